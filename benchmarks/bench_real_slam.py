"""The SLAM half on real footage: loops, trajectories and the map of every shared real sequence.

For each shared real sequence (KITTI 06 frames 0-50, 7-Scenes redkitchen frames 0-499, the
HoloLens walk's 200 frames) it runs ``scslam run --adapt`` as a user would, then the same
networks on the sequence *played back*: its frames forwards, then backwards (a folder of links,
read by the ``folder`` reader with the sequence's own intrinsics and ground truth), which revisits
every place it saw. It prints, per run,

    | sequence | run | keyframes | loops verified / accepted / true | precision | recall |
    | PoseNet f2f | optimised | mesh F-score 5 cm / 10 cm |

- a loop is *true* when its two frames are a ground-truth revisit: within :data:`INDOOR_RADIUS_M`
  (:data:`OUTDOOR_RADIUS_M` on KITTI) and :data:`REVISIT_DEG` of each other; precision is the
  share of accepted loops that are true;
- recall is the share of keyframes with a ground-truth revisit among the keyframes older than the
  detector's ``loops.exclude_recent`` window that have an accepted true loop;
- ATE after 7-DoF alignment; the mesh F-score is the run's own (``metrics.json`` ``map``, scored
  against the sensor depth fused with the ground-truth poses) where the run has depth ground truth.

Then the targets of the SLAM half, each marked held out or a training figure with the settings
tuned on that sequence (:data:`TUNED`; the adaptation's own list is in ``bench_real_video.py``).

    .venv/bin/python benchmarks/bench_real_slam.py [--only 7scenes|kitti06|hololens]
        [--reuse DIR] [--out DIR] [--chance N]

``--chance N`` runs each row N more times with a change that should not matter: the largest
forward-backward tracking error kept (``tracker.epipolar.fb_threshold``) scaled by 1.002, 0.998,
1.004, ... (which marginal tracks survive). The spread it prints is how far a figure moves by
chance; a variant's figure inside it is not a measured difference (the SLAM half is chaotic: one
loop more or less, or a keyframe earlier, moves a real run's ATE by several per cent).

``--reuse DIR`` takes each sequence's adapted weights from an earlier run folder
``DIR/<sequence>/adapt/adapted.pth`` (``bench_real_video.py``'s layout, or this benchmark's own
``--out``) instead of adapting again. Reads ``../shared/data`` (or ``$SCSLAM_SHARED_DATA``); the
figures depend on the CPU only through time.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

# bench_real_video sits beside this script, whose folder Python puts first on sys.path
from bench_real_video import SHIPPED, ate_of, chosen_sequences, config, real_footage_args, seed_adaptation

from scslam.evaluation.loops import REVISIT_ANGLE_DEG, revisit_pairs
from scslam.runtime import cpu_model

#: A loop between two frames closer than this (metres) with orientations within
#: :data:`REVISIT_DEG` is a true revisit indoors (7-Scenes, HoloLens) ...
INDOOR_RADIUS_M = 0.3
#: ... and on KITTI (a car moves about 1 m a frame; a lane is 3.5 m wide).
OUTDOOR_RADIUS_M = 3.0
REVISIT_DEG = REVISIT_ANGLE_DEG

#: SLAM-half settings tuned on real footage -> the sequences they were chosen on. A figure on one
#: of these sequences is a training figure for the settings listed.
TUNED: dict[str, tuple[str, ...]] = {
    "loops.exclude_recent 10 (the kitchen's revisit is 16 keyframes back)": ("7scenes",),
    "loops.orb_features 3000 (at the input's size)": ("7scenes",),
    "loops.max_baseline 0.3": ("7scenes",),
    "loops.descriptor encoder (kept over orb's feature votes)": ("7scenes", "hololens"),
    "the loop pose's check (loops.max_rotation_gap_deg 6, min_parallax_deg 3, epipolar_threshold 1)":
        ("7scenes",),
    "pose_graph.posenet_sigma_factor 1.0 (PoseNet's motion beside the refined one)": ("7scenes",),
    "the adaptation (its recipe, the judge)": ("kitti06", "7scenes", "hololens"),
    "tracker.refine hybrid, tracker.epipolar.full_size, lost_rotation_deg 1.5": ("kitti06", "7scenes"),
    "keyframes from the refined turn (diagnosed on the walk's failed refinements)": ("hololens",),
    "the map's depth after a refused adaptation (scslam.app.map_depth; built on the kitchen's refusal)": ("7scenes",),
    "loops.mutual (every loop verified both ways; designed on the false loops, its checks chosen on the kitchen)":
        ("7scenes", "hololens"),
    "loops.best_only (one loop a visit, the most inliers; designed on the walk's false loops played back)":
        ("hololens",),
}


def radius(name: str) -> float:
    return OUTDOOR_RADIUS_M if name.startswith("kitti") else INDOOR_RADIUS_M


def loop_figures(run_dir: Path, gt: np.ndarray, max_distance: float, exclude_recent: int) -> dict:
    """Loops of a run folder (``loops.json``, ``keyframes.json``) against the ground-truth revisits."""
    loops = json.loads((run_dir / "loops.json").read_text())["loops"]
    kf = np.array([k["frame"] for k in json.loads((run_dir / "keyframes.json").read_text())["keyframes"]], np.int64)
    accepted = [(int(r["frame_i"]), int(r["frame_j"])) for r in loops if r["accepted"]]
    true = [p for p in accepted if revisit_pairs(gt, [p[0]], [p[1]], max_distance, REVISIT_DEG)[0]]
    false = [p for p in accepted if p not in true]
    worst = max((float(np.linalg.norm(gt[i, :3, 3] - gt[j, :3, 3])) for i, j in false), default=0.0)
    hit = {j for _, j in true}
    queries = found = 0
    for q in range(len(kf)):
        older = kf[: max(0, q - exclude_recent)]
        if len(older) and revisit_pairs(gt, older, np.full(len(older), kf[q]), max_distance, REVISIT_DEG).any():
            queries += 1
            found += int(kf[q]) in hit
    return {"keyframes": int(len(kf)), "verified": len(loops), "accepted": len(accepted), "true": len(true),
            "false_pairs": false, "worst_false_m": worst,
            "precision": len(true) / len(accepted) if accepted else None,
            "revisit_queries": queries, "recall": found / queries if queries else None,
            "accepted_pairs": accepted}


def played_back(name: str, overrides: dict, folder: Path) -> dict:
    """A folder of links to the sequence's frames forwards then backwards (the last frame once),
    with its native intrinsics and ground truth, and the config overrides that read it."""
    from scslam.datasets import open_from_config

    cfg = config(overrides)
    cfg.data.width = cfg.data.height = 0  # native: the links' own size
    seq = open_from_config(cfg.data)
    base = getattr(seq, "parent", seq)
    index = list(getattr(seq, "indices", range(len(seq))))
    paths = getattr(base, "files", None) or base._files  # 7-Scenes keeps its colour files only privately
    files = [paths[i] for i in index]
    gt = seq.gt_poses
    order = list(range(len(files))) + list(range(len(files) - 2, -1, -1))
    images = folder / "images"
    images.mkdir(parents=True, exist_ok=True)
    for f in images.iterdir():
        f.unlink()
    for k, i in enumerate(order):
        (images / f"{k:06d}{files[i].suffix}").symlink_to(files[i].resolve())
    K = seq.K
    W, H = seq.image_size
    (folder / "camera.yaml").write_text(f"fx: {float(K[0, 0])!r}\nfy: {float(K[1, 1])!r}\ncx: {float(K[0, 2])!r}\ncy: {float(K[1, 2])!r}\n"
                                        f"width: {W}\nheight: {H}\n")
    np.savetxt(folder / "poses.txt", gt[order].reshape(len(order), 16))
    return {"data.kind": "folder", "data.root": str(images), "data.intrinsics": str(folder / "camera.yaml"),
            "data.ground_truth": str(folder / "poses.txt")}


def run_one(name: str, label: str, overrides: dict, out: Path, weights: Path, adapt: bool,
            reuse_adaptation: bool = True) -> dict:
    """One run. With ``adapt`` the networks are adapted first; given an earlier run's
    ``adapted.pth`` (with its record) and ``reuse_adaptation``, the run reuses that adaptation
    instead (and so the map's depth after a refusal, :mod:`scslam.app.map_depth`); without it
    (another input, such as the played-back frames) the file is run as plain weights."""
    from scslam.app.run import run_slam
    from scslam.trajectory import read_kitti_poses

    cfg = config(overrides)
    t0 = time.perf_counter()
    source = None if adapt or not reuse_adaptation else seed_adaptation(Path(weights), out)
    say = {"stage": lambda line: print(f"  {name}: {line}", flush=True)}
    if source is not None:
        res = run_slam(cfg, out, weights=source, overwrite=True, adapt={"reuse": True, **say})
        if not res.adaptation or not res.adaptation.get("reused"):
            raise SystemExit(f"{weights}: the adaptation was not reused (other input or adapt.* settings)")
    else:
        res = run_slam(cfg, out, weights=weights, overwrite=True, adapt={"reuse": False, **say} if adapt else False)
    gt = read_kitti_poses(res.out_dir / "ground_truth.txt")
    row = {"sequence": name, "run": label, "seconds": time.perf_counter() - t0, "frames": res.frames,
           "posenet_f2f": ate_of(res.metrics, "frame_to_frame"), "optimised": ate_of(res.metrics, "optimised"),
           "weights": res.metrics["run"]["weights"], "map": res.metrics.get("map")}
    row.update(loop_figures(res.out_dir, gt, radius(name), int(cfg.loops.exclude_recent)))
    return row


def fscores(m: dict | None) -> tuple[float | None, float | None]:
    """(F-score at 5 cm, at 10 cm) of a ``metrics.json`` ``map`` entry scored against depth."""
    if not m or m.get("error"):
        return None, None
    at = {round(float(a["threshold"]), 3): a.get("fscore") for a in m.get("at") or []}
    return at.get(0.05), at.get(0.1)


def num(v, fmt="{:.3f}") -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v)


def table(rows: list[dict]) -> str:
    head = ["sequence", "run", "keyframes", "loops verified / accepted / true", "precision", "recall",
            "PoseNet f2f", "optimised", "mesh F-score 5 / 10 cm"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        f5, f10 = fscores(r["map"])
        lines.append("| " + " | ".join([
            f"{r['sequence']} ({r['frames']} frames)", r["run"], str(r["keyframes"]),
            f"{r['verified']} / {r['accepted']} / {r['true']}", num(r["precision"], "{:.2f}"),
            num(r["recall"], "{:.2f}") + f" of {r['revisit_queries']}",
            f"{r['posenet_f2f']:.3f} m", f"{r['optimised']:.3f} m",
            f"{num(f5, '{:.2f}')} / {num(f10, '{:.2f}')}"]) + " |")
    return "\n".join(lines)


def targets(rows: list[dict]) -> str:
    lines = ["| sequence | run | target | figure | met | counts? |", "|---|---|---|---|---|---|"]
    for r in rows:
        name = r["sequence"]
        tuned = [k for k, seqs in TUNED.items() if name in seqs]
        counts = "held out" if not tuned else "training figure (tuned here: " + "; ".join(k.split(" (")[0] for k in tuned) + ")"
        checks = [(f"no accepted loop farther than {radius(name):g} m / {REVISIT_DEG:g} deg from a revisit",
                   f"{r['accepted'] - r['true']} false (worst {r['worst_false_m']:.2f} m)", r["accepted"] == r["true"]),
                  ("optimised <= PoseNet f2f", f"{r['optimised']:.3f} vs {r['posenet_f2f']:.3f} m",
                   r["optimised"] <= r["posenet_f2f"] + 1e-9)]
        if r["run"] == "played back":
            checks.append(("loop recall >= 0.5", num(r["recall"], "{:.2f}"), (r["recall"] or 0.0) >= 0.5))
        elif name == "7scenes":
            found = [p for p in r["accepted_pairs"] if 320 <= p[0] <= 345 and 480 <= p[1] <= 499]
            checks.append(("a loop between frames 480-499 and 320-345", f"{len(found)} accepted", bool(found)))
        if r["run"] != "played back" and name in ("7scenes", "hololens"):
            f5, f10 = fscores(r["map"])
            checks.append(("mesh F-score >= 0.35 at 5 cm, >= 0.6 at 10 cm", f"{num(f5, '{:.2f}')} / {num(f10, '{:.2f}')}",
                           f5 is not None and f10 is not None and f5 >= 0.35 and f10 >= 0.6))
        for what, fig, ok in checks:
            lines.append(f"| {name} | {r['run']} | {what} | {fig} | {'yes' if ok else 'no'} | {counts} |")
    if TUNED:
        lines.append("\nTuned on real footage (a figure on these sequences is a training figure for that setting):")
        lines += [f"- {k}: {', '.join(v)}" for k, v in TUNED.items()]
    return "\n".join(lines)


def chance_factor(k: int) -> float:
    """The ``k``-th rerun's scale of ``tracker.epipolar.fb_threshold``: 1.002, 0.998, 1.004, 0.996, ..."""
    step = 0.002 * ((k + 1) // 2)
    return round(1.0 + step if k % 2 else 1.0 - step, 6)


def reruns(name: str, label: str, overrides: dict, out: Path, weights: Path, n: int,
           reuse_adaptation: bool = True) -> list[dict]:
    """``n`` reruns of a row with the weights it ran with (an adaptation is reused, not repeated;
    with ``reuse_adaptation`` off, as for the played-back input, the file is plain weights) and
    ``tracker.epipolar.fb_threshold`` scaled by :func:`chance_factor`, each in ``out``'s sibling
    ``<out>_chance<k>``."""
    from scslam.config import Config

    base = float(overrides.get("tracker.epipolar.fb_threshold", Config().tracker.epipolar.fb_threshold))
    rows = []
    for k in range(1, n + 1):
        varied = {**overrides, "tracker.epipolar.fb_threshold": base * chance_factor(k)}
        rows.append(run_one(name, label, varied, out.with_name(f"{out.name}_chance{k}"), weights, adapt=False,
                            reuse_adaptation=reuse_adaptation))
        print(json.dumps({"chance": k, **{key: v for key, v in rows[-1].items() if key != "accepted_pairs"}}),
              flush=True)
    return rows


def _span(values: list, fmt: str) -> str:
    known = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
    if not known:
        return "n/a"
    lo, hi = min(known), max(known)
    return fmt.format(lo) if lo == hi else f"{fmt.format(lo)}-{fmt.format(hi)}"


def chance_table(rows: list[dict], spreads: list[list[dict]]) -> str:
    """Per row: the figure of the run itself, then the range over it and its reruns."""
    head = ["sequence", "run", "optimised (range)", "loops accepted / true (range)", "recall (range)",
            "mesh F-score 5 cm (range)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r, extra in zip(rows, spreads):
        every = [r] + extra
        lines.append("| " + " | ".join([
            r["sequence"], r["run"],
            f"{r['optimised']:.3f} m ({_span([x['optimised'] for x in every], '{:.3f}')})",
            f"{r['accepted']} / {r['true']} ({_span([x['accepted'] for x in every], '{}')} / "
            f"{_span([x['true'] for x in every], '{}')})",
            f"{num(r['recall'], '{:.2f}')} ({_span([x['recall'] for x in every], '{:.2f}')})",
            f"{num(fscores(r['map'])[0], '{:.2f}')} ({_span([fscores(x['map'])[0] for x in every], '{:.2f}')})",
        ]) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = real_footage_args(__doc__, "runs/bench_real_slam", "take DIR/<sequence>/adapt/adapted.pth instead of adapting")
    parser.add_argument("--chance", type=int, default=0, metavar="N",
                        help="rerun each row N times with a change that should not matter, and print the spread")
    args = parser.parse_args()
    if args.chance < 0:
        raise SystemExit(f"--chance {args.chance}: expected 0 or more reruns")
    rows: list[dict] = []
    spreads: list[list[dict]] = []  # per row: its reruns under --chance
    for name, overrides in chosen_sequences(args).items():
        adapted = None if args.reuse is None else args.reuse / name / "adapt" / "adapted.pth"
        if adapted is not None and not adapted.is_file():
            raise SystemExit(f"{adapted}: not found (--reuse expects DIR/<sequence>/adapt/adapted.pth)")
        rows.append(run_one(name, "--adapt" if adapted is None else "adapted (reused)", overrides,
                            args.out / name / "adapt", adapted or SHIPPED, adapt=adapted is None))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "accepted_pairs"}), flush=True)
        weights = Path(rows[-1]["weights"])
        spreads.append(reruns(name, rows[-1]["run"], overrides, args.out / name / "adapt", weights, args.chance))
        # the played-back folder replaces the input; every other setting (--set) stays
        back = {**{k: v for k, v in overrides.items() if not k.startswith("data.")},
                **played_back(name, overrides, args.out / name / "played_back_input")}
        rows.append(run_one(name, "played back", back, args.out / name / "played_back", weights, adapt=False,
                            reuse_adaptation=False))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "accepted_pairs"}), flush=True)
        spreads.append(reruns(name, "played back", back, args.out / name / "played_back", weights, args.chance,
                              reuse_adaptation=False))
    print(f"\n{cpu_model()}, {args.threads} threads, float32; ATE after 7-DoF alignment; "
          f"a true loop joins frames within {INDOOR_RADIUS_M:g} m indoors ({OUTDOOR_RADIUS_M:g} m on KITTI) "
          f"and {REVISIT_DEG:g} deg\n")
    print(table(rows))
    print()
    print(targets(rows))
    if args.chance:
        print(f"\nChance: each row and {args.chance} reruns with tracker.epipolar.fb_threshold scaled by "
              f"{', '.join(f'{chance_factor(k):g}' for k in range(1, args.chance + 1))}\n")
        print(chance_table(rows, spreads))


if __name__ == "__main__":
    main()
