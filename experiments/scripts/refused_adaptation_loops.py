"""Loops of a kept run (``--set run.keep_keyframes=true``) against the ground truth.

``errors RUN``: each accepted loop of ``RUN/loops.json`` with the ground-truth distance of its
frames, the error of its pose (rotation, degrees; translation, metres after the trajectory's
scale: ground-truth path over tracked path between keyframes) and the error of the odometry's
own pose between the same keyframes.

``pairs RUN``: every keyframe pair at least ``--gap`` keyframes apart verified as the detector
does (forward with the odometry's drift check, then back), the frames at the input's own size,
once with the keyframes' own (tracking) depth and once with the depth network a refused
adaptation left for the map (``adapted.map_depth.pth``), scaled per keyframe like the map
(:class:`scslam.app.map_depth.KeyframeScaledDepth`); prints the verdicts and the accepted pairs.

    scslam run --input ../shared/data/7scenes_redkitchen --max-frames 500 --adapt \
        --set run.keep_keyframes=true --out RUN
    .venv/bin/python experiments/scripts/refused_adaptation_loops.py pairs RUN
    .venv/bin/python experiments/scripts/refused_adaptation_loops.py errors RUN
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from backend.loop_verification import Verifier
from frontend.geometry import scale_intrinsics
from frontend.tracker import rotation_angle_deg
from scslam.app.map_depth import KeyframeScaledDepth
from scslam.config import load_config
from scslam.datasets import open_from_config
from scslam.slam.settings import loop_closure_config
from scslam.trajectory import read_kitti_poses


class KeptRun:
    """A run folder's keyframes, ground truth and metres per trajectory unit."""

    def __init__(self, run: Path) -> None:
        self.run = run
        kfs = json.loads((run / "keyframes.json").read_text())["keyframes"]
        self.ids = [k["id"] for k in kfs]
        self.frames = [k["frame"] for k in kfs]
        self.tracked = [np.array(k["T_world_cam_tracked"]) for k in kfs]
        self.opt = [np.array(k["T_world_cam_opt"]) for k in kfs]
        self.gt = read_kitti_poses(run / "ground_truth.txt")
        gt_path = sum(np.linalg.norm(self.gt[self.frames[k]][:3, 3] - self.gt[self.frames[k - 1]][:3, 3])
                      for k in range(1, len(kfs)))
        path = sum(np.linalg.norm(self.tracked[k][:3, 3] - self.tracked[k - 1][:3, 3]) for k in range(1, len(kfs)))
        self.scale = float(gt_path / path)

    def pose_error(self, fi: int, fj: int, T_i_j: np.ndarray) -> tuple[float, float]:
        """(rotation deg, translation m) of ``T_i_j`` (trajectory units) against the ground truth."""
        Tg = np.linalg.inv(self.gt[fi]) @ self.gt[fj]
        T = np.array(T_i_j, dtype=float)
        T[:3, 3] *= self.scale
        return rotation_angle_deg((np.linalg.inv(Tg) @ T)[:3, :3]), float(np.linalg.norm(T[:3, 3] - Tg[:3, 3]))

    def apart(self, fi: int, fj: int) -> tuple[float, float]:
        Tg = np.linalg.inv(self.gt[fi]) @ self.gt[fj]
        return float(np.linalg.norm(Tg[:3, 3])), rotation_angle_deg(Tg[:3, :3])


def errors(run: Path) -> None:
    r = KeptRun(run)
    print(f"metres per trajectory unit {r.scale:.3f}")
    loops = json.loads((run / "loops.json").read_text())["loops"]
    for loop in loops:
        if not loop["accepted"]:
            continue
        fi, fj = loop["frame_i"], loop["frame_j"]
        ki, kj = r.frames.index(fi), r.frames.index(fj)
        d, a = r.apart(fi, fj)
        le = r.pose_error(fi, fj, np.array(loop["T_i_j"]))
        oe = r.pose_error(fi, fj, np.linalg.inv(r.tracked[ki]) @ r.tracked[kj])
        print(f"{fi}-{fj}: {d:.2f} m / {a:.1f} deg apart; loop pose off {le[0]:.1f} deg / {le[1]:.3f} m, "
              f"odometry {oe[0]:.1f} deg / {oe[1]:.3f} m; GNC weight {loop.get('gnc_weight')}")


