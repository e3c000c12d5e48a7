"""The one root of scslam's exceptions.

Every error the project raises on bad input (a file, a config, an argument, a weights file...)
derives from :class:`ScslamError`: ``frontend.errors.FrontendError``,
``backend.errors.BackendError`` and the application's errors in ``scslam.errors``. A user (and
the CLI) catches them all with ``except ScslamError``; any other exception is a bug.
"""


class ScslamError(Exception):
    """Base class: a problem with the user's input, explained in one line."""
