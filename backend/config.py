"""The back end's settings: one dataclass per component, each the one home of its defaults.

These classes need only numpy, so that the application can build its configuration from them
without loading gtsam or open3d. Each checks its own ranges in ``__post_init__`` and raises
:class:`~backend.errors.BackendError` as ``"<Class>.<field>: ..."``. The application's config
sections (``scslam.config``) are subclasses of these classes, with the field names as keys.
A field with ``metadata={"setting": False}`` is set by the caller, not by a config file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from backend.errors import BackendError
from backend.util import sigmas_vector

#: :attr:`PoseGraphConfig.robust_loss` values.
ROBUST_LOSSES = ("none", "huber", "cauchy")
#: :attr:`PoseGraphConfig.optimizer` values.
OPTIMIZERS = ("lm", "gnc")
#: :attr:`PoseGraphConfig.gnc_loss` values.
GNC_LOSSES = ("gm", "tls")


@dataclass
class PoseGraphConfig:
    """Settings of the pose graph.

    Attributes:
        odometry_sigmas: (6,) default standard deviations of an odometry edge, (rx, ry, rz, tx, ty, tz).
        loop_sigmas: (6,) default standard deviations of a loop edge.
        prior_sigmas: (6,) standard deviations of the prior that anchors the first keyframe.
        robust_loss: loss on loop edges for ``optimizer="lm"`` and for :meth:`PoseGraph.update`:
            ``"none"``, ``"huber"`` or ``"cauchy"``. Huber (convex) is the default because a
            redescending loss (Cauchy) starting from a drifted trajectory sees the true loops as
            outliers too and may leave them open; false loops are GNC's job.
        robust_threshold: the loss's parameter ``k`` on the whitened residual (in sigmas).
        optimizer: batch solver of :meth:`PoseGraph.optimize`: ``"gnc"`` (graduated non-convexity
            around LM, the default: it rejects false loops even from a badly drifted start; loop
            edges stay Gaussian inside it) or ``"lm"`` (Levenberg-Marquardt with ``robust_loss``).
        gnc_loss: GNC's surrogate loss, ``"gm"`` (Geman-McClure) or ``"tls"`` (truncated least squares).
        gnc_inlier_probability: chi-square probability that sets GNC's inlier threshold per factor.
        gnc_step: factor by which GNC moves its control parameter towards the true loss each step.
        gnc_inner_iterations: LM iterations per GNC step (the steps warm-start each other, so a
            few suffice; full convergence per step is much slower and no more accurate).
        similarity: optimise Sim(3) keyframe poses (``Similarity3``) instead of SE(3).
        odometry_scale_sigma: Sim(3) only: standard deviation of the log scale change along one
            odometry edge.
        loop_scale_sigma: Sim(3) only: standard deviation of the log scale of a loop edge.
        prior_scale_sigma: Sim(3) only: standard deviation of the first keyframe's log scale.
        max_iterations: LM iteration limit (and GNC's outer iteration limit).
        relative_error_tol: LM relative error decrease at which it stops.
        absolute_error_tol: LM absolute error decrease at which it stops.
        isam2_relinearize_threshold: iSAM2 relinearises a variable whose update exceeds this.
        isam2_relinearize_skip: iSAM2 checks for relinearisation every this many updates.
        isam2_loop_iterations: iSAM2 steps run by :meth:`PoseGraph.update` when loop edges arrive.
            One by default: a loop keyframe's update costs a fraction of three steps', and the
            correction, landing a little later, completes over the next updates as they go on
            relinearising (the measurements: ``experiments/README.md``).
        posenet_sigma_factor: with a refiner, PoseNet's own relative motion between consecutive
            keyframes enters the graph beside the refined one (where a refinement was accepted
            between them), so the graph fuses the two: its sigmas are this factor times the odds
            ``s / (1 - s)`` of the refiner's recent acceptance share ``s``, times the refined
            motion's; the two add up to one edge of ``odometry_sigmas``
            (:mod:`backend.pose_graph_odometry`). 0 leaves only the refined motion (how the
            default was chosen: ``experiments/README.md``).
        refine_share_frames: the refined frames over which that acceptance share is taken (30:
            one second of 30 Hz video).
    """

    odometry_sigmas: tuple[float, ...] = (0.01, 0.01, 0.01, 0.05, 0.05, 0.05)
    loop_sigmas: tuple[float, ...] = (0.02, 0.02, 0.02, 0.1, 0.1, 0.1)
    prior_sigmas: tuple[float, ...] = (1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6)
    robust_loss: str = "huber"
    robust_threshold: float = 3.0
    optimizer: str = "gnc"
    gnc_loss: str = "gm"
    gnc_inlier_probability: float = 0.99
    gnc_step: float = 2.0
    gnc_inner_iterations: int = 10
    similarity: bool = False
    odometry_scale_sigma: float = 0.01
    loop_scale_sigma: float = 0.05
    prior_scale_sigma: float = 1e-6
    max_iterations: int = 100
    relative_error_tol: float = 1e-5
    absolute_error_tol: float = 1e-5
    isam2_relinearize_threshold: float = 0.01
    isam2_relinearize_skip: int = 1
    isam2_loop_iterations: int = 1
    posenet_sigma_factor: float = 1.0
    refine_share_frames: int = 30

    def __post_init__(self) -> None:
        for key in ("odometry_sigmas", "loop_sigmas", "prior_sigmas"):
            sigmas_vector(getattr(self, key), 6, f"PoseGraphConfig.{key}")
        choices = {"robust_loss": ROBUST_LOSSES, "optimizer": OPTIMIZERS, "gnc_loss": GNC_LOSSES}
        for key, allowed in choices.items():
            if getattr(self, key) not in allowed:
                raise BackendError(
                    f"PoseGraphConfig.{key}: expected one of {', '.join(allowed)}, got {getattr(self, key)!r}"
                )
        positive = (
            "robust_threshold",
            "odometry_scale_sigma",
            "loop_scale_sigma",
            "prior_scale_sigma",
            "relative_error_tol",
            "absolute_error_tol",
            "isam2_relinearize_threshold",
        )
        for key in positive:
            if not float(getattr(self, key)) > 0:
                raise BackendError(f"PoseGraphConfig.{key}: expected a positive number")
        if not float(self.posenet_sigma_factor) >= 0:
            raise BackendError("PoseGraphConfig.posenet_sigma_factor: expected a number >= 0")
        if not float(self.gnc_step) > 1.0:
            raise BackendError("PoseGraphConfig.gnc_step: expected a number > 1")
        if not 0.0 < self.gnc_inlier_probability < 1.0:
            raise BackendError("PoseGraphConfig.gnc_inlier_probability: expected a value in (0, 1)")
        ints = (
            "max_iterations",
            "isam2_relinearize_skip",
            "isam2_loop_iterations",
            "gnc_inner_iterations",
            "refine_share_frames",
        )
        for key in ints:
            if int(getattr(self, key)) < 1:
                raise BackendError(f"PoseGraphConfig.{key}: expected an integer >= 1")


@dataclass
class LoopClosureConfig:
    """Settings of loop detection and verification.

    Attributes:
        exclude_recent: the most recent keyframes never proposed as candidates (they overlap by
            odometry, not by a loop).
        num_candidates: how many of the best-ranked keyframes are verified per query.
        candidate_separation: verified candidates are at least this many keyframes apart
            (1 verifies the plain top ranks).
        min_score: minimum descriptor cosine similarity for a keyframe to be verified.
        thumbnail_size: (width, height) of the default thumbnail descriptor.
        orb_features: ORB features per image.
        ratio: Lowe's ratio test threshold (best / second-best Hamming distance).
        min_depth: depth at or below which a pixel is invalid (depth units of the caller).
        max_depth: depth above which a pixel is invalid (``inf`` keeps all).
        reprojection_error: PnP RANSAC inlier threshold, pixels.
        ransac_iterations: PnP RANSAC iterations.
        ransac_confidence: PnP RANSAC confidence.
        min_inliers: accept only with at least this many PnP inliers.
        min_inlier_ratio: accept only with inliers / matches at least this.
        max_position_sigma: accept only if the standard deviation of the query's position in the
            candidate (from the PnP covariance at the inliers) is at most this fraction of the
            candidate's median depth; ``inf`` disables the check.
        max_depth_step: features whose depth varies by more than this fraction over the 3x3
            pixels around them lie on a depth edge and get no 3-D point; 0 disables the check.
        max_drift: with odometry poses (``LoopDetector.add_keyframe(..., pose=...)``), accept
            only if the loop's translation differs from the odometry's ``T_i_j`` by at most this
            fraction of the path travelled from ``i`` to ``j`` plus ``i``'s median depth (all in
            depth units): the relative drift the odometry is allowed; ``inf`` disables the check.
        max_baseline: accept only if the loop's translation is at most this fraction of the
            candidate's median depth: a loop joins two views of one place, and the further apart
            the cameras, the more the learned depth's errors bend the PnP pose; ``inf`` disables.
        min_depth_consistency: when the query's depth is known, accept only if at least this
            fraction of the candidate's depth (a coarse grid), moved into the query by the PnP pose
            and the measured scale, agrees with the query's depth. It rejects poses that fit a
            repeated texture (tiles, shelves) but not the scene's geometry.
        depth_tolerance: relative depth difference counted as agreement.
        grid_size: (width, height) of the depth grid kept per keyframe for that check.
        loop_pose: ``"epipolar"``: the loop's rotation and translation direction from the
            essential matrix of the matches (:mod:`backend.loop_epipolar`), the candidate's depth
            giving the translation's length only; ``"pnp"``: PnP on the candidate's depth, whose
            rotation bends to absorb the depth's errors, the default: with ``max_rotation_gap_deg``
            the epipolar rotation vets it instead, since on the synthetic towns the essential
            matrix is the one that errs (the measurements: ``experiments/README.md``).
        epipolar_threshold: essential-matrix inlier threshold, pixels.
        min_parallax_deg: below this median parallax of the epipolar inliers the essential
            matrix is ill-determined: the loop keeps PnP's pose (on so short a baseline the
            depth's errors bend it little).
        max_rotation_gap_deg: reject a loop whose PnP rotation differs from the epipolar one
            (or, without parallax, the rays' rotation) by more than this, degrees: a depth-free
            sign that the depth is badly wrong there; ``inf`` disables.
        mutual: accept a loop only if it also verifies the other way round: the candidate's
            ORB features matched into the query's, PnP on the query's own depth, and the same
            inlier, inlier-ratio and position-spread checks. The way back confirms the place,
            not the pose (the loop keeps the forward pose, whose rotation the forward check
            vetted; the depth and odometry checks are the forward one's). A pose that one
            learned depth map bends to fit (a sideways step taken for a turn) is rarely
            well-determined on the other's (``experiments/README.md``, "Loops verified both
            ways").
        best_only: of the loops a keyframe's candidates give to neighbouring keyframes (fewer
            than ``2 * candidate_separation`` apart: one visit of the place), accept only the one
            with the most PnP inliers; the others see the place from farther away or at an angle
            (on the HoloLens walk played back, every loop between frames farther than 0.3 m apart
            came beside such a loop of the same keyframe with 2-5 times its inliers;
            ``experiments/README.md``, "One loop a visit"). Loops to distant keyframes (two
            visits) are all kept.
        seed: seed of OpenCV's random generator before each RANSAC, for repeatable results.
    """

    exclude_recent: int = 10
    num_candidates: int = 5
    candidate_separation: int = 3
    min_score: float = 0.0
    thumbnail_size: tuple[int, int] = (16, 12)
    orb_features: int = 3000
    ratio: float = 0.8
    min_depth: float = 1e-6
    max_depth: float = math.inf
    reprojection_error: float = 3.0
    ransac_iterations: int = 200
    ransac_confidence: float = 0.999
    min_inliers: int = 30
    min_inlier_ratio: float = 0.3
    max_position_sigma: float = 0.02
    max_depth_step: float = 0.05
    max_drift: float = 0.5
    max_baseline: float = 0.3
    min_depth_consistency: float = 0.7
    depth_tolerance: float = 0.1
    grid_size: tuple[int, int] = (40, 30)
    loop_pose: str = "pnp"
    epipolar_threshold: float = 1.0
    min_parallax_deg: float = 3.0
    max_rotation_gap_deg: float = 6.0
    mutual: bool = True
    best_only: bool = True
    seed: int = field(default=0, metadata={"setting": False})

    def __post_init__(self) -> None:
        ints = (
            "exclude_recent",
            "num_candidates",
            "candidate_separation",
            "orb_features",
            "ransac_iterations",
            "min_inliers",
        )
        for key in ints:
            if int(getattr(self, key)) < (0 if key == "exclude_recent" else 1):
                raise BackendError(f"LoopClosureConfig.{key}: expected a positive integer")
        if len(self.thumbnail_size) != 2 or min(self.thumbnail_size) < 4:
            raise BackendError("LoopClosureConfig.thumbnail_size: expected (width, height) >= 4")
        if not 0.0 < self.ratio <= 1.0:
            raise BackendError("LoopClosureConfig.ratio: expected a value in (0, 1]")
        for key in ("min_inlier_ratio", "min_depth_consistency"):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise BackendError(f"LoopClosureConfig.{key}: expected a value in [0, 1]")
        if not self.max_position_sigma > 0:
            raise BackendError("LoopClosureConfig.max_position_sigma: expected a positive number")
        if not self.max_drift > 0:
            raise BackendError("LoopClosureConfig.max_drift: expected a positive number")
        if not self.max_baseline > 0:
            raise BackendError("LoopClosureConfig.max_baseline: expected a positive number")
        if not (self.max_depth_step >= 0 and math.isfinite(self.max_depth_step)):
            raise BackendError("LoopClosureConfig.max_depth_step: expected a number >= 0")
        if not self.depth_tolerance > 0:
            raise BackendError("LoopClosureConfig.depth_tolerance: expected a positive number")
        if len(self.grid_size) != 2 or min(self.grid_size) < 2:
            raise BackendError("LoopClosureConfig.grid_size: expected (width, height) >= 2")
        if not 0.0 < self.ransac_confidence < 1.0:
            raise BackendError("LoopClosureConfig.ransac_confidence: expected a value in (0, 1)")
        if not self.reprojection_error > 0:
            raise BackendError("LoopClosureConfig.reprojection_error: expected a positive number")
        if self.loop_pose not in ("epipolar", "pnp"):
            raise BackendError(
                f"LoopClosureConfig.loop_pose: expected 'epipolar' or 'pnp', got {self.loop_pose!r}"
            )
        if not self.epipolar_threshold > 0:
            raise BackendError("LoopClosureConfig.epipolar_threshold: expected a positive number")
        if not self.min_parallax_deg >= 0:
            raise BackendError("LoopClosureConfig.min_parallax_deg: expected a number >= 0")
        if not self.max_rotation_gap_deg > 0:
            raise BackendError("LoopClosureConfig.max_rotation_gap_deg: expected a positive number")
        if not 0.0 <= self.min_depth < self.max_depth:
            raise BackendError("LoopClosureConfig.min_depth/max_depth: expected 0 <= min < max")


@dataclass
class TSDFConfig:
    """Settings of TSDF fusion (lengths in the depth maps' units).

    Attributes:
        voxel_size: absolute voxel edge; None sets it to ``reference_depth / voxels_per_depth``,
            the reference depth being the median valid depth of the first fused keyframe.
        voxels_per_depth: voxels per reference depth when ``voxel_size`` is None.
        truncation_voxels: TSDF truncation distance, in voxels.
        max_depth: depth beyond which pixels are ignored; None sets it to
            ``max_depth_factor * reference_depth``.
        max_depth_factor: see ``max_depth``.
        min_depth: depth at or below which pixels are ignored.
        min_observations: surfaces are extracted from voxels seen by at least this many
            keyframes (each integration adds one to a voxel's weight).
        block_resolution: voxels per edge of a hashed voxel block.
        initial_blocks: initial hash-map capacity in blocks (it grows on demand).
    """

    voxel_size: float | None = None
    voxels_per_depth: float = 64.0
    truncation_voxels: float = 4.0
    max_depth: float | None = None
    max_depth_factor: float = 3.0
    min_depth: float = 0.0
    min_observations: int = 1
    block_resolution: int = 8
    initial_blocks: int = field(default=20000, metadata={"setting": False})

    def __post_init__(self) -> None:
        for key in ("voxel_size", "max_depth"):
            value = getattr(self, key)
            if value is not None and not (np.isfinite(value) and value > 0):
                raise BackendError(f"TSDFConfig.{key}: expected a positive number or None")
        for key in ("voxels_per_depth", "truncation_voxels", "max_depth_factor"):
            if not (np.isfinite(getattr(self, key)) and getattr(self, key) > 0):
                raise BackendError(f"TSDFConfig.{key}: expected a positive number")
        for key in ("min_observations", "block_resolution", "initial_blocks"):
            if int(getattr(self, key)) < 1:
                raise BackendError(f"TSDFConfig.{key}: expected a positive integer")
        if not (np.isfinite(self.min_depth) and self.min_depth >= 0):
            raise BackendError("TSDFConfig.min_depth: expected a number >= 0")
        if self.max_depth is not None and self.max_depth <= self.min_depth:
            raise BackendError("TSDFConfig.max_depth: expected a value above min_depth")
