"""robosuite, imported once and quietly, with images the right way up. Every module of this package
that uses robosuite imports this module first."""

from __future__ import annotations

import contextlib
import io
import logging

import kinet_manip  # noqa: F401  (sets MUJOCO_GL before mujoco loads)
from kinet_manip.errors import ConfigError

# robosuite logs four warnings and prints two lines at import about optional extras we do not
# use (private macros, robosuite_models, gym); keep them off the user's terminal. Its INFO lines
# ("Loading controller configuration") are dropped too; its warnings and errors still show.
logging.disable(logging.WARNING)
try:
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            import robosuite
        except ModuleNotFoundError as exc:
            if exc.name != "robosuite":
                raise
            raise ConfigError(
                "robosuite is not installed; install it without its dependencies: "
                "pip install --no-deps robosuite==1.5.2 (make install does; README.md, set-up, says why)"
            ) from None
        import robosuite.utils.camera_utils  # noqa: F401  (imports robosuite.wrappers, which prints)
        from robosuite import macros
finally:
    logging.disable(logging.NOTSET)
logging.getLogger("robosuite_logs").setLevel(logging.WARNING)

# Images come out upside down otherwise.
macros.IMAGE_CONVENTION = "opencv"
