"""The map's levers measured on a kept run: its keyframes refused with other settings and masks,
each mesh scored against the run's measured-depth reference (as ``metrics.json``'s ``map``, on a
seeded 50 000 of the mesh's vertices and of the reference's surface), with two oracle rows that
say what limits the figure (the sensor depth with the run's poses; the learned depth with the
ground-truth poses).

    scslam run ... --set run.keep_keyframes=true --out RUN      (7-Scenes, or folder input with data.depth)
    PYTHONPATH=. .venv/bin/python experiments/scripts/map_levers.py RUN

The reference (fused once, with the depth maps at half size for the seen test) is cached in
RUN/ref_cache.pkl. Oracle rows read 7-Scenes' sensor depth of the keyframes' own frames.
"""

from __future__ import annotations

import json
import pickle
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from backend.config import TSDFConfig
from backend.mapping import TSDFMap
from frontend.geometry import scale_intrinsics
from scslam.config import load_config
from scslam.datasets import open_from_config
from scslam.evaluation.map_reference import fuse_reference, run_depth_views, seen_mask
from scslam.evaluation.map_score import fit_map_alignment
from scslam.evaluation.mesh import fscore_from_distances, point_to_surface_distance, sample_surface

SAMPLES = 50_000


def read_poses(path: Path) -> np.ndarray:
    rows = np.loadtxt(path).reshape(-1, 3, 4)
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    T[:, :3] = rows
    return T


