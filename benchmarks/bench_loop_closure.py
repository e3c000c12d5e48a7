"""Loop-closure precision and recall against ground truth, and its cost per keyframe.

(The whole pipeline on the shared real sequences, forwards and played back, with the networks:
``benchmarks/bench_loops_real.py``.)

    python benchmarks/bench_loop_closure.py                      # demo loop (seed 7) and 7-Scenes
    python benchmarks/bench_loop_closure.py --seeds 7 1 2 3      # four synthetic towns
    python benchmarks/bench_loop_closure.py --skip-7scenes --aliasing 45   # repeated 45 m blocks
    python benchmarks/bench_loop_closure.py --skip-synth --step 10 --exclude 10
    python benchmarks/bench_loop_closure.py --retrieval votes   # ORB feature votes (loops.descriptor: orb)

Synthetic loops: the sequence of ``scslam demo`` (a rendered loop driven 1.1 times, 560 frames at
416x128 with two moving cars; ``--seeds`` picks the towns, ``--aliasing`` builds them from
repeated identical blocks). Every ``--synth-step``-th frame is a keyframe (about the tracker's
density on it) with its ground-truth depth times the drift scale of the demo's ground-truth
front end, so that depth units wander as learned depth does, and with that front end's drifting
odometry pose (as ``scslam run`` hands them over; ``--no-odometry`` leaves them out). The
detector runs with the pipeline's loop settings (``configs/default.yaml``; ``--set KEY=VALUE``
overrides one, ``--cache DIR`` keeps the rendered keyframes for the next run). A loop is true,
and a keyframe has a revisit, as ``metrics.json`` of a run says (:func:`scslam.evaluation.loops.loop_truth`, ``eval.loop_truth_*`` and
``eval.revisit_distance``): its pose is within 5 degrees and 1 m of the truth; a revisit is an
older keyframe, outside the excluded window, within 10 m and 30 degrees.

7-Scenes redkitchen (real RGB-D): keyframes every ``--step``-th frame with the metric sensor
depth and the default ``LoopClosureConfig`` (``--exclude`` sets ``exclude_recent``).

- an accepted loop is true when its PnP pose is within ``--max-deg`` degrees and ``--max-m`` metres
  of the ground-truth relative pose (7-Scenes colour and depth are not registered, which biases
  colour-based PnP by a few degrees on wide baselines; false loops are off by 12-20 degrees);
- a query has a revisit when some keyframe outside the excluded window sees the same surfaces:
  at least ``--min-overlap`` of a grid of its depth lands in the query with a matching depth.

Printed: verified and accepted candidates, precision (true / accepted), recall (queries with a
true accepted loop / queries with a revisit), why candidates were rejected, and the median and
mean time of ``add_keyframe`` (ORB, retrieval, verification of up to ``num_candidates``
candidates), with the load average (other processes on the cores slow every figure).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]

from backend.loop_closure import LoopClosureConfig, LoopDetector  # noqa: E402

K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])


def load(folder: Path, i: int):
    bgr = cv2.imread(str(folder / f"frame-{i:06d}.color.jpg"), cv2.IMREAD_COLOR)
    raw = cv2.imread(str(folder / f"frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
    depth = raw.astype(np.float32) / 1000.0
    depth[(raw == 0) | (raw == 65535)] = 0.0
    return (
        cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
        depth,
        np.loadtxt(folder / f"frame-{i:06d}.pose.txt"),
    )


def overlap(di: np.ndarray, dj: np.ndarray, T_j_i: np.ndarray) -> float:
    v, u = np.mgrid[4:480:16, 4:640:16]
    z = di[v, u]
    keep = z > 0
    u, v, z = u[keep], v[keep], z[keep]
    P = np.stack([(u - 320) / 585 * z, (v - 240) / 585 * z, z])
    Q = T_j_i[:3, :3] @ P + T_j_i[:3, 3:4]
    front = Q[2] > 0.1
    uq = 585 * Q[0] / np.where(front, Q[2], 1) + 320
    vq = 585 * Q[1] / np.where(front, Q[2], 1) + 240
    ok = front & (uq >= 0) & (uq < 640) & (vq >= 0) & (vq < 480)
    dq = np.zeros_like(z)
    dq[ok] = dj[vq[ok].astype(int), uq[ok].astype(int)]
    ok &= (dq > 0) & (np.abs(dq - Q[2]) < 0.05 + 0.05 * Q[2])
    return float(ok.mean()) if ok.size else 0.0


def pose_error(T: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    E = np.linalg.inv(T_ref) @ T
    return float(np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))), float(
        np.linalg.norm(E[:3, 3])
    )


def timing_line(times: list[float], config: LoopClosureConfig, size: str) -> str:
    return (
        f"add_keyframe median {statistics.median(times) * 1e3:.1f} ms, mean "
        f"{statistics.mean(times) * 1e3:.1f} ms, max {max(times) * 1e3:.1f} ms ({size}, "
        f"{config.orb_features} ORB features, {config.num_candidates} candidates); load average "
        f"{os.getloadavg()[0]:.2f}"
    )


def reasons_line(reasons: collections.Counter) -> str:
    return "rejected: " + ", ".join(f"{n} {r}" for r, n in reasons.most_common() if r != "accepted")


def default_retrieval() -> str:
    """``votes`` where the pipeline's ``loops.descriptor`` is ``orb``; else the descriptor (the
    thumbnail here: this benchmark has no networks)."""
    from scslam.config import Config

    return "votes" if Config().loops.descriptor == "orb" else "descriptor"


# ------------------------------------------------------------------------------------ synthetic
def run_synth(seed: int, frames: int, step: int, aliasing: float, overrides: dict, with_odometry: bool = True,
              cache: Path | None = None, retrieval: str = "votes") -> dict:
    """Stream the keyframes of one synthetic town through the detector; return the tallies."""
    from scslam.config import Config
    from scslam.evaluation.loops import loop_truth, revisit_radius
    from scslam.slam.frontends import drifting_odometry
    from scslam.slam.settings import loop_closure_config
    from scslam.slam.system import LoopRecord
    from scslam.synth import SyntheticSequence

    cfg = Config()
    cfg.runtime.seed = seed
    config = dataclasses.replace(loop_closure_config(cfg), **overrides)
    t0 = time.perf_counter()
    cached = None if cache is None else cache / f"loop_s{seed}_f{frames}_k{step}_a{aliasing:g}.npz"
    if cached is not None and cached.is_file():
        with np.load(cached) as data:
            images, depths, poses, K_seq = data["images"], data["depths"], data["poses"], data["K"]
    else:
        seq = SyntheticSequence("loop", frames, (416, 128), moving_objects=2, seed=seed, aliasing=aliasing)
        rendered = [seq.render(f) for f in range(0, len(seq), step)]
        images = np.stack([r.image for r in rendered])
        depths = np.stack([r.depth for r in rendered])
        poses, K_seq = seq.poses, seq.K
        if cached is not None:
            cache.mkdir(parents=True, exist_ok=True)
            np.savez(cached, images=images, depths=depths, poses=poses, K=K_seq)
    odometry, scales = drifting_odometry(poses, seed)  # the ground-truth front end's defaults
    frame_ids = list(range(0, len(poses), step))
    views = [(images[k], depths[k] * np.float32(scales[f])) for k, f in enumerate(frame_ids)]
    render_s = time.perf_counter() - t0
    detector = LoopDetector(K_seq, config, retrieval=retrieval)
    times, records = [], []
    for k, (image, depth) in enumerate(views):
        t = time.perf_counter()
        extra = {"pose": odometry[frame_ids[k]]} if with_odometry else {}
        found = detector.add_keyframe(k, image, depth, **extra)
        times.append(time.perf_counter() - t)
        for c in found:
            metric = dataclasses.replace(c)  # the pose in metres, for the truth check
            if c.T_i_j is not None:
                metric.T_i_j = c.T_i_j.copy()
                metric.T_i_j[:3, 3] /= scales[frame_ids[c.i]]
            records.append(LoopRecord(metric, frame_ids[c.i], frame_ids[c.j]))
    r = cfg.eval
    # the synthetic town is a KITTI-layout sequence: eval.revisit_distance 0 means 10 m there, as in a run
    truth = loop_truth(records, frame_ids, poses, config.exclude_recent, 1.0, r.loop_truth_translation,
                       r.loop_truth_rotation_deg, r.revisit_distance or revisit_radius("kitti_odometry", poses))
    found = round((truth.recall or 0.0) * truth.revisit_queries)  # queries with a true accepted loop
    return {
        "seed": seed, "keyframes": len(views), "verified": len(records), "accepted": truth.accepted,
        "true": truth.true_accepted, "queries": truth.revisit_queries, "found": found, "times": times, "render_s": render_s, "config": config,
        "reasons": collections.Counter(rec.candidate.reason for rec in records),
        "false": [(rec.candidate.i, rec.candidate.j, rec.frame_i, rec.frame_j)
                  for rec, t in zip(records, truth.true) if rec.candidate.accepted and not t],
    }


def synth_main(args, overrides: dict) -> None:
    total = collections.Counter()
    times: list[float] = []
    reasons: collections.Counter = collections.Counter()
    config = None
    for seed in args.seeds:
        res = run_synth(seed, args.frames, args.synth_step, args.aliasing, overrides, not args.no_odometry, args.cache,
                        args.retrieval)
        config = res["config"]
        times += res["times"]
        reasons += res["reasons"]
        for key in ("keyframes", "verified", "accepted", "true", "queries", "found"):
            total[key] += res[key]
        p = res["true"] / res["accepted"] if res["accepted"] else float("nan")
        rc = res["found"] / res["queries"] if res["queries"] else float("nan")
        print(f"  seed {seed}: {res['keyframes']} keyframes (rendered or read in {res['render_s']:.0f} s), verified "
              f"{res['verified']}, accepted {res['accepted']}, true {res['true']}: precision {p:.3f}, recall "
              f"{rc:.3f} ({res['found']} of {res['queries']}); median {statistics.median(res['times']) * 1e3:.1f} ms")
        for i, j, fi, fj in res["false"]:
            print(f"    false loop: keyframes {i}-{j} (frames {fi}-{fj})")
    p = total["true"] / total["accepted"] if total["accepted"] else float("nan")
    rc = total["found"] / total["queries"] if total["queries"] else float("nan")
    kind = f"repeated {args.aliasing:g} m blocks" if args.aliasing else "demo towns"
    print(f"synthetic loops ({kind}, seeds {' '.join(map(str, args.seeds))}): {total['keyframes']} keyframes "
          f"(one every {args.synth_step} of {args.frames} frames), verified {total['verified']}, accepted "
          f"{total['accepted']}, true {total['true']}")
    print(f"precision {p:.3f}  recall {rc:.3f} ({total['found']} of {total['queries']} queries with a revisit)")
    print(reasons_line(reasons))
    print(timing_line(times, config, "416x128"))


# ------------------------------------------------------------------------------------- 7-Scenes
def sevenscenes_main(args, overrides: dict) -> None:
    if not args.data.is_dir():
        print(f"{args.data}: 7-Scenes folder not found (set --data or SCSLAM_SHARED_DATA); skipped")
        return
    ids = list(range(0, args.frames_7scenes, args.step))
    frames = {i: load(args.data, i) for i in ids}
    config = dataclasses.replace(
        LoopClosureConfig(exclude_recent=args.exclude, candidate_separation=args.separation), **overrides
    )
    detector = LoopDetector(K, config, retrieval=args.retrieval)
    times, verified, accepted, true_queries = [], 0, 0, set()
    true_loops = 0
    reasons: collections.Counter = collections.Counter()
    for j in ids:
        img, depth, _ = frames[j]
        t = time.perf_counter()
        records = detector.add_keyframe(j, img, depth)
        times.append(time.perf_counter() - t)
        verified += len(records)
        reasons.update(r.reason for r in records)
        for r in records:
            if not r.accepted:
                continue
            accepted += 1
            T_gt = np.linalg.inv(frames[r.i][2]) @ frames[j][2]
            rot, trans = pose_error(r.T_i_j, T_gt)
            if rot < args.max_deg and trans < args.max_m:
                true_loops += 1
                true_queries.add(j)
    with_revisit = 0
    for n, j in enumerate(ids):
        _, dj, Tj = frames[j]
        for i in ids[: max(0, n - args.exclude)]:
            _, di, Ti = frames[i]
            if overlap(di, dj, np.linalg.inv(Tj) @ Ti) >= args.min_overlap:
                with_revisit += 1
                break
    precision = true_loops / accepted if accepted else float("nan")
    recall = len(true_queries) / with_revisit if with_revisit else float("nan")
    print(f"7-Scenes redkitchen: {len(ids)} keyframes (every {args.step}th frame), exclude_recent {args.exclude}")
    print(f"verified {verified} candidates, accepted {accepted}, true {true_loops}")
    print(
        f"precision {precision:.3f}  recall {recall:.3f} ({len(true_queries)} of {with_revisit} "
        f"queries with a revisit)"
    )
    print(reasons_line(reasons))
    print(timing_line(times, config, "640x480"))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default_data = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[7], help="synthetic towns (demo: 7)")
    parser.add_argument("--frames", type=int, default=560, help="synthetic frames (demo: 560)")
    parser.add_argument("--synth-step", type=int, default=3, help="a synthetic keyframe every N frames")
    parser.add_argument("--aliasing", type=float, default=0.0,
                        help="build the towns from identical blocks of this length in metres (0: off)")
    parser.add_argument("--no-odometry", action="store_true",
                        help="synthetic: hand no odometry poses to the detector (no drift check)")
    parser.add_argument("--cache", type=Path, help="synthetic: keep the rendered keyframes in this folder and reuse them")
    parser.add_argument("--skip-synth", action="store_true")
    parser.add_argument("--skip-7scenes", action="store_true")
    parser.add_argument("--data", type=Path, default=default_data / "7scenes_redkitchen")
    parser.add_argument("--step", type=int, default=5)
    parser.add_argument("--exclude", type=int, default=20)
    parser.add_argument("--frames-7scenes", type=int, default=500)
    parser.add_argument("--max-deg", type=float, default=10.0)
    parser.add_argument("--max-m", type=float, default=0.3)
    parser.add_argument("--min-overlap", type=float, default=0.3)
    parser.add_argument("--separation", type=int, default=LoopClosureConfig().candidate_separation)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a LoopClosureConfig field, e.g. --set max_position_sigma=inf")
    parser.add_argument("--retrieval", choices=["votes", "descriptor"], default=default_retrieval(),
                        help="ORB feature votes, or the grey thumbnail descriptor (default: what loops.descriptor "
                             "of configs/default.yaml means here: %(default)s)")
    args = parser.parse_args()
    fields = {f.name: f.type for f in dataclasses.fields(LoopClosureConfig)}
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        if key not in fields:
            parser.error(f"--set {item}: LoopClosureConfig has no field {key!r}")
        kind = str(fields[key])
        if "bool" in kind:
            if value.lower() not in ("true", "false"):
                parser.error(f"--set {item}: expected true or false")
            overrides[key] = value.lower() == "true"
        else:
            overrides[key] = float(value) if "float" in kind else value if "str" in kind else int(value)
    if not args.skip_synth:
        synth_main(args, overrides)
    if not args.skip_7scenes:
        sevenscenes_main(args, overrides)


if __name__ == "__main__":
    main()
