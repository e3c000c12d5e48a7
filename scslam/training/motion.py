"""The input's own motion, as adaptation measures it without labels: the parallax of one frame
step (``adapt.skip: 0``) and the teacher pass's trajectory (the tracker's refinement of the frames
with the networks as they are), whose frame-to-frame motion PoseNet is fitted to."""

from __future__ import annotations

import copy
import math
from typing import Any

import numpy as np

#: ``adapt.skip: 0`` picks the smallest frame step whose parallax (PoseNet's translation over the
#: median predicted depth) reaches this: a 10 Hz car has ~0.07 a frame, a 30 Hz hand-held camera
#: indoors ~0.003, too little for the photometric loss to teach depth (the 7-Scenes kitchen gets
#: step 3; the fit of PoseNet to the teacher then restores its motion between neighbouring frames).
AUTO_SKIP_PARALLAX = 0.01
#: The largest step ``adapt.skip: 0`` picks.
AUTO_SKIP_MAX = 4
#: Frame pairs (evenly spread) whose motion ``adapt.skip: 0`` measures.
AUTO_SKIP_PAIRS = 64


def frame_parallax(source: Any, depth_net: Any, pose_net: Any, size: tuple[int, int]) -> float:
    """Median parallax of one frame step of ``source``: PoseNet's translation between
    neighbouring frames over the median depth the depth network predicts (both in the networks'
    own, scale-consistent units), over :data:`AUTO_SKIP_PAIRS` evenly spread pairs."""
    from frontend.inference import DepthPredictor, PosePredictor

    n = len(source)
    idx = np.unique(np.linspace(0, n - 2, min(AUTO_SKIP_PAIRS, n - 1)).round().astype(int))
    tgt = [source[i][0] for i in idx]
    ref = [source[i + 1][0] for i in idx]
    was = depth_net.training, pose_net.training
    depth_net.eval()
    pose_net.eval()
    try:
        t = np.linalg.norm(PosePredictor(pose_net, size=size, batch_size=8, bf16=False).predict(tgt, ref)[:, :3],
                           axis=1)
        depths = DepthPredictor(depth_net, size=size, batch_size=8, bf16=False).predict(tgt)
    finally:
        depth_net.train(was[0])
        pose_net.train(was[1])
    d = float(np.median([np.median(x) for x in depths]))
    return float(np.median(t)) / max(d, 1e-9)


def auto_skip(parallax: float, frames: int, sequence_length: int) -> int:
    """The frame step ``adapt.skip: 0`` takes for a per-step ``parallax``: the smallest whose
    parallax reaches :data:`AUTO_SKIP_PARALLAX`, at most :data:`AUTO_SKIP_MAX` and at most what
    ``frames`` frames allow for one snippet."""
    want = math.ceil(AUTO_SKIP_PARALLAX / parallax) if parallax > 0 and math.isfinite(parallax) else 1
    fits = max(1, (frames - 1) // max(1, sequence_length - 1))
    return int(max(1, min(want, AUTO_SKIP_MAX, fits)))


def teacher_trajectory(cfg: Any, seq: Any, source: Any, depth_net: Any, pose_net: Any, size: tuple[int, int],
                       device: Any = "cpu", refine: str | None = None, native: Any = None) -> np.ndarray:
    """``(N, 4, 4)`` ``T_world_cam`` of every frame of ``source`` tracked with the networks and
    the refinement ``refine`` (default ``adapt.teacher``; loop closure as ``loops`` says, no
    map): the optimised trajectory of that run, whose odometry is the refined chain.
    ``native``: the input at its own size, for the refinement (as the run's reader hands on)."""
    from frontend.inference import DepthPredictor, PosePredictor
    from scslam.slam.api import Slam
    from scslam.slam.frontends import NetworkFrontEnd
    from scslam.training.sources import full_frame

    run_cfg = copy.deepcopy(cfg)
    run_cfg.tracker.refine = cfg.adapt.teacher if refine is None else refine
    run_cfg.tsdf.enabled = False
    depth_net.eval()
    pose_net.eval()
    batch = max(1, cfg.tracker.window)
    front_end = NetworkFrontEnd(DepthPredictor(depth_net, size=size, batch_size=batch, bf16=False),
                                PosePredictor(pose_net, size=size, batch_size=batch, bf16=False))
    K = np.asarray(source[0][1], dtype=np.float64)
    with Slam(front_end, K, config=run_cfg, size=size) as slam:
        for i in range(len(source)):
            slam.track(source[i][0], float(i), full_image=full_frame(native, i, source[i][0]))
        result = slam.finish()
    depth_net.train()
    pose_net.train()
    return np.asarray(result.opt, dtype=np.float64)


def frame_motions(poses: np.ndarray) -> np.ndarray:
    """``(N - 1, 4, 4)`` ``T_t+1_t`` of a trajectory of ``T_world_cam`` (what PoseNet gives for
    ``pose_net(I_t, I_t+1)``)."""
    poses = np.asarray(poses, dtype=np.float64)
    return np.linalg.inv(poses[1:]) @ poses[:-1]


def smooth_trajectory(poses: np.ndarray, sigma: float) -> np.ndarray:
    """``(N, 4, 4)`` poses smoothed over time with a Gaussian of ``sigma`` frames: positions
    filtered (edges held), rotations the weighted mean of their neighbours' (scipy's
    ``Rotation.mean``). ``sigma <= 0`` returns a copy."""
    from scipy.ndimage import gaussian_filter1d
    from scipy.spatial.transform import Rotation

    poses = np.asarray(poses, dtype=np.float64)
    out = poses.copy()
    if sigma <= 0 or len(poses) < 2:
        return out
    out[:, :3, 3] = gaussian_filter1d(poses[:, :3, 3], sigma, axis=0, mode="nearest")
    R = Rotation.from_matrix(poses[:, :3, :3])
    r = int(math.ceil(3 * sigma))
    w = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    for i in range(len(poses)):
        lo, hi = max(0, i - r), min(len(poses), i + r + 1)
        out[i, :3, :3] = R[lo:hi].mean(weights=w[lo - i + r:hi - i + r]).as_matrix()
    return out
