"""Configs: one set of rules, options generated from the fields, JSON round trips and earlier layouts."""

from __future__ import annotations

from pathlib import Path

import pytest

from kinet_manip.cli import Parser
from kinet_manip.collection.config import CollectConfig
from kinet_manip.errors import ArenaError, CameraError, ConfigError
from kinet_manip.learn.config import TrainConfig
from kinet_manip.model.config import BaselineConfig, KINetConfig, ModelConfig
from kinet_manip.model.registry import model_config
from kinet_manip.planning.config import PlanConfig
from kinet_manip.settings import add_options, differences, field_docs, integer, nest, one_of
from kinet_manip.sim.config import WorldConfig


def test_the_rules_name_the_field_the_value_and_what_is_allowed():
    with pytest.raises(ConfigError, match=r"^pushes must be an integer from 1 to 10, got 0$"):
        integer("pushes", 0, 1, 10)
    with pytest.raises(ConfigError, match=r"^seed must be a non-negative integer, got True$"):
        integer("seed", True, 0)
    with pytest.raises(ArenaError, match=r"^arena must be one of blocks, ycb, got 'moon'$"):
        one_of("arena", "moon", ("blocks", "ycb"), ArenaError)
    with pytest.raises(ConfigError, match=r"^lr must be a number > 0 and < 1, got 2$"):
        TrainConfig(data=Path("d"), out=Path("o"), lr=2)


def test_every_option_of_a_config_gets_its_type_choices_default_and_docstring_help():
    p = Parser(prog="x")
    added = add_options(p, WorldConfig, ("arena", "objects", "cameras", "ycb_root", "control_freq"))
    assert added == {
        "arena": "--arena",
        "objects": "--objects",
        "cameras": "--cameras",
        "ycb_root": "--ycb-root",
        "control_freq": "--control-freq",
    }
    args = p.parse_args(["--cameras", "top, angled", "--objects", "4", "--ycb-root", "/tmp/y"])
    assert (
        args.cameras == ("top", "angled")
        and args.objects == 4
        and args.ycb_root == Path("/tmp/y")
        and args.control_freq == 20
    )
    helps = {a.dest: a.help for a in p._actions}
    assert helps["arena"].startswith("blocks (sampled blocks) or ycb") and helps["arena"].endswith("(default blocks)")
    assert helps["ycb_root"].endswith("(default $KINET_YCB_ROOT)")
    with pytest.raises(SystemExit) as exit_:
        p.parse_args(["--arena", "moon"])
    assert exit_.value.code == 2


def test_a_bad_value_of_a_parsed_option_is_a_usage_error_not_a_traceback(capsys):
    p = Parser(prog="x")
    add_options(p, CollectConfig, ("objects",))
    assert p.parse_args(["--objects", "2-4"]).objects == (2, 4)
    with pytest.raises(SystemExit):
        p.parse_args(["--objects", "two"])
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "objects must be N or A-B" in err


def test_docstring_entries_cover_every_option_the_commands_generate():
    for cls in (WorldConfig, CollectConfig, ModelConfig, KINetConfig, BaselineConfig, TrainConfig, PlanConfig):
        docs = field_docs(cls)
        inherited = set(ModelConfig.__dataclass_fields__) if cls in (KINetConfig, BaselineConfig) else set()
        own = set(cls.__dataclass_fields__) - inherited
        assert own <= set(docs), (cls.__name__, sorted(own - set(docs)))


def test_configs_round_trip_through_json_and_nest_one_world():
    collect = CollectConfig(
        WorldConfig(arena="blocks", cameras=("top", "angled"), image_size=32), objects=(2, 4), pushes=3
    )
    assert collect.world.objects == 4 and collect.episode_world(2).objects == 2
    assert CollectConfig.from_json(collect.to_json()) == collect
    plan = PlanConfig(
        checkpoint=Path("c"),
        out=Path("o"),
        world=WorldConfig(objects=5, cameras=("angled",)),
        planners=("cem", "random"),
    )
    assert plan.camera == "angled" and PlanConfig.from_json(plan.to_json()) == plan
    with pytest.raises(CameraError, match="one view"):
        PlanConfig(checkpoint=Path("c"), out=Path("o"), world=WorldConfig(cameras=("top", "angled")))


def test_the_flat_layouts_of_earlier_versions_still_load():
    flat = {
        "arena": "blocks",
        "objects": [3, 3],
        "episodes": 100,
        "pushes": 30,
        "geometry": "train",
        "background": "random",
        "cameras": ["top"],
        "image_size": 64,
        "ycb_root": None,
        "seed": 1,
    }
    old = CollectConfig.from_json(flat)
    assert old.world.background == "random" and old.world.cameras == ("top",) and old.episodes == 100
    assert nest({"world": {"a": 1}, "b": 2}, "world", ("b",)) == {"world": {"a": 1}, "b": 2}


