"""A whole run, as ``scslam run`` does it: a data set's frames through :class:`~scslam.slam.api.Slam`
into a run folder (trajectories, keyframes, loops, map, metrics and report).

Typical use::

    cfg = resolve_run_config(load_config(files, overrides), sequence="09", kitti_root=root)
    result = run_slam(cfg, "runs/09", weights="model.pth", progress=callback)
"""

from __future__ import annotations

import copy
import os
import re
import shutil
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scslam.app.frame_loop import Progress, read_frames
from scslam.app.frame_loop import Tracked as _Tracked
from scslam.app.frame_loop import track as _track
from scslam.app.outputs import PARTIAL_FILES, score_map, solver_json
from scslam.app.run_folder import KEYFRAME_DIR, LOG_FILE, PartialTrajectory, prepare_folder
from scslam.app.stopping import StopSignals, signal_name
from scslam.config import Config, check_config, write_resolved_config
from scslam.datasets import Sequence, frames_found, open_from_config
from scslam.errors import ConfigError, DatasetError, OutputError, ScslamError
from scslam.io import write_json
from scslam.slam import threads
from scslam.slam.api import Slam, SlamResult
from scslam.slam.data_checks import skipped_warning
from scslam.slam.frontends import FrontEnd, build_front_end, front_end_warnings, release_front_end
from scslam.slam.keyframes import LOOP_FEATURE_DIR
from scslam.slam.mapping import MapCancelled, MapSummary
from scslam.slam.observer import BorrowedObserver, SlamObserver
from scslam.slam.outputs import keyframes_json, loops_json, write_trajectories
from scslam.slam.timing import STAGES, StageTimer

__all__ = ["KEYFRAME_DIR", "LOG_FILE", "RunResult", "default_run_dir", "read_frames", "run_slam"]


@dataclass
class RunResult:
    """What :func:`run_slam` did and wrote.

    Attributes:
        out_dir: the run folder.
        frames: frames tracked (all of the sequence unless ``interrupted``).
        total_frames: frames in the sequence.
        keyframes: keyframes.
        loops_verified / loops_accepted / loops_used: candidates verified, accepted by
            verification, and kept by the solver (GNC weight >= 0.5).
        interrupted: the run was stopped by a stop signal (Ctrl-C's SIGINT, SIGTERM, SIGHUP: see
            :mod:`scslam.app.stopping`) or a KeyboardInterrupt; every output (trajectories, map,
            report, plots) holds the frames tracked so far. A second signal while the run finished
            skipped the map and the plots (named in ``warnings``).
        signal: the name of the first stop signal (``"SIGTERM"``), None when not interrupted.
        skipped_frames: frames left out under ``data.on_bad_frame: skip``, as
            ``{"index": position in the sequence, "reason": message}``.
        outputs: label -> path of every file written.
        metrics: the contents of ``metrics.json``.
        table: frame-to-frame against optimised (:func:`scslam.evaluation.format_odometry_table`),
            or None without ground truth.
        timings: seconds per stage (:data:`~scslam.slam.timing.STAGES`) and ``"total"``.
        fps: frames per second over the run's time until its report was written (``metrics.json``
            ``timing.frames_per_s``, the figure of ``report.md``).
        tracking_fps: frames per second of the frame loop alone (reading, networks, tracker, loop
            detection; ``timing.tracking_frames_per_s``), what a progress bar over the frames shows.
        warnings: what went wrong without costing the run its outputs (e.g. the mesh picture could
            not be rendered), one line each; also in ``metrics.json`` (``warnings``).
        adaptation: with ``adapt``: the adapted weights, whether they were reused, the steps and
            seconds, and the photometric loss before and after (``metrics.json`` ``run.adaptation``).
        failures: parts of the scoring or report that failed (``"evaluation: Error: message"``),
            one line each; everything else is written, and ``metrics.json`` (``failures``) and
            ``report.md`` name them. ``scslam run`` exits with status 2 when there are any.
    """

    out_dir: Path
    frames: int
    total_frames: int
    keyframes: int
    loops_verified: int
    loops_accepted: int
    loops_used: int
    interrupted: bool
    skipped_frames: list[dict] = field(default_factory=list)
    outputs: dict[str, Path] = field(default_factory=dict)
    metrics: dict = field(default_factory=dict)
    table: str | None = None
    timings: dict[str, float] = field(default_factory=dict)
    fps: float = 0.0
    warnings: list[str] = field(default_factory=list)
    tracking_fps: float = 0.0
    failures: list[str] = field(default_factory=list)
    adaptation: dict | None = None
    signal: str | None = None

    def stage_shares(self) -> dict[str, float]:
        """Fraction of the total time per stage."""
        total = self.timings.get("total", 0.0)
        return {s: (self.timings.get(s, 0.0) / total if total > 0 else 0.0) for s in STAGES}


