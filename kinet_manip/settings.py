"""What every config dataclass shares: one set of validation rules, JSON round trips, and command-line
options generated from the fields, so that an option is declared once, where its field is.

A field's help is its entry in the class docstring (a line `name: text`, continued by more-indented
lines; `a, b: text` documents two). Field metadata adds what the type cannot say:

    arena: str = field(default="blocks", metadata=option(choices=ARENAS))
    objects: tuple[int, int] = field(default=(3, 3), metadata=option(parse=object_range, show="3"))

Standard library only: the config modules import this and nothing heavier.
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from kinet_manip.errors import ConfigError, KinetError


# --- validation ------------------------------------------------------------------------------------
def integer(name: str, value: Any, low: int, high: int | None = None, error: type[Exception] = ConfigError) -> int:
    """`value` if it is an int (not a bool) in [low, high]; else `error` naming the field and the range."""
    if isinstance(value, bool) or not isinstance(value, int) or value < low or (high is not None and value > high):
        if high is not None:
            allowed = f"an integer from {low} to {high}"
        else:
            allowed = (
                "a non-negative integer"
                if low == 0
                else "a positive integer"
                if low == 1
                else f"an integer of at least {low}"
            )
        raise error(f"{name} must be {allowed}, got {value!r}")
    return value


def number(
    name: str,
    value: Any,
    low: float | None = None,
    high: float | None = None,
    *,
    above: float | None = None,
    below: float | None = None,
    error: type[Exception] = ConfigError,
) -> float:
    """`value` if it is a real number within the bounds (low <= value <= high, above < value < below)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and value == value
    ok = ok and (low is None or value >= low) and (high is None or value <= high)
    ok = ok and (above is None or value > above) and (below is None or value < below)
    if not ok:
        if low == 0 and high is None and above is None and below is None:
            allowed = "a non-negative number"
        elif above == 0 and low is None and high is None and below is None:
            allowed = "positive"
        else:
            parts = [
                f">= {low}" if low is not None else "",
                f"> {above}" if above is not None else "",
                f"<= {high}" if high is not None else "",
                f"< {below}" if below is not None else "",
            ]
            allowed = "a number " + " and ".join(p for p in parts if p)
        raise error(f"{name} must be {allowed}, got {value!r}")
    return value


def one_of(name: str, value: Any, allowed: Iterable[Any], error: type[Exception] = ConfigError) -> Any:
    """`value` if it is one of `allowed`; else `error` listing them."""
    allowed = tuple(allowed)
    if value not in allowed:
        raise error(f"{name} must be one of {', '.join(map(str, allowed))}, got {value!r}")
    return value


def distinct(name: str, values: Iterable[Any], allowed: Iterable[Any], error: type[Exception] = ConfigError) -> tuple:
    """`values` as a tuple if they are one or more distinct members of `allowed`."""
    values, allowed = tuple(values), tuple(allowed)
    if not values or len(set(values)) != len(values) or any(v not in allowed for v in values):
        raise error(f"{name} must be distinct names from {', '.join(map(str, allowed))}, got {list(values)!r}")
    return values


def set_field(config: Any, name: str, value: Any) -> None:
    """Normalise a field of a frozen dataclass in its __post_init__ (a list to a tuple, a str to a Path)."""
    object.__setattr__(config, name, value)


