"""The package's exceptions: one root, one subclass per failure a user can meet.

Every message names the offending value and what is allowed, so a CLI can print it as one line.
"""

from __future__ import annotations


class KinetError(Exception):
    """Root of every error kinet_manip raises on purpose."""


class ConfigError(KinetError, ValueError):
    """A configuration value is out of range or of the wrong kind."""


class ArenaError(ConfigError):
    """An arena cannot be built from the requested objects, geometry or background."""


class YCBError(KinetError):
    """A YCB root is missing, empty, or holds an object that cannot be loaded."""


class DownloadError(YCBError):
    """Fetching or unpacking a YCB archive failed."""


class CameraError(KinetError, ValueError):
    """An unknown camera, or a pixel that does not map onto the table plane."""


class PushRejected(KinetError):
    """A push was refused before it started; ``reason`` says why (nothing was executed)."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(f"push rejected ({reason}): {detail}")
        self.reason = reason
        self.detail = detail
