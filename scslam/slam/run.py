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
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from scslam.config import Config, check_config, write_resolved_config
from scslam.datasets import Frame, Sequence, frames_found, open_from_config
from scslam.errors import ConfigError, DatasetError
from scslam.io import prepare_run_dir, write_json
from scslam.slam import threads
from scslam.slam.api import Slam, SlamResult
from scslam.slam.data_checks import skipped_warning
from scslam.slam.frontends import FrontEnd, build_front_end, front_end_warnings, release_front_end
from scslam.slam.keyframes import LOOP_FEATURE_DIR, KeyframeStore
from scslam.slam.mapping import MapSummary
from scslam.slam.observer import SlamObserver
from scslam.slam.outputs import (
    RUN_FILES,
    keyframes_json,
    loops_json,
    score_synthetic_map,
    solver_json,
    write_trajectories,
)
from scslam.slam.threads import Prefetcher
from scslam.slam.timing import STAGES, StageTimer

#: Folder of the run that holds the spilled keyframes while the run lasts.
KEYFRAME_DIR = "keyframes"
#: What ``scslam run`` printed and warned, written by the command line when the run returns.
LOG_FILE = "log.txt"

Progress = Callable[[int, int | None], Any] | None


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
        interrupted: the run was stopped by Ctrl-C (KeyboardInterrupt); every output (trajectories,
            map, report, plots) holds the frames tracked so far.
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

    def stage_shares(self) -> dict[str, float]:
        """Fraction of the total time per stage."""
        total = self.timings.get("total", 0.0)
        return {s: (self.timings.get(s, 0.0) / total if total > 0 else 0.0) for s in STAGES}


def read_frames(seq: Sequence, on_bad_frame: str = "stop",
                skipped: list[dict] | None = None) -> Iterator[tuple[int, Frame]]:
    """Yield ``(position, frame)`` for the frames of ``seq`` in order, one read at a time.

    A frame that cannot be read (corrupt or truncated image, another size than the first...:
    a :class:`DatasetError` of the reader) stops the iteration with that error when
    ``on_bad_frame`` is ``"stop"``; under ``"skip"`` it is left out and appended to ``skipped``
    as ``{"index": position, "reason": message}``.
    """
    if on_bad_frame not in ("stop", "skip"):
        raise ConfigError(f"data.on_bad_frame: expected stop or skip, got {on_bad_frame!r}")
    for i in range(len(seq)):
        try:
            frame = seq[i]
        except DatasetError as exc:
            if on_bad_frame == "stop":
                raise DatasetError(f"{exc} (frame {i} of {len(seq)})") from None
            if skipped is not None:
                skipped.append({"index": i, "reason": str(exc)})
            continue
        yield i, frame


def default_run_dir(cfg: Config) -> Path:
    """``output.dir / run_<sequence or input name>``."""
    if cfg.data.kind in ("kitti_odometry", "kitti_raw"):
        name = str(cfg.data.sequence)
    else:
        name = Path(cfg.data.root).stem or "input"
    return Path(cfg.output.dir) / ("run_" + re.sub(r"[^A-Za-z0-9_.-]+", "_", name))


@dataclass
class _Tracked:
    """What the frame loop saw: the position in the sequence of every frame handed to the
    system, the frames skipped as unreadable, the read error that stopped it, Ctrl-C."""

    positions: list[int] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    stopped: DatasetError | None = None
    interrupted: bool = False
    seconds: float = 0.0  # wall-clock seconds of the frame loop, its last flush included


def _prepare_folder(cfg: Config, out_dir: str | os.PathLike | None, overwrite: bool) -> Path:
    """The run folder, emptied of a previous run's outputs, with an empty keyframe spill."""
    from scslam.report import REPORT_FILES

    out = prepare_run_dir(out_dir if out_dir is not None else default_run_dir(cfg), overwrite=overwrite)
    for name in (*RUN_FILES, *REPORT_FILES, LOG_FILE):  # a rerun must not leave outputs of the last one behind
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(out / KEYFRAME_DIR, ignore_errors=True)
    (out / KEYFRAME_DIR).mkdir()
    return out


