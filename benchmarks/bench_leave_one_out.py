"""Leave-one-out figures for the run-time settings that were tuned on the shared real sequences.

Each setting of :data:`CANDIDATES` was chosen on some of the shared real sequences (KITTI 06
0-50, 7-Scenes redkitchen 0-499, the HoloLens walk), so its default's figure there is a training
figure. Here each setting is chosen again, for each sequence in turn, on the *other two* only,
among the candidate values listed (the default first), and the figure on the held-out sequence
is that choice's:

    | setting | held out | chosen on the others | optimised ATE held out: chosen / default |

The choice is the candidate with the smallest geometric mean, over the other sequences, of its
optimised ATE over the default's, where that mean is below ``1 - MARGIN`` (else the default):
:data:`MARGIN` is what chance moves a run by (a perturbation that should change nothing moved
these runs by 0-4 %, experiments/README.md "Cheaper tracks for the hybrid refinement"). One
setting changes at a time, the others stay at their defaults.

The runs are the README's ``--adapt`` runs, reusing the adaptations of an earlier
``benchmarks/bench_real_video.py --out DIR`` (``--reuse DIR``; adaptation is deterministic and
does not depend on these settings). The judge's verdict is the one reached with the default
settings: a setting that would change the verdict (it tracks the held-back frames with the run's
tracker) is not followed into it. ``--shipped`` runs the shipped weights instead, no adaptation.
The adaptation recipe itself is not covered: one adaptation takes 5-10 minutes per sequence and
candidate.

    .venv/bin/python benchmarks/bench_leave_one_out.py --reuse DIR [--out DIR] [--shipped]
        [--only SETTING]

Runs are cached in ``--out``/results.json (results_shipped.json with ``--shipped``): a rerun
goes on where it stopped and prints the tables again; remove the file after changing the code or
the adaptations. The figures depend
on the CPU only through time; the CPU model is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path

from bench_real_video import REPO, SHIPPED, ate_of, config, rerun_adaptation, sequences, setting_of

from scslam.runtime import cpu_model

#: Setting -> (the candidate values, the default first; the sequences it was tuned on, as
#: bench_real_video.TUNED and experiments/README.md have them).
CANDIDATES: dict[str, tuple[list, tuple[str, ...]]] = {
    "tracker.refine": (["hybrid", "direct", "epipolar", "none"], ("kitti06", "7scenes")),
    "tracker.direct.min_gain": ([0.2, 0.0, 0.1, 0.4], ("kitti06", "7scenes")),
    "tracker.epipolar.lost_rotation_deg": ([1.5, 1.0, 3.0], ("7scenes",)),  # the walk held out (experiments/README)
    "pose_graph.posenet_sigma_factor": ([1.0, 0.0, 0.5, 2.0], ("7scenes",)),
}


#: A candidate must beat the default by this fraction on the other sequences to be chosen.
MARGIN = 0.04


def choose(ates: dict[str, dict], candidates: list, held_out: str) -> tuple[object, float]:
    """The candidate chosen without ``held_out`` (``ates[sequence][repr(value)]``: optimised ATEs)
    and its score: the smallest geometric mean over the other sequences of ATE / the default's ATE,
    where it is below ``1 - MARGIN``; else the default, ``candidates[0]``, and the best score."""
    others = [s for s in ates if s != held_out]
    best, best_score = candidates[0], math.inf
    for value in candidates[1:]:
        logs = [math.log(ates[s][repr(value)] / ates[s][repr(candidates[0])]) for s in others]
        score = math.exp(sum(logs) / len(logs)) if logs else 1.0
        if score < best_score:
            best, best_score = value, score
    return (best, best_score) if best_score < 1.0 - MARGIN else (candidates[0], best_score)


def run_one(name: str, overrides: dict, out: Path, reuse: Path | None) -> dict:
    """One run of sequence ``name`` with ``overrides`` on top of its own: the ``--adapt`` run
    reusing ``reuse/<name>/adapt``, or (``reuse`` None) the shipped weights."""
    from scslam.app.run import run_slam

    cfg = config(overrides)
    t0 = time.perf_counter()
    res = (run_slam(cfg, out, weights=SHIPPED, overwrite=True) if reuse is None
           else rerun_adaptation(cfg, reuse / name / "adapt", out))
    return {"optimised": ate_of(res.metrics, "optimised"), "posenet_f2f": ate_of(res.metrics, "frame_to_frame"),
            "seconds": round(time.perf_counter() - t0, 1)}


def tables(results: dict, names: list[str], settings: dict) -> str:
    lines = ["| setting (tuned on) | value | " + " | ".join(names) + " |",
             "|---|---|" + "---|" * len(names)]
    for setting, (values, tuned) in settings.items():
        for k, value in enumerate(values):
            cells = [f"{results[n][setting][repr(value)]['optimised']:.3f} m" for n in names]
            label = f"{setting} ({', '.join(tuned)})" if k == 0 else ""
            lines.append(f"| {label} | {value}{' (default)' if k == 0 else ''} | " + " | ".join(cells) + " |")
    lines += ["", "| setting | held out | chosen on the others | optimised ATE held out: chosen / default |",
              "|---|---|---|---|"]
    for setting, (values, _tuned) in settings.items():
        ates = {n: {v: r["optimised"] for v, r in results[n][setting].items()} for n in names}
        for held in names:
            value, score = choose(ates, values, held)
            chosen, default = ates[held][repr(value)], ates[held][repr(values[0])]
            others = [n for n in names if n != held]
            best = "" if value != values[0] else f"; the best other {score:.2f}x"
            lines.append(f"| {setting} | {held} | {value} (on {', '.join(others)}"
                         f"{f': {score:.2f}x the default' if value != values[0] else best}) | "
                         f"{chosen:.3f} / {default:.3f} m ({chosen / default:.2f}x) |")
    lines += ["", f"A candidate is chosen where it beats the default by {MARGIN:.0%} on the others "
              "(what chance moves a run by). A held-out figure is one for its setting alone: the other settings stay at their defaults, "
              "some of them tuned on that sequence (bench_real_video.TUNED)."]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reuse", type=Path, help="the run folders of an earlier bench_real_video.py --out (DIR/<sequence>/adapt)")
    ap.add_argument("--shipped", action="store_true", help="the shipped weights' runs, no adaptation (no --reuse needed)")
    ap.add_argument("--out", type=Path, default=Path("runs/bench_leave_one_out"))
    ap.add_argument("--only", action="append", choices=sorted(CANDIDATES), help="these settings")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    if not args.shipped and args.reuse is None:
        raise SystemExit("--reuse DIR (an earlier bench_real_video.py --out) or --shipped")
    import torch

    from scslam.config import Config

    torch.set_num_threads(args.threads)
    shared = Path(os.environ.get("SCSLAM_SHARED_DATA", REPO.parent / "shared" / "data"))
    settings = {k: v for k, v in CANDIDATES.items() if not args.only or k in args.only}
    defaults = Config()
    for setting, (values, _) in settings.items():
        default = getattr(*setting_of(defaults, setting))
        if default != values[0]:
            raise SystemExit(f"{setting}: the default is {default!r}, CANDIDATES says {values[0]!r}")
    cache_file = args.out / ("results_shipped.json" if args.shipped else "results.json")
    results = json.loads(cache_file.read_text()) if cache_file.is_file() else {}
    chosen = sequences(shared)
    names = list(chosen)
    for name, (overrides, _) in chosen.items():
        for setting, (values, _) in settings.items():
            for value in values:
                key = repr(value)
                if key in results.get(name, {}).get(setting, {}):
                    continue
                if value == values[0] and results.get(name, {}).get("default"):  # one run of the defaults
                    row = results[name]["default"]
                else:
                    row = run_one(name, {**overrides, setting: value}, args.out / name,
                                  None if args.shipped else args.reuse)
                    if value == values[0]:
                        results.setdefault(name, {})["default"] = row
                results.setdefault(name, {}).setdefault(setting, {})[key] = row
                print(json.dumps({"sequence": name, "setting": setting, "value": value, **row}), flush=True)
                args.out.mkdir(parents=True, exist_ok=True)
                tmp = cache_file.with_suffix(".tmp")
                tmp.write_text(json.dumps(results, indent=1))
                tmp.replace(cache_file)
    print(f"\n{cpu_model()}, {args.threads} threads, float32; optimised ATE after 7-DoF alignment; "
          f"{'shipped weights' if args.shipped else '--adapt (the adaptations reused, the default settings verdict)'}\n")
    print(tables(results, names, settings))


if __name__ == "__main__":
    main()