def default_run_dir(cfg: Config) -> Path:
    """``output.dir / run_<sequence or input name>``."""
    if cfg.data.kind in ("kitti_odometry", "kitti_raw"):
        name = str(cfg.data.sequence)
    else:
        name = Path(cfg.data.root).stem or "input"
    return Path(cfg.output.dir) / ("run_" + re.sub(r"[^A-Za-z0-9_.-]+", "_", name))


def _prepare_folder(cfg: Config, out_dir: str | os.PathLike | None, overwrite: bool) -> Path:
    """The run folder (:func:`~scslam.app.run_folder.prepare_folder`; default :func:`default_run_dir`)."""
    return prepare_folder(out_dir if out_dir is not None else default_run_dir(cfg), overwrite)


@dataclass
class _Run:
    """A run under way: its settings, sequence, system, folder and the files written so far."""

    cfg: Config
    seq: Sequence
    device: str
    slam: Slam
    out: Path
    timer: StageTimer
    outputs: dict[str, Path] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)
    adaptation: dict | None = None

    @property
    def spill(self) -> Path:
        return self.out / KEYFRAME_DIR


def _setup(cfg: Config, out_dir: str | os.PathLike | None, weights: str | os.PathLike | None,
           front_end: FrontEnd | None, overwrite: bool | None, timer: StageTimer,
           adapt: Mapping[str, Any] | None = None, observer: SlamObserver | None = None) -> _Run:
    """Check the settings, open the sequence, load the front end (everything that can fail on
    the user's input fails before the run folder is created), then prepare the folder. With
    ``adapt`` the networks are first adapted to the sequence (:func:`_adapt`)."""
    from scslam.runtime import resolve_device, seed_everything, set_threads

    cfg = copy.deepcopy(cfg)
    if weights is not None and str(weights):
        cfg.run.weights, cfg.run.front_end = str(weights), "network"
    check_config(cfg)  # everything in the settings that can fail on the user's input, before the folder exists
    seq = open_from_config(cfg.data)
    if len(seq) < 2:
        raise DatasetError(f"{seq.name}: a run needs at least 2 frames, the sequence has {len(seq)}")
    set_threads(cfg.runtime.threads)
    seed_everything(cfg.runtime.seed)
    device = resolve_device(cfg.runtime.device)
    adaptation, out = None, None
    try:
        if adapt is not None:
            if front_end is not None or cfg.run.front_end != "network":
                raise ConfigError("--adapt: adaptation fine-tunes the network front end (run.front_end: network)")
            if cfg.run.pose_weights:
                raise ConfigError("--adapt: needs one weights file with both networks (run.pose_weights is set)")
            from scslam.training.adapt import adapt_size

            # weights that do not load, or a size the networks cannot adapt at, fail before the folder
            # exists (the torch network alone: the front end is built once, on the adapted weights)
            adapt_size(cfg, cfg.run.weights)
            out = _prepare_folder(cfg, out_dir, cfg.output.overwrite if overwrite is None else bool(overwrite))
            adaptation = _adapt(cfg, out, device, adapt)
            cfg.run.weights = str(adaptation.weights)
            seed_everything(cfg.runtime.seed)
        if front_end is None:
            front_end = build_front_end(cfg, seq, device)
        if adapt is None:
            out = _prepare_folder(cfg, out_dir, cfg.output.overwrite if overwrite is None else bool(overwrite))
        config_file = write_resolved_config(cfg, out / "config.yaml")
        slam = Slam(front_end, seq.K, config=cfg, size=seq.image_size, spill_dir=out / KEYFRAME_DIR, timer=timer,
                    observer=None if observer is None else BorrowedObserver(observer))
        run = _Run(cfg, seq, device, slam, out, timer, {"config": config_file},
                   warnings=front_end_warnings(front_end, seq.image_size))
        if adaptation is not None:
            run.adaptation = adaptation.summary()
            run.outputs["adapted_weights"] = adaptation.weights
            run.warnings.extend(adaptation.warnings)
        return run
    except BaseException:
        if out is not None:  # the folder is prepared: its empty keyframe spill goes
            shutil.rmtree(out / KEYFRAME_DIR, ignore_errors=True)
        raise


