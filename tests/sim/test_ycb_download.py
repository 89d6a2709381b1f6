"""ycb_download against a loopback HTTP server serving small fake archives (no internet)."""

from __future__ import annotations

import functools
import http.server
import io
import os
import struct
import subprocess
import sys
import tarfile
import threading
import zlib
from pathlib import Path

import pytest

from kinet_manip.errors import ConfigError, DownloadError
from kinet_manip.sim.ycb_download import (
    OFFICIAL_BASE_URL,
    archive_url,
    download_ycb,
    main,
)

REPO = Path(__file__).resolve().parents[2]
OBJ = "003_cracker_box"
OBJ2 = "005_tomato_soup_can"


def _png() -> bytes:
    """A valid 1x1 grey PNG."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", 1, 1, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\x00\x80")) + chunk(b"IEND", b"")
    )


MESH = {
    "textured.obj": b"mtllib textured.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1\n",
    "textured.mtl": b"newmtl material_0\nmap_Kd texture_map.png\n",
    "texture_map.png": _png(),
}


def _write_tgz(path: Path, members: dict[str, bytes], links: dict[str, str] | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with tarfile.open(path, "w:gz") as tar:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
        for name, target in (links or {}).items():
            info = tarfile.TarInfo(name)
            info.type = tarfile.SYMTYPE
            info.linkname = target
            tar.addfile(info)


def _good(obj: str) -> dict[str, bytes]:
    return {f"{obj}/google_16k/{name}": data for name, data in MESH.items()}


class _Handler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, format: str, *args: object) -> None:  # keep pytest output quiet
        pass


@pytest.fixture
def server(tmp_path: Path):
    """Serve tmp_path/www on 127.0.0.1; yields (base_url, www, requested paths)."""
    www = tmp_path / "www"
    (www / "google").mkdir(parents=True)
    requests: list[str] = []

    class Handler(_Handler):
        def do_GET(self) -> None:
            requests.append(self.path)
            super().do_GET()

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(www)))
    thread = threading.Thread(target=httpd.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}/data", www, requests
    finally:
        httpd.shutdown()
        httpd.server_close()
        thread.join(timeout=5)


def _publish(www: Path, obj: str, members: dict[str, bytes], links: dict[str, str] | None = None) -> None:
    # The handler serves www/, and base_url ends in /data, so archives live under www/data/google/.
    _write_tgz(www / "data" / "google" / f"{obj}_google_16k.tgz", members, links)


def _assert_layout(root: Path, obj: str) -> None:
    for name, data in MESH.items():
        assert (root / obj / "google_16k" / name).read_bytes() == data


def _leftovers(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir()) if root.exists() else []


def test_archive_url_default_is_official() -> None:
    assert archive_url(OBJ) == f"{OFFICIAL_BASE_URL}/google/{OBJ}_google_16k.tgz"
    assert archive_url(OBJ, "http://x/data/") == f"http://x/data/google/{OBJ}_google_16k.tgz"


def test_download_produces_layout_then_skips_then_force(server, tmp_path: Path) -> None:
    base, www, requests = server
    _publish(www, OBJ, _good(OBJ))
    _publish(www, OBJ2, _good(OBJ2))
    root = tmp_path / "ycb"

    folders = download_ycb([OBJ, OBJ2], root, base_url=base)
    assert folders == [root / OBJ, root / OBJ2]
    _assert_layout(root, OBJ)
    _assert_layout(root, OBJ2)
    assert _leftovers(root) == [OBJ, OBJ2]
    assert len(requests) == 2

    assert download_ycb([OBJ], root, base_url=base) == [root / OBJ]
    assert len(requests) == 2  # already present: no second request

    (root / OBJ / "google_16k" / "textured.obj").write_bytes(b"stale")
    (root / OBJ / "poisson").mkdir()  # another YCB format beside google_16k must survive
    download_ycb([OBJ], root, base_url=base, force=True)
    assert requests[-1] == f"/data/google/{OBJ}_google_16k.tgz" and len(requests) == 3
    _assert_layout(root, OBJ)
    assert (root / OBJ / "poisson").is_dir()
    assert _leftovers(root) == [OBJ, OBJ2]


def test_incomplete_existing_folder_is_redownloaded(server, tmp_path: Path) -> None:
    base, www, requests = server
    _publish(www, OBJ, _good(OBJ))
    root = tmp_path / "ycb"
    (root / OBJ / "google_16k").mkdir(parents=True)
    (root / OBJ / "google_16k" / "textured.obj").write_bytes(b"half")
    download_ycb([OBJ], root, base_url=base)
    assert len(requests) == 1
    _assert_layout(root, OBJ)
    assert _leftovers(root) == [OBJ]


def test_404_raises_and_leaves_nothing(server, tmp_path: Path) -> None:
    base, _www, _requests = server
    root = tmp_path / "ycb"
    with pytest.raises(DownloadError) as err:
        download_ycb([OBJ], root, base_url=base)
    message = str(err.value)
    assert OBJ in message and "404" in message and f"{base}/google/{OBJ}_google_16k.tgz" in message
    assert _leftovers(root) == []


def test_unreachable_server_raises_download_error(tmp_path: Path) -> None:
    import socket

    with socket.socket() as sock:  # a loopback port nobody listens on
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    root = tmp_path / "ycb"
    with pytest.raises(DownloadError, match=OBJ):
        download_ycb([OBJ], root, base_url=f"http://127.0.0.1:{port}/data", timeout_s=5)
    assert _leftovers(root) == []


@pytest.mark.parametrize(
    "extra, links, needle",
    [
        ({f"{OBJ}/../evil": b"x"}, None, "../evil"),
        ({"/tmp/evil_abs": b"x"}, None, "/tmp/evil_abs"),
        ({}, {f"{OBJ}/google_16k/link": "/etc/passwd"}, "link"),
    ],
    ids=["dotdot", "absolute", "symlink"],
)
def test_unsafe_member_raises_and_leaves_nothing(server, tmp_path: Path, extra, links, needle) -> None:
    base, www, _requests = server
    _publish(www, OBJ, {**_good(OBJ), **extra}, links)
    root = tmp_path / "ycb"
    with pytest.raises(DownloadError) as err:
        download_ycb([OBJ], root, base_url=base)
    message = str(err.value)
    assert f"{OBJ}_google_16k.tgz" in message and needle in message
    assert _leftovers(root) == []
    assert not (tmp_path / "evil").exists()


def test_wrong_top_folder_raises_and_leaves_nothing(server, tmp_path: Path) -> None:
    base, www, _requests = server
    _publish(www, OBJ, _good("004_sugar_box"))
    root = tmp_path / "ycb"
    with pytest.raises(DownloadError, match="004_sugar_box"):
        download_ycb([OBJ], root, base_url=base)
    assert _leftovers(root) == []


def test_missing_mesh_file_or_garbage_raises(server, tmp_path: Path) -> None:
    base, www, _requests = server
    members = _good(OBJ)
    del members[f"{OBJ}/google_16k/texture_map.png"]
    _publish(www, OBJ, members)
    (www / "data" / "google" / f"{OBJ2}_google_16k.tgz").write_bytes(b"not a tarball")
    root = tmp_path / "ycb"
    with pytest.raises(DownloadError, match="texture_map.png"):
        download_ycb([OBJ], root, base_url=base)
    with pytest.raises(DownloadError, match=OBJ2):
        download_ycb([OBJ2], root, base_url=base)
    assert _leftovers(root) == []


@pytest.mark.parametrize("bad", ["cracker_box", "3_cracker_box", "003_Cracker", "003_../x", "003_a b", ""])
def test_bad_object_name_raises_config_error(tmp_path: Path, bad: str) -> None:
    with pytest.raises(ConfigError) as err:
        download_ycb([OBJ, bad], tmp_path / "ycb", base_url="http://127.0.0.1:9/data")
    assert repr(bad) in str(err.value) and "NNN_name" in str(err.value)
    assert not (tmp_path / "ycb").exists()  # checked before anything is created or fetched


def _cli(*args: str, env_root: str | None = None) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "KINET_YCB_ROOT"}
    if env_root is not None:
        env["KINET_YCB_ROOT"] = env_root
    return subprocess.run(
        [sys.executable, "-m", "kinet_manip.sim.ycb_download", *args],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_cli_bad_name_exits_2_with_one_line(tmp_path: Path) -> None:
    result = _cli("cracker_box", "--root", str(tmp_path / "ycb"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "cracker_box" in lines[0]
    assert "Traceback" not in result.stderr


def test_cli_downloads_against_local_server(server, tmp_path: Path) -> None:
    base, www, requests = server
    _publish(www, OBJ, _good(OBJ))
    root = tmp_path / "ycb"
    result = _cli(OBJ, "--root", str(root), "--base-url", base)
    assert result.returncode == 0, result.stderr
    _assert_layout(root, OBJ)
    out = result.stdout.strip().splitlines()
    assert out[0].startswith("downloaded") and OBJ in out[0]
    assert out[-1] == f"YCB root: {root}"

    again = _cli(OBJ, "--base-url", base, env_root=str(root))  # --root from KINET_YCB_ROOT
    assert again.returncode == 0, again.stderr
    assert again.stdout.startswith("already present") and len(requests) == 1


def test_cli_download_error_is_one_line(server, tmp_path: Path, capsys) -> None:
    base, _www, _requests = server
    assert main([OBJ, "--root", str(tmp_path / "ycb"), "--base-url", base]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "404" in err[0]


def test_cli_requires_root_without_env(tmp_path: Path) -> None:
    result = _cli(OBJ)
    assert result.returncode == 2 and "--root" in result.stderr and "Traceback" not in result.stderr
