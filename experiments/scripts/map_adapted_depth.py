"""The map of a kept run with another network's depth: the run's own poses (tracked with the
source weights), each keyframe's depth from ``--weights`` scaled to the run's depth median (the
trajectory's units), fused and scored like the map; and a label-free score of both depths'
shapes against points triangulated with the run's poses (Lucas-Kanade tracks of the input's own
frames, keyframe to the frame ``--gap`` later), beside the same score against the sensor depth.

    scslam run ... --set run.keep_keyframes=true --out RUN          (7-Scenes)
    PYTHONPATH=.:experiments/scripts .venv/bin/python experiments/scripts/map_adapted_depth.py RUN \
        --weights ADAPTED.pth
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch
from map_levers import KeptRun, show  # experiments/scripts on PYTHONPATH

from frontend.geometry import scale_intrinsics
from frontend.inference import DepthPredictor
from scslam.datasets import open_from_config


def triangulated(r: KeptRun, seq, f: int, g: int, width: int = 320):
    """Points of frame ``f`` (pixels at ``width`` and their triangulated depth, run units) from
    LK tracks into frame ``g`` with the run's poses; parallax at least 2 degrees."""
    def grey(i):
        img = seq[i].full_image if seq[i].full_image is not None else seq[i].image
        h = int(round(img.shape[0] * width / img.shape[1]))
        return cv2.cvtColor(cv2.resize(img, (width, h), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2GRAY)
    a, b = grey(f), grey(g)
    H = a.shape[0]
    K = np.asarray(scale_intrinsics(r.K, width / r.size[0], H / r.size[1]))
    p0 = cv2.goodFeaturesToTrack(a, 800, 0.001, 5, blockSize=3)
    if p0 is None:
        return None
    p0 = p0.astype(np.float32)
    p1, st, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, winSize=(21, 21), maxLevel=3)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, p0.copy(), winSize=(21, 21), maxLevel=3,
                                            flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((back - p0).reshape(-1, 2), axis=1) < 0.5)
    u0, u1 = p0.reshape(-1, 2)[ok].astype(np.float64), p1.reshape(-1, 2)[ok].astype(np.float64)
    T = np.linalg.inv(r.opt[g]) @ r.opt[f]  # f's points into g
    P0 = K @ np.c_[np.eye(3), np.zeros(3)]
    P1 = K @ T[:3]
    X = cv2.triangulatePoints(P0, P1, u0.T, u1.T)
    X = (X[:3] / X[3]).T
    Y = X @ T[:3, :3].T + T[:3, 3]
    r0 = X / np.linalg.norm(X, axis=1, keepdims=True)
    r1 = (X - (-T[:3, :3].T @ T[:3, 3])) / np.linalg.norm(X + T[:3, :3].T @ T[:3, 3], axis=1, keepdims=True)
    parallax = np.degrees(np.arccos(np.clip(np.sum(r0 * r1, axis=1), -1, 1)))
    proj = Y @ K.T
    err = np.linalg.norm(proj[:, :2] / proj[:, 2:] - u1, axis=1)
    keep = (X[:, 2] > 0) & (Y[:, 2] > 0) & (parallax > 2.0) & (err < 1.0)
    return u0[keep], X[keep, 2], (width, H)


def depth_at(depth: np.ndarray, uv: np.ndarray, size) -> np.ndarray:
    """``depth`` (any size) at the pixels ``uv`` of an image of ``size`` (nearest)."""
    h, w = depth.shape
    u = np.clip(np.round((uv[:, 0] + 0.5) * w / size[0] - 0.5).astype(int), 0, w - 1)
    v = np.clip(np.round((uv[:, 1] + 0.5) * h / size[1] - 0.5).astype(int), 0, h - 1)
    return depth[v, u]


