"""``scslam demo``: the whole system on an embedded default, needing no data set or weights.

It renders a synthetic loop with moving cars (exact depth and poses) that drives a little more
than one lap, and runs the SLAM pipeline on it: tracker, loop closure (ORB + PnP on depth),
gtsam pose graph, TSDF map, evaluation of frame-to-frame against optimised odometry. Until scslam
ships trained weights, the front end is the ground-truth one with seeded odometry drift
(``run.front_end=ground_truth``), and the outputs say so.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from scslam.config import Config
from scslam.io import prepare_run_dir
from scslam.synth import synthesize_sequence

SEQUENCE = "demo"


@dataclass
class DemoResult:
    out_dir: Path
    table: str
    metrics: dict
    outputs: dict[str, Path] = field(default_factory=dict)


def demo_config(data_root: Path, frames: int, seed: int) -> Config:
    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", str(data_root), SEQUENCE, 2
    cfg.synth.frames, cfg.synth.seed, cfg.synth.moving_objects = frames, seed, 2
    cfg.run.front_end = "ground_truth"
    cfg.runtime.seed = seed
    cfg.eval.segment_lengths = [50.0, 100.0, 200.0, 400.0]  # the loop is ~600 m
    return cfg


def run_demo(out_dir: str | os.PathLike = "runs/demo", frames: int = 560, seed: int = 7, overwrite: bool = False,
             progress: Optional[Callable[[int, int], None]] = None,
             run_progress: Optional[Callable[[int, int], None]] = None) -> DemoResult:
    """Render the demo loop into ``out_dir/data`` and run the system into ``out_dir/run``."""
    from scslam.pipeline import run_slam

    out = prepare_run_dir(out_dir, overwrite=overwrite)
    data_root = out / "data"
    data_root.mkdir(exist_ok=True)
    cfg = demo_config(data_root, frames, seed)
    summary = synthesize_sequence(data_root, SEQUENCE, trajectory="loop", frames=frames,
                                  size=(cfg.synth.width, cfg.synth.height), moving_objects=cfg.synth.moving_objects,
                                  seed=seed, progress=progress, overwrite=overwrite)
    result = run_slam(cfg, out / "run", overwrite=overwrite, progress=run_progress)
    head = (f"{summary.frames}-frame synthetic loop of {summary.path_length_m:.0f} m with "
            f"{cfg.synth.moving_objects} moving cars; front end: ground-truth motion and depth with seeded "
            f"drift (no learned weights yet); {result.keyframes} keyframes, {result.loops_accepted} loops "
            f"accepted, {result.loops_used} kept by the optimiser; {result.fps:.1f} frames/s\n")
    score = result.metrics.get("map")
    if score is not None and "error" not in score:
        head += (f"mesh F-score against the synthetic scene: {score['fscore']:.3f} at {score['threshold']:g} m "
                 f"(precision {score['precision']:.3f}, recall {score['recall']:.3f})\n")
    return DemoResult(result.out_dir, head + (result.table or ""), result.metrics, dict(result.outputs))
