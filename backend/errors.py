"""Errors raised by the back end (caught by the CLI beside ``scslam.errors.ScslamError``)."""


class BackendError(Exception):
    """Base class of every error the back end raises on bad input."""
