"""Keyframe pose graph on gtsam: odometry and loop edges, batch LM / GNC or iSAM2.

Variables are the keyframe poses ``T_world_kf`` (``Pose3``), or, with
``PoseGraphConfig.similarity``, similarities ``S_world_kf = [s R, t; 0 1]`` (``Similarity3``) whose
scale ``s`` absorbs the slow scale drift of monocular odometry (scale-drift-aware pose graphs,
Strasdat et al. 2010). Edges are ``BetweenFactor`` s of a measured ``T_i_j`` (frame ``j`` into frame
``i``); the first keyframe carries a prior. Loop edges take a robust loss (Huber or Cauchy), or the
whole batch problem is solved by graduated non-convexity (``GncLMOptimizer``), which then treats the
prior and odometry as known inliers.

Noise sigmas follow gtsam's tangent order: ``(rx, ry, rz, tx, ty, tz)`` for Pose3, then the log of
the scale as a seventh entry for Similarity3. Rotation sigmas are in radians, translation sigmas in
the units of the odometry (network units for the learned front end).

With its helpers (:mod:`backend.pose_graph_values`: keys, Sim(3) and noise models;
:mod:`backend.pose_graph_solver`: the batch LM / GNC solve; :mod:`backend.pose_graph_g2o`: g2o
files) it is the only part of the back end that imports gtsam.
"""

from __future__ import annotations

import math
import os
import time
from collections import deque
from dataclasses import dataclass, field

import gtsam
import numpy as np

from backend.config import GNC_LOSSES, OPTIMIZERS, ROBUST_LOSSES, PoseGraphConfig  # noqa: F401 - re-exported
from backend.errors import BackendError
from backend.pose_graph_g2o import read_g2o
from backend.pose_graph_solver import solve_batch
from backend.pose_graph_values import diagonal_noise, from_sim3, key, scaled, to_sim3
from backend.util import as_pose

__all__ = ["GNC_LOSSES", "OPTIMIZERS", "ROBUST_LOSSES", "OptimizationSummary", "PoseGraph", "PoseGraphConfig",
           "read_g2o"]


@dataclass
class OptimizationSummary:
    """What the last :meth:`PoseGraph.optimize` or :meth:`PoseGraph.update` did.

    Attributes:
        method: ``"lm"``, ``"gnc"`` or ``"isam2"``.
        iterations: LM iterations; -1 for GNC (gtsam does not report them); iSAM2 steps run.
        initial_error: total graph error at the start (nan for iSAM2).
        final_error: total graph error at the end (nan for iSAM2, to keep updates cheap).
        seconds: wall time of the solve.
        loop_weights: GNC only: final weight of each loop edge, keyed by ``(i, j)`` of the edge in
            insertion order as a list of ``((i, j), weight)``; 0 means rejected as an outlier.
    """

    method: str
    iterations: int
    initial_error: float
    final_error: float
    seconds: float
    loop_weights: list[tuple[tuple[int, int], float]] = field(default_factory=list)


@dataclass
class _Edge:
    i: int
    j: int
    kind: str  # "odometry" or "loop"
    T_i_j: np.ndarray  # (4, 4) rigid
    scale: float  # Sim(3) scale of the measurement (1 for rigid odometry)
    noise: gtsam.noiseModel.Base  # Gaussian noise of the edge, dimension 6 or 7


