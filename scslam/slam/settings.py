"""The app's settings onto the library's: ``scslam run``'s options onto the config, and the
config's sections onto the front end's and back end's own config dataclasses."""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from backend.loop_closure import LoopClosureConfig
from backend.mapping import TSDFConfig
from backend.pose_graph import PoseGraphConfig
from frontend.align import AlignConfig, DirectAligner
from frontend.epipolar import EpipolarConfig, EpipolarRefiner
from frontend.tracker import TrackerConfig
from scslam.config import Config
from scslam.errors import ConfigError

#: Environment variable naming the KITTI odometry root when neither ``--kitti-root`` nor
#: ``data.root`` gives one.
KITTI_ROOT_ENV = "KITTI_ODOMETRY_ROOT"


def resolve_run_config(
    cfg: Config,
    *,
    sequence: str | None = None,
    kitti_root: str | os.PathLike | None = None,
    input_path: str | os.PathLike | None = None,
    intrinsics: str | os.PathLike | None = None,
    weights: str | os.PathLike | None = None,
    environ: Mapping[str, str] | None = None,
) -> Config:
    """Apply the options of ``scslam run`` to a copy of ``cfg``.

    ``--input VIDEO|DIR --intrinsics FILE`` selects ``data.kind`` ``video`` or ``folder``;
    otherwise ``--sequence`` selects a KITTI odometry sequence whose root comes from
    ``kitti_root``, else ``data.root``, else the ``KITTI_ODOMETRY_ROOT`` variable.

    Args:
        cfg: the loaded config (not modified).
        sequence: KITTI odometry sequence id (``"09"``).
        kitti_root: folder holding ``sequences/`` (and ``poses/``).
        input_path: a video file or a folder of images (the user's own footage).
        intrinsics: intrinsics YAML for ``input_path`` (else ``data.intrinsics``).
        weights: weights file (else ``run.weights``).
        environ: environment to read ``KITTI_ODOMETRY_ROOT`` from (default ``os.environ``).

    Returns:
        The resolved copy.

    Raises:
        ConfigError: both ``input_path`` and ``sequence``/``kitti_root``, ``input_path``
            without intrinsics, or a KITTI sequence without any root.
    """
    cfg = copy.deepcopy(cfg)
    env = os.environ if environ is None else environ
    if weights is not None and str(weights):
        cfg.run.weights = str(weights)
    if input_path is not None and str(input_path):
        if sequence or kitti_root:
            raise ConfigError("--input: give either --input (own footage) or --sequence/--kitti-root, not both")
        path = Path(input_path)
        if not path.exists():
            raise ConfigError(f"--input {path}: no such video file or image folder")
        cfg.data.kind = "folder" if path.is_dir() else "video"
        cfg.data.root = str(path)
        if intrinsics is not None and str(intrinsics):
            cfg.data.intrinsics = str(intrinsics)
        if not cfg.data.intrinsics:
            raise ConfigError(f"--input {path}: needs the camera intrinsics (--intrinsics FILE or data.intrinsics)")
        return cfg
    if intrinsics is not None and str(intrinsics):
        raise ConfigError("--intrinsics: only used with --input VIDEO|DIR")
    if sequence is not None and str(sequence):
        cfg.data.kind = "kitti_odometry"
        cfg.data.sequence = str(sequence)
    if kitti_root is not None and str(kitti_root):
        cfg.data.kind = "kitti_odometry"
        cfg.data.root = str(kitti_root)
    if cfg.data.kind == "kitti_odometry" and not cfg.data.root:
        root = env.get(KITTI_ROOT_ENV, "")
        if not root:
            raise ConfigError(
                "KITTI odometry root unknown: give --kitti-root DIR, set data.root in a config file, "
                f"or set {KITTI_ROOT_ENV}"
            )
        cfg.data.root = root
    return cfg


def tracker_config(cfg: Config) -> TrackerConfig:
    t = cfg.tracker
    return TrackerConfig(
        keyframe_mode=t.keyframe_mode, keyframe_every=t.keyframe_every,
        keyframe_translation=t.keyframe_translation, keyframe_rotation_deg=t.keyframe_rotation_deg,
        keyframe_max_gap=t.keyframe_max_gap, fb_average=t.fb_average, window=t.window,
    )