def _track(slam: Slam, seq: Sequence, cfg: Config, progress: Progress) -> tuple[SlamResult, _Tracked]:
    """Every readable frame of ``seq`` through ``slam`` (read ahead on a thread with
    ``runtime.prefetch``), then solved; Ctrl-C stops the reading and solves what was tracked."""
    seen = _Tracked()
    source = read_frames(seq, cfg.data.on_bad_frame, seen.skipped)
    frames = Prefetcher(source, cfg.runtime.prefetch) if cfg.runtime.prefetch else source
    start = time.perf_counter()
    try:
        try:
            while True:
                with slam.timer.stage("read"):
                    try:
                        item = next(frames, None)
                    except DatasetError as exc:  # data.on_bad_frame: stop
                        seen.stopped, item = exc, None
                if item is None:
                    break
                position, frame = item
                slam.add_frame(frame, position)
                seen.positions.append(position)
                if progress is not None:
                    progress(position + 1, len(seq))
            slam.flush()
        except KeyboardInterrupt:
            seen.interrupted = True
        finally:
            seen.seconds = time.perf_counter() - start
            if isinstance(frames, Prefetcher):
                frames.close()
        return slam.finish(flush=False), seen
    finally:
        slam.close()  # the background loop detector, also when reading or tracking failed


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
    adaptation = None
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
    slam = Slam(seq.K, front_end, cfg, size=seq.image_size, store=KeyframeStore(out / KEYFRAME_DIR), timer=timer,
                observer=observer)
    run = _Run(cfg, seq, device, slam, out, timer, {"config": config_file},
               warnings=front_end_warnings(front_end, seq.image_size))
    if adaptation is not None:
        run.adaptation = adaptation.summary()
        run.outputs["adapted_weights"] = adaptation.weights
        run.warnings.extend(adaptation.warnings)
    return run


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


def _write_map(run: _Run, result: SlamResult) -> MapSummary:
    """mesh.ply and cloud.ply, fused from the spilled keyframes with the optimised poses."""
    summary = result.write_map(run.out / "mesh.ply", run.out / "cloud.ply")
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
            map_summary: MapSummary | None, trim: Callable[[], Any]) -> tuple[dict, str | None]:
    """Scores against the ground truth (trajectories, the map of a synthetic scene), then
    metrics.json, the plots and report.md; ``(metrics, table)``."""
    from scslam.report import attempt, evaluate_run, write_run_report

    cfg, n = run.cfg, len(result.f2f)
    # a result resting on little or degenerate data says so (console, metrics.json, report.md)
    for warning in (skipped_warning(len(seen.skipped), len(seen.positions)), *result.warnings):
        if warning and warning not in run.warnings:
            run.warnings.append(warning)
    reports = (attempt(run.failures, "evaluation", evaluate_run, gt, result.f2f, result.opt, cfg.eval, stamps)
               if gt is not None and n >= 2 else None)
    map_score = (attempt(run.failures, "map scoring", score_synthetic_map, cfg, run.seq, result, gt,
                         run.outputs["mesh"], map_summary.depth_max)
                 if reports is not None and map_summary is not None else None)
    trim()
    written, metrics, table = write_run_report(
        run.out, _run_info(run, result, seen), reports, result, gt, cfg, dict(run.timer.seconds),
        run.timer.elapsed(), map_score=map_score, warnings=run.warnings, tracking_seconds=seen.seconds,
        failures=run.failures,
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
        cfg: resolved config (see :func:`~scslam.slam.settings.resolve_run_config`); ``data``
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
        A :class:`RunResult`. Ctrl-C during tracking stops reading, solves the graph of what was
        tracked and writes every output of the frames tracked so far: trajectories, map, report
        and plots (``interrupted=True``). A second Ctrl-C during those steps is not caught: the
        KeyboardInterrupt leaves this function with the files written until then (the
        trajectories first).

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
    if observer is not None:
        observer.start(run.seq.K, run.seq.image_size, run.seq.timestamps, run.seq.gt_poses)
    result, seen = _track(run.slam, run.seq, run.cfg, progress)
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
    trim()
    map_summary = None
    if result.has_map:
        with timer.stage("map"):
            map_summary = _write_map(run, result)
            trim()  # the fusion's freed volumes and meshes, before the picture ray-casts the whole mesh
            _write_mesh_view(run)
        trim()
    if observer is not None:
        observer.map(run.outputs.get("mesh"), run.outputs.get("cloud"))
    _drop_keyframes(run)
    with timer.stage("report"):
        metrics, table = _report(run, result, seen, stamps, gt, map_summary, trim)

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
        adaptation=run.adaptation,
    )