def _adapt(cfg: Config, out: Path, device: str, options: Mapping[str, Any]) -> Any:
    """The networks of ``run.weights`` adapted to the run's own frames into
    ``out/adapted.pth`` (:func:`scslam.training.adapt.adapt_weights`), or the file an earlier
    run of the same input, weights and settings left there."""
    from scslam.training.adapt import ADAPTED_WEIGHTS, adapt_weights

    return adapt_weights(cfg, cfg.run.weights, out / ADAPTED_WEIGHTS, work_dir=out / "adapt", device=device,
                         reuse=options.get("reuse", True), progress=options.get("progress"),
                         stage=options.get("stage"))


def _write_files(run: _Run, result: SlamResult, seen: _Tracked, stamps: np.ndarray, gt: np.ndarray | None) -> None:
    """Trajectories (with the ground truth when there is one), keyframes.json, loops.json."""
    if len(result.f2f):
        run.outputs.update(write_trajectories(run.out, result, stamps, gt))
    run.outputs["keyframes"] = write_json(run.out / "keyframes.json", keyframes_json(result, stamps, seen.skipped))
    run.outputs["loops"] = write_json(run.out / "loops.json", loops_json(result.loops))


def _write_map(run: _Run, result: SlamResult, stop: StopSignals) -> MapSummary | None:
    """mesh.ply and cloud.ply, fused from the spilled keyframes with the optimised poses; None,
    and neither file, when a second stop signal cancels the fusion (between two keyframes)."""
    from scslam.app import map_depth

    # after a refused adaptation the map's depth may be its network's (recorded in run.adaptation)
    depth_for = map_depth.for_run(run.adaptation, result)
    try:
        summary = result.write_map(run.out / "mesh.ply", run.out / "cloud.ply", cancel=lambda: stop.hurry,
                                   depth_for=depth_for)
    except MapCancelled:
        return None
    run.outputs["mesh"], run.outputs["cloud"] = run.out / "mesh.ply", run.out / "cloud.ply"
    return summary


#: Size ``(W, H)`` of the mesh picture of a run: small, a fraction of a second to ray-cast on a CPU.
MESH_VIEW_SIZE = (480, 360)


def _write_mesh_view(run: _Run) -> None:
    """``mesh_top_view.png``: the mesh ray-cast from above (:func:`backend.mapping.write_mesh_image`).
    A failure costs the run only the picture: it becomes a warning."""
    from backend.mapping import write_mesh_image
    from scslam.report import MESH_VIEW_FILE

    try:
        run.outputs["mesh_top_view"] = write_mesh_image(
            run.outputs["mesh"], run.out / MESH_VIEW_FILE, size=MESH_VIEW_SIZE, elevation_deg=85.0)
    except Exception as exc:  # noqa: BLE001 - a picture must not cost the run its report; named below
        run.warnings.append(f"{run.out / MESH_VIEW_FILE}: mesh picture not written ({type(exc).__name__}: "
                            f"{' '.join(str(exc).split())})")


def _drop_keyframes(run: _Run) -> None:
    """Remove the keyframe spill, or keep its images and depths under ``run.keep_keyframes``."""
    if run.cfg.run.keep_keyframes:
        shutil.rmtree(run.spill / LOOP_FEATURE_DIR, ignore_errors=True)
        run.outputs["keyframe_data"] = run.spill
    else:
        shutil.rmtree(run.spill, ignore_errors=True)


