"""scslam's exception hierarchy.

Every error caused by the user's input (files, configs, arguments) is a :class:`ScslamError`;
the CLI prints its message as one line on stderr and exits with code 2. Any other exception is a
bug and keeps its traceback.
"""

from backend.errors import BackendError
from frontend.errors import FrontendError


class ScslamError(Exception):
    """Base class: a problem with the user's input, explained in one line."""


class ConfigError(ScslamError):
    """A config file or ``--set`` override has an unknown key, a wrong type, or bad YAML."""


class DatasetError(ScslamError):
    """A dataset folder, image, calibration or pose file is missing or malformed."""


class OutputError(ScslamError):
    """An output location cannot be written (exists without --overwrite, read-only...)."""


class EvaluationError(ScslamError):
    """Trajectories or depth maps cannot be compared (length mismatch, too short...)."""


class DependencyError(ScslamError):
    """A package a command needs is missing, too old, or cannot be imported (a system library missing)."""


#: Everything the CLI reports as a one-line user error.
USER_ERRORS = (ScslamError, FrontendError, BackendError)
