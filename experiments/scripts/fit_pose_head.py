"""Can PoseNet learn a teacher trajectory of the very frames it is to track? Encoder frozen.

Reads weights and a teacher trajectory of the same frames (KITTI pose file: e.g. the optimised
trajectory of a run, or an adaptation's ``adapt/teacher_poses.txt``), fits PoseNet's decoder to
the teacher's ``T_t+1_t`` with :func:`frontend.train.pose_fit.fit_pose_decoder` (what ``scslam
adapt`` does after its teacher pass), and prints the ATE (7-DoF) of the teacher and of PoseNet's
chain before and after, and the seconds it took. ``--out`` writes both networks (depth unchanged)
as a weights file ``scslam run`` reads, e.g. to run the tracker again from the fitted PoseNet.

    .venv/bin/python experiments/scripts/fit_pose_head.py --weights W.pth --teacher T.txt \
        --root ../shared/data/7scenes_redkitchen --frames 500 --size 160 128 --epochs 30 --out W2.pth
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--weights", required=True)
    p.add_argument("--teacher", required=True)
    p.add_argument("--kind", default="7scenes")
    p.add_argument("--root", required=True)
    p.add_argument("--sequence", default="")
    p.add_argument("--frames", type=int, default=500)
    p.add_argument("--size", type=int, nargs=2, default=[160, 128])
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--smooth", type=float, default=0.0, help="Gaussian smoothing of the teacher, frames")
    p.add_argument("--out", default="")
    p.add_argument("--held-out", type=int, nargs=2, metavar=("START", "FRAMES"),
                   help="also score PoseNet's chain on these frames, which the fit did not see")
    args = p.parse_args()

    from frontend.inference import PosePredictor
    from frontend.networks.checkpoints import (
        load_depth_net,
        load_pose_net,
        save_checkpoint,
    )
    from frontend.train.pose_fit import fit_pose_decoder
    from scslam.config import Config
    from scslam.datasets import open_from_config
    from scslam.evaluation.trajectory_metrics import absolute_trajectory_error
    from scslam.training import chain_relative as chain
    from scslam.training.motion import frame_motions, smooth_trajectory
    from scslam.training.sources import InMemory
    from scslam.trajectory import read_kitti_poses

    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.max_frames = args.kind, args.root, args.frames
    if args.sequence:
        cfg.data.sequence = args.sequence
    cfg.data.width, cfg.data.height = args.size
    size = tuple(args.size)
    seq = open_from_config(cfg.data)
    gt = np.asarray(seq.gt_poses)
    images = [f[0] for f in InMemory(seq).frames]
    pose_net, _ = load_pose_net(args.weights)
    pose_net.eval()
    pred = PosePredictor(pose_net, size=size, batch_size=8, bf16=False, engine="torch")

    def ate(T):
        return absolute_trajectory_error(gt, T).rmse

    teacher = read_kitti_poses(args.teacher)[: len(images)]
    held = None
    if args.held_out:
        hcfg = Config()
        hcfg.data.kind, hcfg.data.root = args.kind, args.root
        hcfg.data.start, hcfg.data.max_frames = args.held_out
        hcfg.data.width, hcfg.data.height = args.size
        hseq = open_from_config(hcfg.data)
        held = ([f[0] for f in InMemory(hseq).frames], np.asarray(hseq.gt_poses))

    def held_ate() -> str:
        if held is None:
            return ""
        return f"; on held-out frames {absolute_trajectory_error(held[1], chain(pred.predict_sequence(held[0]))).rmse:.4f} m"

    print(f"PoseNet chain ATE before {ate(chain(pred.predict_sequence(images))):.4f} m{held_ate()}; "
          f"teacher {ate(teacher):.4f} m", flush=True)
    x = torch.cat([pred.preprocess(images[s:s + 64]) for s in range(0, len(images), 64)])
    if args.smooth > 0:
        teacher = smooth_trajectory(teacher, args.smooth)
        print(f"teacher smoothed over {args.smooth:g} frames: {ate(teacher):.4f} m", flush=True)
    res = fit_pose_decoder(pose_net, x, torch.from_numpy(frame_motions(teacher)).float(), epochs=args.epochs,
                           lr=args.lr, batch_size=args.batch,
                           progress=lambda e, loss: print(f"  epoch {e}: {loss:.3f}", flush=True) if e % 5 == 0 else None)
    print(f"fit: {res.pairs} pairs, loss {res.loss_before:.3f} -> {res.loss_after:.3f}, {res.seconds:.1f} s; "
          f"PoseNet chain ATE after {ate(chain(pred.predict_sequence(images))):.4f} m{held_ate()}", flush=True)
    if args.out:
        depth_net, meta = load_depth_net(args.weights)
        save_checkpoint(args.out, {"depth": depth_net, "pose": pose_net},
                        {k: meta[k] for k in ("width", "height", "mean", "std") if meta.get(k) is not None})


if __name__ == "__main__":
    main()
