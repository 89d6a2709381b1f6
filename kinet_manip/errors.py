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

    def __reduce__(self):  # rebuilt from its arguments when it crosses processes (workers, Ray)
        return type(self), (self.reason, self.detail)


class ObjectStateWithheld(KinetError):
    """Planning code read the objects' poses or geometry, which a robot does not know (PushWorld.withheld)."""


class EpisodeError(KinetError):
    """An episode file cannot be read; ``path`` names it and the message says what is wrong."""

    def __init__(self, path, detail: str) -> None:
        super().__init__(f"{path}: {detail}")
        self.path = path
        self.detail = detail

    def __reduce__(self):  # rebuilt from its arguments when it crosses processes (workers, Ray)
        return type(self), (self.path, self.detail)


class TruncatedEpisode(EpisodeError):
    """The file ends early (a crash or a copy cut short): no MCAP footer."""


class CorruptEpisode(EpisodeError):
    """A CRC does not match or a record cannot be parsed: the bytes changed after writing."""


class NotMCAP(EpisodeError):
    """The file does not start with the MCAP magic."""


class NotAnEpisode(EpisodeError):
    """A valid MCAP file that is not a kinet_manip episode (no `episode` metadata, or it breaks the contract)."""


class NewerFormat(EpisodeError):
    """An episode written by a newer kinet_manip than this one; upgrade to read it."""


class DatasetError(KinetError):
    """An output or dataset folder cannot be used as asked (not a folder, not empty, config mismatch)."""


class CheckpointError(KinetError):
    """A checkpoint is missing, truncated or unreadable, or does not fit the run (config, data)."""


class NonFiniteTraining(KinetError):
    """Training steps in a row whose loss or gradients were not finite (none was applied): the run stopped."""


class RunFolderBusy(KinetError):
    """Another live process holds the run folder (runfolder.RunLock); nothing was touched."""