# --- JSON ------------------------------------------------------------------------------------------
def to_json(config: Any) -> dict:
    """A config dataclass as JSON-ready values: Paths as strings, tuples as lists, nested configs as dicts."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return to_json(v)
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, (tuple, list)):
            return [plain(x) for x in v]
        return v

    return {f.name: plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def from_json(cls: type, d: dict) -> Any:
    """The inverse of `to_json` for `cls`: lists back to tuples, nested configs through their own from_json.
    An unknown key raises ConfigError naming it."""
    hints = typing.get_type_hints(cls)
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ConfigError(f"{cls.__name__} has no setting {', '.join(unknown)}")
    values = {}
    for name, value in d.items():
        kind = _strip_none(hints[name])
        if dataclasses.is_dataclass(kind) and isinstance(value, dict):
            value = getattr(kind, "from_json", lambda v, kind=kind: from_json(kind, v))(value)
        elif typing.get_origin(kind) is tuple and isinstance(value, list):
            value = tuple(value)
        values[name] = value
    return cls(**values)


ABSENT = object()
"""A key that one side of `differences` does not have."""


def differences(
    old: Mapping, new: Mapping, ignore: Iterable[str] = (), same: Callable[[Any, Any], bool] | None = None
) -> dict[str, tuple[Any, Any]]:
    """{dotted name: (old value, new value)} for every setting that differs between two `to_json` dicts
    (nested dicts field by field, "world.arena"); `ignore` holds names, or prefixes of dotted names,
    that may differ. Lists and tuples are equal when their items are; a missing key is ABSENT."""
    same = same or _same_json
    ignored = set(ignore)
    out: dict[str, tuple[Any, Any]] = {}

    def walk(a: Mapping, b: Mapping, prefix: str) -> None:
        for k in list(a) + [k for k in b if k not in a]:
            name = prefix + str(k)
            parts = name.split(".")
            if any(".".join(parts[:i]) in ignored for i in range(1, len(parts) + 1)):
                continue
            x, y = a.get(k, ABSENT), b.get(k, ABSENT)
            if isinstance(x, Mapping) and isinstance(y, Mapping):
                walk(x, y, name + ".")
            elif not (x is y if ABSENT in (x, y) else same(x, y)):
                out[name] = (x, y)

    walk(old, new, "")
    return out


def _same_json(a: Any, b: Any) -> bool:
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same_json(x, y) for x, y in zip(a, b))
    if isinstance(a, bool) != isinstance(b, bool):  # True == 1 in Python, not in a config
        return False
    return a == b


def nest(d: dict, key: str, names: Iterable[str], **extra: Any) -> dict:
    """An earlier flat layout read as the nested one: the `names` found at the top of `d` moved into
    d[key] (with `extra` set there too). A dict that has `key` already is returned as it is."""
    if key in d:
        return dict(d)
    d = dict(d)
    d[key] = {**{n: d.pop(n) for n in names if n in d}, **extra}
    return d


# --- command-line options ----------------------------------------------------------------------------
def option(
    *,
    choices: Iterable[Any] | Callable[[], Iterable[Any]] | None = None,
    parse: Callable[[str], Any] | None = None,
    show: str | None = None,
    metavar: str | None = None,
    flag: str | None = None,
    internal: str | None = None,
) -> dict:
    """Field metadata for `add_options`: allowed values (or a function giving them when the option is made),
    a parser of the option's text (its errors should be the package's), the default as the option would be
    written, a metavar, a flag other than --field-name.
    `internal` says why a field has no option at all (a test wants every other field to have one)."""
    return {
        "cli": {
            "choices": None if choices is None else choices if callable(choices) else tuple(choices),
            "parse": parse,
            "show": show,
            "metavar": metavar,
            "flag": flag,
            "internal": internal,
        }
    }


def internal_reason(field: dataclasses.Field) -> str | None:
    """Why `field` has no command-line option, or None if it should have one."""
    return field.metadata.get("cli", {}).get("internal")


def field_docs(cls: type) -> dict[str, str]:
    """Each field's entry in the class docstring, joined to one line."""
    docs: dict[str, str] = {}
    current: list[str] = []
    for line in (cls.__doc__ or "").splitlines():
        m = re.match(r"^    ([a-z_][a-z0-9_]*(?:, [a-z_][a-z0-9_]*)*): (.*)$", line)
        if m:
            current = m.group(1).split(", ")
            for name in current:
                docs[name] = m.group(2).strip()
        elif current and line.startswith("        ") and line.strip():
            for name in current:
                docs[name] += " " + line.strip()
        else:
            current = []
    return docs


def flag_of(field: dataclasses.Field) -> str:
    return field.metadata.get("cli", {}).get("flag") or "--" + field.name.replace("_", "-")


def flags(cls: type, names: Iterable[str] | None = None) -> dict[str, str]:
    """{field: its option} for the fields of `cls` (all, or `names`), for naming options in error messages."""
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    return {n: flag_of(by_name[n]) for n in (names if names is not None else by_name)}


def add_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    names: Iterable[str],
    defaults: Any | None = None,
) -> dict[str, str]:
    """Add one option per named field of config class `cls`, typed by its annotation, with its docstring
    entry as help and its default (from `defaults`, an instance, or the class's own) shown. Returns {field: flag}."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    by_name = {f.name: f for f in dataclasses.fields(cls)}
    added = {}
    for name in names:
        field = by_name[name]
        meta = field.metadata.get("cli", {})
        required = (
            defaults is None and field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING
        )
        default = getattr(defaults, name) if defaults is not None else _default(field)
        kind = _strip_none(hints[name])
        kwargs: dict[str, Any] = {"dest": name, "default": default}
        if meta.get("parse"):
            kwargs["type"] = _argparse_type(meta["parse"])
        elif kind is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif typing.get_origin(kind) is tuple:
            kwargs["type"] = _comma_list(typing.get_args(kind)[0])
        elif kind in (int, float, str, Path):
            kwargs["type"] = kind
        if meta.get("choices") is not None and not meta.get("parse") and typing.get_origin(kind) is not tuple:
            choices = meta["choices"]
            kwargs["choices"] = tuple(choices() if callable(choices) else choices)
        if meta.get("metavar"):
            kwargs["metavar"] = meta["metavar"]
        shown = meta.get("show") or _show(default)
        text = docs.get(name, "").replace("%", "%%")
        kwargs["help"] = text if required else f"{text} (default {shown})" if text else f"default {shown}"
        if required:
            kwargs["required"] = True
            del kwargs["default"]
        flag = flag_of(field)
        parser.add_argument(flag, **kwargs)
        added[name] = flag
    return added


def chosen(args: argparse.Namespace, names: Iterable[str]) -> dict[str, Any]:
    """The parsed values of the named fields, ready for the config's constructor."""
    return {n: getattr(args, n) for n in names}


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    if field.default_factory is not dataclasses.MISSING:
        return field.default_factory()
    return None


def _show(value: Any) -> str:
    if value is None:
        return "none"
    if isinstance(value, (tuple, list)):
        return ",".join(map(str, value))
    return str(value)


def _strip_none(kind: Any) -> Any:
    """X for `X | None` (or Optional[X]), else the type itself."""
    if typing.get_origin(kind) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return kind


def _argparse_type(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    """`parse` with the package's errors turned into argparse's, so a bad value is one usage line."""

    def wrapped(text: str) -> Any:
        try:
            return parse(text)
        except KinetError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    wrapped.__name__ = getattr(parse, "__name__", "value")
    return wrapped


def _comma_list(item: type) -> Callable[[str], tuple]:
    def parse(text: str) -> tuple:
        return tuple(item(part.strip()) for part in text.split(",") if part.strip())

    parse.__name__ = f"comma-separated {item.__name__}"
    return parse
