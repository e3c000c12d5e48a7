"""What pose refinement (``tracker.refine: direct | epipolar``) does to the tracker's odometry.

Runs the streaming tracker (PoseNet windows, keyframes by motion, DispResNet on keyframes) on a
synthetic sequence with ground truth, once with PoseNet's poses and once per refinement named in
``--methods`` (``direct``: photometric alignment to the keyframe depth; ``epipolar``: essential
matrix of tracked corners, length from the keyframe depth), and prints per variant: KITTI t_err /
r_err, ATE (7-DoF alignment), the mean per-frame rotation error per camera axis (x: pitch, y: yaw,
z: roll; a bias shows here), the share of refinements accepted, why the others were not, and
frames/s. ``--depth ground_truth`` gives the direct refinement the rendered depth instead (what
better depth would give). It also prints how the network's depth errs against the rendered depth by
distance (median of predicted / true after median scaling).

    .venv/bin/python experiments/scripts/eval_refine.py --root runs/synth_kitti_224x64 --sequence 09 --methods direct epipolar
    .venv/bin/python experiments/scripts/eval_refine.py --root runs/demo/data --sequence demo --native-size --methods direct epipolar
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the CLI: spinning threads stall on a busy machine
ROOT = Path(__file__).resolve().parents[2]

from frontend.align import AlignConfig  # noqa: E402
from frontend.epipolar import SCALE_SOURCES, EpipolarConfig  # noqa: E402
from frontend.tracker import Tracker, TrackerConfig  # noqa: E402
from scslam.datasets import open_sequence  # noqa: E402
from scslam.evaluation import evaluate_odometry  # noqa: E402
from scslam.slam.frontends import NetworkFrontEnd, read_depth_png  # noqa: E402
from scslam.slam.settings import make_refiner  # noqa: E402


def rotation_bias_deg(gt: np.ndarray, est: np.ndarray) -> np.ndarray:
    """Mean per-frame rotation error (rotation vector, degrees) per camera axis."""
    from scipy.spatial.transform import Rotation

    def rel(P):
        return np.einsum("nij,njk->nik", np.linalg.inv(P[:-1]), P[1:])

    vg = Rotation.from_matrix(rel(gt)[:, :3, :3]).as_rotvec()
    ve = Rotation.from_matrix(rel(est)[:, :3, :3]).as_rotvec()
    return np.degrees((ve - vg).mean(axis=0))


class _GroundTruthDepth:
    """``depth_fn`` giving the rendered depth of each frame (recognised by its pixels)."""

    def __init__(self, seq, frames: int, depth_dir: Path):
        self.index = {seq[i].image.tobytes(): i for i in range(frames)}
        self.seq, self.dir = seq, depth_dir

    def __call__(self, images):
        out = [read_depth_png(self.dir / f"{self.seq[self.index[im.tobytes()]].name}.png") for im in images]
        return np.stack(out).astype(np.float32), None


def run(seq, frames: int, front: NetworkFrontEnd, depth_fn, aligner) -> dict:
    refine = aligner is not None
    tracker = Tracker(TrackerConfig(), front.pose_fn, depth_fn, front.pose_sequence_fn,
                      None if aligner is None else aligner.refine)
    poses, keyframes = [], 0
    t0 = time.perf_counter()
    for i in range(frames):
        for r in tracker.track(seq[i].image):
            poses.append(r.T_world_cam)
            keyframes += r.is_keyframe
    for r in tracker.finish():
        poses.append(r.T_world_cam)
        keyframes += r.is_keyframe
    seconds = time.perf_counter() - t0
    est = np.asarray(poses)
    rep = evaluate_odometry(seq.gt_poses[:frames], est, align="7dof")
    counts = tracker.refine_counts
    return {
        "t_err": rep.kitti.t_err, "r_err": rep.kitti.r_err, "ate": rep.ate.rmse,
        "bias": rotation_bias_deg(seq.gt_poses[:frames], est), "fps": frames / seconds, "keyframes": keyframes,
        "accepted": (counts.get("accepted", 0) / max(1, sum(counts.values()))) if refine else None,
        "counts": dict(counts),
    }


def depth_errors_by_distance(seq, front: NetworkFrontEnd, depth_dir: Path, every: int = 20) -> list[str]:
    import cv2

    ratios, truth = [], []
    for i in range(0, len(seq), every):
        f = seq[i]
        d, _ = front.depth_fn(f.image[None])
        g = read_depth_png(depth_dir / f"{f.name}.png")
        d = cv2.resize(d[0], (g.shape[1], g.shape[0]), interpolation=cv2.INTER_NEAREST)
        m = (g > 0) & (g < 80)
        s = np.median(g[m]) / np.median(d[m])
        ratios.append(d[m] * s / g[m])
        truth.append(g[m])
    r, g = np.concatenate(ratios), np.concatenate(truth)
    lines = []
    for lo, hi in [(0, 5), (5, 10), (10, 20), (20, 40), (40, 80)]:
        k = (g >= lo) & (g < hi)
        if k.any():
            lines.append(f"  true depth {lo:>2}-{hi:<2} m: {100 * k.mean():4.1f} % of pixels, "
                         f"median predicted/true {np.median(r[k]):.3f}, abs_rel {np.mean(np.abs(r[k] - 1)):.3f}")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default=str(ROOT / "weights" / "scslam-synth-r18-224x64.pth"))
    ap.add_argument("--root", required=True, help="KITTI-layout root of a synthetic sequence (scslam synth / train)")
    ap.add_argument("--sequence", required=True)
    ap.add_argument("--frames", type=int, default=0, help="first N frames (0 = all)")
    ap.add_argument("--native-size", action="store_true",
                    help="track the frames at their own size (as scslam run does); default: the network's size")
    ap.add_argument("--depth", choices=("network", "ground_truth", "both"), default="both",
                    help="depth the refinement aligns against")
    ap.add_argument("--points", type=int, default=AlignConfig.points)
    ap.add_argument("--iterations", type=int, nargs="+", default=list(AlignConfig.iterations),
                    help="Gauss-Newton iterations per pyramid level, coarsest first")
    ap.add_argument("--methods", nargs="+", choices=("direct", "epipolar"), default=["direct"],
                    help="refinements to compare with PoseNet's poses")
    ap.add_argument("--epipolar-scale", choices=SCALE_SOURCES, default=EpipolarConfig.scale,
                    help="epipolar: where the translation's length comes from")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0 = torch's default)")
    args = ap.parse_args()

    import torch

    if args.threads > 0:
        torch.set_num_threads(args.threads)
    front = NetworkFrontEnd.from_weights(args.weights)
    root = Path(args.root)
    seq = open_sequence("kitti_odometry", root, args.sequence, camera=2,
                        size=None if args.native_size else front.depth.size)
    if seq.gt_poses is None:
        raise SystemExit(f"{root}/poses/{args.sequence}.txt: ground truth needed")
    frames = len(seq) if args.frames <= 0 else min(args.frames, len(seq))
    depth_dir = root / "sequences" / args.sequence / "depth_2"
    variants = [("PoseNet", front.depth_fn, "none")]
    for method in args.methods:
        if args.depth in ("network", "both"):
            variants.append((f"{method} (network depth)", front.depth_fn, method))
        # Rendered depth is in metres, PoseNet's translations in the network's units: the direct
        # alignment absorbs the mismatch, the epipolar refinement would chain PoseNet's motion
        # in one unit onto lengths in the other (its rotation does not use depth at all).
        if args.depth in ("ground_truth", "both") and method == "direct":
            variants.append((f"{method} (rendered depth)", _GroundTruthDepth(seq, frames, depth_dir), method))
    print(f"{args.sequence}: {frames} frames at {seq.image_size[0]}x{seq.image_size[1]}, weights {Path(args.weights).name}")
    align = AlignConfig(points=args.points, iterations=tuple(args.iterations))
    epipolar = EpipolarConfig(scale=args.epipolar_scale)
    print(f"{'variant':<26} {'t_err %':>8} {'r_err':>7} {'ATE m':>7}  {'rotation bias deg/frame (x, y, z)':<34} "
          f"{'accepted':>8} {'fps':>6}")
    for name, depth_fn, method in variants:
        settings = {"none": None, "direct": align, "epipolar": epipolar}[method]
        r = run(seq, frames, front, depth_fn, make_refiner(seq.K, settings))
        acc = "" if r["accepted"] is None else f"{100 * r['accepted']:.0f} %"
        bias = ", ".join(f"{b:+.3f}" for b in r["bias"])
        print(f"{name:<26} {r['t_err']:8.2f} {r['r_err']:7.2f} {r['ate']:7.2f}  {bias:<34} {acc:>8} {r['fps']:6.1f}")
        rejected = {k: v for k, v in r["counts"].items() if k != "accepted"}
        if rejected:
            print(" " * 28 + "not accepted: " + ", ".join(f"{k} {v}" for k, v in sorted(rejected.items())))
    print("network depth against the rendered depth (median scaling):")
    print("\n".join(depth_errors_by_distance(seq, front, depth_dir)))


if __name__ == "__main__":
    main()
