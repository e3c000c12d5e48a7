"""Errors raised by the back end, children of the project's one root ``ScslamError``."""

from scslam_common.errors import ScslamError


class BackendError(ScslamError):
    """Base class of every error the back end raises on bad input."""
