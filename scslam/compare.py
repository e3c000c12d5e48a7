"""Comparing finished run folders: against a ground truth when there is one, else with each other.

:func:`compare_runs` reads ``trajectory_f2f.txt`` and ``trajectory_opt.txt`` of each run folder
(and ``metrics.json``, else ``keyframes.json`` and ``loops.json``, for keyframes and loops). With a ground truth for every run (each run's
``ground_truth.txt``, or one KITTI / TUM file given for all) both trajectories are scored against
it (KITTI t_err / r_err, ATE, RPE). Without one the runs are compared with each other: every
trajectory against the first run's optimised one, after the same alignment, in that trajectory's
units. :func:`write_comparison` writes the table (markdown and JSON) and an overlaid top view.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scslam.errors import EvaluationError
from scslam.evaluation import (
    OdometryReport,
    evaluate_odometry,
    path_length,
    read_trajectory_pair,
    trajectory_format_of,
)
from scslam.evaluation.odometry import MIN_ASSOCIATED_FRACTION
from scslam.io import write_json, write_text, write_with
from scslam.trajectory import read_kitti_poses

#: Column names of the two trajectories of a run.
F2F, OPT = "frame_to_frame", "optimised"
#: Files :func:`write_comparison` writes.
COMPARE_FILES = ("comparison.md", "comparison.json", "comparison_top_view.png")
#: Run names longer than this are shortened in the printed table.
MAX_NAME = 12
_TRAJ = {"f2f": "trajectory_f2f", "opt": "trajectory_opt"}


@dataclass
class RunSummary:
    """What a run folder holds besides its trajectories (None: not recorded)."""

    name: str
    folder: Path
    frames: int
    keyframes: int | None
    loops_accepted: int | None
    loops_used: int | None
    path_length: dict[str, float]  #: own path length of each trajectory, in its units

    def to_dict(self) -> dict:
        return {"name": self.name, "folder": str(self.folder), "frames": self.frames, "keyframes": self.keyframes,
                "loops_accepted": self.loops_accepted, "loops_used": self.loops_used,
                "path_length": dict(self.path_length)}


@dataclass
class Comparison:
    """Trajectories of one or more run folders side by side.

    Attributes:
        table: printable table.
        reports: column name -> :class:`OdometryReport` (``frame_to_frame`` / ``optimised`` for
            one run, ``<run>/f2f`` / ``<run>/opt`` for several); against the ground truth, or
            against the reference trajectory when there is none.
        mode: ``ground_truth`` or ``relative``.
        reference: what the figures are measured against (the ground-truth source, or the
            reference column).
        runs: one :class:`RunSummary` per run folder.
        warnings: what the user should know (runs without ground truth, ...).
    """

    table: str
    reports: dict[str, OdometryReport] = field(default_factory=dict)
    mode: str = "ground_truth"
    reference: str = ""
    runs: list[RunSummary] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    align: str = ""

    def __str__(self) -> str:
        return self.table

    def to_dict(self) -> dict:
        return {"mode": self.mode, "reference": self.reference, "align": self.align,
                "runs": [r.to_dict() for r in self.runs],
                "trajectories": {k: r.to_dict() for k, r in self.reports.items()}, "warnings": list(self.warnings)}


def _run_eval_config(run_dir: Path):
    """The ``eval`` section the run was scored with (defaults when its config is missing)."""
    from scslam.config import Config, load_config

    cfg_path = run_dir / "config.yaml"
    return (load_config([cfg_path]) if cfg_path.is_file() else Config()).eval


def _count(value: Any) -> int | None:
    return int(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else None


def _read_json(path: Path) -> dict:
    """A run's JSON file as a dict (empty when the file is missing)."""
    if not path.is_file():
        return {}
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise EvaluationError(f"{path}: cannot be read as JSON ({exc})") from None
    return info if isinstance(info, dict) else {}


