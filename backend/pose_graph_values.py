"""gtsam pieces of the pose graph: variable keys, Sim(3) conversions and diagonal noise models.

Noise sigmas follow gtsam's tangent order: ``(rx, ry, rz, tx, ty, tz)`` for Pose3, then the log of
the scale as a seventh entry for Similarity3.
"""

from __future__ import annotations

import gtsam
import numpy as np

from backend.util import sigmas_vector


def key(i: int) -> int:
    """gtsam key of keyframe ``i``'s variable."""
    return gtsam.symbol("x", i)


def to_sim3(T: np.ndarray, scale: float = 1.0) -> gtsam.Similarity3:
    """(4, 4) rigid ``T`` with scale ``s`` -> the similarity ``p -> s R p + t``."""
    # gtsam's Similarity3(R, t, s) maps p -> s (R p + t), hence t / s.
    return gtsam.Similarity3(gtsam.Rot3(T[:3, :3]), T[:3, 3] / scale, float(scale))


def from_sim3(S: gtsam.Similarity3) -> tuple[np.ndarray, float]:
    """Similarity ``p -> s R p + t`` -> (rigid (4, 4) ``[R, t; 0 1]``, ``s``)."""
    s = float(S.scale())
    T = np.eye(4)
    T[:3, :3] = S.rotation().matrix()
    T[:3, 3] = s * np.asarray(S.translation())
    return T, s


def scaled(T_a_b: np.ndarray, s: float) -> np.ndarray:
    """Relative transform whose translation is expressed in units ``s`` times larger."""
    out = T_a_b.copy()
    out[:3, 3] *= s
    return out


def diagonal_noise(sigmas, scale_sigma: float, dim: int) -> gtsam.noiseModel.Base:
    """Diagonal Gaussian noise of dimension ``dim``: the six ``sigmas`` (rx, ry, rz, tx, ty, tz),
    and ``scale_sigma`` as the seventh for Sim(3) (``dim`` 7)."""
    s = sigmas_vector(sigmas, 6, "sigmas")
    if dim == 7:
        s = np.append(s, scale_sigma)
    return gtsam.noiseModel.Diagonal.Sigmas(s)