def _report(run: _Run, result: SlamResult, seen: _Tracked, stamps: np.ndarray, gt: np.ndarray | None,
            map_summary: MapSummary | None, trim: Callable[[], Any], quick: bool = False) -> tuple[dict, str | None]:
    """Scores against the ground truth (trajectories, the map against a synthetic scene or measured depth), then
    metrics.json, the plots and report.md; ``(metrics, table)``. ``quick``: neither the map's
    score nor the plots."""
    from scslam.report import attempt, evaluate_run, write_run_report

    cfg, n = run.cfg, len(result.f2f)
    # a result resting on little or degenerate data says so (console, metrics.json, report.md)
    for warning in (skipped_warning(len(seen.skipped), len(seen.positions)), *result.warnings):
        if warning and warning not in run.warnings:
            run.warnings.append(warning)
    reports = (attempt(run.failures, "evaluation", evaluate_run, gt, result.f2f, result.opt, cfg.eval, stamps)
               if gt is not None and n >= 2 else None)
    rows = np.asarray(seen.positions[:n], dtype=np.int64)
    map_score = (attempt(run.failures, "map scoring", score_map, cfg, run.seq, result, gt, rows,
                         run.outputs["mesh"], map_summary.depth_max)
                 if reports is not None and map_summary is not None and not quick else None)
    trim()
    written, metrics, table = write_run_report(
        run.out, _run_info(run, result, seen), reports, result, gt, cfg, dict(run.timer.seconds),
        run.timer.elapsed(), plots=not quick, map_score=map_score, warnings=run.warnings,
        tracking_seconds=seen.seconds, failures=run.failures,
    )
    run.outputs.update(written)
    return metrics, table


def _run_info(run: _Run, result: SlamResult, seen: _Tracked) -> dict:
    """The ``run`` entry of ``metrics.json``."""
    cfg, seq, device = run.cfg, run.seq, run.device
    n, system = len(result.f2f), run.slam.system
    front_end = system.front_end
    return {
        "sequence": seq.name, "frames": n, "total_frames": len(seq), "interrupted": seen.interrupted,
        # the first stop signal (SIGINT, SIGTERM, SIGHUP), None when not interrupted; the second one,
        # which cut the steps after the frame loop short (no map, plots: see warnings)
        "signal": seen.signal, "second_signal": seen.second_signal,
        "frames_found": frames_found(seq),  # in the input, before data.start / stride / max_frames
        "skipped_frames": seen.skipped, "stopped_at": None if seen.stopped is None else str(seen.stopped),
        "front_end": getattr(front_end, "name", type(front_end).__name__),
        "weights": cfg.run.weights or None if cfg.run.front_end == "network" else None, "device": device,
        "image_size": list(seq.image_size), "keyframes": len(result.keyframes),
        # (W, H) the networks ran at; None for a front end without networks
        "network_size": None if getattr(front_end, "network_size", None) is None else list(front_end.network_size),
        "fallbacks": [[i, what] for i, what in system.fallbacks if i < n],
        # tracker.refine: how many refinements were accepted, and why the others were not
        "refinement": system.tracker.refine_counts_until(n) if system.aligner is not None else None,  # tracked only
        "refinement_method": cfg.tracker.refine if system.aligner is not None else None,
        # tracker.refine: hybrid: how many of the accepted are the epipolar pose (PoseNet lost)
        "refinement_epipolar": getattr(system.aligner, "rescued", None),
        # keyframes made after their refinement: the refined pose turned the keyframe's by more
        # than tracker.keyframe_rotation_deg where PoseNet's motion had not
        "keyframes_from_refined_turns": sum(i < n for i in system.tracker.refined_keyframes),
        "online_solver_error": system.online_error,
        # scslam run --adapt: the weights adapted to this input, and the photometric loss before and after
        "adaptation": run.adaptation,
        "solver": solver_json(result),
    }


