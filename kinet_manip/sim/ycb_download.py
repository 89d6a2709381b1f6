"""Download official YCB ``google_16k`` meshes into a YCB root, crash-safely.

Layout written (the official one, which the YCB loader reads)::

    <root>/<id>_<name>/google_16k/{textured.obj, textured.mtl, texture_map.png, ...}

Each archive is fetched into a temporary file inside ``root``, unpacked into a temporary folder
inside ``root`` after every member has been checked, verified, and only then renamed into place,
so an interrupted or failed run never leaves a half-written object folder behind.

CLI::

    python -m kinet_manip.sim.ycb_download 003_cracker_box 005_tomato_soup_can --root ~/ycb
"""

from __future__ import annotations

import argparse
import http.client
import os
import re
import shutil
import sys
import tarfile
import tempfile
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Sequence
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from kinet_manip.errors import ConfigError, DownloadError, KinetError
from kinet_manip.sim.ycb import YCB_ROOT_ENV as ROOT_ENV_VAR

OFFICIAL_BASE_URL = "http://ycb-benchmarks.s3-website-us-east-1.amazonaws.com/data"
"""Where the YCB project publishes its archives; ``<base>/google/<object>_google_16k.tgz``."""

REQUIRED_FILES = ("textured.obj", "textured.mtl", "texture_map.png")
_PRESENT_FILES = ("textured.obj", "texture_map.png")
_NAME_RE = re.compile(r"[0-9]{3}_[a-z0-9_]+")
_CHUNK = 1 << 20


def check_object_name(obj: str) -> str:
    """Return ``obj`` if it is a YCB object name like ``003_cracker_box``, else raise ConfigError.

    The name becomes a URL component and a folder name, so anything else is refused up front.
    """
    if not isinstance(obj, str) or _NAME_RE.fullmatch(obj) is None:
        raise ConfigError(
            f"YCB object name {obj!r} is not of the form NNN_name "
            "(three digits, '_', then lowercase letters, digits or '_'; e.g. '003_cracker_box')"
        )
    return obj


def archive_url(obj: str, base_url: str = OFFICIAL_BASE_URL) -> str:
    """The URL of ``obj``'s ``google_16k`` archive under ``base_url``."""
    return f"{base_url.rstrip('/')}/google/{check_object_name(obj)}_google_16k.tgz"


def object_present(folder: str | Path) -> bool:
    """True if ``folder`` (``<root>/<object>``) already holds a usable ``google_16k`` mesh."""
    mesh = Path(folder) / "google_16k"
    return all((mesh / name).is_file() for name in _PRESENT_FILES)


def download_ycb(
    objects: Sequence[str],
    root: str | Path,
    *,
    base_url: str = OFFICIAL_BASE_URL,
    force: bool = False,
    timeout_s: float = 60.0,
) -> list[Path]:
    """Fetch each object's ``google_16k`` archive into ``root`` and return the object folders.

    Objects already present are skipped unless ``force``. All names are checked before anything is
    fetched. Raises ConfigError for a bad argument and DownloadError for a network, HTTP or archive
    failure; on failure nothing half-written is left in ``root``.
    """
    if isinstance(objects, str):
        raise ConfigError(f"objects must be a sequence of YCB object names, got the string {objects!r}")
    names = [check_object_name(obj) for obj in objects]
    scheme = urllib.parse.urlsplit(base_url).scheme
    if scheme not in ("http", "https", "file"):
        raise ConfigError(f"base_url {base_url!r} must be an http://, https:// or file:// URL")
    if not timeout_s > 0:
        raise ConfigError(f"timeout_s must be > 0 seconds, got {timeout_s!r}")
    root = Path(root).expanduser()
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DownloadError(f"cannot create YCB root {str(root)!r}: {exc}") from exc

    folders = []
    for obj in names:
        folder = root / obj
        if force or not object_present(folder):
            _download_one(obj, root, archive_url(obj, base_url), timeout_s)
        folders.append(folder)
    return folders


def _download_one(obj: str, root: Path, url: str, timeout_s: float) -> None:
    """Fetch, check, unpack and install one archive; temporaries are always removed."""
    try:
        fd, partial_name = tempfile.mkstemp(prefix=f".download_{obj}_", suffix=".tgz.partial", dir=root)
    except OSError as exc:
        raise DownloadError(f"cannot write into YCB root {str(root)!r}: {exc}") from exc
    partial = Path(partial_name)
    staging: Path | None = None
    try:
        with os.fdopen(fd, "wb") as out:
            _fetch(obj, url, out, timeout_s)
        staging = Path(tempfile.mkdtemp(prefix=f".download_{obj}_", suffix=".extract", dir=root))
        _extract(obj, url, partial, staging)
        _install(obj, root, staging / obj)
    except OSError as exc:
        raise DownloadError(f"installing YCB object {obj!r} into {str(root)!r} failed: {exc}") from exc
    finally:
        partial.unlink(missing_ok=True)
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)


