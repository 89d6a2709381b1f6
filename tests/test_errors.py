"""The package's exceptions cross process boundaries intact: a spawned worker's or a Ray task's error
reaches the collecting process with its type, message and fields."""

from __future__ import annotations

import inspect
import pickle

import kinet_manip.errors as E


def _all_errors() -> list[type[E.KinetError]]:
    return [cls for _, cls in inspect.getmembers(E, inspect.isclass) if issubclass(cls, E.KinetError)]


def test_every_error_pickles_with_its_message_and_fields():
    errors = _all_errors()
    assert len(errors) >= 15
    for cls in errors:
        n = len(inspect.signature(cls.__init__).parameters) - 1  # without self
        args = ("a/path", "what went wrong")[:n] if n <= 2 else None
        exc = cls(*args) if args else cls("what went wrong")
        back = pickle.loads(pickle.dumps(exc))
        assert type(back) is cls and str(back) == str(exc) and vars(back) == vars(exc), cls.__name__