def _summary(d: Path, name: str, f2f: np.ndarray, opt: np.ndarray) -> RunSummary:
    """Keyframes and loops from ``metrics.json`` (``scslam run``), else from ``keyframes.json``
    and ``loops.json`` (which ``SlamResult.save`` writes too)."""
    info = _read_json(d / "metrics.json")
    run, loops = info.get("run") or {}, info.get("loops") or {}
    keyframes = _count(run.get("keyframes")) if isinstance(run, dict) else None
    accepted = _count(loops.get("accepted")) if isinstance(loops, dict) else None
    used = _count(loops.get("used")) if isinstance(loops, dict) else None
    if keyframes is None:
        keyframes = _count(_read_json(d / "keyframes.json").get("count"))
    if accepted is None or used is None:
        saved = _read_json(d / "loops.json")
        accepted = _count(saved.get("accepted")) if accepted is None else accepted
        used = _count(saved.get("used")) if used is None else used
    return RunSummary(name, d, len(opt), keyframes, accepted, used,
                      {"f2f": path_length(f2f), "opt": path_length(opt)})


def short_names(names: Sequence[str], width: int = MAX_NAME) -> list[str]:
    """Names of at most ``width`` characters, kept apart: what several long names share at the
    start and at the end goes first, then the middle of a name still too long becomes ``~``
    (``run1``, ``run2``... when the shortened names would clash)."""
    out = list(names)
    if len(out) > 1 and any(len(n) > width for n in out):
        prefix = len(os.path.commonprefix(out))
        suffix = len(os.path.commonprefix([n[prefix:][::-1] for n in out]))
        if all(len(n) > prefix + suffix for n in out):
            out = [n[prefix: len(n) - suffix] for n in out]
    cut = [n if len(n) <= width else n[: width // 2 - 1] + "~" + n[-(width - width // 2):] for n in out]
    return cut if len(set(cut)) == len(cut) else [f"run{i + 1}" for i in range(len(cut))]


def _fmt(x: float | None, spec: str = ".4g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    if spec == ".4g" and abs(x) < 1e-6:
        return "0"  # round-off of a trajectory against itself
    return format(x, spec)


def _rows(cmp: Comparison, columns: list[tuple[RunSummary, str]]) -> list[tuple[str, list[str]]]:
    reps = list(cmp.reports.values())
    unit = "m" if cmp.mode == "ground_truth" else "ref"  # relative: in the reference's units
    rows = [("alignment", [r.alignment.mode for r in reps]), ("scale", [_fmt(r.alignment.scale) for r in reps]),
            ("poses", [str(r.num_poses) for r in reps])]
    if cmp.mode == "ground_truth":
        rows += [("gt path length [m]", [_fmt(r.path_length, ".1f") for r in reps]),
                 ("path length [m]", [_fmt(path_length(r.est_poses), ".1f") for r in reps]),
                 ("KITTI t_err [%]", [_fmt(r.kitti.t_err) for r in reps]),
                 ("KITTI r_err [deg/100m]", [_fmt(r.kitti.r_err) for r in reps])]
    else:
        rows += [("path length [own]", [_fmt(run.path_length[k]) for run, k in columns]),
                 ("path length [ref]", [_fmt(path_length(r.est_poses)) for r in reps])]
    rows += [(f"ATE rmse [{unit}]", [_fmt(r.ate.rmse) for r in reps]),
             (f"ATE max [{unit}]", [_fmt(r.ate.max) for r in reps]),
             (f"RPE trans rmse [{unit}]", [_fmt(r.rpe.translation.rmse) if r.rpe else "n/a" for r in reps]),
             ("RPE rot rmse [deg]", [_fmt(r.rpe.rotation.rmse) if r.rpe else "n/a" for r in reps]),
             ("frames", [str(run.frames) for run, _ in columns]),
             ("keyframes", [_fmt(run.keyframes, "d") for run, _ in columns]),
             ("loops accepted", [_fmt(run.loops_accepted, "d") for run, _ in columns]),
             ("loops used", [_fmt(run.loops_used, "d") for run, _ in columns])]
    return rows


def _columns(cmp: Comparison) -> list[tuple[RunSummary, str]]:
    if len(cmp.runs) == 1:
        return [(cmp.runs[0], "f2f"), (cmp.runs[0], "opt")]
    return [(run, k) for run in cmp.runs for k in ("f2f", "opt")]


def _intro(cmp: Comparison) -> str:
    if cmp.mode == "ground_truth":
        return f"against the ground truth ({cmp.reference}), {cmp.align} alignment"
    return (f"no ground truth: each trajectory against {cmp.reference}, {cmp.align} alignment; [own]: in the run's "
            "units, [ref]: in the reference's")


def format_comparison(cmp: Comparison) -> str:
    """The printed table: one column per trajectory, short run names (legend below when shortened)."""
    columns = _columns(cmp)
    rows = _rows(cmp, columns)
    several = len(cmp.runs) > 1
    heads = [k for _, k in columns] if several else [F2F, OPT]  # several: run names on a line above
    w0 = max(len(label) for label, _ in rows)
    widths = [max(len(h), *(len(cells[i]) for _, cells in rows)) for i, h in enumerate(heads)]
    lines = [_intro(cmp)]
    if several:
        short = short_names([r.name for r in cmp.runs])
        for i, name in enumerate(short):  # a run's two columns together are as wide as its name
            widths[2 * i + 1] += max(0, len(name) - (widths[2 * i] + 2 + widths[2 * i + 1]))
        lines.append(" " * w0 + "  " + "  ".join(n.center(widths[2 * i] + 2 + widths[2 * i + 1])
                                                 for i, n in enumerate(short)))
    lines.append(" " * w0 + "  " + "  ".join(h.rjust(w) for h, w in zip(heads, widths)))
    lines += [label.ljust(w0) + "  " + "  ".join(c.rjust(w) for c, w in zip(cells, widths)) for label, cells in rows]
    if len(cmp.runs) > 1:
        short = short_names([r.name for r in cmp.runs])
        if short != [r.name for r in cmp.runs]:
            lines += [f"  {s}: {r.name}" for s, r in zip(short, cmp.runs)]
    return "\n".join(lines)


def format_comparison_markdown(cmp: Comparison, plot: str | None = None) -> str:
    """``comparison.md``: the same figures as a markdown table, full run names."""
    columns = _columns(cmp)
    heads = [F2F, OPT] if len(cmp.runs) == 1 else [f"{run.name} {k}" for run, k in columns]
    lines = ["# Run comparison", "", _intro(cmp).capitalize() + ".", "",
             "| | " + " | ".join(heads) + " |", "|---|" + "---:|" * len(heads)]
    lines += [f"| {label} | " + " | ".join(cells) + " |" for label, cells in _rows(cmp, columns)]
    lines += ["", "Runs:", ""] + [f"- {r.name}: `{r.folder}`" for r in cmp.runs]
    if cmp.warnings:
        lines += ["", "Warnings:", ""] + [f"- {w}" for w in cmp.warnings]
    if plot:
        lines += ["", f"![top view]({plot})"]
    return "\n".join(lines) + "\n"


def _read_run(d: Path) -> tuple[np.ndarray, np.ndarray]:
    if not d.is_dir():
        raise EvaluationError(f"{d}: run folder not found")
    for f in ("trajectory_f2f.txt", "trajectory_opt.txt"):
        if not (d / f).is_file():
            raise EvaluationError(f"{d / f}: not found (is {d} a folder written by scslam run?)")
    f2f, opt = read_kitti_poses(d / "trajectory_f2f.txt"), read_kitti_poses(d / "trajectory_opt.txt")
    if len(f2f) != len(opt):
        raise EvaluationError(f"{d / 'trajectory_opt.txt'}: holds {len(opt)} poses but trajectory_f2f.txt {len(f2f)}")
    return f2f, opt


def _against_gt(d: Path, label: str, gt_file: Path | None, est: np.ndarray):
    """``(gt, est, timestamps)`` of one trajectory of run ``d``: its ground_truth.txt, or ``gt_file``."""
    if gt_file is None:
        gt = read_kitti_poses(d / "ground_truth.txt")
        if len(gt) != len(est):
            raise EvaluationError(f"{d / (_TRAJ[label] + '.txt')}: holds {len(est)} poses but ground_truth.txt "
                                  f"holds {len(gt)}")
        return gt, est, None
    if trajectory_format_of(gt_file) == "tum":
        tum = d / f"{_TRAJ[label]}.tum"
        if not tum.is_file():
            raise EvaluationError(f"{tum}: not found (a TUM ground truth --gt is matched to the runs' .tum files)")
        return read_trajectory_pair(gt_file, tum, "tum")
    gt = read_kitti_poses(gt_file)
    if len(gt) != len(est):
        raise EvaluationError(f"{gt_file}: holds {len(gt)} poses but {d / (_TRAJ[label] + '.txt')} holds {len(est)} "
                              "(a KITTI ground truth must have one pose per frame of the run)")
    return gt, est, None


def compare_runs(run_dirs: Sequence[str | os.PathLike], align: str | None = None,
                 gt: str | os.PathLike | None = None) -> Comparison:
    """Compare the trajectories of finished run folders.

    With a ground truth for every run (``gt``: one KITTI or TUM file for all runs; else each
    run's ``ground_truth.txt``) both trajectories of each run are scored against it with the
    ``eval`` settings of its ``config.yaml`` (so the figures are those of its ``metrics.json``).
    When a run lacks ``ground_truth.txt`` and no ``gt`` is given, the runs are compared with
    each other: each trajectory against the first run's optimised trajectory, after the same
    alignment, in that reference's units (a warning names the runs without ground truth).

    Args:
        run_dirs: run folders written by :func:`scslam.app.run.run_slam`.
        align: ``none | scale | 6dof | 7dof`` for every run; default each run's ``eval.align``
            (the first run's without ground truth).
        gt: a KITTI (one pose per frame) or TUM (matched by timestamp to the runs' ``.tum``
            files) ground-truth trajectory for all runs.

    Raises:
        EvaluationError: no run folder, a folder without trajectories, one run without ground
            truth, or trajectories of different lengths without ground truth.
    """
    dirs = [Path(d) for d in run_dirs]
    if not dirs:
        raise EvaluationError("compare: no run folder given")
    gt_file = None if gt is None else Path(gt)
    if gt_file is not None and not gt_file.is_file():
        raise EvaluationError(f"{gt_file}: ground-truth file not found")
    names = [d.resolve().name or str(d) for d in dirs]
    if len(set(names)) < len(names):
        names = [str(d) for d in dirs]
    trajs = {d: _read_run(d) for d in dirs}
    runs = [_summary(d, n, *trajs[d]) for d, n in zip(dirs, names)]
    missing = [d for d in dirs if not (d / "ground_truth.txt").is_file()]
    mode = "ground_truth" if gt_file is not None or not missing else "relative"
    warnings = []
    if mode == "relative":
        if len(dirs) == 1:
            raise EvaluationError(f"{dirs[0] / 'ground_truth.txt'}: not found (the run had no ground truth to "
                                  "compare with: give --gt FILE, or several runs to compare with each other)")
        if len(missing) < len(dirs):
            warnings.append(f"{', '.join(str(d) for d in missing)}: no ground_truth.txt, so no run is scored against "
                            "a ground truth; the runs are compared with each other (give --gt FILE to score them all)")
    key = (lambda name, label: F2F if label == "f2f" else OPT) if len(dirs) == 1 else (lambda name, label: f"{name}/{label}")
    reports: dict[str, OdometryReport] = {}
    first_ev = _run_eval_config(dirs[0])
    ref = trajs[dirs[0]][1]
    for d, name in zip(dirs, names):
        ev = _run_eval_config(d) if mode == "ground_truth" else first_ev
        mode_align = align or ev.align
        for label, est in zip(("f2f", "opt"), trajs[d]):
            k = key(name, label)
            if mode == "ground_truth":
                g, e, stamps = _against_gt(d, label, gt_file, est)
                if len(e) < MIN_ASSOCIATED_FRACTION * len(est):
                    warnings.append(f"{k}: only {len(e)} of {len(est)} poses matched a ground-truth time in {gt_file}; "
                                    "the figures cover those poses only")
            else:
                if len(est) != len(ref):
                    raise EvaluationError(f"{d / (_TRAJ[label] + '.txt')}: holds {len(est)} poses but the reference "
                                          f"{dirs[0] / 'trajectory_opt.txt'} holds {len(ref)} (without ground truth "
                                          "runs are compared frame by frame)")
                g, e, stamps = ref, est, None
            reports[k] = evaluate_odometry(g, e, name=k, align=mode_align, lengths=tuple(ev.segment_lengths),
                                           step=ev.segment_step, rpe_delta=ev.rpe_delta, timestamps=stamps)
    aligns = sorted({r.alignment.mode for r in reports.values()})
    if mode == "ground_truth":
        reference = str(gt_file) if gt_file is not None else "each run's ground_truth.txt"
    else:
        reference = f"{names[0]}/opt" if len(dirs) > 1 else OPT
    cmp = Comparison("", reports, mode, reference, runs, warnings, ", ".join(aligns))
    cmp.table = format_comparison(cmp)
    return cmp


def plot_comparison(path: str | os.PathLike, cmp: Comparison) -> Path:
    """Top view (x-z) of every run's optimised trajectory (solid) and frame-to-frame one (dashed),
    aligned as in the table, over the ground truth (or the reference) when there is one."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 7.0), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    reps = list(cmp.reports.values())
    if cmp.mode == "ground_truth":
        drawn = set()
        for r in reps[1::2]:  # one ground-truth line per run (the same one with --gt)
            key = r.gt_poses.tobytes()
            if key not in drawn:
                p = r.gt_poses[:, :3, 3]
                ax.plot(p[:, 0], p[:, 2], color="black", linewidth=1.5, label="ground truth" if not drawn else None)
                drawn.add(key)
    columns = _columns(cmp)
    colours = {}
    for (run, label), r in zip(columns, reps):
        colour = colours.setdefault(run.name, f"C{len(colours) % 10}")
        p = r.est_poses[:, :3, 3]
        ax.plot(p[:, 0], p[:, 2], color=colour, linewidth=1.0 if label == "opt" else 0.7,
                linestyle="-" if label == "opt" else "--", label=f"{run.name} {label}")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(("against ground truth" if cmp.mode == "ground_truth" else f"against {cmp.reference}")
                 + f", alignment: {cmp.align}")
    fig.tight_layout()
    return write_with(path, lambda tmp: fig.savefig(tmp, format="png"))


def write_comparison(out: str | os.PathLike, cmp: Comparison, plots: bool = True) -> dict[str, Path]:
    """Write ``comparison.md``, ``comparison.json`` and (with ``plots``) ``comparison_top_view.png``
    into the existing folder ``out``."""
    out = Path(out)
    written: dict[str, Path] = {}
    if plots:
        written["top_view"] = plot_comparison(out / COMPARE_FILES[2], cmp)
    written["table"] = write_text(out / COMPARE_FILES[0], format_comparison_markdown(cmp, COMPARE_FILES[2] if plots else None))
    written["json"] = write_json(out / COMPARE_FILES[1], cmp.to_dict())
    return written


__all__ = ["COMPARE_FILES", "F2F", "OPT", "Comparison", "RunSummary", "compare_runs", "format_comparison",
           "format_comparison_markdown", "plot_comparison", "short_names", "write_comparison"]
