"""Keyframe depth from multi-view stereo with the run's own poses, fused and scored like the map.

A plane sweep (fronto-parallel planes, uniform in inverse depth between a quarter and four times
the keyframe's median learned depth) over the input's own frames at a working size: each frame
``offsets`` away from the keyframe is warped onto it through every plane with the run's optimised
poses, the cost is one minus the zero-mean normalised cross-correlation over ``window`` x
``window`` pixels, averaged over the best two neighbours (occlusion), and each pixel takes the
plane of least cost (parabola-refined) where that cost is low, the texture is enough and the best
plane is not at the range's end. What it asks: do the tracked poses carry a better map than the
learned depth does (``map_levers.py`` found the learned depth's shape to be the limit)?

    scslam run ... --set run.keep_keyframes=true --out RUN
    PYTHONPATH=. .venv/bin/python experiments/scripts/map_stereo.py RUN [--width 320]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from map_levers import KeptRun, show  # experiments/scripts on PYTHONPATH

from backend.config import TSDFConfig
from backend.mapping import TSDFMap
from frontend.geometry import scale_intrinsics
from scslam.datasets import open_from_config

#: least local standard deviation (intensities in [0, 1]) of a pixel whose stereo depth is kept
MIN_STD = 0.02


def box(x: torch.Tensor, k: int) -> torch.Tensor:
    return F.avg_pool2d(x, k, stride=1, padding=k // 2, count_include_pad=False)


def sweep(ref: np.ndarray, others: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray, depths: np.ndarray,
          window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plane-sweep cost volume of grey ``ref`` (H, W float32 in [0,1]) against ``others``
    ((grey image, T_other_ref)); returns (best depth, its cost, the ref's local std)."""
    H, W = ref.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float32)
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], 0).reshape(3, -1).astype(np.float32)
    r = torch.from_numpy(ref)[None, None]
    mr = box(r, window)
    sr = (box(r * r, window) - mr * mr).clamp_min(1e-8).sqrt()
    costs = []
    for img, T in others:
        o = torch.from_numpy(img)[None, None]
        R, t = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        Rr = torch.from_numpy(K.astype(np.float32) @ R @ rays)  # (3, HW)
        Kt = torch.from_numpy(K.astype(np.float32) @ t)[:, None]
        per = []
        for d in depths:
            p = Rr * float(d) + Kt
            z = p[2].clamp_min(1e-6)
            gx = (p[0] / z) / (W - 1) * 2 - 1
            gy = (p[1] / z) / (H - 1) * 2 - 1
            bad = (p[2] <= 1e-6)
            gx = torch.where(bad, torch.full_like(gx, 2.0), gx)
            grid = torch.stack([gx, gy], -1).reshape(1, H, W, 2)
            per.append(F.grid_sample(o, grid, mode="bilinear", padding_mode="zeros", align_corners=True))
        w = torch.cat(per, 1)  # (1, D, H, W)
        mw = box(w, window)
        sw = (box(w * w, window) - mw * mw).clamp_min(1e-8).sqrt()
        zncc = (box(w * r, window) - mw * mr) / (sw * sr)
        c = 1 - zncc
        c = torch.where(w == 0, torch.full_like(c, 2.0), c)  # warped outside the frame
        costs.append(c[0])
    C = torch.stack(costs, 0)  # (N, D, H, W)
    if len(costs) >= 2:
        C = torch.topk(C, 2, dim=0, largest=False).values.mean(0)
    else:
        C = C[0]
    best = C.argmin(0)
    D = C.shape[0]
    i0 = best.clamp(1, D - 2)
    c0 = C.gather(0, (i0 - 1)[None])[0]
    c1 = C.gather(0, i0[None])[0]
    c2 = C.gather(0, (i0 + 1)[None])[0]
    den = c0 - 2 * c1 + c2
    off = torch.where(den > 1e-6, 0.5 * (c0 - c2) / den, torch.zeros_like(den)).clamp(-0.5, 0.5)
    inv = torch.from_numpy((1.0 / depths).astype(np.float32))
    step = inv[1] - inv[0]
    inv_best = inv[i0] + off * step
    depth = (1.0 / inv_best).numpy()
    cost = C.min(0).values.numpy()
    edge = ((best == 0) | (best == D - 1)).numpy()
    depth[edge] = 0
    return depth, cost, sr[0, 0].numpy()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("--width", type=int, default=320)
    ap.add_argument("--offsets", type=int, nargs="+", default=[-8, -4, 4, 8])
    ap.add_argument("--planes", type=int, default=64)
    ap.add_argument("--window", type=int, default=7)
    ap.add_argument("--max-cost", type=float, nargs="+", default=[0.2, 0.35])
    ap.add_argument("--gt-poses", action="store_true", help="also the oracle with the ground-truth poses")
    args = ap.parse_args()
    torch.set_num_threads(2)
    r = KeptRun(args.run)
    seq = open_from_config(r.cfg.data)
    n = len(r.opt)
    show("the run's map (learned depth, as map_levers fuses it)", r.score(r.fuse(r.depths)))
    al_inv = np.linalg.inv(r.al.matrix)

    def gt_pose(f):
        P = al_inv @ r.gt[f]
        Q = np.eye(4)
        Q[:3, :3], Q[:3, 3] = P[:3, :3] * r.al.scale, P[:3, 3]
        return Q

    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def frame(f):
        if f not in cache:
            fr = seq[f]
            img = fr.full_image if fr.full_image is not None else fr.image
            h0, w0 = img.shape[:2]
            H = int(round(h0 * args.width / w0))
            small = cv2.resize(img, (args.width, H), interpolation=cv2.INTER_AREA)
            cache[f] = (small, cv2.cvtColor(small, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0)
        return cache[f]

    for source in (["run"] + (["gt"] if args.gt_poses else [])):
        pose = (lambda f: r.opt[f]) if source == "run" else gt_pose
        t0 = time.perf_counter()
        out = []  # per keyframe: (image, depth, cost, std, K, T)
        for k, dnet in zip(r.kf, r.depths):
            f = k["frame"]
            img, grey = frame(f)
            H, W = grey.shape
            K = np.asarray(scale_intrinsics(r.K, W / r.size[0], H / r.size[1]))
            med = float(np.median(dnet[dnet > 0]))
            depths = 1.0 / np.linspace(1.0 / (0.25 * med), 1.0 / (4.0 * med), args.planes)
            Ti = pose(f)
            others = [(frame(f + o)[1], np.linalg.inv(pose(f + o)) @ Ti) for o in args.offsets if 0 <= f + o < n]
            d, c, s = sweep(grey, others, K, depths, args.window)
            out.append((img, d, c, s, K, Ti))
        print(f"sweep with the {source} poses: {time.perf_counter() - t0:.1f} s for {len(out)} keyframes", flush=True)
        for mc in args.max_cost:
            tsdf = TSDFMap(TSDFConfig())
            kept = []
            for img, d, c, s, K, T in out:
                m = (d > 0) & (c < mc) & (s > MIN_STD)
                kept.append(m.mean())
                tsdf.integrate(img, np.where(m, d, 0).astype(np.float32), K, T)
            show(f"stereo, {source} poses, cost < {mc}, std > {MIN_STD} (kept {np.mean(kept):.0%})",
                 r.score(tsdf.extract_mesh().vertices))
        # stereo where confident, the learned depth (scaled to the stereo's median ratio) elsewhere
        tsdf = TSDFMap(TSDFConfig())
        for (img, d, c, s, K, T), dnet in zip(out, r.depths):
            m = (d > 0) & (c < 0.2) & (s > MIN_STD)
            dn = cv2.resize(dnet, (d.shape[1], d.shape[0]), interpolation=cv2.INTER_LINEAR)
            ratio = float(np.median(d[m] / dn[m])) if m.sum() > 100 else 1.0
            tsdf.integrate(img, np.where(m, d, dn * ratio).astype(np.float32), K, T)
        show(f"stereo where cost < 0.2, learned depth x its median ratio elsewhere ({source} poses)",
             r.score(tsdf.extract_mesh().vertices))


if __name__ == "__main__":
    main()
