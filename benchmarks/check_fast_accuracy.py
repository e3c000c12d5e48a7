"""Do the fast paths change the trajectory error? t_err of fast configurations against fp32 batch 1.

    .venv/bin/python benchmarks/check_fast_accuracy.py --weights runs/train_synth_224x64_epoch4.pth
    .venv/bin/python benchmarks/check_fast_accuracy.py --weights FILE --max-frames 400   # a quick look
    .venv/bin/python benchmarks/check_fast_accuracy.py --weights FILE --variant mine runtime.precision=bf16 tracker.window=4

Runs :func:`scslam.run_slam` with the network front end on one sequence several times:

- ``reference``: both networks in fp32, contiguous memory, batch 1 (``tracker.window=1``);
- the variants (``--set``-style overrides): ``default`` (configs/default.yaml: windows of 8
  frames, channels-last, DispResNet in bf16 where the CPU runs it fast, PoseNet fp32) and
  ``fast`` (PoseNet in bf16 too), or those given with ``--variant NAME KEY=VALUE ...``.

and prints, for the frame-to-frame and the optimised trajectory, the KITTI t_err (%) and r_err
(deg/100 m) of each, and the relative change of t_err against the reference,
``|t_err - t_err_ref| / t_err_ref``, with PASS when it is within ``--tolerance`` (2 %). The
plain VO loop of the paper (bench_e2e's baseline) is scored too: it should match the
reference's frame-to-frame t_err.

The sequence defaults to the held-out synthetic sequence 09 that ``configs/train_synth.yaml``
renders (``runs/synth_kitti_224x64``, validation, not trained on); when it is missing it is
rendered there along ``../shared/data/kitti_gt_poses/09.txt``. The networks run at the weights'
training size unless ``--size`` is given. Loop closure is on and TSDF fusion off (it does not
change the trajectories).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as scslam's command line sets it (before torch loads)

import numpy as np

VARIANTS = {
    "default": [],
    "fast": ["runtime.precision=bf16"],
}
REFERENCE = ["runtime.precision=fp32", "tracker.window=1"]


def config(args, overrides):
    from scslam.config import load_config

    cfg = load_config(args.config, overrides)
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = (
        "kitti_odometry", str(args.root), args.sequence, 2)
    cfg.data.width, cfg.data.height = args.size
    cfg.data.max_frames = args.max_frames
    cfg.tsdf.enabled = False
    return cfg


def t_errs(metrics: dict) -> dict[str, tuple[float, float]]:
    out = {}
    for name, report in (metrics.get("trajectories") or {}).items():
        kitti = report.get("kitti") or {}
        out[name] = (kitti.get("t_err_percent"), kitti.get("r_err_deg_per_100m"))
    return out


def plain_vo(cfg, weights: Path, size) -> np.ndarray:
    """Frame-to-frame chain of the paper's loop (fp32, batch 1, contiguous)."""
    from frontend.inference import PosePredictor, vectors_to_matrices
    from scslam.datasets import open_from_config

    seq = open_from_config(cfg.data)
    pose = PosePredictor.from_weights(weights, size=size, batch_size=1, bf16=False, channels_last=False)
    poses, prev = [np.eye(4)], None
    for frame in seq:
        x = pose.preprocess([frame.image])
        if prev is not None:
            T = vectors_to_matrices(pose.predict_tensor(prev, x).double().numpy())[0]
            poses.append(poses[-1] @ np.linalg.inv(T))
        prev = x
    return np.stack(poses)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--weights", type=Path, required=True, help="trained weights file")
    parser.add_argument("--root", type=Path, default=REPO / "runs" / "synth_kitti_224x64",
                        help="KITTI-layout root holding sequences/SEQUENCE")
    parser.add_argument("--sequence", default="09")
    parser.add_argument("--max-frames", type=int, default=0, help="first frames only (0 = all)")
    parser.add_argument("--size", help="WIDTHxHEIGHT of frames and networks (default: the weights' training size)")
    parser.add_argument("--config", action="append", default=[], help="config file(s) under every run")
    parser.add_argument("--variant", nargs="+", action="append", metavar=("NAME", "KEY=VALUE"),
                        help="a configuration to check: its name and --set overrides (replaces the default ones)")
    parser.add_argument("--tolerance", type=float, default=0.02, help="allowed relative change of t_err")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch threads (0 = torch's default; 1 on a machine whose cores are busy)")
    args = parser.parse_args()
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)

    from bench_e2e import network_front_end

    from frontend.networks.checkpoints import load_depth_net
    from scslam.app.run import run_slam
    from scslam.evaluation import evaluate_odometry
    from scslam.synth import synthesize_sequence

    _, meta = load_depth_net(args.weights)
    if args.size:
        args.size = tuple(int(v) for v in args.size.lower().split("x"))
    elif meta.get("width") and meta.get("height"):
        args.size = (int(meta["width"]), int(meta["height"]))
    else:
        raise SystemExit(f"{args.weights}: no training size in the file; give --size WIDTHxHEIGHT")
    if not (args.root / "sequences" / args.sequence).is_dir():
        poses = REPO.parent / "shared" / "data" / "kitti_gt_poses" / f"{args.sequence}.txt"
        print(f"rendering sequence {args.sequence} at {args.size[0]}x{args.size[1]} into {args.root} ...")
        synthesize_sequence(args.root, args.sequence, trajectory=str(poses), size=args.size, moving_objects=3, seed=0)

    variants = {v[0]: v[1:] for v in args.variant} if args.variant else dict(VARIANTS)
    runs = {"reference": REFERENCE, **variants}
    results: dict[str, dict] = {}
    print(f"{args.root}/sequences/{args.sequence}, {args.max_frames or 'all'} frames, networks at "
          f"{args.size[0]}x{args.size[1]}, weights {args.weights}")
    gt = None
    for name, overrides in runs.items():
        cfg = config(args, overrides)
        front = network_front_end(cfg, str(args.weights), args.size)
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            res = run_slam(cfg, Path(tmp) / "run", front_end=front)
        results[name] = {"errors": t_errs(res.metrics), "seconds": time.perf_counter() - t0, "frames": res.frames,
                         "keyframes": res.keyframes, "loops": res.loops_used, "bf16": (front.pose.bf16, front.depth.bf16),
                         "window": cfg.tracker.window}
        print(f"  {name}: {' '.join(overrides) or '(defaults)'}: {res.frames} frames in "
              f"{results[name]['seconds']:.0f} s", flush=True)
        if gt is None:
            from scslam.datasets import open_from_config

            gt = open_from_config(cfg.data).gt_poses
    cfg = config(args, REFERENCE)
    vo = plain_vo(cfg, args.weights, args.size)
    e = cfg.eval
    vo_report = evaluate_odometry(gt[: len(vo)], vo, align=e.align, lengths=tuple(e.segment_lengths),
                                  step=e.segment_step, rpe_delta=e.rpe_delta)
    vo_err = (vo_report.kitti.t_err, vo_report.kitti.r_err)

    ref = results["reference"]["errors"]
    print(f"\n{'':12s} {'bf16 pose/depth':>15s} {'window':>6s} {'keyframes':>9s} {'loops':>5s}   "
          + "   ".join(f"{k + ': t_err (r_err)':>33s} {'change':>12s}" for k in ref))
    print(f"{'plain VO':12s} {'no/no':>15s} {1:6d} {'':9s} {'':5s}   {vo_err[0]:10.3f} % ({vo_err[1]:6.3f} deg/100m)")
    failed = False
    for name, r in results.items():
        cells = []
        for k, (t, rot) in r["errors"].items():
            t_ref = ref[k][0]
            change = abs(t - t_ref) / t_ref if t is not None and t_ref else float("nan")
            ok = change <= args.tolerance
            failed |= not ok and name != "reference"
            cells.append(f"{t:10.3f} % ({rot:6.3f} deg/100m) {100 * change:6.2f} % {'PASS' if ok else 'FAIL'}")
        flags = "/".join("yes" if b else "no" for b in r["bf16"])
        print(f"{name:12s} {flags:>15s} {r['window']:6d} {r['keyframes']:9d} {r['loops']:5d}   " + "   ".join(cells))
    print(f"\nt_err change allowed: {100 * args.tolerance:.1f} % (relative to the reference); "
          + ("all variants within it" if not failed else "some variant outside it"))
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