def shape_error(depth: np.ndarray, uv: np.ndarray, z: np.ndarray, size) -> float:
    """Median relative error of ``depth`` (any size) at ``uv`` (pixels at ``size``) against ``z``
    after the median ratio between them."""
    d = depth_at(depth, uv, size)
    good = d > 0
    d, z = d[good], z[good]
    s = np.median(z / d)
    return float(np.median(np.abs(d * s - z) / z))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--weights", type=Path, required=True)
    ap.add_argument("--gap", type=int, default=10)
    ap.add_argument("--held-back", action="store_true",
                    help="score the shapes on the keyframes of the adaptation's held-back blocks only (the judge's frames)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    r = KeptRun(args.run)
    seq = open_from_config(r.cfg.data)
    pred = DepthPredictor.from_weights(args.weights)
    other = [np.asarray(pred.predict(img[None]))[0].astype(np.float32) for img in r.images]
    h, w = r.depths[0].shape
    scaled = []
    for d_run, d_new in zip(r.depths, other):
        d_new = cv2.resize(d_new, (w, h), interpolation=cv2.INTER_LINEAR)
        scaled.append((d_new * np.median(d_run) / np.median(d_new)).astype(np.float32))
    show("the run's map (its own depth)", r.score(r.fuse(r.depths)))
    show(f"{args.weights.name}'s depth, each keyframe scaled to the run's median", r.score(r.fuse(scaled)))
    ratio = float(np.median([np.median(d) / np.median(cv2.resize(o, (w, h))) for d, o in zip(r.depths, other)]))
    show(f"{args.weights.name}'s depth, one scale for all (the median ratio {ratio:.3f})",
         r.score(r.fuse([(cv2.resize(o, (w, h)) * ratio).astype(np.float32) for o in other])))
    # each keyframe's points, triangulated once: to the frame ``gap`` later (the last frame near the end)
    tris = []
    for k in r.kf:
        g = min(k["frame"] + args.gap, len(r.opt) - 1)
        tri = triangulated(r, seq, k["frame"], g) if g > k["frame"] else None
        tris.append(tri if tri is not None and len(tri[1]) >= 30 else None)
    for name, depths in (("the run's depth", r.depths), (args.weights.name, scaled)):
        fitted = [(d * (1.0 if tri is None else float(np.median(tri[1] / depth_at(d, tri[0], tri[2]))))).astype(np.float32)
                  for d, tri in zip(depths, tris)]
        show(f"{name}, each keyframe scaled to its points triangulated with the run's poses", r.score(r.fuse(fitted)))
    label = r.cfg.data.kind == "7scenes"
    if label:
        from scslam.datasets.sevenscenes import read_depth_png
    from scslam.training.judge import holdout_blocks

    blocks = holdout_blocks(len(r.opt))
    rows = []
    for k, d_run, d_new, tri in zip(r.kf, r.depths, scaled, tris):
        f = k["frame"]
        if f + args.gap >= len(r.opt) or tri is None or (args.held_back and not any(f in b for b in blocks)):
            continue
        uv, z, size = tri
        row = [shape_error(d_run, uv, z, size), shape_error(d_new, uv, z, size)]
        if label:
            sensor = read_depth_png(Path(r.cfg.data.root) / f"frame-{f:06d}.depth.png")
            sh, sw = sensor.shape
            vv, uu = np.nonzero(sensor > 0)
            pick = np.random.default_rng(0).choice(len(vv), min(4000, len(vv)), replace=False)
            uvs = np.c_[uu[pick], vv[pick]].astype(np.float64)
            row += [shape_error(d_run, uvs, sensor[vv[pick], uu[pick]], (sw, sh)),
                    shape_error(d_new, uvs, sensor[vv[pick], uu[pick]], (sw, sh))]
        rows.append(row)
    rows = np.array(rows)
    print(f"keyframes scored: {len(rows)}; median over keyframes of the median relative shape error")
    print(f"  against triangulated points (label-free): run's depth {np.median(rows[:, 0]):.3f}, "
          f"{args.weights.name} {np.median(rows[:, 1]):.3f}; the latter better on {np.mean(rows[:, 1] < rows[:, 0]):.0%}")
    if label:
        print(f"  against the sensor depth (labels): run's depth {np.median(rows[:, 2]):.3f}, "
              f"{args.weights.name} {np.median(rows[:, 3]):.3f}; the latter better on {np.mean(rows[:, 3] < rows[:, 2]):.0%}")


if __name__ == "__main__":
    main()