def test_each_model_family_has_its_own_config_and_old_checkpoints_load_as_theirs():
    assert isinstance(model_config("visin", crop_px=12), BaselineConfig) and isinstance(
        model_config("kinet-no-ctr"), KINetConfig
    )
    with pytest.raises(ConfigError, match="model must be one of kinet, kinet-deterministic, kinet-no-ctr"):
        KINetConfig(model="forw")
    # an earlier checkpoint recorded every field for every model
    recorded = {
        **KINetConfig().to_json(),
        "channels": [16, 32, 64],
        "w_feature": 1.0,
        "w_inverse": 1.0,
        "crop_px": 16,
        "pairs": "consecutive",
    }
    assert ModelConfig.from_json(recorded) == KINetConfig()
    del recorded["w_cover"]  # recorded before the cover term existed: trained without it
    assert ModelConfig.from_json(recorded) == KINetConfig(w_cover=0.0)
    del recorded["decoder"]  # recorded before the pixel-shuffle decoder: drawn by upsampling
    assert ModelConfig.from_json(recorded) == KINetConfig(w_cover=0.0, decoder="upsample")
    baseline = {**BaselineConfig(model="forwinv").to_json(), "keypoints": 6, "negatives": "episode"}
    assert ModelConfig.from_json(baseline) == BaselineConfig(model="forwinv")
    with pytest.raises(ConfigError, match="w_competition belong to an earlier keypoint detector"):
        ModelConfig.from_json({**KINetConfig().to_json(), "w_competition": 1.0})


def test_differences_are_named_by_dotted_paths_and_lists_equal_tuples():
    old = CollectConfig().to_json()
    new = CollectConfig(WorldConfig(cameras=("top",), background="random"), episodes=99).to_json()
    assert differences(old, new, ignore=("episodes",)) == {"world.background": ("fixed", "random")}
    assert differences({"a": [1, 2]}, {"a": (1, 2)}) == {} and differences({"f": True}, {"f": 1}) == {"f": (True, 1)}


def test_train_refuses_a_setting_of_the_other_model_family(capsys):
    from kinet_manip.train import main

    assert main(["--data", "d", "--out", "o", "--model", "forw", "--keypoints", "3"]) == 2
    assert (
        capsys.readouterr().err.strip() == "python -m kinet_manip.train: error: --keypoints: keypoints is a setting of "
        "--model kinet, kinet-deterministic, kinet-no-ctr, vcdn, not of --model forw"
    )


def test_help_texts_say_what_a_field_means_and_name_every_arm():
    import re

    from kinet_manip import collect

    configs = (CollectConfig, WorldConfig, TrainConfig, KINetConfig, BaselineConfig, PlanConfig)
    results = re.compile(r"\d+% (closer|further)|seeds? \d|coverage \d|gave coverage", re.IGNORECASE)
    for cls in configs:
        for name, doc in field_docs(cls).items():
            assert not results.search(doc), f"{cls.__name__}.{name}'s help reports a measurement: {doc!r}"
    robots = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "robots").glob("*.toml"))
    robot_help = " ".join(next(a for a in collect.parser()._actions if "--robot" in a.option_strings).help.split())
    assert len(robots) >= 3 and all(r in robot_help for r in robots), robot_help


def _unflagged(parser, classes: tuple[type, ...], aliases: dict[str, str] | None = None) -> list[str]:
    """Fields of `classes` (nested configs field by field) that are neither an option of `parser` nor
    marked internal; `aliases` maps a field to the option that sets it under another name."""
    import dataclasses
    import typing

    from kinet_manip.settings import internal_reason

    dests = {a.dest for a in parser._actions}
    aliases = aliases or {}
    missing = []
    for cls in classes:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            kind = hints[f.name]
            if dataclasses.is_dataclass(kind):
                missing += _unflagged(parser, (ModelConfig,) if kind is ModelConfig else (kind,), aliases)
            elif f.name not in dests and aliases.get(f.name) not in dests and internal_reason(f) is None:
                missing.append(f"{cls.__name__}.{f.name}")
    return missing


def test_every_config_field_is_an_option_or_marked_internal():
    """A field added to a config without an option (and without a reason to have none) fails here."""
    import argparse
    from dataclasses import dataclass, field

    from kinet_manip import collect, plan, train
    from kinet_manip.settings import option

    assert _unflagged(train.parser(), (TrainConfig, KINetConfig, BaselineConfig)) == []
    assert _unflagged(collect.parser(), (CollectConfig,)) == []
    assert _unflagged(plan.parser(), (PlanConfig,), {"cameras": "camera"}) == []

    @dataclass(frozen=True)
    class Toy:
        width: int = 3
        depth: int = 2
        size: int = field(default=64, metadata=option(internal="set from the data"))

    toy = argparse.ArgumentParser()
    add_options(toy, Toy, ("width",))
    assert _unflagged(toy, (Toy,)) == ["Toy.depth"]