def refine_config(cfg: Config) -> AlignConfig | EpipolarConfig | None:
    """The tracker's pose refinement settings (``tracker.refine``): an :class:`AlignConfig` for
    "direct", an :class:`EpipolarConfig` for "epipolar", None for "none"."""
    t = cfg.tracker
    if t.refine == "none":
        return None
    if t.refine == "epipolar":
        return EpipolarConfig(features=t.epipolar_features, lk_window=t.epipolar_lk_window,
                              ransac_threshold=t.epipolar_ransac_threshold, min_parallax=t.epipolar_min_parallax,
                              scale=t.epipolar_scale)
    return AlignConfig(levels=t.refine_levels, iterations=tuple(t.refine_iterations), points=t.refine_points)


def make_refiner(K: np.ndarray, refine: AlignConfig | EpipolarConfig | None) -> DirectAligner | EpipolarRefiner | None:
    """The refiner that ``refine_config`` describes, for images with intrinsics ``K``."""
    if refine is None:
        return None
    if isinstance(refine, EpipolarConfig):
        return EpipolarRefiner(K, refine)
    return DirectAligner(K, refine)


def pose_graph_config(cfg: Config) -> PoseGraphConfig:
    g = cfg.pose_graph
    return PoseGraphConfig(
        odometry_sigmas=tuple(g.odometry_sigmas), loop_sigmas=tuple(g.loop_sigmas),
        prior_sigmas=tuple(g.prior_sigmas), robust_loss=g.robust_loss,
        robust_threshold=g.robust_threshold, optimizer=g.optimizer, gnc_loss=g.gnc_loss,
        gnc_inlier_probability=g.gnc_inlier_probability, similarity=g.similarity,
        odometry_scale_sigma=g.odometry_scale_sigma, loop_scale_sigma=g.loop_scale_sigma,
        max_iterations=g.max_iterations,
    )


def loop_closure_config(cfg: Config) -> LoopClosureConfig:
    c = cfg.loops
    return LoopClosureConfig(
        exclude_recent=c.exclude_recent, num_candidates=c.num_candidates, min_score=c.min_score,
        orb_features=c.orb_features, ratio=c.ratio, reprojection_error=c.reprojection_error,
        ransac_iterations=c.ransac_iterations, min_inliers=c.min_inliers,
        min_inlier_ratio=c.min_inlier_ratio, min_depth_consistency=c.min_depth_consistency,
        depth_tolerance=c.depth_tolerance, max_position_sigma=c.max_position_sigma,
        max_depth_step=c.max_depth_step, max_drift=c.max_drift, seed=cfg.runtime.seed,
    )


def tsdf_config(cfg: Config) -> TSDFConfig:
    c = cfg.tsdf
    if c.every < 1:
        raise ConfigError(f"tsdf.every: expected an integer >= 1, got {c.every}")
    if c.max_blocks < 0:
        raise ConfigError(f"tsdf.max_blocks: expected 0 (one volume) or a positive number of blocks, got {c.max_blocks}")
    for key in ("voxel_size", "max_depth"):
        if getattr(c, key) < 0:
            raise ConfigError(f"tsdf.{key}: expected a number >= 0 (0 = relative), got {getattr(c, key)}")
    return TSDFConfig(
        voxel_size=c.voxel_size or None, voxels_per_depth=c.voxels_per_depth,
        truncation_voxels=c.truncation_voxels, max_depth=c.max_depth or None,
        max_depth_factor=c.max_depth_factor, min_observations=c.min_observations,
    )


def network_precision(cfg: Config) -> tuple[bool | None, bool | None]:
    """``(pose_bf16, depth_bf16)`` of ``run.pose_precision`` / ``run.depth_precision``: True for
    ``bf16``, False for ``fp32``, None for ``auto`` (:mod:`frontend.inference`'s measured defaults)."""
    as_flag = {"auto": None, "fp32": False, "bf16": True}
    return as_flag[cfg.run.pose_precision], as_flag[cfg.run.depth_precision]


def mesh_eval_settings(cfg: Config) -> tuple[float, int]:
    """``(eval.mesh_threshold, eval.mesh_samples)``, checked (ConfigError otherwise)."""
    threshold, samples = cfg.eval.mesh_threshold, cfg.eval.mesh_samples
    if not (math.isfinite(threshold) and threshold > 0):
        raise ConfigError(f"eval.mesh_threshold: expected a positive distance in metres, got {threshold}")
    if samples < 1:
        raise ConfigError(f"eval.mesh_samples: expected an integer >= 1, got {samples}")
    return float(threshold), int(samples)
