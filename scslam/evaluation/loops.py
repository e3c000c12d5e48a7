"""Verified loops against the ground truth: revisits (for the recall) and true loops (precision).

A loop is *true* when its measured pose agrees with the ground-truth relative pose of its two
frames; two keyframes are a *revisit* when they are within a radius and
:data:`REVISIT_ANGLE_DEG` of each other (:func:`revisit_radius`: metres by the kind of data).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # for the annotations only: importing the system would pull in gtsam and torch
    from scslam.slam.system import LoopRecord


def _angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angles of ``(..., 3, 3)`` matrices, degrees."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


#: Keyframes count as a revisit of each other only when their orientations differ by less than this.
REVISIT_ANGLE_DEG = 30.0


def _is_revisit(gt: np.ndarray, a: np.ndarray, b: np.ndarray, max_distance: float,
                max_angle_deg: float = REVISIT_ANGLE_DEG) -> np.ndarray:
    d = np.linalg.norm(gt[a, :3, 3] - gt[b, :3, 3], axis=-1)
    R = np.swapaxes(gt[a, :3, :3], -1, -2) @ gt[b, :3, :3]
    return (d < max_distance) & (_angle_deg(R) < max_angle_deg)


def revisit_pairs(gt: np.ndarray, frames_a: Sequence[int], frames_b: Sequence[int], max_distance: float,
                  max_angle_deg: float = REVISIT_ANGLE_DEG) -> np.ndarray:
    """Whether each pair of frames ``(frames_a[k], frames_b[k])`` is a ground-truth revisit: their
    cameras (``gt``: ``(N, 4, 4)`` ``T_world_cam``, metres) closer than ``max_distance`` and their
    orientations within ``max_angle_deg``. ``(K,)`` bool."""
    a, b = np.asarray(frames_a, dtype=np.int64), np.asarray(frames_b, dtype=np.int64)
    if not len(a):
        return np.zeros(0, bool)
    return _is_revisit(np.asarray(gt, dtype=np.float64), a, b, max_distance, max_angle_deg)


#: Kinds of driving data, where a revisit is within :data:`OUTDOOR_REVISIT_M` of the first visit.
DRIVING_KINDS = ("kitti_odometry", "kitti_raw")
#: Revisit radius of driving data (metres): KITTI's lanes, a car passing the same place.
OUTDOOR_REVISIT_M = 10.0
#: Elsewhere (7-Scenes, a HoloLens walk, own footage with ground truth), a handheld camera
#: indoors: a revisit is within this many metres (and :data:`REVISIT_ANGLE_DEG`), where the two
#: views share most of what they see at a room's depths of 1-3 m.
INDOOR_REVISIT_M = 0.3
#: Kinds whose revisit radius is :data:`INDOOR_REVISIT_M` whatever the ground truth's extent.
INDOOR_KINDS = ("7scenes",)
#: Other footage (folders, videos), indoors or out: the radius is this share of the ground truth's
#: extent (the diagonal of the box its positions fill), between :data:`INDOOR_REVISIT_M` and
#: :data:`OUTDOOR_REVISIT_M`: a walk through rooms 12 m across or less gets 0.3 m (the shared
#: HoloLens walk: 6.6 m), a drive 400 m across or more 10 m.
REVISIT_EXTENT_SHARE = 0.025


def revisit_radius(kind: str, gt: np.ndarray) -> float:
    """The revisit radius in metres for loop recall (``eval.revisit_distance: 0``, automatic):
    :data:`OUTDOOR_REVISIT_M` for driving data; :data:`INDOOR_REVISIT_M` for indoor kinds
    (7-Scenes); other footage: :data:`REVISIT_EXTENT_SHARE` of the ground truth's extent, between
    the two. (A quarter of the extent, as before, called 7-Scenes views 0.47 m apart a revisit.)
    ``gt``: ``(N, 4, 4)`` ground-truth poses in metres."""
    if kind in DRIVING_KINDS:
        return OUTDOOR_REVISIT_M
    if kind in INDOOR_KINDS:
        return INDOOR_REVISIT_M
    positions = np.asarray(gt, dtype=np.float64)[:, :3, 3]
    extent = float(np.linalg.norm(positions.max(axis=0) - positions.min(axis=0))) if len(positions) else 0.0
    return float(np.clip(REVISIT_EXTENT_SHARE * extent, INDOOR_REVISIT_M, OUTDOOR_REVISIT_M))


@dataclass
class LoopTruth:
    """Verified loops against the ground truth.

    A loop is *true* when its measured ``T_i_j`` agrees with the ground-truth relative pose of its
    two frames: rotation within ``max_rotation_deg`` and translation, times the trajectory's
    scale (estimate units to metres), within ``max_translation``.

    Attributes:
        true: per loop record, whether it is true.
        accepted / true_accepted: loops accepted by verification, and how many are true.
        used / true_used: loops the solver kept (GNC), and how many are true.
        precision: ``true_accepted / accepted`` (None without accepted loops).
        revisit_queries: keyframes with a ground-truth revisit (closer than ``revisit_distance``,
            orientations within :data:`REVISIT_ANGLE_DEG`) among the keyframes older than the
            detector's ``exclude_recent`` window.
        recall: fraction of those keyframes with at least one true accepted loop (None when none).
    """

    true: list[bool]
    accepted: int
    true_accepted: int
    used: int
    true_used: int
    precision: float | None
    revisit_queries: int
    recall: float | None
    scale: float
    max_translation: float
    max_rotation_deg: float
    revisit_distance: float

    def to_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "true"}


def loop_truth(loops: Sequence[LoopRecord], keyframe_frames: Sequence[int], gt: np.ndarray, exclude_recent: int,
               scale: float = 1.0, max_translation: float = 1.0, max_rotation_deg: float = 5.0,
               revisit_distance: float = 10.0) -> LoopTruth:
    """Check loop records (with ``candidate``, ``frame_i``, ``frame_j``, ``used``) against ``gt``.

    Args:
        loops: :class:`scslam.slam.system.LoopRecord` s.
        keyframe_frames: frame of each keyframe, in keyframe order.
        gt: ``(N, 4, 4)`` ground truth of the frames.
        exclude_recent: the detector's window of recent keyframes that are never candidates.
        scale: metres per estimate unit (the 7-DoF alignment's scale of the trajectory).
        max_translation, max_rotation_deg: tolerances of a true loop (metres, degrees).
        revisit_distance: keyframes closer than this (metres) are revisits (for the recall).
    """
    gt = np.asarray(gt, dtype=np.float64)
    true = []
    for r in loops:
        T = r.candidate.T_i_j
        if T is None:
            true.append(False)
            continue
        T_gt = np.linalg.inv(gt[r.frame_i]) @ gt[r.frame_j]
        rot = float(_angle_deg(np.asarray(T)[:3, :3].T @ T_gt[:3, :3]))
        trans = float(np.linalg.norm(scale * np.asarray(T)[:3, 3] - T_gt[:3, 3]))
        true.append(rot < max_rotation_deg and trans < max_translation)
    true_a = np.array(true, bool)
    accepted = np.array([r.candidate.accepted for r in loops], bool)
    used = np.array([r.used for r in loops], bool)
    kf = np.asarray(keyframe_frames, dtype=np.int64)
    hit = {int(r.frame_j) for r, t, a in zip(loops, true, accepted) if t and a}
    queries = found = 0
    for q in range(len(kf)):
        older = kf[: max(0, q - int(exclude_recent))]
        if len(older) and _is_revisit(gt, older, np.full(len(older), kf[q]), revisit_distance).any():
            queries += 1
            found += int(kf[q]) in hit
    n_acc = int(accepted.sum())
    return LoopTruth(
        true=true, accepted=n_acc, true_accepted=int((true_a & accepted).sum()),
        used=int(used.sum()), true_used=int((true_a & used).sum()),
        precision=float((true_a & accepted).sum()) / n_acc if n_acc else None,
        revisit_queries=queries, recall=found / queries if queries else None, scale=float(scale),
        max_translation=float(max_translation), max_rotation_deg=float(max_rotation_deg),
        revisit_distance=float(revisit_distance),
    )