class PoseGraph:
    """Keyframe pose graph.

    Typical use::

        graph = PoseGraph(PoseGraphConfig())
        graph.add_keyframe(0, T_world_kf0)
        graph.add_keyframe(1, T_world_kf1)
        graph.add_odometry(0, 1, T_0_1)
        graph.add_loop(0, 57, T_0_57)
        poses = graph.optimize()          # {keyframe id: (4, 4) T_world_kf}

    or, online, :meth:`update` after each keyframe (iSAM2). Keyframe ids are non-negative ints;
    the first keyframe added is anchored by the prior.
    """

    def __init__(self, config: PoseGraphConfig | None = None) -> None:
        self.config = config if config is not None else PoseGraphConfig()
        c = self.config
        self._dim = 7 if c.similarity else 6
        self._odometry_noise = self._diagonal(c.odometry_sigmas, c.odometry_scale_sigma)
        self._loop_noise = self._diagonal(c.loop_sigmas, c.loop_scale_sigma)
        self._prior_noise = self._diagonal(c.prior_sigmas, c.prior_scale_sigma)
        self._first: int | None = None
        self._initial: dict[int, np.ndarray | None] = {}  # id -> (4, 4) initial T_world_kf or None
        self._edges: list[_Edge] = []
        self._odometry_neighbours: dict[int, list[tuple[int, np.ndarray]]] = {}
        self._estimate: dict[int, np.ndarray] = {}
        self._estimate_keys: list[int] = []
        self._estimate_array = np.zeros((0, 4, 4))
        self._scales: dict[int, float] = {}
        self.summary: OptimizationSummary | None = None
        # iSAM2 state: what has already been handed to it.
        self._isam: gtsam.ISAM2 | None = None
        self._isam_keys: set[int] = set()
        self._isam_edges = 0

    # ----------------------------------------------------------------------------------- building
    def _diagonal(self, sigmas, scale_sigma: float) -> gtsam.noiseModel.Base:
        return diagonal_noise(sigmas, scale_sigma, self._dim)

    def _check_id(self, i, name: str) -> int:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0:
            raise BackendError(f"{name}: expected a non-negative integer keyframe id, got {i!r}")
        return int(i)

    def add_keyframe(self, i: int, T_world_kf: np.ndarray | None = None) -> None:
        """Add keyframe ``i`` with its initial pose.

        Args:
            i: keyframe id (non-negative int, new).
            T_world_kf: (4, 4) initial camera pose. When None, it is chained at solve time from a
                neighbour through an odometry edge (the neighbour's latest estimate composed with
                the edge), which suits online use after a loop closure has moved the estimate.
                The first keyframe defaults to the identity.
        """
        i = self._check_id(i, "add_keyframe")
        if i in self._initial:
            raise BackendError(f"add_keyframe: keyframe {i} already exists")
        T = None if T_world_kf is None else as_pose(T_world_kf, f"add_keyframe({i})")
        if self._first is None:
            self._first = i
            T = np.eye(4) if T is None else T
        self._initial[i] = T

    def _add_edge(self, kind: str, i: int, j: int, T_i_j, scale: float, noise) -> None:
        name = f"add_{kind}({i}, {j})"
        i = self._check_id(i, name)
        j = self._check_id(j, name)
        if i == j:
            raise BackendError(f"{name}: an edge needs two different keyframes")
        for k in (i, j):
            if k not in self._initial:
                raise BackendError(f"{name}: keyframe {k} has not been added (add_keyframe first)")
        if not (np.isfinite(scale) and scale > 0):
            raise BackendError(f"{name}: scale must be positive, got {scale}")
        edge = _Edge(i, j, kind, as_pose(T_i_j, name), float(scale), noise)
        self._edges.append(edge)
        if kind == "odometry":
            # neighbour y of x with T_y_x: how x's start is chained from y's
            self._odometry_neighbours.setdefault(j, []).append((i, edge.T_i_j))
            self._odometry_neighbours.setdefault(i, []).append((j, np.linalg.inv(edge.T_i_j)))

    def add_odometry(self, i: int, j: int, T_i_j: np.ndarray, sigmas=None, scale_sigma: float | None = None) -> None:
        """Add an odometry edge (several between one pair are fused by the solve).

        Args:
            i, j: existing keyframe ids.
            T_i_j: (4, 4) measured transform from frame ``j`` into frame ``i``.
            sigmas: (6,) standard deviations (rx, ry, rz, tx, ty, tz); default
                ``config.odometry_sigmas``.
            scale_sigma: Sim(3) graphs only: standard deviation of the log scale change; default
                ``config.odometry_scale_sigma``.
        """
        if sigmas is None and scale_sigma is None:
            noise = self._odometry_noise
        else:
            noise = self._diagonal(
                self.config.odometry_sigmas if sigmas is None else sigmas,
                self.config.odometry_scale_sigma if scale_sigma is None else float(scale_sigma),
            )
        self._add_edge("odometry", i, j, T_i_j, 1.0, noise)

    def add_loop(self, i: int, j: int, T_i_j: np.ndarray, sigmas=None, scale: float = 1.0) -> None:
        """Add a loop edge (robust loss, or screened by GNC).

        Args:
            i, j: existing keyframe ids.
            T_i_j: (4, 4) measured rigid transform from frame ``j`` into frame ``i``, translation in
                frame ``i``'s units.
            sigmas: (6,) standard deviations (rx, ry, rz, tx, ty, tz); default ``config.loop_sigmas``.
            scale: Sim(3) graphs only (ignored otherwise): the measured similarity is
                ``[scale * R, t; 0 1]``, i.e. one unit of frame ``j``'s depth is ``scale`` units of
                frame ``i``'s.
        """
        noise = (
            self._loop_noise
            if sigmas is None
            else self._diagonal(sigmas, self.config.loop_scale_sigma)
        )
        self._add_edge("loop", i, j, T_i_j, scale if self.config.similarity else 1.0, noise)

    @property
    def keyframes(self) -> list[int]:
        """Sorted keyframe ids."""
        return sorted(self._initial)

    @property
    def num_odometry(self) -> int:
        return sum(e.kind == "odometry" for e in self._edges)

    @property
    def num_loops(self) -> int:
        return sum(e.kind == "loop" for e in self._edges)

    # ------------------------------------------------------------------------------ gtsam pieces
    def _value(self, T: np.ndarray, scale: float = 1.0):
        return to_sim3(T, scale) if self._dim == 7 else gtsam.Pose3(T)

    def _factor(self, e: _Edge, robust: bool):
        noise = e.noise
        if robust and e.kind == "loop" and self.config.robust_loss != "none":
            k = self.config.robust_threshold
            m = gtsam.noiseModel.mEstimator
            kernel = m.Huber.Create(k) if self.config.robust_loss == "huber" else m.Cauchy.Create(k)
            noise = gtsam.noiseModel.Robust.Create(kernel, noise)
        if self._dim == 7:
            return gtsam.BetweenFactorSimilarity3(
                key(e.i), key(e.j), to_sim3(e.T_i_j, e.scale), noise
            )
        return gtsam.BetweenFactorPose3(key(e.i), key(e.j), gtsam.Pose3(e.T_i_j), noise)

    def _prior_factor(self):
        i = self._first
        T = self._initial[i]
        if self._dim == 7:
            return gtsam.PriorFactorSimilarity3(key(i), to_sim3(T), self._prior_noise)
        return gtsam.PriorFactorPose3(key(i), gtsam.Pose3(T), self._prior_noise)

    def _starting_poses(
        self, keys, use_estimate: bool = True
    ) -> tuple[dict[int, np.ndarray], dict[int, float]]:
        """Start of each of ``keys``: latest estimate (unless ``use_estimate`` is False), else
        the given initial pose, else chained through odometry from a keyframe that has one."""
        poses: dict[int, np.ndarray] = {}
        scales: dict[int, float] = {}
        missing = []
        for i in keys:
            known = self._known_start(i, use_estimate)
            if known is None:
                missing.append(i)
            else:
                poses[i], scales[i] = known
        if missing:
            self._chain(poses, scales, missing, use_estimate)
        return poses, scales

    def _known_start(self, i: int, use_estimate: bool = True):
        if use_estimate and i in self._estimate:
            return self._estimate[i], self._scales.get(i, 1.0)
        if self._initial[i] is not None:
            return self._initial[i], 1.0
        return None

    def _chain(self, poses, scales, missing: list[int], use_estimate: bool = True) -> None:
        """Breadth-first search from each missing keyframe to the nearest one with a start."""
        for b in missing:
            if b in poses:
                continue
            parent: dict[int, tuple[int, np.ndarray] | None] = {b: None}
            queue = deque([b])
            root = None
            while queue:
                x = queue.popleft()
                if x in poses:
                    start = (poses[x], scales[x])
                else:
                    start = self._known_start(x, use_estimate)
                if start is not None:
                    root = x
                    break
                for y, T_y_x in self._odometry_neighbours.get(x, []):
                    if y not in parent:
                        parent[y] = (x, T_y_x)
                        queue.append(y)
            if root is None:
                raise BackendError(
                    f"pose graph: keyframe {b} has no initial pose and no odometry path to one"
                )
            if root in poses:
                T, s = poses[root], scales[root]
            else:
                T, s = self._known_start(root, use_estimate)
            x = root
            while parent[x] is not None:  # walk back from the root to b
                child, T_x_child = parent[x]
                T = T @ scaled(T_x_child, s)
                poses[child], scales[child] = T, s
                x = child

    def _values(self, poses, scales, keys) -> gtsam.Values:
        values = gtsam.Values()
        for i in keys:
            values.insert(key(i), self._value(poses[i], scales[i]))
        return values

    def _read(self, values: gtsam.Values, keys: list[int]) -> None:
        """Replace the estimate by ``values``, which hold exactly the (sorted) ``keys``."""
        n = len(keys)
        poses = np.zeros((n, 4, 4))
        poses[:, 3, 3] = 1.0
        if self._dim == 7:
            scales = np.empty(n)
            for k, i in enumerate(keys):
                poses[k], scales[k] = from_sim3(values.atSimilarity3(key(i)))
        else:
            # one call for all poses (rows in key order: 9 rotation entries row-major, then t)
            flat = gtsam.utilities.extractPose3(values)
            if flat.shape != (n, 12):
                raise BackendError(
                    f"pose graph: expected {n} poses in the solution, got {len(flat)}"
                )
            poses[:, :3, :3] = flat[:, :9].reshape(n, 3, 3)
            poses[:, :3, 3] = flat[:, 9:]
            scales = np.ones(n)
        self._estimate_keys = list(keys)
        self._estimate_array = poses
        self._estimate = dict(zip(self._estimate_keys, poses, strict=True))  # views into the array
        self._scales = dict(zip(self._estimate_keys, scales.tolist(), strict=True))

    # ------------------------------------------------------------------------------------ solving
    def optimize(self) -> dict[int, np.ndarray]:
        """Batch-optimise the whole graph (LM or GNC, per ``config.optimizer``).

        LM starts from the latest estimate where one exists, else from the initial poses. GNC
        starts from the initial poses (odometry, the known inliers): its first step weighs every
        loop fully, and from an estimate that earlier robust updates (iSAM2 with Huber or
        Cauchy loops) bent towards false loops it can settle on a collapsed trajectory.

        Returns:
            {keyframe id: (4, 4) float64 optimised ``T_world_kf``} (rotation and position; the
            Sim(3) scales are in :meth:`scales`).
        """
        if self._first is None:
            raise BackendError("optimize: the pose graph has no keyframes")
        gnc = self.config.optimizer == "gnc"
        graph = gtsam.NonlinearFactorGraph()
        graph.add(self._prior_factor())
        loop_factor_index = []
        for e in self._edges:
            if e.kind == "loop":
                loop_factor_index.append((graph.size(), (e.i, e.j)))
            graph.add(self._factor(e, robust=not gnc))
        keys = sorted(self._initial)
        poses, scales = self._starting_poses(keys, use_estimate=not (gnc and loop_factor_index))
        initial = self._values(poses, scales, keys)
        start = time.perf_counter()
        initial_error = graph.error(initial)
        result, iterations, method, weights = solve_batch(graph, initial, loop_factor_index, self.config)
        seconds = time.perf_counter() - start
        self._read(result, keys)
        self.summary = OptimizationSummary(
            method, iterations, float(initial_error), float(graph.error(result)), seconds, weights
        )
        # A later update() must start from this estimate, so iSAM2 is rebuilt on demand.
        self._isam = None
        self._isam_keys = set()
        self._isam_edges = 0
        return self.estimate

    def update(self, iterations: int | None = None) -> dict[int, np.ndarray]:
        """Incremental solve (iSAM2): hand over the keyframes and edges added since the last call.

        Loop edges take ``config.robust_loss`` (GNC is batch-only). After :meth:`optimize`, the
        next update rebuilds iSAM2 from the batch estimate. Call it after each keyframe: one
        iSAM2 step is one relinearisation, enough for odometry but not for a large correction
        handed over at once.

        Args:
            iterations: iSAM2 steps to run; default 1, or ``config.isam2_loop_iterations`` when
                loop edges are among the new edges.

        Returns:
            {keyframe id: (4, 4) float64 ``T_world_kf``}, as :meth:`optimize`.
        """
        if self._first is None:
            raise BackendError("update: the pose graph has no keyframes")
        pending = self._edges[self._isam_edges :]
        if iterations is None:
            has_loop = any(e.kind == "loop" for e in pending)
            iterations = int(self.config.isam2_loop_iterations) if has_loop else 1
        if int(iterations) < 1:
            raise BackendError(f"update: iterations must be >= 1, got {iterations}")
        start = time.perf_counter()
        new_factors = gtsam.NonlinearFactorGraph()
        if self._isam is None:
            params = gtsam.ISAM2Params()
            params.setRelinearizeThreshold(float(self.config.isam2_relinearize_threshold))
            params.relinearizeSkip = int(self.config.isam2_relinearize_skip)
            self._isam = gtsam.ISAM2(params)
            new_factors.add(self._prior_factor())
        for e in pending:
            new_factors.add(self._factor(e, robust=True))
        self._isam_edges = len(self._edges)
        new_keys = sorted(set(self._initial) - self._isam_keys)
        poses, scales = self._starting_poses(new_keys)
        new_values = self._values(poses, scales, new_keys)
        self._isam.update(new_factors, new_values)
        for _ in range(int(iterations) - 1):
            self._isam.update()
        self._isam_keys.update(new_keys)
        result = self._isam.calculateEstimate()
        self._read(result, sorted(self._isam_keys))
        # The graph error is not computed here: it is a pass over every factor per keyframe.
        self.summary = OptimizationSummary(
            "isam2", int(iterations), math.nan, math.nan, time.perf_counter() - start
        )
        return self.estimate

    @property
    def estimate(self) -> dict[int, np.ndarray]:
        """{keyframe id: (4, 4) float64 ``T_world_kf``} of the last solve (copies)."""
        return dict(zip(self._estimate_keys, self._estimate_array.copy(), strict=True))

    def scales(self) -> dict[int, float]:
        """{keyframe id: Sim(3) scale ``s``} of the last solve (all 1 for SE(3) graphs).

        Keyframe ``i``'s depth map in world units is ``s_i`` times its own; a point ``X`` of its
        camera frame lies at ``T_world_kf[:3, :3] @ (s_i X) + T_world_kf[:3, 3]``.
        """
        return dict(sorted(self._scales.items()))

    # ---------------------------------------------------------------------------------------- g2o
    @classmethod
    def from_g2o(
        cls,
        path: str | os.PathLike,
        config: PoseGraphConfig | None = None,
        robust_loops: bool = False,
    ) -> PoseGraph:
        """Load a 3-D g2o / TORO pose graph (``VERTEX_SE3:QUAT``, ``EDGE_SE3:QUAT``, ``EDGE3``).

        Edges keep the noise of the file. Vertices without a pose in the file are chained from
        the lowest id along consecutive-id edges. With ``robust_loops``, edges between
        non-consecutive ids become loop edges (robust loss / GNC); otherwise all edges are odometry.
        ``config.similarity`` must be False (g2o files hold SE(3) graphs).
        """
        graph_config = config if config is not None else PoseGraphConfig()
        if graph_config.similarity:
            raise BackendError(
                f"{path}: g2o graphs are SE(3); set PoseGraphConfig.similarity=False"
            )
        poses, edges = read_g2o(path)
        ids = sorted(set(poses) | {i for i, _, _, _ in edges} | {j for _, j, _, _ in edges})
        if not ids:
            raise BackendError(f"{path}: no vertices or edges")
        self = cls(graph_config)
        for i in ids:
            self.add_keyframe(i, poses.get(i))
        for i, j, T, noise in edges:
            kind = "loop" if robust_loops and abs(j - i) != 1 else "odometry"
            self._add_edge(kind, i, j, T, 1.0, noise)
        return self
