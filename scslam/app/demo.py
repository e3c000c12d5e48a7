"""``scslam demo``: the whole system on an embedded default, needing no data set.

It renders a synthetic loop with moving cars (exact depth and poses; its town seed is not one the
shipped weights were trained on) that drives a little more than one lap, and runs the SLAM
pipeline on it with the weights scslam ships (``weights/``, trained by ``configs/train_synth.yaml``):
tracker, loop closure (ORB + PnP on the learned depth), gtsam pose graph, TSDF map, and the
evaluation of frame-to-frame against optimised odometry. ``ground_truth=True`` swaps in the
ground-truth front end with seeded odometry drift (``run.front_end=ground_truth``) instead.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from scslam.config import SHIPPED_WEIGHTS, Config
from scslam.errors import ConfigError
from scslam.io import prepare_run_dir
from scslam.synth import synthesize_sequence

SEQUENCE = "demo"


@dataclass
class DemoResult:
    out_dir: Path
    table: str
    metrics: dict
    outputs: dict[str, Path] = field(default_factory=dict)


def demo_config(data_root: Path, frames: int, seed: int, weights: Path | None = None) -> Config:
    """The demo's run config: the network front end with ``weights``, or the ground-truth one (None)."""
    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", str(data_root), SEQUENCE, 2
    cfg.synth.frames, cfg.synth.seed, cfg.synth.moving_objects = frames, seed, 2
    if weights is None:
        cfg.run.front_end = "ground_truth"
    else:
        cfg.run.front_end, cfg.run.weights = "network", str(weights)
    cfg.runtime.seed = seed
    # Networks: rotation and heading from the essential matrix of tracked corners, the length
    # from the keyframe depth, since PoseNet's rotations are what drift at 224x64. Ground-truth
    # depth: photometric alignment to it, which exact depth makes the more accurate of the two
    # (README, "Pose refinement").
    cfg.tracker.refine = "direct" if weights is None else "epipolar"
    # exact depth: every alignment that lowers the cost is right (min_gain guards against a
    # depth network's errors, which this front end does not have)
    cfg.tracker.direct.min_gain = 0.0 if weights is None else cfg.tracker.direct.min_gain
    cfg.eval.segment_lengths = [50.0, 100.0, 200.0, 400.0]  # the loop is ~600 m
    return cfg


def _figure(metrics: dict, *path: str) -> float | None:
    x: object = metrics
    for key in path:
        if not isinstance(x, dict) or x.get(key) is None:
            return None
        x = x[key]
    return float(x) if isinstance(x, (int, float)) else None


def quality_lines(metrics: dict) -> list[str]:
    """The demo's quality figures, one per line: f2f and optimised t_err and ATE (7-DoF), loops, mesh."""
    lines = []
    f_t = _figure(metrics, "trajectories", "frame_to_frame", "kitti", "t_err_percent")
    o_t = _figure(metrics, "trajectories", "optimised", "kitti", "t_err_percent")
    f_a = _figure(metrics, "trajectories", "frame_to_frame", "ate", "rmse")
    o_a = _figure(metrics, "trajectories", "optimised", "ate", "rmse")
    if f_t is not None and o_t is not None:
        lines.append(f"KITTI t_err: frame-to-frame {f_t:.2f} %, optimised {o_t:.2f} % (7-DoF alignment)")
    if f_a is not None and o_a is not None and f_a > 0:
        lines.append(f"ATE rmse: frame-to-frame {f_a:.2f} m, optimised {o_a:.2f} m ({100 * (o_a - f_a) / f_a:+.0f} %)")
    loops = metrics.get("loops") or {}
    truth = loops.get("truth") or {}
    if loops:
        text = f"loop closures: {loops.get('accepted', 0)} accepted, {loops.get('used', 0)} kept by the optimiser"
        if truth.get("precision") is not None:
            text += (f"; against ground-truth revisits: precision {truth['precision']:.2f}, "
                     f"recall {truth.get('recall', float('nan')):.2f}")
        lines.append(text)
    mesh = metrics.get("map") or {}
    if mesh.get("error"):
        lines.append(f"mesh against the synthetic scene: not scored ({mesh['error']})")
    elif mesh.get("fscore") is not None:
        lines.append(f"mesh against the synthetic scene: F-score {mesh['fscore']:.3f} at {mesh.get('threshold', float('nan')):g} m "
                     f"(precision {mesh.get('precision', float('nan')):.3f}, recall {mesh.get('recall', float('nan')):.3f})")
    return lines


def run_demo(out_dir: str | os.PathLike = "runs/demo", frames: int = 560, seed: int = 7, overwrite: bool = False,
             progress: Callable[[int, int], None] | None = None,
             run_progress: Callable[[int, int], None] | None = None,
             weights: str | os.PathLike | None = None, ground_truth: bool = False,
             observer: Any = None) -> DemoResult:
    """Render the demo loop into ``out_dir/data`` and run the system into ``out_dir/run``.

    Args:
        weights: weights file of the network front end (default: :data:`SHIPPED_WEIGHTS`).
        ground_truth: use the ground-truth front end with seeded drift instead of networks.
        observer: a :class:`~scslam.slam.observer.SlamObserver` told of the run (e.g.
            :class:`scslam.viz.RerunObserver` for ``scslam demo --record``); the caller closes it.

    Raises:
        ConfigError: the weights file is missing (checked before anything is written).
    """
    from scslam.app.run import run_slam

    wpath = None
    if not ground_truth:
        wpath = Path(weights) if weights else SHIPPED_WEIGHTS
        if not wpath.is_file():
            raise ConfigError(f"demo weights: {wpath}: file not found (pass --weights FILE or --ground-truth-front-end)")
    out = prepare_run_dir(out_dir, overwrite=overwrite)
    data_root = out / "data"
    data_root.mkdir(exist_ok=True)
    cfg = demo_config(data_root, frames, seed, wpath)
    summary = synthesize_sequence(data_root, SEQUENCE, trajectory="loop", frames=frames,
                                  size=(cfg.synth.width, cfg.synth.height), moving_objects=cfg.synth.moving_objects,
                                  seed=seed, progress=progress, overwrite=overwrite)
    result = run_slam(cfg, out / "run", overwrite=overwrite, progress=run_progress, observer=observer)
    if wpath is None:
        front = "ground-truth motion and depth with seeded drift"
    else:
        front = f"networks of {wpath.name}" + (" (shipped with scslam)" if wpath == SHIPPED_WEIGHTS else "")
    head = (f"{summary.frames}-frame synthetic loop of {summary.path_length_m:.0f} m with "
            f"{cfg.synth.moving_objects} moving cars (town seed {seed}); front end: {front}; "
            f"{result.keyframes} keyframes, {result.loops_accepted} loops accepted, {result.loops_used} kept by "
            f"the optimiser; {result.fps:.1f} frames/s\n")
    quality = quality_lines(result.metrics)
    text = head + (result.table or "") + ("\n\n" + "\n".join(quality) if quality else "")
    return DemoResult(result.out_dir, text, result.metrics, dict(result.outputs))