def run_slam(
    cfg: Config,
    out_dir: str | os.PathLike | None = None,
    *,
    weights: str | os.PathLike | None = None,
    front_end: FrontEnd | None = None,
    overwrite: bool | None = None,
    progress: Progress = None,
    observer: SlamObserver | None = None,
    adapt: bool | Mapping[str, Any] = False,
) -> RunResult:
    """Run the whole system on the sequence ``cfg.data`` describes and write the run folder.

    Args:
        cfg: resolved config (see :func:`~scslam.app.settings.resolve_run_config`); ``data``
            picks the frames, ``tracker``, ``pose_graph``, ``loops``, ``tsdf`` and ``run`` the rest.
        out_dir: run folder (default :func:`default_run_dir`).
        weights: weights file (overrides ``run.weights``; implies ``run.front_end=network``).
        front_end: a ready :class:`~scslam.slam.frontends.FrontEnd` (overrides ``run.front_end``).
            Its networks' compiled engines are released after the frame loop
            (:func:`~scslam.slam.frontends.release_front_end`); used again, it builds them anew.
        overwrite: write into an existing non-empty folder (default ``output.overwrite``).
        progress: called as ``progress(frames_done, total_frames)`` after every frame.
        observer: told of the run as it goes (:class:`~scslam.slam.observer.SlamObserver`, e.g.
            :class:`scslam.viz.RerunObserver`): the sequence at the start, every frame, keyframe,
            loop and graph update, the solve and the map; the caller closes it. None costs nothing.
        adapt: first adapt the networks to the sequence itself (``adapt`` settings;
            :mod:`scslam.training.adapt`) into ``out_dir/adapted.pth`` and run with those; an
            earlier run's adapted weights of the same input, weights and settings are reused.
            A mapping may give ``progress`` (each training step), ``stage`` (a line per phase)
            and ``reuse`` (default True).

    Returns:
        A :class:`RunResult`. A stop signal during tracking (Ctrl-C's SIGINT, SIGTERM, SIGHUP; in
        the main thread, where they are not ignored or handled by someone else: see
        :class:`~scslam.app.stopping.StopSignals`) stops reading after the frame at hand, solves
        the graph of what was tracked and writes every output of the frames tracked so far:
        trajectories, map, report and plots (``interrupted=True``, ``signal``). Until the function
        returns, no further signal raises: a second one makes the steps left quick (no map,
        mesh picture, map score or plots; the trajectories, metrics.json and report.md are
        written, the keyframe spill removed). A KeyboardInterrupt raised otherwise (by a handler
        of the caller's) during tracking counts as a stop signal; during the steps after it,
        it leaves this function with the files written until then (the trajectories first).

    While tracking, the frame-to-frame trajectory so far is rewritten every ``run.partial_every``
    frames (:data:`~scslam.app.outputs.PARTIAL_FILES`), removed once the trajectories are
    written: what a kill no handler sees (SIGKILL, a power cut) leaves. When the run fails, the
    keyframe spill (which no map will be fused from) is removed; a failure before the
    trajectories are written rewrites the partial trajectory with every frame tracked, and the
    error's message (a :class:`ScslamError`'s) says what is left.

    A frame that cannot be read is handled as ``data.on_bad_frame`` says (see
    :func:`read_frames`). ``skip``: the trajectory files hold one row per frame read (the TUM
    files' timestamps show the gap), ``metrics.json`` (``run.skipped_frames``) and
    ``keyframes.json`` (``skipped_frames``) list the frames left out; keyframe, loop and
    fallback frame numbers count the frames read. ``stop``: the frames before the bad one are
    tracked, solved and written as for a finished run, then the DatasetError is raised.

    Raises:
        ConfigError, DatasetError, OutputError, FrontendError, CheckpointError, BackendError.
    """
    timer = StageTimer()
    with timer.stage("setup"):
        adapt_options = (dict(adapt) if isinstance(adapt, Mapping) else {}) if adapt else None
        run = _setup(cfg, out_dir, weights, front_end, overwrite, timer, adapt_options, observer)
    seen = _Tracked()
    partial = PartialTrajectory(run.out, run.seq.timestamps, run.cfg.run.partial_every)
    with StopSignals() as stop:
        try:
            return _run(run, seen, partial, stop, progress, observer)
        except BaseException as exc:
            note = _after_failure(run, seen, partial)
            if note and isinstance(exc, ScslamError):
                exc.args = (f"{exc}; {note}",)
            raise


def _after_failure(run: _Run, seen: _Tracked, partial: PartialTrajectory) -> str | None:
    """Clean up after a run that failed: remove the keyframe spill (no map will be fused from
    it; on a full disk it is what filled it); before the trajectories are written, rewrite the
    partial trajectory with every frame tracked. What is left, for the error's message (None
    when the trajectories are written)."""
    shutil.rmtree(run.spill, ignore_errors=True)
    if "trajectory_f2f" in run.outputs:
        return None
    tracked = min(len(run.slam.system.f2f), len(seen.positions))
    if partial.every and tracked > partial.rows:
        try:
            partial.write(run.slam.system.f2f, seen.positions)
        except OutputError:  # the disk may still be full: the last one written stays
            pass
    kept = (f"{PARTIAL_FILES[0]} holds the frame-to-frame poses of the first {partial.rows} frames"
            if partial.rows else "no trajectory is written")
    return f"the run stopped after {tracked} frames tracked: {KEYFRAME_DIR}/ is removed, {kept}"