def pairs(run: Path, gap: int, radius: float, angle: float) -> None:
    r = KeptRun(run)
    cfg = load_config([run / "config.yaml"])
    adaptation = json.loads((run / "metrics.json").read_text())["run"].get("adaptation") or {}

    def load(kf_id: int) -> tuple[np.ndarray, np.ndarray]:
        with np.load(run / "keyframes" / f"kf_{kf_id:06d}.npz") as d:
            return d["image"], d["depth"]

    cfg.data.width, cfg.data.height = 0, 0  # the input's own size, as loops see it
    seq = open_from_config(cfg.data)
    K_full = np.asarray(seq.K)
    (h, w), (W, H) = load(r.ids[0])[0].shape[:2], seq.image_size
    K_small = np.asarray(scale_intrinsics(K_full, w / W, h / H))
    images = {kf: seq[f].image for kf, f in zip(r.ids, r.frames)}
    depths = {"the tracking depth": {kf: load(kf)[1] for kf in r.ids}}
    if adaptation.get("map_depth"):
        from frontend.inference import DepthPredictor

        predictor = DepthPredictor.from_weights(Path(adaptation["map_depth"]))

        def predict(image: np.ndarray) -> np.ndarray:
            return np.asarray(predictor.predict(image[None]), np.float32)[0]

        scaled = KeyframeScaledDepth(predict, load, r.ids, r.opt, K_small, 1.0)
        depths["the map's depth network"] = {kf: scaled(kf, load(kf)[0], None) for kf in r.ids}
    lc = loop_closure_config(cfg)
    path = np.concatenate([[0.0], np.cumsum([np.linalg.norm(r.tracked[k][:3, 3] - r.tracked[k - 1][:3, 3])
                                             for k in range(1, len(r.ids))])])
    for name, dep in depths.items():
        ver = Verifier(K_full, lc)
        back = Verifier(K_full, dataclasses.replace(lc, max_rotation_gap_deg=math.inf))
        feats = {kf: ver.features(images[kf], dep[kf]) for kf in r.ids}
        lifted = {kf: ver.lift(feats[kf], dep[kf]) for kf in r.ids}
        verdicts: dict[tuple[bool, str], int] = {}
        shown = []
        for jj in range(len(r.ids)):
            for ii in range(jj - gap + 1):
                i, j, fi, fj = r.ids[ii], r.ids[jj], r.frames[ii], r.frames[jj]
                d, a = r.apart(fi, fj)
                true = d <= radius and a <= angle
                odometry = (np.linalg.inv(r.tracked[ii]) @ r.tracked[jj], path[jj] - path[ii])
                rec = ver.verify(i, j, math.nan, lifted[i], feats[j], dep[j], odometry)
                if rec.accepted and lc.mutual and not back.verify(j, i, math.nan, lifted[j], feats[i], None, None).accepted:
                    rec.accepted, rec.reason = False, "not verified back"
                verdicts[(true, rec.reason)] = verdicts.get((true, rec.reason), 0) + 1
                if rec.accepted or true:
                    err = "" if rec.T_i_j is None else "pose off {:.1f} deg / {:.3f} m".format(
                        *r.pose_error(fi, fj, rec.T_i_j))
                    shown.append(f"    {fi}-{fj} ({d:.2f} m, {a:.1f} deg; {'true' if true else 'not true'}): "
                                 f"{rec.reason}, {rec.inliers} inliers, depth agreement {rec.depth_consistency:.2f}; {err}")
        print(f"{name}: {sum(verdicts.values())} pairs, "
              f"{sum(n for (t, _), n in verdicts.items() if t)} true (within {radius} m and {angle} deg)")
        for (true, reason), n in sorted(verdicts.items()):
            print(f"  {'true' if true else 'other'} pairs, {reason}: {n}")
        print("\n".join(shown))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("pairs", "errors"))
    ap.add_argument("run", type=Path)
    ap.add_argument("--gap", type=int, default=10, help="fewest keyframes between a pair (loops.exclude_recent)")
    ap.add_argument("--radius", type=float, default=0.3, help="a true revisit: frames at most this far apart, m")
    ap.add_argument("--angle", type=float, default=30.0, help="... and turned at most this much, degrees")
    a = ap.parse_args()
    if a.what == "errors":
        errors(a.run)
    else:
        pairs(a.run, a.gap, a.radius, a.angle)


if __name__ == "__main__":
    main()
