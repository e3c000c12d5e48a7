"""Errors raised by the front end.

The front end does not import ``scslam``; the CLI catches :class:`FrontendError` beside
``scslam.errors.ScslamError`` and turns it into one line on stderr.
"""


class FrontendError(Exception):
    """Base class of every error the front end raises on bad input."""


class CheckpointError(FrontendError):
    """A weights file is missing, corrupt, or does not match the architecture."""
