"""What the streaming system tells an onlooker while it runs: the observer hook.

A :class:`SlamObserver` is handed to :class:`~scslam.slam.api.Slam` (``observer=``) or
:func:`~scslam.app.run.run_slam`; the system calls its methods as the run goes::

    start(K, size, timestamps, gt)  once, before the first frame: by Slam (times and truth None),
                                    or by run_slam with the sequence's (gt: None without ground truth)
    frame(...)                      every frame tracked, in order (its tracked pose, PoseNet's, image, time)
    keyframe(...)                   every keyframe (its image and predicted depth), after its frame
    loop(record)                    every verified loop candidate, accepted or rejected
    graph(poses)                    after every online pose-graph update (optimised keyframe poses)
    solved(result)                  after the batch solve (every frame placed)
    map(mesh_path, cloud_path)      run_slam, once mesh.ply and cloud.ply are written
    close()                         once, at the end: by Slam on finish, close or the end of its
                                    with block (also after an error); run_slam leaves it to its caller

The base class does nothing; the system skips every call when no observer is given (``None``),
so watching costs nothing when off. :class:`scslam.viz.RerunObserver` logs it all to Rerun.
Observers must not keep the arrays they are given beyond the call unless they copy them: the
system reuses none of them, but the keyframe store may.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


class SlamObserver:
    """The hook's methods, each a no-op here; subclass and override what you need.

    Shapes: poses ``(4, 4)`` float64 ``T_world_cam`` (world = the first camera), images ``(H, W, 3)``
    uint8 RGB, depth ``(h, w)`` float32 in network units, ``K`` ``(3, 3)``.
    """

    def start(self, K: np.ndarray, size: tuple[int, int], timestamps: np.ndarray | None,
              gt: np.ndarray | None) -> None:
        """Before the first frame: intrinsics, ``(W, H)``, the sequence's times ``(N,)`` and its
        ground-truth poses ``(N, 4, 4)`` (None without)."""

    def frame(self, index: int, t: float, image: np.ndarray, T_world_tracked: np.ndarray, *,
              T_world_posenet: np.ndarray, keyframe: bool, residual: tuple[str, float] | None) -> None:
        """Frame ``index`` (count of frames tracked, from 0) at time ``t`` s was tracked.

        ``T_world_tracked``: the tracker's pose, refined where the refinement was taken, the one
        the pose graph is built on (:attr:`scslam.FramePose.T_world_cam`); ``T_world_posenet``:
        PoseNet's frame-to-frame chain (the paper's odometry, ``trajectory_f2f``), the same pose
        without ``tracker.refine``. ``residual``: the pose refinement's cost of this frame's
        pose, ``(name, value)``: ``("photometric_residual", robust RMS in 0-1 intensities)``
        for ``tracker.refine: direct``, ``("sampson_distance_px", median Sampson distance in
        pixels)`` for ``epipolar``; ``hybrid`` gives the first, or the second where it took the
        epipolar pose; None without refinement (or before the first keyframe)."""

    def keyframe(self, kf_id: int, index: int, image: np.ndarray, depth: np.ndarray,
                 T_world_tracked: np.ndarray) -> None:
        """Frame ``index`` became keyframe ``kf_id`` with this predicted ``depth``, at its tracked
        pose (``T_world_tracked`` as for :meth:`frame`)."""

    def loop(self, record: Any) -> None:
        """A loop candidate was verified (:class:`~scslam.slam.system.LoopRecord`; accepted or not:
        ``record.candidate.accepted``, ``record.candidate.reason``)."""

    def graph(self, poses: dict[int, np.ndarray]) -> None:
        """The online solver updated the graph: ``{keyframe id: optimised T_world_kf}``."""

    def solved(self, result: Any) -> None:
        """The batch solve is done (:class:`~scslam.slam.system.Solution`: ``f2f``, ``opt``,
        ``keyframes``, ``loops``, ``keyframe_poses``)."""

    def map(self, mesh_path: Path | None, cloud_path: Path | None) -> None:
        """The map was written (None: no map)."""

    def close(self) -> None:
        """The run is over (also after an error or Ctrl-C): flush and release what is held."""


class BorrowedObserver(SlamObserver):
    """``observer`` lent to a :class:`~scslam.slam.api.Slam` by the one who starts and closes it.

    Every event but :meth:`start` and :meth:`close` is passed on; those two are left to the
    owner, who knows more than the Slam (:func:`~scslam.slam.run.run_slam` starts its observer
    with the sequence's times and ground truth, and tells it of the map after the solve).
    """

    def __init__(self, observer: SlamObserver):
        self.observer = observer

    def start(self, K: np.ndarray, size: tuple[int, int], timestamps: np.ndarray | None,
              gt: np.ndarray | None) -> None:
        """The owner's to call."""

    def frame(self, index: int, t: float, image: np.ndarray, T_world_tracked: np.ndarray, *,
              T_world_posenet: np.ndarray, keyframe: bool, residual: tuple[str, float] | None) -> None:
        self.observer.frame(index, t, image, T_world_tracked, T_world_posenet=T_world_posenet,
                            keyframe=keyframe, residual=residual)

    def keyframe(self, kf_id: int, index: int, image: np.ndarray, depth: np.ndarray,
                 T_world_tracked: np.ndarray) -> None:
        self.observer.keyframe(kf_id, index, image, depth, T_world_tracked)

    def loop(self, record: Any) -> None:
        self.observer.loop(record)

    def graph(self, poses: dict[int, np.ndarray]) -> None:
        self.observer.graph(poses)

    def solved(self, result: Any) -> None:
        self.observer.solved(result)

    def map(self, mesh_path: Path | None, cloud_path: Path | None) -> None:
        self.observer.map(mesh_path, cloud_path)

    def close(self) -> None:
        """The owner's to call."""
