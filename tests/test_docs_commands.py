"""Every `python -m kinet_manip.<command>` that README.md and docs/ show parses against today's CLI: its
options exist and take the values written (nothing runs; paths need not exist)."""

from __future__ import annotations

import importlib
import re
import shlex
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = sorted([REPO / "README.md", REPO / "assets" / "models" / "README.md", *(REPO / "docs").rglob("*.md")])
COMMAND = re.compile(r"python -m kinet_manip\.(\w+(?:\.\w+)*)")
# Where a shell command ends: a comment, a second command, a pipe.
END = re.compile(r"\s#|&&|\|\||;|\s\|\s|`|\)(?=[\s,.:;]|$)|$")
FENCE = re.compile(r"^```.*?^```", re.M | re.S)


def _code(text: str) -> list[str]:
    """The shell lines of a markdown text: fenced and indented code blocks (continuations joined) and
    inline code spans (which may wrap in prose)."""
    snippets = []
    for block in FENCE.findall(text):
        snippets += re.sub(r"\\\n\s*", " ", block).splitlines()[1:-1]
    prose = FENCE.sub("", text)
    snippets += [line for line in prose.splitlines() if line.startswith("    ")]
    snippets += [span.replace("\n", " ") for span in re.findall(r"`([^`]+)`", prose)]
    return [s for s in snippets if "kinet_manip." in s]


def commands() -> list[tuple[str, str, list[str]]]:
    """(where, module, argv) of every command written in the docs; a bare `python -m kinet_manip.x`
    names the command, "..." abbreviates one, and a line that says "since removed" records a command of
    an earlier version (docs/notes/), so none of those is checked."""
    found = []
    for doc in DOCS:
        for line in _code(doc.read_text()):
            for match in COMMAND.finditer(line):
                rest = line[match.end() :]
                text = rest[: END.search(rest).start()]
                if any(c in text for c in "[|<") or "..." in text or "since removed" in line:
                    continue  # a synopsis (alternatives, optional parts, placeholders), an abbreviation, a record
                try:
                    argv = shlex.split(text)
                except ValueError:
                    continue
                if argv:
                    found.append((f"{doc.relative_to(REPO)}: {line.strip()[:60]}", match.group(1), argv))
    return found


FOUND = commands()


def test_the_docs_show_commands_of_every_main_tool():
    modules = {module for _, module, _ in FOUND}
    assert {"collect", "train", "plan", "evaluate", "replay", "sweep", "score"} <= modules, modules
    assert len(FOUND) > 40


@pytest.mark.parametrize(("where", "module", "argv"), FOUND, ids=[w for w, _, _ in FOUND])
def test_each_command_in_the_docs_parses(where, module, argv):
    cli = importlib.import_module(f"kinet_manip.{module}")
    if module == "plan" and "--suite" in argv:
        cli = importlib.import_module("kinet_manip.planning.suite")
    try:
        parsed = cli.parse(argv)
    except SystemExit as exc:
        pytest.fail(f"{where}: python -m kinet_manip.{module} {shlex.join(argv)} does not parse (exit {exc.code})")
    if module == "sweep":  # the options after -- are train's
        importlib.import_module("kinet_manip.train").parse(["--data", "d", "--out", "o", *parsed[1]])
