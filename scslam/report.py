"""What a SLAM run reports: metrics, loop precision, plots, ``report.md``, and run comparisons.

:func:`evaluate_run` scores the frame-to-frame and the optimised trajectory against ground truth
(one alignment each, ``eval.align``); :func:`loop_truth` (from :mod:`scslam.evaluation.loops`) checks verified loops against
the ground-truth poses (precision) and revisits (recall); :func:`write_run_report` writes ``metrics.json``, the plots and
``report.md`` into a run folder; :func:`compare_runs` (from :mod:`scslam.compare`) compares
finished run folders.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

# F2F, OPT: the column names of a run's two trajectories; run comparisons live in scslam.compare
from scslam.compare import F2F, OPT, Comparison, compare_runs  # noqa: F401 (re-exported)
from scslam.evaluation import (
    OdometryReport,
    evaluate_odometry,
    format_odometry_table,
    plot_segment_errors,
)
from scslam.evaluation.loops import REVISIT_ANGLE_DEG, LoopTruth, loop_truth, revisit_radius
from scslam.io import write_json, write_text, write_with

if TYPE_CHECKING:  # for the annotations only: importing the system would pull in gtsam and torch
    from scslam.config import Config
    from scslam.slam.system import Solution

TOP_VIEW_FILE = "trajectory_top_view.png"
SEGMENT_FILE = "segment_errors.png"
#: The run's mesh ray-cast from above (written by :func:`scslam.app.run.run_slam`, shown in the report).
MESH_VIEW_FILE = "mesh_top_view.png"


def evaluate_run(gt: np.ndarray, f2f: np.ndarray, opt: np.ndarray, eval_cfg: Any,
                 timestamps: np.ndarray | None = None) -> dict[str, OdometryReport]:
    """Score both trajectories of a run against ``gt`` (all ``(N, 4, 4)``).

    ``eval_cfg`` is the ``eval`` config section (``align``, ``segment_lengths``,
    ``segment_step``, ``rpe_delta``).

    Returns:
        ``{"frame_to_frame": report, "optimised": report}``.
    """
    kwargs = {"align": eval_cfg.align, "lengths": tuple(eval_cfg.segment_lengths), "step": eval_cfg.segment_step,
              "rpe_delta": eval_cfg.rpe_delta, "timestamps": timestamps}
    return {F2F: evaluate_odometry(gt, f2f, name=F2F, **kwargs), OPT: evaluate_odometry(gt, opt, name=OPT, **kwargs)}


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def plot_run_top_view(
    path: str | os.PathLike, gt: np.ndarray | None, estimates: Mapping[str, np.ndarray],
    loops: Sequence[tuple[int, int, bool]] = (), loop_on: str | None = None, title: str | None = None,
) -> Path:
    """Top view (x-z) of ground truth and estimates, with loop pairs drawn as segments.

    Args:
        path: output ``.png``.
        gt: ``(N, 4, 4)`` or None.
        estimates: name -> ``(N, 4, 4)`` (aligned to ``gt`` when there is one).
        loops: ``(frame_i, frame_j, used)`` triples, drawn between the positions of those frames
            on the estimate ``loop_on`` (default: the last estimate); used loops solid green,
            the others dashed red.
    """
    fig = _figure(7.0, 7.0)
    ax = fig.add_subplot(1, 1, 1)
    if gt is not None:
        p = np.asarray(gt)[:, :3, 3]
        ax.plot(p[:, 0], p[:, 2], color="black", linewidth=1.5, label="ground truth")
    for name, poses in estimates.items():
        p = np.asarray(poses)[:, :3, 3]
        ax.plot(p[:, 0], p[:, 2], linewidth=1.0, label=name)
    if estimates:
        base = np.asarray(estimates[loop_on] if loop_on else list(estimates.values())[-1])[:, :3, 3]
        drawn = {True: False, False: False}
        for i, j, used in loops:
            if max(i, j) >= len(base):
                continue
            style = {"color": "tab:green", "linewidth": 0.8} if used else {"color": "tab:red", "linewidth": 0.8, "linestyle": "--"}
            label = None
            if not drawn[used]:
                label, drawn[used] = ("loop (used)" if used else "loop (rejected by the solver)"), True
            ax.plot([base[i, 0], base[j, 0]], [base[i, 2], base[j, 2]], label=label, **style)
        ax.plot([base[0, 0]], [base[0, 2]], "ks", markerfacecolor="none", markersize=8, label="start")
    ax.set_xlabel("x")
    ax.set_ylabel("z")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, linewidth=0.3)
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return write_with(path, lambda tmp: fig.savefig(tmp, format="png"))


def _num(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


#: Files :func:`write_run_report` may write.
REPORT_FILES = ("metrics.json", "report.md", TOP_VIEW_FILE, SEGMENT_FILE, MESH_VIEW_FILE)


def write_run_report(
    out: Path, run_info: dict, reports: Mapping[str, OdometryReport] | None, solution: Solution,
    gt: np.ndarray | None, cfg: Config, timings: Mapping[str, float], elapsed: float, plots: bool = True,
    map_score: Mapping[str, Any] | None = None, warnings: Sequence[str] = (),
    tracking_seconds: float | None = None, failures: list[str] | None = None,
) -> tuple[dict[str, Path], dict, str | None]:
    """Write ``metrics.json``, ``report.md`` and (with ``plots``) the top view and, with ground
    truth, the segment-error plot into the run folder ``out``.

    Args:
        run_info: the ``run`` entry of ``metrics.json`` (sequence, frames, front end...).
        reports: :func:`evaluate_run`'s reports, or None without ground truth.
        solution: the run's :class:`scslam.slam.system.Solution`.
        gt: ``(N, 4, 4)`` ground truth of the frames, or None.
        cfg: the run's :class:`scslam.config.Config`.
        timings: seconds per stage so far; elapsed: seconds since the run started.
        map_score: the mesh F-score against a synthetic scene or measured depth
            (:func:`scslam.app.outputs.score_map`), the ``map`` entry; None: not scored.
        tracking_seconds: wall-clock seconds of the frame loop (``timing.tracking_s`` and
            ``tracking_frames_per_s``; ``frames_per_s`` counts ``elapsed``, the whole run so far).
        warnings: what went wrong without stopping the run, the ``warnings`` entry (listed in the
            report too). A :data:`MESH_VIEW_FILE` already in ``out`` is shown in the report.
        failures: steps of the run's scoring or reporting that failed so far, one line each
            (``"evaluation: ..."``); a plot or loop score that fails here is added to it. The
            ``failures`` entry of ``metrics.json`` and a section of the report list them: what
            failed costs the run only that part of its report.

    Returns:
        ``(written {label: path}, metrics dict, table or None)``.
    """
    written: dict[str, Path] = {}
    if (out / MESH_VIEW_FILE).is_file():
        written["mesh_top_view"] = out / MESH_VIEW_FILE
    loops, keyframes = solution.loops, solution.keyframes
    failures = failures if failures is not None else []
    truth = None
    if gt is not None and len(keyframes):
        scale = reports[OPT].alignment.scale if reports is not None else 1.0
        truth = attempt(failures, "loop scoring", loop_truth, loops, [k.frame for k in keyframes], gt,
                        cfg.loops.exclude_recent, scale, cfg.eval.loop_truth_translation,
                        cfg.eval.loop_truth_rotation_deg,
                        cfg.eval.revisit_distance or revisit_radius(cfg.data.kind, gt))
    frames = max(1, int(run_info["frames"]))
    metrics: dict[str, Any] = {
        "run": run_info,
        "trajectories": None if reports is None else {k: r.to_dict() for k, r in reports.items()},
        "loops": {
            "verified": len(loops), "accepted": sum(r.candidate.accepted for r in loops),
            "used": sum(r.used for r in loops), "truth": None if truth is None else truth.to_dict(),
        },
        "map": None if map_score is None else dict(map_score),
        "warnings": list(warnings),
        "timing": {
            "seconds": {k: round(float(v), 4) for k, v in timings.items()},
            "elapsed_s": round(float(elapsed), 4),
            "frames_per_s": round(frames / elapsed, 3) if elapsed > 0 else None,
            "tracking_s": None if tracking_seconds is None else round(float(tracking_seconds), 4),
            "tracking_frames_per_s": (round(frames / tracking_seconds, 3)
                                      if tracking_seconds is not None and tracking_seconds > 0 else None),
        },
    }
    table = None if reports is None else attempt(failures, "odometry table", format_odometry_table, reports)
    loop_pairs = [(int(r.frame_i), int(r.frame_j), bool(r.used)) for r in loops if r.candidate.accepted]
    if plots and len(solution.f2f):
        _write_plots(out, reports, solution, loop_pairs, written, failures)
    metrics["failures"] = list(failures)
    written["metrics"] = write_json(out / "metrics.json", metrics)
    text = attempt(failures, "report.md", _markdown, run_info, table, metrics, truth, written, timings, elapsed)
    if text is None:  # the report's own failure: a plain page that still says what failed
        text = "\n".join([f"# SLAM run: {run_info.get('sequence')}", "", "## Failed", ""]
                         + [f"- {f}" for f in failures] + ["", "See metrics.json.", ""])
        metrics["failures"] = list(failures)
        write_json(out / "metrics.json", metrics)
    written["report"] = write_text(out / "report.md", text)
    return written, metrics, table


def attempt(failures: list[str], what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
    """``fn(*args, **kwargs)``, or None with ``"what: Error: message"`` appended to ``failures``
    when it raises: one part of a run's scoring or report must not cost the run the rest."""
    try:
        return fn(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - named in failures, metrics.json and the report
        failures.append(f"{what}: {type(exc).__name__}: {' '.join(str(exc).split())}")
        return None


def _write_plots(out: Path, reports: Mapping[str, OdometryReport] | None, solution: Solution,
                 loop_pairs: list, written: dict[str, Path], failures: list[str]) -> None:
    """The top view and, with ground truth, the segment-error plot; a failed plot is a failure line."""
    if reports is not None:
        align = ", ".join(sorted({r.alignment.mode for r in reports.values()}))
        estimates = {k: r.est_poses for k, r in reports.items()}
        plotted = {
            "top_view": attempt(failures, f"plot {TOP_VIEW_FILE}", plot_run_top_view,
                                out / TOP_VIEW_FILE, reports[F2F].gt_poses, estimates, loop_pairs, loop_on=OPT,
                                title=f"top view (x-z), alignment: {align}"),
            "segment_errors": attempt(failures, f"plot {SEGMENT_FILE}", plot_segment_errors,
                                      out / SEGMENT_FILE, {k: r.kitti for k, r in reports.items()},
                                      title=f"KITTI segment errors, alignment: {align}"),
        }
    else:
        plotted = {"top_view": attempt(failures, f"plot {TOP_VIEW_FILE}", plot_run_top_view,
                                       out / TOP_VIEW_FILE, None, {F2F: solution.f2f, OPT: solution.opt}, loop_pairs,
                                       loop_on=OPT, title="top view (x-z), network units, no ground truth")}
    written.update({k: v for k, v in plotted.items() if v is not None})


def _markdown(run_info: dict, table: str | None, metrics: dict, truth: LoopTruth | None,
              written: Mapping[str, Path], timings: Mapping[str, float], elapsed: float) -> str:
    """The report's Markdown: the run, its trajectories, loops, map, warnings, failures and timing."""
    lines = _run_lines(run_info)
    lines += _trajectory_lines(table, written)
    lines += _loop_lines(metrics["loops"], truth)
    lines += _map_lines(metrics.get("map"))
    if "mesh_top_view" in written:
        lines += ([] if metrics.get("map") else ["", "## Map"]) + [
            "", f"![mesh, seen from above]({Path(written['mesh_top_view']).name})"]
    if metrics.get("warnings"):
        lines += ["", "## Warnings", ""] + [f"- {w}" for w in metrics["warnings"]]
    if metrics.get("failures"):
        lines += ["", "## Failed", "", "These parts of the scoring or report could not be made; the rest is "
                  "written.", ""] + [f"- {f}" for f in metrics["failures"]]
    return "\n".join(lines + _timing_lines(metrics["timing"], timings, elapsed))


def _run_lines(run_info: dict) -> list[str]:
    """The title, an interruption notice, and the run's facts as a list (ending with a blank)."""
    lines = [f"# SLAM run: {run_info['sequence']}", ""]
    if run_info["interrupted"]:
        by = f" ({run_info['signal']})" if run_info.get("signal") else ""
        lines += [(f"**Interrupted**{by} after {run_info['frames']} of {run_info['total_frames']} frames: "
                  "the trajectories, the map and the plots hold the frames tracked so far"
                   + (f"; a second signal ({run_info['second_signal']}) skipped what Warnings lists."
                      if run_info.get("second_signal") else ".")), ""]
    lines += [
        (f"- frames: {run_info['frames']} of {run_info['total_frames']}, {run_info['image_size'][0]}x"
        f"{run_info['image_size'][1]} pixels"
         + (f"; the networks ran at {run_info['network_size'][0]}x{run_info['network_size'][1]}"
            if run_info.get("network_size") else "")),
        f"- front end: {run_info['front_end']}" + (f" ({run_info['weights']})" if run_info.get("weights") else ""),
        f"- keyframes: {run_info['keyframes']}" + (
            f" ({run_info['keyframes_from_refined_turns']} where the refined pose turned more than PoseNet's)"
            if run_info.get("keyframes_from_refined_turns") else ""),
        f"- device: {run_info['device']}",
    ]
    refinement = run_info.get("refinement")
    if refinement:
        asked = sum(refinement.values())
        others = ", ".join(f"{k}: {v}" for k, v in sorted(refinement.items()) if k != "accepted")
        method = run_info.get("refinement_method") or "direct"
        rescued = run_info.get("refinement_epipolar")
        lines.append(f"- {method} pose refinement: {refinement.get('accepted', 0)} of {asked} accepted"
                     + (f", {rescued} of them the epipolar pose where PoseNet was lost" if rescued else "")
                     + (f" ({others}; PoseNet's pose kept)" if others else ""))
    adapted = run_info.get("adaptation")
    if adapted:
        lines.append(_adaptation_line(adapted))
    if run_info["fallbacks"]:
        lines.append(f"- network outputs replaced (NaN/Inf): {len(run_info['fallbacks'])}")
    if run_info.get("skipped_frames"):
        shown = ", ".join(str(f["index"]) for f in run_info["skipped_frames"][:10])
        more = len(run_info["skipped_frames"]) - 10
        lines.append(f"- frames skipped as unreadable (positions in the sequence): {shown}"
                     + (f" (+{more} more)" if more > 0 else "") + "; see metrics.json")
    if run_info.get("stopped_at"):
        lines.append(f"- stopped at a frame that cannot be read: {run_info['stopped_at']}")
    if run_info.get("online_solver_error"):
        lines.append(f"- online solver: {run_info['online_solver_error']} (batch solve only)")
    lines.append("")
    return lines


def _adaptation_line(adapted: Mapping[str, Any]) -> str:
    """The run-facts line of test-time adaptation: its cost, losses and judge, or why it was not used."""
    how = "reused from an earlier run" if adapted["reused"] else f"{adapted['seconds']:.0f} s"
    judged = adapted.get("judge") or {}
    verdict = (f"; judge's error on held-back frames {judged['source']['error']:.3f} with the source weights, "
               f"{judged['adapted']['error']:.3f} adapted" if judged.get("source") and judged.get("adapted") else "")
    if adapted.get("source_kept"):
        choice = adapted.get("map_depth_choice")
        map_line = f"\n- map depth: {choice['why']}" if choice else ""
        return f"- adaptation not used ({how}{verdict}): the source weights, unchanged{map_line}"
    return (f"- adapted to this input ({adapted['steps']} steps, {how}): photometric loss "
            f"{adapted['photo_before']:.4f} before, {adapted['photo_after']:.4f} after{verdict}; "
            f"weights {Path(adapted['weights']).name}")


def _trajectory_lines(table: str | None, written: Mapping[str, Path]) -> list[str]:
    """The Trajectories section: the error table (or why there is none) and the plots written."""
    lines = ["## Trajectories", ""]
    if table is None:
        lines += ["No ground truth: trajectories are in network units and not scored.", ""]
    else:
        lines += [("Frame-to-frame odometry (as SC-Depth chains it) against the pose-graph optimised "
                  "trajectory, each aligned to the ground truth as named."), "", "```", table, "```", ""]
    if "top_view" in written:
        lines += [f"![top view]({Path(written['top_view']).name})", ""]
    if "segment_errors" in written:
        lines += [f"![segment errors]({Path(written['segment_errors']).name})", ""]
    return lines


def _loop_lines(lp: Mapping[str, Any], truth: LoopTruth | None) -> list[str]:
    """The Loops section: candidates verified, accepted and kept, and against ground truth."""
    lines = ["## Loops", "", f"- verified candidates: {lp['verified']}", f"- accepted by verification: {lp['accepted']}",
             f"- kept by the solver: {lp['used']}"]
    if truth is not None:
        prec = "n/a" if truth.precision is None else f"{truth.precision:.3f}"
        rec = "n/a" if truth.recall is None else f"{truth.recall:.3f}"
        lines += [(f"- against ground truth (true: pose within {truth.max_translation:g} m and "
                  f"{truth.max_rotation_deg:g} deg): precision {prec} ({truth.true_accepted}/{truth.accepted}); "
                  f"recall {rec} over {truth.revisit_queries} keyframes with a revisit "
                  f"(< {truth.revisit_distance:g} m, < {REVISIT_ANGLE_DEG:g} deg)")]
    return lines


def _timing_lines(timing: Mapping[str, Any], timings: Mapping[str, float], elapsed: float) -> list[str]:
    """The Timing section: seconds and share per stage, then the totals and frame rates."""
    lines = ["", "## Timing", "", "Seconds per stage until this report was written.", "",
             "| stage | seconds | share |", "|---|---:|---:|"]
    for stage, seconds in timings.items():
        share = seconds / elapsed if elapsed > 0 else 0.0
        lines.append(f"| {stage} | {seconds:.3f} | {100 * share:.1f} % |")
    fps, tracking = timing["frames_per_s"], timing.get("tracking_frames_per_s")
    lines += ["", f"{elapsed:.2f} s in all" + (f", {fps:.1f} frames/s overall" if fps else "")
              + (f" (tracking {tracking:.1f} frames/s: the frame loop alone, as the progress bar counts)"
                 if tracking else ""), ""]
    return lines


def _map_lines(score: Mapping[str, Any] | None) -> list[str]:
    if score is None:
        return []
    if score.get("reference_kind") == "depth":
        return _depth_map_lines(score)
    lines = ["", "## Map", ""]
    if "error" in score:
        return lines + [f"- mesh F-score against the synthetic scene: not scored ({score['error']})"]
    ref, al = score["reference"], score["alignment"]

    return lines + [
        (f"- mesh F-score against the synthetic scene: {score['fscore']:.3f} at {score['threshold']:g} m "
         f"(precision {score['precision']:.3f}, recall {score['recall']:.3f})"),
        (f"- accuracy (mesh to scene) {_metres(score['accuracy'])} mean, {_metres(score['accuracy_median'])} median; "
         f"completeness (scene to mesh) {_metres(score['completeness'])} mean, "
         f"{_metres(score['completeness_median'])} median"),
        (f"- reference: {ref['visible']} scene points seen by the {ref['views']} fused keyframes within "
         f"{ref['max_depth_m']:.1f} m (of {ref['samples']} sampled on the scene mesh near them); the mesh moved "
         f"by the {al['mode']} alignment (scale {al['scale']:.4f}) of the optimised trajectory, fitted to the "
         "camera positions and orientations"),
    ]


def _metres(x: Any) -> str:
    return "n/a" if x is None else f"{x:.3f} m"


def _depth_map_lines(score: Mapping[str, Any]) -> list[str]:
    """The map scored against measured depth (:func:`scslam.app.outputs.score_depth_map_of_run`)."""
    lines = ["", "## Map", ""]
    if "error" in score:
        return lines + [f"- mesh against the measured depth: not scored ({score['error']})"]
    ref, al, pred = score["reference"], score["alignment"], score["predicted"]
    lines += ["| threshold | precision | recall | F-score |", "|---:|---:|---:|---:|"]
    lines += [f"| {a['threshold']:g} m | {a['precision']:.3f} | {a['recall']:.3f} | {a['fscore']:.3f} |"
              for a in score["at"]]
    lines += [
        "",
        (f"- accuracy (mesh to reference) {_metres(score['accuracy_median'])} median, {_metres(score['accuracy'])} "
         f"mean; completeness (reference to mesh) {_metres(score['completeness_median'])} median, "
         f"{_metres(score['completeness'])} mean"),
        (f"- reference: {ref['source']}, {ref['views']} frames fused with their ground-truth poses "
         f"(TSDF, {100 * ref['voxel_m']:g} cm voxels); precision over the {pred['seen']} of {pred['sampled']} mesh "
         f"vertices drawn that a reference frame saw with a measured depth; the mesh moved by the {al['mode']} "
         f"alignment (scale {al['scale']:.4f}) of the optimised trajectory, fitted to the camera positions and "
         "orientations"),
    ]
    if score.get("image"):
        lines += ["", f"![reference, map, map coloured by its distance to the reference]({score['image']})"]
    elif score.get("image_error"):
        lines += [f"- picture not written: {score['image_error']}"]
    return lines