class KeptRun:
    """A run folder with its keyframes kept, its alignment and its cached reference."""

    def __init__(self, run: Path):
        self.run = run
        self.gt, self.opt = read_poses(run / "ground_truth.txt"), read_poses(run / "trajectory_opt.txt")
        self.kf = json.loads((run / "keyframes.json").read_text())["keyframes"]
        arm = float(np.median([k["median_depth"] for k in self.kf if k["median_depth"]]))
        self.al = fit_map_alignment(self.gt, self.opt, "7dof", arm)
        self.cfg = load_config([run / "config.yaml"], [])
        seq = open_from_config(self.cfg.data)
        self.K, self.size = seq.K, seq.image_size
        cache = run / "ref_cache.pkl"
        if cache.exists():
            self.ref_v, self.ref_f, self.views = pickle.loads(cache.read_bytes())
        else:
            views = run_depth_views(self.cfg.data.kind, seq, range(len(self.gt)), self.cfg.data.depth).spread()
            got = []

            def keep(T, d):
                got.append((T.copy(), cv2.resize(d, (d.shape[1] // 2, d.shape[0] // 2), interpolation=cv2.INTER_NEAREST)))

            ref = fuse_reference(views, self.gt, each=keep)
            self.ref_v, self.ref_f = ref.vertices, ref.faces.astype(np.int64)
            self.views = (got, scale_intrinsics(views.K, 0.5, 0.5))
            cache.write_bytes(pickle.dumps((self.ref_v, self.ref_f, self.views)))
        self.ref_points = sample_surface(self.ref_v, self.ref_f, SAMPLES, 0)
        data = [np.load(run / "keyframes" / f"kf_{k['id']:06d}.npz") for k in self.kf]
        self.images = [d["image"] for d in data]
        self.depths = [d["depth"].astype(np.float32) for d in data]
        self.poses = [np.array(k["T_world_cam_opt"]) for k in self.kf]
        h, w = self.depths[0].shape
        self.K_depth = scale_intrinsics(self.K, w / self.size[0], h / self.size[1])

    def fuse(self, depths, config: TSDFConfig | None = None, poses=None) -> np.ndarray:
        tsdf = TSDFMap(config or TSDFConfig())
        for image, depth, T in zip(self.images, depths, poses or self.poses):
            tsdf.integrate(image, depth, self.K_depth, T)
        return tsdf.extract_mesh().vertices

    def score(self, vertices: np.ndarray) -> list:
        moved = vertices @ (self.al.scale * self.al.rotation).T + self.al.translation
        rng = np.random.default_rng(0)
        drawn = moved if len(moved) <= SAMPLES else moved[rng.choice(len(moved), SAMPLES, replace=False)]
        views, K = self.views
        seen = np.zeros(len(drawn), bool)
        for T, d in views:
            todo = np.flatnonzero(~seen)
            seen[todo[seen_mask(drawn[todo], T, d, K)]] = True
        acc = point_to_surface_distance(drawn[seen], self.ref_v, self.ref_f)
        comp = cKDTree(moved).query(self.ref_points)[0]
        return [fscore_from_distances(acc, comp, t) for t in (0.05, 0.10)]

    def gt_poses_in_run_frame(self) -> list[np.ndarray]:
        inv = np.linalg.inv(self.al.matrix)
        out = []
        for k in self.kf:
            P = inv @ self.gt[k["frame"]]
            Q = np.eye(4)
            Q[:3, :3], Q[:3, 3] = P[:3, :3] * self.al.scale, P[:3, 3]
            out.append(Q)
        return out


def show(name: str, s: list) -> None:
    a, b = s
    print(f"| {name} | {a.fscore:.3f} ({a.precision:.3f} / {a.recall:.3f}) | {b.fscore:.3f} ({b.precision:.3f} / "
          f"{b.recall:.3f}) | {a.accuracy_median:.3f} | {a.completeness_median:.3f} |", flush=True)


def agreeing(r: KeptRun, depths, tol: float, reach: int) -> list[np.ndarray]:
    """Each keyframe's depth kept where that of a keyframe within ``reach``, warped by the relative
    pose, agrees within ``tol`` (relative)."""
    K = r.K_depth
    h, w = depths[0].shape
    v, u = np.mgrid[0:h, 0:w]
    out = []
    for i, d in enumerate(depths):
        P = np.stack([(u - K[0, 2]) / K[0, 0] * d, (v - K[1, 2]) / K[1, 1] * d, d], -1).reshape(-1, 3)
        ok_any = np.zeros(h * w, bool)
        for j in range(max(0, i - reach), min(len(depths), i + reach + 1)):
            if j == i:
                continue
            T = np.linalg.inv(r.poses[j]) @ r.poses[i]
            Q = P @ T[:3, :3].T + T[:3, 3]
            z = Q[:, 2]
            ok = z > 1e-6
            zs = np.where(ok, z, 1.0)
            uq = np.round(K[0, 0] * Q[:, 0] / zs + K[0, 2]).astype(int)
            vq = np.round(K[1, 1] * Q[:, 1] / zs + K[1, 2]).astype(int)
            ok &= (uq >= 0) & (uq < w) & (vq >= 0) & (vq < h)
            idx = np.flatnonzero(ok)
            dq = depths[j][vq[idx], uq[idx]]
            ok_any[idx[np.abs(z[idx] - dq) <= tol * dq]] = True
        out.append(np.where(ok_any.reshape(h, w), d, 0.0).astype(np.float32))
    return out


def main() -> None:
    r = KeptRun(Path(sys.argv[1]))
    print("| map | F 5 cm (P / R) | F 10 cm (P / R) | accuracy median | completeness median |")
    print("|---|---|---|---|---|")
    show("the run's map (defaults)", r.score(r.fuse(r.depths)))
    if r.cfg.data.kind == "7scenes":
        from scslam.datasets.sevenscenes import read_depth_png

        h, w = r.depths[0].shape
        sensor = [cv2.resize(read_depth_png(Path(r.cfg.data.root) / f"frame-{k['frame']:06d}.depth.png"), (w, h),
                             interpolation=cv2.INTER_NEAREST) / r.al.scale for k in r.kf]
        gtp = r.gt_poses_in_run_frame()
        show("oracle: sensor depth, ground-truth poses", r.score(r.fuse(sensor, poses=gtp)))
        show("oracle: sensor depth, the run's poses", r.score(r.fuse(sensor)))
        show("oracle: learned depth, ground-truth poses", r.score(r.fuse(r.depths, poses=gtp)))
    for name, c in [("max_depth_factor 1.5", TSDFConfig(max_depth_factor=1.5)),
                    ("min_observations 2", TSDFConfig(min_observations=2)),
                    ("min_observations 3", TSDFConfig(min_observations=3)),
                    ("voxels_per_depth 32", TSDFConfig(voxels_per_depth=32)),
                    ("truncation_voxels 2", TSDFConfig(truncation_voxels=2)),
                    ("truncation_voxels 8", TSDFConfig(truncation_voxels=8))]:
        show(name, r.score(r.fuse(r.depths, c)))
    for tol, reach in ((0.02, 1), (0.05, 1), (0.05, 2)):
        show(f"neighbours agree within {tol:.0%} (reach {reach})", r.score(r.fuse(agreeing(r, r.depths, tol, reach))))
    for q in (0.7, 0.85):
        show(f"nearest {q:.0%} of each keyframe's pixels",
             r.score(r.fuse([np.where(d <= np.quantile(d, q), d, 0).astype(np.float32) for d in r.depths])))
    for f in (1.2, 1.4, 1.55):
        show(f"depth x {f} (a scale only the labels give)", r.score(r.fuse([d * f for d in r.depths])))


if __name__ == "__main__":
    main()
