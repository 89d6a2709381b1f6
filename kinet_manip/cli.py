"""What every command line shares: one-line errors with exit code 2, option names in messages, and
SIGTERM answered as Ctrl-C is (exit code 143 instead of 130)."""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import sys
import threading
from pathlib import Path
from typing import NoReturn

from kinet_manip.errors import KinetError

USAGE_ERROR = 2
INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT
TERMINATED = 143  # SIGTERM (what SLURM, Kubernetes and `timeout` send first), as a shell reports it


DISK_FULL = 74  # a write failed for want of room: a full disk, a quota, a size limit (sysexits' EX_IOERR)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C raises KeyboardInterrupt, so that every command answers both alike:
    what is finished is kept, what is in progress is saved, and the command to continue is printed."""


_TERMINATION = threading.Event()


def terminate_as_interrupt(defer: bool = False) -> None:
    """From now on SIGTERM raises Terminated in the main thread (a no-op outside it); with `defer`, it
    only records the request (termination_requested), for a loop that must stop at a point every
    process agrees on: torchrun's processes, one of which may be inside a collective when it arrives.
    A process forked later inherits the handler but not the answer: there SIGTERM ends it as by default
    (a pool's worker that its parent terminates prints no traceback of its own)."""
    if threading.current_thread() is not threading.main_thread():
        return

    owner = os.getpid()

    def raise_terminated(signum: int, frame: object) -> None:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # a second SIGTERM ends the process at once
        if os.getpid() != owner:  # a forked worker that inherited this handler: end as SIGTERM does
            os.kill(os.getpid(), signal.SIGTERM)
            return
        _TERMINATION.set()
        if not defer:
            raise Terminated

    signal.signal(signal.SIGTERM, raise_terminated)


def termination_requested() -> bool:
    """Whether SIGTERM has arrived since terminate_as_interrupt (with defer, nothing else tells)."""
    return _TERMINATION.is_set()


def interrupt_code(exc: KeyboardInterrupt) -> int:
    """The exit code of a command ended by `exc`: 143 for SIGTERM (also where a library turned it into a
    plain KeyboardInterrupt on its way, as Ray's wait does), 130 for Ctrl-C."""
    return TERMINATED if isinstance(exc, Terminated) or _TERMINATION.is_set() else INTERRUPTED


class Parser(argparse.ArgumentParser):
    """argparse, but a bad option prints one line (no usage block) and exits 2."""

    @classmethod
    def for_command(cls, prog: str, doc: str, epilog: str = "") -> Parser:
        """A command's parser from its module docstring: the first paragraph describes it, the rest
        (its example commands) is the epilog, as written."""
        head, _, rest = doc.partition("\n\n")
        return cls(
            prog=prog, description=head, epilog=rest + epilog, formatter_class=argparse.RawDescriptionHelpFormatter
        )

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see --help)", file=sys.stderr)
        sys.exit(USAGE_ERROR)


def exit_now(code: int) -> NoReturn:
    """End the process with `code` once everything is written and closed, without unloading its
    modules: robosuite, numba and MuJoCo take about 0.3 s to tear down, a fifth of a short command."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def command_line(prog: str, argv: list[str] | None) -> str:
    """`prog` with the arguments it was given (sys.argv's when `argv` is None), quoted for a shell: what a
    command whose finished parts are reused prints as the command that continues it."""
    return f"{prog} {shlex.join(sys.argv[1:] if argv is None else argv)}".strip()


def disk_full_exit(prog: str, exc: OSError, kept: str, resume: str) -> int:
    """For a full disk (runfolder.disk_full): say in one line what could not be written, what is kept and
    how to continue once there is room, and return DISK_FULL. Any other OSError is raised again."""
    from kinet_manip.runfolder import disk_full

    full = disk_full(exc)
    if full is None:
        raise exc
    print(
        f"{prog}: error: {full.strerror or full} writing {full.filename}; {kept}. Free some space, then continue "
        f"with: {resume}",
        file=sys.stderr,
    )
    return DISK_FULL


def fail(prog: str, exc: KinetError, options: dict[str, str] | None = None) -> int:
    """Print `exc` as one line, naming the option when its message starts with a config field."""
    message = str(exc)
    head = message.split(" ", 1)[0]
    if options and head in options:
        message = f"{options[head]}: {message}"
    print(f"{prog}: error: {message}", file=sys.stderr)
    return USAGE_ERROR


def ycb_root_option(arena: str, root: Path | None) -> Path | None:
    """--ycb-root resolved for --arena ycb (else passed through); YCBError naming the option if unusable."""
    if arena != "ycb":
        return root
    from kinet_manip.errors import YCBError
    from kinet_manip.sim.ycb import resolve_root

    try:
        return resolve_root(root).resolve()
    except YCBError as exc:
        raise YCBError(f"--ycb-root: {exc}") from None


def given_options(parser: argparse.ArgumentParser, argv: list[str] | None) -> set[str]:
    """The destinations of the options written on the command line (not left at their defaults)."""
    saved = [(a, a.default) for a in parser._actions]
    try:
        for action, _ in saved:
            action.default = argparse.SUPPRESS
        return set(vars(parser.parse_args(argv)))
    finally:
        for action, default in saved:
            action.default = default


def python_command(module: str) -> str:
    """`<this interpreter> -m module`, short when the interpreter lies under the working directory
    (.venv/bin/python), so that a printed hint runs as written without an activated environment."""
    exe = Path(sys.executable)
    try:
        exe = exe.relative_to(Path.cwd())
    except ValueError:
        pass
    return f"{shlex.quote(str(exe))} -m {module}"
