"""Two more figures a loop's verification could use: do they tell a loop whose pose is wrong?
(experiments/README.md, "Two more figures for a loop's verification".)

    .venv/bin/python experiments/scripts/loop_figures.py --reuse DIR --out runs/loop_figures [--set K=V ...]

Runs ``benchmarks/bench_real_slam.py`` with those arguments, the loop verifier patched to record,
for every candidate whose epipolar pose has parallax enough to give a translation direction, the
angle between that direction and PnP's (the depth shapes PnP's translation, not the epipolar
one); and beside the depth consistency (the share of the candidate's depth grid that agrees with
the query's depth within ``depth_tolerance``) the share that contradicts it by free space: a grid
point in front of the query's surface by more than the tolerance, where the query should have seen
it (a point behind that surface may be hidden from the query, and says nothing). Then prints, per
run, every loop that passed the forward checks or failed only the depth
or the way back, against the ground truth: the frames' distance, the pose's rotation error, the
direction error of PnP's and of the essential matrix's translation, and the gap between the two.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(REPO), str(REPO / "benchmarks")]

import scslam.app.run as run_module  # noqa: E402
from backend import loop_verification  # noqa: E402
from backend.loop_epipolar import epipolar_pose  # noqa: E402

GAPS: dict[tuple[str, int, int], dict] = {}
CURRENT = {"out": ""}
SHOWN = ("accepted", "not verified back", "inconsistent depth", "inconsistent rotation")


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na == 0 or nb == 0:
        return math.nan
    return math.degrees(math.acos(float(np.clip(a @ b / (na * nb), -1.0, 1.0))))


def rot_deg(R: np.ndarray) -> float:
    return math.degrees(math.acos(min(1.0, max(-1.0, (float(np.trace(R)) - 1.0) / 2.0))))


def patch() -> None:
    run_slam = run_module.run_slam

    def tagged(cfg, out, *args, **kwargs):
        CURRENT["out"] = str(Path(out).resolve())
        return run_slam(cfg, out, *args, **kwargs)

    run_module.run_slam = tagged
    original = loop_verification.Verifier._epipolar_pose

    def _epipolar_pose(self, record, kp_i, img, K, obj, T_pnp, P, inl):
        c = self.config
        epi = epipolar_pose(kp_i, img, K, c.epipolar_threshold, c.ransac_confidence, c.min_parallax_deg,
                            min_inliers=max(int(c.min_inliers) // 2, 8))
        CURRENT["key"] = (CURRENT["out"], record.i, record.j)
        if epi is not None and epi.direction is not None:
            GAPS.setdefault(CURRENT["key"], {}).update({
                "gap": angle_deg(T_pnp[:3, 3], np.asarray(epi.direction, float)),
                "t_pnp_j_i": T_pnp[:3, 3].copy(), "t_epi_j_i": np.asarray(epi.direction, float).copy(),
            })
        return original(self, record, kp_i, img, K, obj, T_pnp, P, inl)

    loop_verification.Verifier._epipolar_pose = _epipolar_pose
    consistency = loop_verification.Verifier._consistency

    def _consistency(self, grid_i, T_j_i, scale, depth_j, image_shape, K):
        P = grid_i @ T_j_i[:3, :3].T + T_j_i[:3, 3]
        uv, ok = self._project(P, K)
        H, W = image_shape
        ok &= (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
        if ok.any():
            zj = self._sample(depth_j, uv[ok], image_shape) * scale
            zi = P[ok, 2]
            seen = np.isfinite(zj)
            if seen.any():
                tol = self.config.depth_tolerance
                front = zi[seen] < (1.0 - tol) * zj[seen]
                GAPS.setdefault(CURRENT["key"], {})["free_space"] = float(front.mean())
                GAPS[CURRENT["key"]]["overlap"] = float(seen.sum() / len(grid_i))
        return consistency(self, grid_i, T_j_i, scale, depth_j, image_shape, K)

    loop_verification.Verifier._consistency = _consistency


def analyse(out: Path) -> None:
    for run in sorted(p.parent for p in out.glob("*/*/loops.json")):
        gt = np.loadtxt(run / "ground_truth.txt").reshape(-1, 3, 4)
        G = np.tile(np.eye(4), (len(gt), 1, 1))
        G[:, :3, :] = gt
        radius = 3.0 if run.parent.name.startswith("kitti") else 0.3
        print(f"\n{run.parent.name}/{run.name}: loop  | gt m / deg | true | rot err | dir err PnP / epi | gap | agree | free-space "
              "violations | overlap | reason")
        for loop in json.loads((run / "loops.json").read_text())["loops"]:
            if loop["reason"] not in SHOWN:
                continue
            T_gt = np.linalg.inv(G[loop["frame_i"]]) @ G[loop["frame_j"]]  # T_i_j
            dist, ang = float(np.linalg.norm(T_gt[:3, 3])), rot_deg(T_gt[:3, :3])
            true = dist <= radius and ang <= 30
            T = np.asarray(loop["T_i_j"])
            rerr = rot_deg(T[:3, :3].T @ T_gt[:3, :3])
            g = GAPS.get((str(run.resolve()), loop["i"], loop["j"]))
            gap = "-"
            derr = "-"
            if g is not None and "gap" in g:
                t_gt_j_i = np.linalg.inv(T_gt)[:3, 3]
                derr = f"{angle_deg(g['t_pnp_j_i'], t_gt_j_i):5.1f} / {angle_deg(g['t_epi_j_i'], t_gt_j_i):5.1f}"
                gap = f"{g['gap']:5.1f}"
            g = g or {}
            agree = loop["depth_consistency"]
            print(f"  {loop['frame_i']:4d}-{loop['frame_j']:4d} | {dist:.2f} / {ang:4.1f} | {'T' if true else 'F'} | "
                  f"{rerr:4.1f} | {derr} | {gap} | {agree if agree is None else round(agree, 2)} | "
                  f"{g.get('free_space', math.nan):.2f} | {g.get('overlap', math.nan):.2f} | {loop['reason']}")


def main() -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from loops_both_ways import run_patched_bench

    run_patched_bench(sys.argv[1:], patch, analyse)


if __name__ == "__main__":
    main()
