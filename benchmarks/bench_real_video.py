"""Real footage, as a user runs it, with and without ``--adapt``, and which figures count.

For each shared real sequence (KITTI 06 frames 0-50, 7-Scenes redkitchen frames 0-499, the
HoloLens walk's 200 frames) it runs ``scslam run`` as a user would (input, intrinsics, nothing
else: the size comes from the input's aspect), once with the shipped weights and once with
``--adapt``, and prints

    | sequence | run | PoseNet f2f | optimised | adaptation | depth abs_rel (held-back frames) | time |

with the straight line at constant speed and the still camera of the same run (ATE after 7-DoF
alignment). Depth abs_rel is measured against the sensor depth (7-Scenes Kinect, HoloLens) on the
frames the adaptation held back and never trained on (median scaling, 0.1-10 m), of the network the
run tracks with and, where a refused adaptation's depth network makes the map
(:mod:`scslam.app.map_depth`), of that one too ("the map's").

Then the leave-one-out table: every setting or recipe that was tuned on real footage, with the
sequences it was tuned on (:data:`TUNED`). A figure counts only on a sequence that tuned none of
the settings it rests on; the others are training figures and are marked so.

    .venv/bin/python benchmarks/bench_real_video.py [--only 7scenes|kitti06|hololens] [--no-adapt] [--out DIR]
        [--reuse DIR]

Reads ``../shared/data`` (or ``$SCSLAM_SHARED_DATA``). The figures depend on the CPU only through
time; state the CPU model (printed) with them.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import yaml

from scslam.runtime import cpu_model

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"

#: Settings tuned on real footage -> the shared sequences they were chosen on (earlier rounds:
#: docs/results.md and experiments/README.md). A figure on one of these sequences is a training
#: figure for the settings listed.
TUNED = {
    "adaptation recipe (adapt.steps, skip, pose_fit_epochs, teacher, second_teacher, depth_steps, "
    "teacher_smoothing, optim.lr, optim.freeze_bn)": ("kitti06", "7scenes"),
    "tracker.direct.min_gain 0.2 (the gated direct refinement of the default run)": ("kitti06", "7scenes"),
    "network height 128 (data.height; 160x128 for 4:3)": ("7scenes",),
    "the judge (holdout, gaps, DIRECTION_WEIGHT, JUDGE_MARGIN)": ("7scenes",),
    "the judge's absolute test (MAX_DIRECTION_DEG 45, added after the HoloLens verdict)": ("hololens",),
    "pose_graph.posenet_sigma_factor 1.0 (PoseNet's motion beside the refined one in the graph)": ("7scenes",),
    "loops (exclude_recent 10, orb_features 3000, max_baseline 0.3, encoder descriptor, the epipolar loop pose)":
        ("7scenes",),
    "tracker.refine hybrid over direct and epipolar, tracker.epipolar.full_size and its pixel scaling "
    "(December 2026; the HoloLens walk held out)": ("kitti06", "7scenes"),
    "keyframes from the refined turn (tracker.keyframe_rotation_deg on the refined pose; diagnosed on the walk's "
    "failed refinements, the kitchen and KITTI 06 runs unchanged by it)": ("hololens",),
}


def sequences(shared: Path) -> dict:
    """name -> (config overrides of the user's command, None); the size is the input's own."""
    return {
        "kitti06": ({"data.kind": "kitti_odometry", "data.root": str(shared / "kitti_odometry"), "data.sequence": "06",
                     "data.camera": 0}, None),
        "7scenes": ({"data.kind": "7scenes", "data.root": str(shared / "7scenes_redkitchen"), "data.max_frames": 500},
                    None),
        "hololens": ({"data.kind": "folder", "data.root": str(shared / "hololens" / "images"),
                      "data.intrinsics": str(shared / "hololens" / "camera.yaml"),
                      "data.ground_truth": str(shared / "hololens" / "poses.txt"),
                      # the sensor depth of every 5th image: the run scores its mesh against it (metrics.json map)
                      "data.depth": str(shared / "hololens" / "depth")}, None),
    }


def setting_of(cfg, dotted: str) -> tuple[object, str]:
    """``(section, key)`` of the setting ``dotted`` (``"tracker.epipolar.lost_rotation_deg"``) in ``cfg``."""
    *path, key = dotted.split(".")
    node = cfg
    for part in path:
        node = getattr(node, part)
    return node, key


def config(overrides: dict, network_size=None, refine: str | None = None):
    from scslam.config import Config

    cfg = Config()
    for dotted, value in overrides.items():
        setattr(*setting_of(cfg, dotted), value)
    if network_size is not None:  # frames read at the size the networks run at
        cfg.run.network_size = list(network_size)
        cfg.data.width, cfg.data.height = network_size
    if refine is not None:
        cfg.tracker.refine = refine
    return cfg


def ate_of(metrics: dict, which: str) -> float:
    return float(metrics["trajectories"][which]["ate"]["rmse"])


def baselines(gt: np.ndarray) -> tuple[float, float]:
    """ATE of a straight line at constant speed (7-DoF aligned) and of the best still camera."""
    from scslam.evaluation import evaluate_odometry

    line = np.tile(np.eye(4), (len(gt), 1, 1))
    line[:, 2, 3] = np.arange(len(gt), dtype=np.float64)
    straight = evaluate_odometry(gt, line, align="7dof", lengths=(1e9,), step=len(gt)).ate.rmse
    p = gt[:, :3, 3]
    still = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1))))
    return float(straight), still


def sensor_depths(name: str, shared: Path, frames: list[int]) -> dict[int, np.ndarray]:
    """Position -> sensor depth in metres of those ``frames`` that have one (7-Scenes: every
    frame; HoloLens: every 5th image); {} for KITTI (no depth shared)."""
    import cv2

    out = {}
    if name == "7scenes":
        from scslam.datasets import SevenScenes

        seq = SevenScenes(shared / "7scenes_redkitchen")
        for i in frames:
            out[i] = seq[i].depth
    elif name == "hololens":
        images = sorted((shared / "hololens" / "images").glob("*.png"))
        for i in frames:
            path = shared / "hololens" / "depth" / images[i].name
            if path.is_file():
                out[i] = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
    return out


def depth_abs_rel(weights: Path, cfg, depths: dict[int, np.ndarray], size) -> float:
    """Mean abs_rel of the depth network of ``weights`` (at ``size``, the size the run ran it
    at; None: the size it was trained at) against ``depths`` (median scaling, 0.1-10 m)."""
    from frontend.inference import DepthPredictor
    from scslam.datasets import open_from_config
    from scslam.evaluation.depth import compute_depth_errors

    if not depths:
        return float("nan")
    seq = open_from_config(cfg.data)
    pred = DepthPredictor.from_weights(weights, size=None if size is None else tuple(size), bf16=False)
    errs = [compute_depth_errors(d, pred.predict([seq[i].image])[0], min_depth=0.1, max_depth=10.0).errors.abs_rel
            for i, d in sorted(depths.items())]
    return float(np.mean(errs))


def held_back(n: int) -> list[int]:
    """The frames ``--adapt`` holds back and never trains on (:func:`scslam.training.judge.holdout_blocks`)."""
    from scslam.training.judge import holdout_blocks

    return [i for b in holdout_blocks(n) for i in b]


def seed_adaptation(adapted: Path, out: Path) -> Path | None:
    """Copy an earlier run's adaptation (``adapted.pth``, its record and, after a refusal, the depth
    network the map may use) into the run folder ``out``, so that ``scslam run --adapt`` there
    reuses it as a user's rerun would; the source weights it was adapted from, or None where
    ``adapted`` has no record beside it (then it is run as plain weights)."""
    import shutil

    from scslam.training.adapt_record import ADAPT_RECORD_SUFFIX, map_depth_path

    record_file = adapted.with_suffix(ADAPT_RECORD_SUFFIX)
    if adapted.name != "adapted.pth" or not record_file.is_file():
        return None
    out.mkdir(parents=True, exist_ok=True)
    for f in (adapted, record_file, map_depth_path(adapted)):
        if f.is_file() and f.resolve() != (out / f.name).resolve():
            shutil.copyfile(f, out / f.name)
    return Path(json.loads(record_file.read_text())["source_weights"])


def rerun_adaptation(cfg, earlier: Path, out: Path):
    """``run_slam`` of ``cfg`` into ``out`` reusing the adaptation of the run folder ``earlier``
    (:func:`seed_adaptation`), as a user's rerun of ``scslam run --adapt`` reuses it; exits where
    ``earlier`` holds none or it is not reused (other input or ``adapt.*`` settings)."""
    from scslam.app.run import run_slam

    source = seed_adaptation(earlier / "adapted.pth", out) if (earlier / "adapted.pth").is_file() else None
    if source is None:
        raise SystemExit(f"{earlier}: expected adapted.pth and adapted.json there (--reuse)")
    res = run_slam(cfg, out, weights=source, overwrite=True, adapt={"reuse": True})
    if not res.adaptation or not res.adaptation.get("reused"):
        raise SystemExit(f"{earlier}: the adaptation was not reused (other input or adapt.* settings)")
    return res


def bench_one(name: str, overrides: dict, out: Path, adapt: bool, shared: Path, reuse: Path | None = None) -> dict:
    """One run; with ``adapt`` and ``reuse``, the adapted weights and record of an earlier run
    folder ``reuse/<name>/adapt`` (``adapted.pth``, ``adapted.json``: adaptation is deterministic)
    and the time it took then, instead of adapting again."""
    from scslam.app.run import run_slam
    from scslam.trajectory import read_kitti_poses

    cfg = config(overrides)
    t0 = time.perf_counter()
    if adapt and reuse is not None:  # as a user's rerun reuses it (and so the map's depth after a refusal)
        res = rerun_adaptation(cfg, reuse / name / "adapt", out / name / "adapt")
        t0 -= float(res.adaptation.get("seconds") or 0.0)
    else:
        res = run_slam(cfg, out / name / ("adapt" if adapt else "shipped"), weights=SHIPPED, overwrite=True,
                       adapt={"reuse": False, "stage": lambda line: print(f"  {name}: {line}", flush=True)} if adapt else False)
    row = {"sequence": name, "run": "--adapt" if adapt else "shipped weights", "seconds": time.perf_counter() - t0,
           "frames": res.frames, "posenet_f2f": ate_of(res.metrics, "frame_to_frame"),
           "optimised": ate_of(res.metrics, "optimised"), "network_size": res.metrics["run"]["network_size"],
           "image_size": res.metrics["run"]["image_size"]}
    gt = read_kitti_poses(res.out_dir / "ground_truth.txt")
    row["straight"], row["still"] = baselines(gt)
    row["path_m"] = float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)))
    weights = Path(res.metrics["run"]["weights"])
    sensor = sensor_depths(name, shared, held_back(res.frames))
    row["abs_rel_held_back"] = depth_abs_rel(weights, cfg, sensor, row["network_size"])
    # after a refused adaptation the map may fuse the adaptation's depth network (scslam.app.map_depth)
    adaptation = res.metrics["run"].get("adaptation") or {}
    chosen = (adaptation.get("map_depth_choice") or {}).get("source")
    map_net = adaptation.get("map_depth")
    row["map_depth"] = chosen or ""
    row["abs_rel_map_held_back"] = (depth_abs_rel(Path(map_net), cfg, sensor, None)
                                    if chosen == "adaptation" and map_net else row["abs_rel_held_back"])
    if res.adaptation:
        a = res.adaptation
        row["adaptation"] = {"source_kept": a.get("source_kept"), "steps": a.get("steps"), "seconds": a.get("seconds"),
                             "judge": a.get("judge"),
                             "phases": [(p["name"], p.get("teacher"), p["kept"]) for p in a.get("phases") or []]}
    return row


def table(rows: list[dict]) -> str:
    head = ["sequence", "run", "PoseNet f2f", "optimised", "straight line", "standing still", "adaptation",
            "depth abs_rel (held back)", "time (adapt + run)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        a = r.get("adaptation")
        if a is None:
            verdict = ""
        else:
            j = a.get("judge") or {}
            errs = (f" (judge {j['source']['error']:.3f} -> {j['adapted']['error']:.3f})"
                    if j.get("source") and j.get("adapted") else "")
            verdict = ("refused, source weights" if a["source_kept"] else "kept") + errs
        cells = [f"{r['sequence']} ({r['frames']} frames, {r['path_m']:.1f} m, {r['image_size'][0]}x{r['image_size'][1]})",
                 r["run"] + f" (networks {r['network_size'][0]}x{r['network_size'][1]})"]
        cells += [f"{r[k]:.3f} m" for k in ("posenet_f2f", "optimised", "straight", "still")]
        depth = "n/a" if np.isnan(r["abs_rel_held_back"]) else f"{r['abs_rel_held_back']:.3f}"
        if r.get("map_depth") == "adaptation":
            depth += f" (the map's: {r['abs_rel_map_held_back']:.3f})"
        cells += [verdict, depth, f"{r['seconds'] / 60:.1f} min"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def targets(rows: list[dict]) -> str:
    """The issue's targets per sequence, each marked as a held-out figure or a training one."""
    by = {(r["sequence"], r["run"]): r for r in rows}
    lines = ["| sequence | target | figure | met | counts? |", "|---|---|---|---|---|"]
    for name in sorted({r["sequence"] for r in rows}):
        plain, adapted = by.get((name, "shipped weights")), by.get((name, "--adapt"))
        if plain is None or adapted is None:
            continue
        tuned = [k for k, seqs in TUNED.items() if name in seqs]
        counts = "held out" if not tuned else "training figure (tuned here: " + "; ".join(k.split(" (")[0] for k in tuned) + ")"
        checks = [("optimised with --adapt <= without", f"{adapted['optimised']:.3f} vs {plain['optimised']:.3f} m",
                   adapted["optimised"] <= plain["optimised"] + 1e-9)]
        if name == "kitti06":
            checks.append(("optimised with --adapt <= 0.25 m", f"{adapted['optimised']:.3f} m", adapted["optimised"] <= 0.25))
        else:
            checks.append(("optimised with --adapt <= 0.25x straight line",
                           f"{adapted['optimised']:.3f} m vs {0.25 * adapted['straight']:.3f} m",
                           adapted["optimised"] <= 0.25 * adapted["straight"]))
            checks.append(("PoseNet f2f with --adapt <= 0.5x straight line",
                           f"{adapted['posenet_f2f']:.3f} m vs {0.5 * adapted['straight']:.3f} m",
                           adapted["posenet_f2f"] <= 0.5 * adapted["straight"]))
        if name == "7scenes":
            checks.append(("depth abs_rel on held-back frames <= 0.15 (the tracking network)",
                           f"{adapted['abs_rel_held_back']:.3f}", adapted["abs_rel_held_back"] <= 0.15))
            if adapted.get("map_depth") == "adaptation":  # the map fuses the refused adaptation's depth
                checks.append(("depth abs_rel on held-back frames <= 0.15 (the map's depth network)",
                               f"{adapted['abs_rel_map_held_back']:.3f}", adapted["abs_rel_map_held_back"] <= 0.15))
        checks.append((f"adaptation + run < 10 min ({adapted['frames']} frames; the target is for 500)",
                       f"{adapted['seconds'] / 60:.1f} min", adapted["seconds"] / 60 < 10))
        for what, fig, ok in checks:
            lines.append(f"| {name} | {what} | {fig} | {'yes' if ok else 'no'} | {counts} |")
    lines.append("\nTuned on real footage (a figure on these sequences is a training figure for that setting):")
    lines += [f"- {k}: {', '.join(v)}" for k, v in TUNED.items()]
    return "\n".join(lines)


