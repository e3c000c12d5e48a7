"""Where the training objective puts its pose minimum, given a depth: rendered, the network's, or
the network's in one band of distance only, against PoseNet's own per-frame error.

For pairs of neighbouring frames ``(t, t+1)`` of a synthetic sequence with rendered depth, the
training loss of the config (photometric with its masks, plus ``gamma`` times ``L_GC``, one
reference, both directions) is minimised over a 6-DoF correction ``D`` of the true pose,
``T_(t+1)_t <- D T_(t+1)_t``, by Adam from ``D = I``. The network's depth is median-scaled to the
rendered one, so only its shape differs. Printed per depth variant: the mean correction (rotation
vector in camera axes, x: pitch, y: yaw, z: roll, in degrees; translation in mm) with its
standard error; then PoseNet's own mean error on the same pairs in the same form. A bias of
PoseNet that matches the minimum on the network's depth, and vanishes on the rendered depth, is
the objective's doing, not the pose network's. A second table gives the network's depth error
(median log of predicted over true) by distance band in the left and right image halves. With
``--depth-steps N`` a third asks the converse at the true poses: the target's depth, free per
pixel from the rendered depth (the references keep theirs), is moved by N Adam steps on the whole
objective (photometric, ``beta`` smoothness, ``gamma`` L_GC, both neighbours), once with the
config's ``beta`` and once without smoothness; it prints how far it moved, in the same bands
and halves. A depth that stays put is a minimum of the objective, so an error the network makes
there is not what the loss asks for.

Sky (no rendered depth) counts as 1000 m and belongs to the last band.

    .venv/bin/python experiments/scripts/loss_minimum.py \\
        --config configs/train_synth.yaml --config configs/train_synth_stage4.yaml \\
        --weights weights/scslam-synth-r18-224x64.pth --sequence 05
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
ROOT = Path(__file__).resolve().parents[2]

import torch  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from frontend.augment import normalize  # noqa: E402
from frontend.geometry import pose_vec2mat  # noqa: E402
from frontend.inference import DepthPredictor, PosePredictor  # noqa: E402
from frontend.losses import photo_and_geometry_loss, smooth_loss  # noqa: E402
from scslam.config import load_config  # noqa: E402
from scslam.datasets import open_sequence  # noqa: E402
from scslam.training import DepthPngSource, train_options  # noqa: E402

SKY_DEPTH = 1000.0


def correction(P: np.ndarray, P_true: np.ndarray) -> np.ndarray:
    """``(6,)`` rotation vector (deg) and translation (mm) of ``P P_true^-1``."""
    D = P @ np.linalg.inv(P_true)
    return np.r_[np.degrees(Rotation.from_matrix(D[:3, :3]).as_rotvec()), 1000.0 * D[:3, 3]]


def minimise(tgt, ref, K, d_tgt, d_ref, T_true: np.ndarray, loss_cfg, gamma: float, steps: int, lr: float):
    """The correction (as :func:`correction`) at which Adam leaves the pair's loss; the correction
    is parametrised as a PoseNet vector (translation, Euler angles)."""
    T0 = torch.from_numpy(T_true).float()
    vec = torch.zeros(1, 6, requires_grad=True)
    opt = torch.optim.Adam([vec], lr=lr)
    for _ in range(steps):
        P = pose_vec2mat(vec) @ T0
        photo, geo = photo_and_geometry_loss(tgt, [ref], K, d_tgt, [d_ref], [P], [torch.linalg.inv(P)], loss_cfg)
        loss = photo + gamma * geo
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return correction((pose_vec2mat(vec)[0] @ T0).double().numpy(), T_true)


def summary(rows: np.ndarray) -> str:
    m, se = rows.mean(0), rows.std(0, ddof=1) / np.sqrt(len(rows))
    rot = ", ".join(f"{a:+.4f}±{b:.4f}" for a, b in zip(m[:3], se[:3]))
    tr = ", ".join(f"{a:+.2f}±{b:.2f}" for a, b in zip(m[3:], se[3:]))
    return f"{rot:44s} {tr}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", action="append", required=True,
                    help="training config file(s), applied in order: data root and loss switches")
    ap.add_argument("--weights", required=True)
    ap.add_argument("--sequence", default="05")
    ap.add_argument("--pairs", type=int, default=40, help="pairs spread evenly over the sequence")
    ap.add_argument("--bands", type=float, nargs="+", default=[0.0, 10.0, 30.0],
                    help="lower edges (m) of the distance bands; the last one is open")
    ap.add_argument("--steps", type=int, default=60, help="Adam steps per pair")
    ap.add_argument("--lr", type=float, default=2e-4)
    ap.add_argument("--depth-steps", type=int, default=0,
                    help="also move the rendered depth this many Adam steps at the true poses (0 = not)")
    ap.add_argument("--threads", type=int, default=0)
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = load_config(args.config)
    opts = train_options(cfg)
    root = Path(cfg.train.root)
    depth_dir = root / "sequences" / args.sequence / "depth_2"
    pose_net = PosePredictor.from_weights(args.weights)
    depth_net = DepthPredictor.from_weights(args.weights)
    seq = open_sequence("kitti_odometry", str(root), args.sequence, camera=2, size=pose_net.size)
    src = DepthPngSource(seq, depth_dir)
    gt = seq.gt_poses
    if gt is None:
        raise SystemExit(f"{root}/poses/{args.sequence}.txt: ground-truth poses needed")
    index = np.unique(np.linspace(0, len(seq) - 2, args.pairs).astype(int))
    edges = sorted(args.bands)
    frames: dict[int, tuple] = {}

    def frame(i: int):
        if i not in frames:
            f = src[i]
            true = f.depth.astype(np.float32).copy()
            sky = true <= 0
            true[sky] = SKY_DEPTH
            net = np.asarray(depth_net.predict([f.image])[0], np.float32).squeeze()
            ok = ~sky
            net *= float(np.median(true[ok]) / np.median(net[ok]))
            img = normalize(torch.from_numpy(f.image).permute(2, 0, 1).float())[None]
            frames[i] = (img, torch.from_numpy(f.K).float()[None], true, net, f.image)
        return frames[i]

    variants = {"rendered depth": lambda t, n: t, "network depth": lambda t, n: n}
    for k, lo in enumerate(edges):
        hi = edges[k + 1] if k + 1 < len(edges) else np.inf
        name = f"network depth at {lo:g}-{hi:g} m only" if np.isfinite(hi) else f"network depth beyond {lo:g} m only"
        variants[name] = lambda t, n, lo=lo, hi=hi: np.where((t >= lo) & (t < hi), n, t)

    gamma = opts.loss.geometry_weight
    trues = np.array([np.linalg.inv(gt[i + 1]) @ gt[i] for i in index])  # T_(t+1)_t per pair
    print(f"{args.sequence}: {len(index)} pairs, {args.steps} Adam steps each (lr {args.lr:g}), loss of {' + '.join(args.config)}")
    print(f"{'depth':36s} {'mean correction: rotation deg (x, y, z)':44s} translation mm (x, y, z)")
    for name, pick in variants.items():
        t0 = time.perf_counter()
        rows = []
        for i, T_true in zip(index, trues):
            ti, K, tt, tn, _ = frame(i)
            ri, _, rt, rn, _ = frame(i + 1)
            d_t = torch.from_numpy(pick(tt, tn))[None, None]
            d_r = torch.from_numpy(pick(rt, rn))[None, None]
            rows.append(minimise(ti, ri, K, d_t, d_r, T_true, opts.loss, gamma, args.steps, args.lr))
        print(f"{name:36s} {summary(np.array(rows))}   ({time.perf_counter() - t0:.0f} s)", flush=True)
    rels = np.array([pose_net.predict_sequence([frame(i)[4], frame(i + 1)[4]])[0] for i in index])
    rels[:, :3, 3] *= np.linalg.norm(trues[:, :3, 3], axis=1).sum() / np.linalg.norm(rels[:, :3, 3], axis=1).sum()
    rows = np.array([correction(r, t) for r, t in zip(rels, trues)])
    print(f"{'PoseNet (translation scaled to truth)':36s} {summary(rows)}")

    print("\nnetwork depth against the rendered depth: median log(predicted / true) after median scaling")
    print_bands(edges, [(frame(i)[2], frame(i)[3]) for i in index])

    if args.depth_steps > 0:
        inner = [i for i in index if 0 < i < len(seq) - 1]
        for beta in (opts.loss.smooth_weight, 0.0):
            t0 = time.perf_counter()
            moved = []
            for i in inner:
                ti, K, tt, _, _ = frame(i)
                refs = [frame(j) for j in (i - 1, i + 1)]
                P = [torch.from_numpy(np.linalg.inv(gt[j]) @ gt[i]).float()[None] for j in (i - 1, i + 1)]
                d = depth_minimum(ti, K, tt, refs, P, opts.loss, beta, gamma, args.depth_steps)
                moved.append((tt, d))
            print(f"\nrendered depth moved by {args.depth_steps} Adam steps at the true poses, beta {beta:g}: "
                  f"median log(moved / rendered) ({time.perf_counter() - t0:.0f} s)")
            print_bands(edges, moved)
    return 0


def depth_minimum(tgt, K, true: np.ndarray, refs, poses, loss_cfg, beta: float, gamma: float, steps: int) -> np.ndarray:
    """The target's depth after ``steps`` Adam steps (on log depth, from ``true``) on the objective."""
    log_d = torch.log(torch.from_numpy(true))[None, None].clone().requires_grad_(True)
    ref_imgs = [r[0] for r in refs]
    ref_depths = [torch.from_numpy(r[2])[None, None] for r in refs]
    poses_inv = [torch.linalg.inv(p) for p in poses]
    opt = torch.optim.Adam([log_d], lr=0.01)
    for _ in range(steps):
        d = log_d.exp()
        photo, geo = photo_and_geometry_loss(tgt, ref_imgs, K, d, ref_depths, poses, poses_inv, loss_cfg)
        loss = photo + gamma * geo + beta * smooth_loss(d, tgt, ref_depths, ref_imgs)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return log_d.detach().exp()[0, 0].numpy()


def print_bands(edges: list[float], pairs: list[tuple[np.ndarray, np.ndarray]]) -> None:
    """Mean over frames of the median of ``log(other / true)`` (after median scaling) per band
    of true depth and image half; ``pairs`` holds ``(true, other)`` depth maps."""
    print(f"{'band':14s} {'left half':>10s} {'right half':>11s}")
    W = pairs[0][0].shape[1]
    for k, lo in enumerate(edges):
        hi = edges[k + 1] if k + 1 < len(edges) else 80.0
        vals = {"l": [], "r": []}
        for true, other in pairs:
            ok = true < SKY_DEPTH
            r = np.log(other / true)
            r = r - np.median(r[ok])
            for side, sl in (("l", np.s_[:, : W // 2]), ("r", np.s_[:, W // 2 :])):
                b = (true[sl] >= lo) & (true[sl] < hi) & ok[sl]
                if b.sum() >= 20:
                    vals[side].append(np.median(r[sl][b]))
        cell = lambda v: f"{np.mean(v):+.4f}" if v else "-"
        print(f"{lo:>5g}-{hi:<5g} m   {cell(vals['l']):>10s} {cell(vals['r']):>11s}")


if __name__ == "__main__":
    sys.exit(main())
