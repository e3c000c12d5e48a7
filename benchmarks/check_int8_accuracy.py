"""What int8 (NNCF post-training quantisation in OpenVINO) changes against fp32, and how fast it is.

    .venv/bin/python benchmarks/check_int8_accuracy.py                       # shipped weights, all data
    .venv/bin/python benchmarks/check_int8_accuracy.py --weights FILE --sequences 09

For each sequence both networks run through :mod:`frontend.engines` twice, OpenVINO fp32 and
OpenVINO int8 (calibrated, as ``runtime.precision: int8`` does, on the first window of 8 frames of
that same sequence), at the weights' training size (``--size`` to change it):

- synthetic 09 and 10 (rendered along ``../shared/data/kitti_gt_poses`` as
  ``configs/train_synth.yaml`` renders them, into ``--data`` when missing): KITTI t_err / r_err of
  the frame-to-frame chain (7-DoF aligned) and depth abs_rel (median scaling, 80 m cap, every
  10th frame) against the rendered ground truth;
- real KITTI 06 (the shared 51 frames, 60 m: too short for t_err's 100 m segments): ATE of the
  chain and the per-frame change of the relative motion (translation and rotation angle);
- real 7-Scenes redkitchen (the shared 500 frames): depth abs_rel against the Kinect depth
  (every 10th frame, median scaling, 0.1-10 m).

It prints each figure for fp32 and int8, the relative change, PASS where it is within 1 %
(the bar for int8 to be on by default), and the ms per frame of each engine (batch 8).
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"


def ensure_synth(data: Path, name: str, size) -> Path:
    from scslam.synth import synthesize_sequence

    root = data / f"synth_{size[0]}x{size[1]}"
    if not (root / "sequences" / name / "times.txt").is_file():
        print(f"rendering synthetic {name} at {size[0]}x{size[1]} into {root} (once) ...", flush=True)
        synthesize_sequence(root, name, trajectory=str(SHARED / "kitti_gt_poses" / f"{name}.txt"), size=size,
                            moving_objects=3, seed=0, overwrite=True)
    return root


def predictors(weights: Path, size, precision: str, cache: str):
    from frontend.inference import DepthPredictor, PosePredictor

    opts = {"engine": "openvino", "precision": precision, "cache_dir": cache, "batch_size": 8, "size": size}
    return DepthPredictor.from_weights(weights, **opts), PosePredictor.from_weights(weights, **opts)


def run_pose(pose, images) -> tuple[np.ndarray, float]:
    from scslam.training import chain_relative

    pose.predict_sequence(images[:9])  # calibration (int8) and warm-up on the first window
    t = time.perf_counter()
    rel = np.concatenate([pose.predict_sequence(images[s : s + 9]) for s in range(0, len(images) - 1, 8)])
    return chain_relative(rel), (time.perf_counter() - t) / len(rel), rel


def run_depth(depth, images) -> tuple[list[np.ndarray], float]:
    depth.predict(images[:8])
    t = time.perf_counter()
    out = list(depth.predict(images))
    return out, (time.perf_counter() - t) / len(images)


def angle_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(float(np.clip((np.trace(R[:3, :3]) - 1) / 2, -1, 1))))


def change(a: float, b: float) -> float:
    return abs(b - a) / abs(a) if a else float("nan")


def line(what: str, a: float, b: float, fmt: str = ".4f") -> str:
    c = change(a, b)
    return f"  {what:34s} fp32 {a:{fmt}}  int8 {b:{fmt}}  change {100 * c:6.2f} %  {'PASS' if c <= 0.01 else 'FAIL'}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", type=Path, default=SHIPPED)
    ap.add_argument("--size", type=int, nargs=2, default=None, metavar=("W", "H"))
    ap.add_argument("--sequences", nargs="*", default=["09", "10"], help="synthetic sequences (KITTI paths)")
    ap.add_argument("--data", type=Path, default=REPO / "runs" / "int8_accuracy")
    args = ap.parse_args()

    from scslam.datasets import open_sequence
    from scslam.evaluation import compute_depth_errors, evaluate_odometry
    from scslam.slam.frontends import read_depth_png

    cache = tempfile.mkdtemp(prefix="scslam-int8-")  # int8 entries are per sequence: keep them out of the user's cache
    from frontend.inference import DepthPredictor

    size = tuple(args.size) if args.size else DepthPredictor.from_weights(args.weights).size
    print(f"weights {args.weights.name} at {size[0]}x{size[1]}; OpenVINO fp32 vs int8 (NNCF, calibrated on each "
          "sequence's first 8 frames)")
    speed = {"fp32": {"pose": [], "depth": []}, "int8": {"pose": [], "depth": []}}
    verdicts = []

    def both(images):
        out = {}
        for precision in ("fp32", "int8"):
            depth, pose = predictors(args.weights, size, precision, cache)
            est, ms_pose, rel = run_pose(pose, images)
            out[precision] = (depth, est, rel)
            speed[precision]["pose"].append(1e3 * ms_pose)
        return out

    for name in args.sequences:
        root = ensure_synth(args.data, name, size)
        seq = open_sequence("kitti_odometry", root, name, camera=2, size=size)
        images = [f.image for f in seq]
        res = both(images)
        print(f"synthetic {name}: {len(images)} frames")
        errs = {}
        for precision, (depth, est, _) in res.items():
            rep = evaluate_odometry(seq.gt_poses, est, align="7dof", name=f"{precision} {name}")
            idx = list(range(0, len(seq), 10))
            preds, ms = run_depth(depth, [images[i] for i in idx])
            speed[precision]["depth"].append(1e3 * ms)
            gt_dir = root / "sequences" / name / "depth_2"
            abs_rel = float(np.mean([compute_depth_errors(read_depth_png(gt_dir / f"{seq[i].name}.png"), p,
                                                          max_depth=80.0).errors.abs_rel for i, p in zip(idx, preds)]))
            errs[precision] = (rep.kitti.t_err, rep.kitti.r_err, abs_rel)
        for k, what in enumerate(("t_err (%)", "r_err (deg/100 m)", "depth abs_rel")):
            verdicts.append(line(f"{name} {what}", errs["fp32"][k], errs["int8"][k]))
            print(verdicts[-1])

    kitti = SHARED / "kitti_odometry"
    if (kitti / "sequences" / "06").is_dir():
        seq = open_sequence("kitti_odometry", kitti, "06", camera=0, size=size)
        images = [f.image for f in seq]
        res = both(images)
        ate = {p: evaluate_odometry(seq.gt_poses, est, align="7dof").ate.rmse for p, (_, est, _) in res.items()}
        r32, r8 = res["fp32"][2], res["int8"][2]
        dt = [np.linalg.norm(a[:3, 3] - b[:3, 3]) / max(np.linalg.norm(a[:3, 3]), 1e-12) for a, b in zip(r32, r8)]
        dr = [angle_deg(a[:3, :3].T @ b[:3, :3]) / max(angle_deg(a), 1e-9) for a, b in zip(r32, r8)]
        print(f"real KITTI 06: {len(images)} frames")
        verdicts.append(line("KITTI 06 ATE (m, 7-DoF)", ate["fp32"], ate["int8"]))
        print(verdicts[-1])
        print(f"  KITTI 06 per-frame motion change: translation {100 * statistics.mean(dt):.2f} % (max "
              f"{100 * max(dt):.2f}), rotation {100 * statistics.mean(dr):.2f} % of the frame's rotation")
    scenes = SHARED / "7scenes_redkitchen"
    if scenes.is_dir():
        seq = open_sequence("7scenes", scenes, size=size)
        idx = list(range(0, len(seq), 10))
        frames = [seq[i] for i in idx]
        images = [f.image for f in frames]
        rel = {}
        for precision in ("fp32", "int8"):
            depth, _ = predictors(args.weights, size, precision, cache)
            preds, _ = run_depth(depth, images)
            rel[precision] = float(np.mean([
                compute_depth_errors(f.depth, p, min_depth=0.1, max_depth=10.0).errors.abs_rel
                for f, p in zip(frames, preds)]))
        print(f"real 7-Scenes redkitchen: {len(idx)} frames")
        verdicts.append(line("7-Scenes depth abs_rel", rel["fp32"], rel["int8"]))
        print(verdicts[-1])
    ok = all(v.endswith("PASS") for v in verdicts)
    print("\nms per frame, batch 8: " + "; ".join(
        f"{p} pose {statistics.median(s['pose']):.1f}, depth {statistics.median(s['depth']):.1f}"
        for p, s in speed.items() if s["pose"] and s["depth"]))
    print(f"int8 within 1 % of fp32 on every figure: {'yes' if ok else 'no'}")


if __name__ == "__main__":
    main()
