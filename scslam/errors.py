"""scslam's exception hierarchy.

Every error caused by the user's input (files, configs, arguments, weights...) is a
:class:`ScslamError`, the one root defined in :mod:`scslam_common.errors` and re-exported here; the front
end's ``FrontendError`` and the back end's ``BackendError`` derive from it too. The CLI prints its
message as one line on stderr and exits with code 2. Any other exception is a bug and keeps its
traceback.
"""

from scslam_common.errors import ScslamError

__all__ = [
    "ConfigError",
    "DatasetError",
    "DependencyError",
    "EvaluationError",
    "OutputError",
    "ScslamError",
    "SlamInputError",
    "SlamStateError",
]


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


class SlamStateError(ScslamError):
    """A :class:`scslam.Slam` used out of order: a frame, ``flush`` or ``finish`` after ``finish``
    or ``close``, ``finish`` twice, the depth of a keyframe it does not have (yet)."""


class SlamInputError(ScslamError, ValueError):
    """A value handed to :class:`scslam.Slam` is not one it takes: intrinsics that are not a 3x3
    camera matrix, a bad ``size``, an image of another type, dtype or shape, a time that is not a
    finite number later than the frame before's. Also a :class:`ValueError`, as Python's own
    functions raise for a bad argument."""
