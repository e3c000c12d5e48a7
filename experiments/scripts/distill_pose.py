"""How far can PoseNet learn the teacher's poses? Pose-only distillation on one real sequence.

Loads weights (e.g. the first, photometric phase of an adaptation), tracks the sequence with the
teacher refinement (``scslam.training.motion.teacher_trajectory``), then trains PoseNet alone on the
teacher's relative poses of frame pairs (both directions, frame steps ``--steps``), and prints the
ATE (7-DoF) of PoseNet's chain before and after each epoch, and the teacher's.

    .venv/bin/python experiments/scripts/distill_pose.py --weights W.pth --kind 7scenes \
        --root ../shared/data/7scenes_redkitchen --frames 500 --size 160 128 --epochs 4
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def chain_ate(pose_net, images, gt, size):
    from frontend.inference import PosePredictor
    from scslam.evaluation.trajectory_metrics import absolute_trajectory_error

    pose_net.eval()
    rel = PosePredictor(pose_net, size=size, batch_size=8, bf16=False).predict_sequence(images)
    T = [np.eye(4)]
    for M in rel:
        T.append(T[-1] @ np.linalg.inv(M))
    return absolute_trajectory_error(gt, np.stack(T)).rmse


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--weights", required=True)
    p.add_argument("--kind", default="7scenes")
    p.add_argument("--root", required=True)
    p.add_argument("--sequence", default="")
    p.add_argument("--frames", type=int, default=500)
    p.add_argument("--size", type=int, nargs=2, default=[160, 128])
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--steps", type=int, nargs="+", default=[1])
    p.add_argument("--bn", choices=["frozen", "train"], default="frozen")
    p.add_argument("--teacher", default="direct")
    p.add_argument("--save", default="")
    args = p.parse_args()
    torch.manual_seed(0)

    from frontend.geometry.poses import pose_vec2mat
    from frontend.inference import DepthPredictor
    from frontend.networks.checkpoints import load_depth_net, load_pose_net
    from scslam.config import Config
    from scslam.datasets import open_from_config
    from scslam.evaluation.trajectory_metrics import absolute_trajectory_error
    from scslam.training.motion import teacher_trajectory
    from scslam.training.sources import InMemory

    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.max_frames = args.kind, args.root, args.frames
    if args.sequence:
        cfg.data.sequence = args.sequence
    cfg.data.width, cfg.data.height = args.size
    cfg.adapt.teacher = args.teacher
    size = tuple(args.size)
    seq = open_from_config(cfg.data)
    gt = np.asarray(seq.gt_poses)
    source = InMemory(seq)
    images = [f[0] for f in source.frames]
    depth_net, _ = load_depth_net(args.weights)
    pose_net, _ = load_pose_net(args.weights)
    t0 = time.perf_counter()
    print(f"PoseNet chain ATE before: {chain_ate(pose_net, images, gt, size):.4f} m", flush=True)
    teacher = teacher_trajectory(cfg, seq, source, depth_net, pose_net, size)
    print(f"teacher ({args.teacher}) ATE: {absolute_trajectory_error(gt, teacher).rmse:.4f} m "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)

    pre = DepthPredictor(depth_net, size=size, batch_size=8, bf16=False)
    x = torch.cat([pre.preprocess(images[s:s + 64]) for s in range(0, len(images), 64)])
    pairs = []  # (tgt, ref, T_ref_tgt)
    for k in args.steps:
        for i in range(len(images) - k):
            j = i + k
            T_j_i = np.linalg.inv(teacher[j]) @ teacher[i]
            pairs.append((i, j, T_j_i))
            pairs.append((j, i, np.linalg.inv(T_j_i)))
    Ts = torch.tensor(np.stack([q[2] for q in pairs]), dtype=torch.float32)
    t_scale = float(np.median(np.linalg.norm(Ts[:, :3, 3].numpy(), axis=1)))
    ang = np.arccos(np.clip((np.trace(Ts[:, :3, :3].numpy(), axis1=1, axis2=2) - 1) / 2, -1, 1))
    r_scale = max(float(np.median(ang)), np.radians(0.05))
    print(f"{len(pairs)} pairs; median teacher motion {t_scale:.4f} (depth units), {np.degrees(r_scale):.3f} deg")
    opt = torch.optim.Adam(pose_net.parameters(), lr=args.lr)
    for epoch in range(args.epochs):
        pose_net.train()
        if args.bn == "frozen":
            for m in pose_net.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.eval()
        order = torch.randperm(len(pairs))
        losses, tparts, rparts = [], [], []
        te = time.perf_counter()
        for s in range(0, len(order), args.batch):
            idx = order[s:s + args.batch]
            tgt = x[[pairs[q][0] for q in idx]]
            ref = x[[pairs[q][1] for q in idx]]
            T = pose_vec2mat(pose_net(tgt, ref))
            P = Ts[idx]
            M = P[:, :3, :3].transpose(-1, -2) @ T[:, :3, :3]
            A = 0.5 * (M - M.transpose(-1, -2))
            rot = A[:, 2, 1].abs() + A[:, 0, 2].abs() + A[:, 1, 0].abs()
            trans = (T[:, :3, 3] - P[:, :3, 3]).abs().sum(-1)
            loss = (trans / t_scale + rot / r_scale).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
            tparts.append(float((trans / t_scale).mean().detach()))
            rparts.append(float((rot / r_scale).mean().detach()))
        ate = chain_ate(pose_net, images, gt, size)
        print(f"epoch {epoch + 1}: loss {np.mean(losses):.3f} (translation {np.mean(tparts):.3f}, "
              f"rotation {np.mean(rparts):.3f})  PoseNet chain ATE {ate:.4f} m  "
              f"({time.perf_counter() - te:.0f} s)", flush=True)
    if args.save:
        torch.save(pose_net.state_dict(), args.save)


if __name__ == "__main__":
    main()
