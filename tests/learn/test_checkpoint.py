"""Checkpoints: weights_only round trips, atomic saves, damaged files, rng restore, config and data checks."""

from __future__ import annotations

import os
import random
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from kinet_manip import CheckpointError, KinetError
from kinet_manip.errors import DatasetError
from kinet_manip.learn import checkpoint as ck
from kinet_manip.learn.checkpoint import (
    CHECKPOINT_VERSION,
    config_differences,
    data_fingerprint,
    load_checkpoint,
    make_state,
    rng_state,
    save_checkpoint,
    set_rng_state,
)

CONFIG = {"lr": 1e-3, "keypoints": 6, "camera": "top", "sizes": (64, 64), "model": {"hidden": 32, "depth": 2}}


def _trained(seed: int = 0):
    torch.manual_seed(seed)
    model = torch.nn.Sequential(torch.nn.Linear(4, 16), torch.nn.ReLU(), torch.nn.Linear(16, 2))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=2, gamma=0.5)
    for _ in range(3):
        opt.zero_grad()
        model(torch.randn(8, 4)).pow(2).sum().backward()
        opt.step()
        sched.step()
    return model, opt, sched


def _state(model, opt, sched, step: int = 3):
    return make_state(
        model=model.state_dict(),
        optimizer=opt.state_dict(),
        scheduler=sched.state_dict(),
        rng=rng_state(),
        step=step,
        epoch=1,
        config=CONFIG,
        data_fingerprint="ab" * 32,
    )


def _tmp_files(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if ".tmp-" in p.name]


def test_round_trip_loads_with_weights_only_and_resumes_the_optimizer(tmp_path):
    model, opt, sched = _trained()
    path = save_checkpoint(tmp_path / "last.pt", _state(model, opt, sched))
    assert path == tmp_path / "last.pt" and _tmp_files(tmp_path) == []
    torch.load(path, weights_only=True)  # what load_checkpoint relies on

    state = load_checkpoint(path)
    assert state["format"] == "kinet_manip.checkpoint" and state["format_version"] == CHECKPOINT_VERSION
    assert state["step"] == 3 and state["epoch"] == 1 and state["config"] == CONFIG
    for k, v in model.state_dict().items():
        assert torch.equal(state["model"][k], v)

    model2, opt2, sched2 = _trained(seed=1)
    model2.load_state_dict(state["model"])
    opt2.load_state_dict(state["optimizer"])
    sched2.load_state_dict(state["scheduler"])
    assert sched2.get_last_lr() == sched.get_last_lr()
    for p, q in zip(opt.state_dict()["state"].values(), opt2.state_dict()["state"].values()):
        assert torch.equal(p["exp_avg"], q["exp_avg"]) and torch.equal(p["exp_avg_sq"], q["exp_avg_sq"])
    # one more identical step on both gives identical weights
    x = torch.randn(8, 4)
    for m, o in ((model, opt), (model2, opt2)):
        o.zero_grad()
        m(x).pow(2).sum().backward()
        o.step()
    for a, b in zip(model.parameters(), model2.parameters()):
        assert torch.equal(a, b)


def test_restoring_the_rng_reproduces_torch_numpy_and_python(tmp_path):
    torch.manual_seed(5), np.random.seed(5), random.seed(5)
    np.random.randn()  # leaves a cached gaussian in numpy's state
    random.gauss(0, 1)  # and in Python's
    save_checkpoint(tmp_path / "rng.pt", make_state(rng=rng_state()))

    def draw():
        return (
            torch.rand(5).tolist(),
            np.random.rand(5).tolist(),
            np.random.randn(3).tolist(),
            [random.random() for _ in range(5)],
            random.gauss(0, 1),
        )

    expected = draw()
    torch.manual_seed(99), np.random.seed(99), random.seed(99)
    assert draw() != expected
    set_rng_state(load_checkpoint(tmp_path / "rng.pt")["rng"])
    assert draw() == expected