def real_footage_args(doc: str, out: str, reuse_help: str) -> argparse.ArgumentParser:
    """The arguments both real-footage benchmarks take: ``--only``, ``--out``, ``--threads``, ``--reuse``."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--only", choices=["kitti06", "7scenes", "hololens"], action="append", help="these sequences")
    ap.add_argument("--out", type=Path, default=Path(out), help="run folders (default: %(default)s)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reuse", type=Path, help=reuse_help)
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a setting on top of each sequence's (a variant to compare; not a default)")
    return ap


def chosen_sequences(args: argparse.Namespace) -> dict:
    """Torch on ``args.threads`` threads; the shared sequences ``--only`` picks (name -> overrides)."""
    import torch

    torch.set_num_threads(args.threads)
    shared = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    extra = {}
    for item in args.overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set {item}: expected KEY=VALUE")
        extra[key] = yaml.safe_load(value)
    return {name: {**overrides, **extra} for name, (overrides, _) in sequences(shared).items()
            if not args.only or name in args.only}


def main() -> None:
    ap = real_footage_args(__doc__, "runs/bench_real_video", "the adapted weights and record of DIR/<sequence>/adapt "
                           "(an earlier --out) instead of adapting again; the time is that adaptation's plus this run's")
    ap.add_argument("--no-adapt", action="store_true", help="only the runs with the shipped weights")
    args = ap.parse_args()
    shared = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    rows = []
    for name, overrides in chosen_sequences(args).items():
        for adapt in (False,) if args.no_adapt else (False, True):
            rows.append(bench_one(name, overrides, args.out, adapt, shared, args.reuse))
            print(json.dumps(rows[-1]), flush=True)
    print(f"\n{cpu_model()}, {args.threads} threads, float32; ATE after 7-DoF alignment\n")
    print(table(rows))
    print()
    print(targets(rows))


if __name__ == "__main__":
    main()
