"""Errors raised by the front end, children of the project's one root ``ScslamError``.

The front end does not import ``scslam``; the root lives in the leaf package ``scslam_common``, so
``except ScslamError`` (the CLI's) catches every front-end error too.
"""

from scslam_common.errors import ScslamError


class FrontendError(ScslamError):
    """Base class of every error the front end raises on bad input."""


class CheckpointError(FrontendError):
    """A weights file is missing, corrupt, or does not match the architecture."""