def test_missing_checkpoint(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint at .*nope.pt"):
        load_checkpoint(tmp_path / "nope.pt")
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        load_checkpoint(tmp_path)


def test_truncated_checkpoints_raise_checkpoint_error_naming_the_file(tmp_path):
    model, opt, sched = _trained()
    good = save_checkpoint(tmp_path / "good.pt", _state(model, opt, sched)).read_bytes()
    assert (
        len(good) > 8192
    )  # cuts past the first 4 KiB make torch's zip reader raise OSError (EINVAL), not RuntimeError
    bad = tmp_path / "bad.pt"
    for cut in sorted({0, 1, 3, 10, 100, len(good) // 2, len(good) - 100, len(good) - 22, len(good) - 1}):
        bad.write_bytes(good[:cut])
        with pytest.raises(CheckpointError, match=r"bad\.pt: truncated or corrupt checkpoint") as info:
            load_checkpoint(bad)
        assert isinstance(info.value, KinetError)
    bad.write_bytes(b"hello, not a checkpoint at all")
    with pytest.raises(CheckpointError, match="bad.pt"):
        load_checkpoint(bad)


def test_flipped_bytes_in_tensor_data_fail_the_crc_check(tmp_path):
    path = save_checkpoint(tmp_path / "w.pt", make_state(w=torch.arange(4096, dtype=torch.float32)))
    data = bytearray(path.read_bytes())
    at = data.find(torch.arange(4096, dtype=torch.float32)[1000:1004].numpy().tobytes())
    assert at > 0
    data[at] ^= 0x01
    path.write_bytes(bytes(data))
    assert load_checkpoint(path, check_crc=False)["w"][1000] != 1000.0  # torch alone loads the damage silently
    with pytest.raises(CheckpointError, match=r"w\.pt: truncated or corrupt checkpoint \(CRC mismatch"):
        load_checkpoint(path)


def test_files_that_load_but_are_not_our_checkpoints(tmp_path):
    path = tmp_path / "x.pt"
    for obj, pattern in [
        ([1, 2, 3], "not a kinet_manip checkpoint"),
        ({"model": {}}, "not a kinet_manip checkpoint"),
        ({"format": "kinet_manip.checkpoint"}, "format_version must be an int"),
        ({"format": "kinet_manip.checkpoint", "format_version": "1"}, "format_version must be an int"),
        ({"format": "kinet_manip.checkpoint", "format_version": CHECKPOINT_VERSION + 1}, "newer kinet_manip"),
    ]:
        torch.save(obj, path)
        with pytest.raises(CheckpointError, match=pattern) as info:
            load_checkpoint(path)
        assert "x.pt" in str(info.value)
    torch.save({"format": "kinet_manip.checkpoint", "format_version": 1, "a": np.zeros(3)}, path)
    with pytest.raises(CheckpointError, match="weights_only"):
        load_checkpoint(path)


def test_make_state_keeps_its_keys():
    with pytest.raises(ValueError, match="format"):
        make_state(format="mine")


def test_a_save_that_fails_midway_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    model, opt, sched = _trained()
    path = save_checkpoint(tmp_path / "last.pt", _state(model, opt, sched))
    before = path.read_bytes()

    real_save = torch.save

    def half_then_fail(obj, f, *a, **k):
        f.write(b"PK\x03\x04 partial bytes")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(ck.torch, "save", half_then_fail)
    with pytest.raises(OSError, match="No space left"):
        save_checkpoint(path, _state(model, opt, sched, step=4))
    monkeypatch.setattr(ck.torch, "save", real_save)
    assert path.read_bytes() == before and _tmp_files(tmp_path) == []

    with pytest.raises(Exception, match="pickle|lambda"):  # torch.save writes part of the zip before failing
        save_checkpoint(path, make_state(fn=lambda x: x))
    assert path.read_bytes() == before and _tmp_files(tmp_path) == []

    with pytest.raises(CheckpointError, match="numpy"):  # picklable, but weights_only loading would refuse it
        save_checkpoint(path, make_state(arr=np.zeros(3)))
    assert path.read_bytes() == before and _tmp_files(tmp_path) == []
    assert load_checkpoint(path)["step"] == 3


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_ctrl_c_in_the_middle_of_a_save_arrives_once_the_checkpoint_is_whole(tmp_path, monkeypatch, name):
    """torch.save turns a KeyboardInterrupt raised during its write into a RuntimeError; the trainer's
    save on Ctrl-C (or on SIGTERM, which the commands raise as Terminated) must not be lost to that."""
    import signal

    from kinet_manip import cli
    from kinet_manip.cli import Terminated, terminate_as_interrupt

    number = getattr(signal, name)

    model, opt, sched = _trained()
    path = save_checkpoint(tmp_path / "last.pt", _state(model, opt, sched))
    real_save = torch.save

    class InterruptedFile:  # the file torch.save writes to; Ctrl-C lands after a few of its writes
        def __init__(self, f):
            self.f, self.writes = f, 0

        def write(self, data):
            self.writes += 1
            if self.writes == 3:
                os.kill(os.getpid(), number)
            return self.f.write(data)

        def __getattr__(self, name):
            return getattr(self.f, name)

    monkeypatch.setattr(ck.torch, "save", lambda obj, f: real_save(obj, InterruptedFile(f)))
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    terminate_as_interrupt()
    try:
        with pytest.raises(Terminated if name == "SIGTERM" else KeyboardInterrupt):
            save_checkpoint(path, _state(model, opt, sched, step=4))
    finally:
        for s, h in handlers.items():
            signal.signal(s, h)
        cli._TERMINATION.clear()  # what the SIGTERM recorded stays in this test
    assert load_checkpoint(path)["step"] == 4 and _tmp_files(tmp_path) == []


def test_config_differences():
    assert config_differences(CONFIG, dict(CONFIG)) == []
    assert config_differences(CONFIG, {**CONFIG, "sizes": [64, 64]}) == []  # a tuple that went through JSON
    now = {**CONFIG, "lr": 2e-3, "keypoints": 9, "model": {"hidden": 32, "depth": 3}, "epochs": 10}
    del now["camera"]
    assert config_differences(CONFIG, now) == [
        "lr: 0.001 in the checkpoint, 0.002 now",
        "keypoints: 6 in the checkpoint, 9 now",
        "camera: 'top' in the checkpoint, absent now",
        "model.depth: 2 in the checkpoint, 3 now",
        "epochs: absent in the checkpoint, 10 now",
    ]
    only_keypoints = config_differences(CONFIG, now, ignore=["lr", "epochs", "model", "camera"])
    assert only_keypoints == ["keypoints: 6 in the checkpoint, 9 now"]
    assert config_differences(CONFIG, now, ignore=["model.depth", "lr", "keypoints", "camera", "epochs"]) == []
    assert config_differences({"flag": True}, {"flag": 1}) == ["flag: True in the checkpoint, 1 now"]
    assert config_differences({"x": float("nan")}, {"x": float("nan")}) == []


def test_data_fingerprint(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    a.write_bytes(b"\x89MCAP0\r\n" + bytes(range(200)))
    b.write_bytes(b"\x89MCAP0\r\n" + bytes(50))
    fp = data_fingerprint([a, b])
    assert len(fp) == 64 and int(fp, 16) >= 0
    assert data_fingerprint([b, a]) == fp  # order of the list does not matter

    st = a.stat()
    os.utime(a, (st.st_atime + 100, st.st_mtime + 100))
    time.sleep(0.01)
    assert data_fingerprint([a, b]) == fp  # touched, not changed

    data = bytearray(a.read_bytes())
    data[-5] ^= 0xFF
    a.write_bytes(bytes(data))
    changed = data_fingerprint([a, b])
    assert changed != fp

    c = tmp_path / "c.mcap"
    c.write_bytes(b"\x89MCAP0\r\n")
    assert data_fingerprint([a, b, c]) != changed
    assert data_fingerprint([a]) != changed

    moved = tmp_path / "moved"
    moved.mkdir()
    for p in (a, b):
        (moved / p.name).write_bytes(p.read_bytes())
    assert data_fingerprint([moved / "a.mcap", moved / "b.mcap"]) == changed  # the folder does not count

    with pytest.raises(DatasetError, match="gone.mcap"):
        data_fingerprint([tmp_path / "gone.mcap"])


def test_an_episode_or_a_dataset_given_as_a_checkpoint_is_named_for_what_it_is(tmp_path):
    from kinet_manip.data import schema as S
    from kinet_manip.learn.inference import load_trained_model

    data = tmp_path / "data"
    data.mkdir()
    episode = data / S.episode_name(0)
    episode.write_bytes(S.MCAP_MAGIC + b"\x00" * 64)
    with pytest.raises(CheckpointError, match=r"episode_000000\.mcap is an episode file \(MCAP\), not a checkpoint"):
        load_trained_model(episode)
    with pytest.raises(CheckpointError, match=r"is a dataset folder, not a training run; train one with"):
        load_trained_model(data)
    other = tmp_path / "notes.pt"
    other.write_bytes(b"hello, not a checkpoint at all")
    with pytest.raises(CheckpointError, match=r"notes\.pt: not a checkpoint \(checkpoints are torch zip archives"):
        load_trained_model(other)