def _run(run: _Run, seen: _Tracked, partial: PartialTrajectory, stop: StopSignals, progress: Progress,
         observer: SlamObserver | None) -> RunResult:
    """The frame loop and every step after it (:func:`run_slam`), with the stop signals recorded."""
    timer = run.timer
    if observer is not None:
        observer.start(run.seq.K, run.seq.image_size, run.seq.timestamps, run.seq.gt_poses)
    result = _track(run.slam, run.seq, run.cfg, progress, stop, seen, partial)
    # nothing after the frame loop runs a network: their compiled engines and buffers go before the
    # map and the scores build their own large arrays
    release_front_end(run.slam.system.front_end)
    n = len(result.f2f)
    rows = np.asarray(seen.positions[:n], dtype=np.int64)
    gt = None if run.seq.gt_poses is None else run.seq.gt_poses[rows]
    stamps = run.seq.timestamps[rows]

    # The steps after the frame loop each build and drop large arrays (the map's volume and mesh,
    # the mesh score's trees); trimming between them keeps one step's freed pages from adding to
    # the next step's peak.
    trim = (threads.heap_trimmer() if run.cfg.runtime.trim_memory else None) or (lambda: None)
    trim()
    with timer.stage("write"):
        _write_files(run, result, seen, stamps, gt)
    partial.remove()  # the trajectories hold every frame it held
    trim()
    map_summary, skipped = None, []
    if result.has_map and stop.hurry:
        skipped.append("the map")
    elif result.has_map:
        with timer.stage("map"):
            try:
                map_summary = _write_map(run, result, stop)
            except ScslamError as exc:  # a full disk: the spill goes below, and the report says what failed
                run.failures.append(f"map: {type(exc).__name__}: {' '.join(str(exc).split())}")
            else:
                trim()  # the fusion's freed volumes and meshes, before the picture ray-casts the whole mesh
                if map_summary is None:
                    skipped.append("the map")
                elif stop.hurry:
                    skipped.append("the mesh picture")
                else:
                    _write_mesh_view(run)
        trim()
    if observer is not None:
        observer.map(run.outputs.get("mesh"), run.outputs.get("cloud"))
    _drop_keyframes(run)
    quick = stop.hurry
    seen.interrupted = seen.interrupted or stop.requested
    seen.signal = stop.first or ("SIGINT" if seen.interrupted else None)
    if quick:
        seen.second_signal = signal_name(stop.signals[1])
        skipped.append("the plots" + (" and the map score" if map_summary is not None and gt is not None else ""))
        run.warnings.append(f"{seen.second_signal} while the run was finishing: {', '.join(skipped)} skipped "
                            "to end promptly")
    with timer.stage("report"):
        metrics, table = _report(run, result, seen, stamps, gt, map_summary, trim, quick)

    timings = dict(timer.seconds, total=timer.elapsed())
    if seen.stopped is not None:
        raise DatasetError(
            f"{seen.stopped}; the run stopped there, the {n} frames before it are written to {run.out} "
            "(data.on_bad_frame: skip leaves such frames out)"
        )
    loops = result.loops
    return RunResult(
        out_dir=run.out, frames=n, total_frames=len(run.seq), keyframes=len(result.keyframes),
        loops_verified=len(loops), loops_accepted=sum(r.candidate.accepted for r in loops),
        loops_used=sum(r.used for r in loops), interrupted=seen.interrupted, skipped_frames=seen.skipped,
        outputs=run.outputs, metrics=metrics, table=table, timings=timings,
        fps=metrics["timing"]["frames_per_s"] or 0.0, warnings=run.warnings,
        tracking_fps=metrics["timing"]["tracking_frames_per_s"] or 0.0, failures=list(run.failures),
        adaptation=run.adaptation, signal=seen.signal,
    )