def _fetch(obj: str, url: str, out: BinaryIO, timeout_s: float) -> None:
    """Stream ``url`` into the open file ``out``; network and HTTP errors become DownloadError."""
    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response:
            shutil.copyfileobj(response, out, _CHUNK)
    except urllib.error.HTTPError as exc:
        cause = f"HTTP {exc.code} {exc.reason}"
    except urllib.error.URLError as exc:
        cause = str(exc.reason)
    except (http.client.HTTPException, OSError) as exc:  # timeouts, resets, truncated bodies
        cause = f"{type(exc).__name__}: {exc}"
    else:
        return
    cause = " ".join(cause.split()) or "unknown error"
    raise DownloadError(f"downloading YCB object {obj!r} from {url} failed: {cause}")


def _extract(obj: str, url: str, archive: Path, dest: Path) -> None:
    """Unpack ``archive`` into ``dest`` after refusing unsafe members; verify the mesh files."""
    label = url.rsplit("/", 1)[-1]
    try:
        with tarfile.open(archive, "r:gz") as tar:
            members = tar.getmembers()
            for member in members:
                _check_member(obj, label, member)
            if hasattr(tarfile, "data_filter"):  # Python >= 3.10.12 / 3.11.4
                tar.extractall(dest, members=members, filter="data")
            else:  # pragma: no cover - older interpreters rely on _check_member alone
                tar.extractall(dest, members=members)
    except DownloadError:
        raise
    except (tarfile.TarError, OSError, EOFError) as exc:
        raise DownloadError(f"archive {label} for YCB object {obj!r} is unreadable: {exc}") from exc
    mesh = dest / obj / "google_16k"
    missing = [name for name in REQUIRED_FILES if not (mesh / name).is_file()]
    if missing:
        raise DownloadError(f"archive {label} for YCB object {obj!r} lacks {obj}/google_16k/{', '.join(missing)}")


def _check_member(obj: str, label: str, member: tarfile.TarInfo) -> None:
    """Refuse absolute paths, ``..``, links, devices and members outside the ``<obj>/`` folder."""
    name = member.name
    path = PurePosixPath(name)
    if path.is_absolute() or name.startswith("\\") or re.match(r"[A-Za-z]:", name):
        problem = "an absolute path"
    elif ".." in path.parts or "\\" in name:
        problem = "a path leaving the archive ('..' or '\\')"
    elif not (member.isfile() or member.isdir()):
        problem = "a link or special file"
    elif not path.parts or path.parts[0] != obj:
        problem = f"outside the top folder {obj!r}"
    else:
        return
    raise DownloadError(f"archive {label} for YCB object {obj!r} has unsafe member {name!r}: {problem}")


def _install(obj: str, root: Path, staged: Path) -> None:
    """Rename the verified ``staged`` object folder into ``root``.

    A new object gets the whole folder in one rename. An existing one (``force``, or a folder
    without a complete mesh) only has its ``google_16k`` swapped, so other YCB formats stored
    beside it survive; the old mesh is restored if the swap fails.
    """
    target = root / obj
    if not target.exists():
        os.replace(staged, target)
        return
    mesh = target / "google_16k"
    trash = Path(tempfile.mkdtemp(prefix=f".download_{obj}_", suffix=".old", dir=root))
    try:
        had_old = mesh.exists() or mesh.is_symlink()
        if had_old:
            os.replace(mesh, trash / "google_16k")
        try:
            os.replace(staged / "google_16k", mesh)
        except BaseException:
            if had_old:
                os.replace(trash / "google_16k", mesh)
            raise
    finally:
        shutil.rmtree(trash, ignore_errors=True)


def parse(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line's options."""
    env_root = os.environ.get(ROOT_ENV_VAR) or None
    parser = argparse.ArgumentParser(
        prog="python -m kinet_manip.sim.ycb_download",
        description="Download official YCB google_16k meshes into a YCB root "
        "(<root>/<id>_<name>/google_16k/textured.obj, ...).",
    )
    parser.add_argument("objects", nargs="+", metavar="OBJECT", help="YCB object names, e.g. 003_cracker_box")
    parser.add_argument(
        "--root",
        default=env_root,
        required=env_root is None,
        help=f"YCB root directory to fill (default: ${ROOT_ENV_VAR}"
        + (f", now {env_root!r})" if env_root else ", which is not set)"),
    )
    parser.add_argument(
        "--base-url",
        default=OFFICIAL_BASE_URL,
        help="server holding google/<object>_google_16k.tgz (default: the official YCB bucket)",
    )
    parser.add_argument("--force", action="store_true", help="download again even if the object is already present")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point: download the named objects, print one line each, return the exit code."""
    args = parse(argv)
    root = Path(args.root).expanduser()
    try:
        for obj in args.objects:
            check_object_name(obj)
        for obj in args.objects:
            present = not args.force and object_present(root / obj)
            (folder,) = download_ycb([obj], root, base_url=args.base_url, force=args.force)
            print(f"{'already present' if present else 'downloaded'}: {obj} -> {folder}")
    except KinetError as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(f"YCB root: {root}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
