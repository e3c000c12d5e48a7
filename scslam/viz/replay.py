"""``scslam view``: a finished run folder logged to Rerun again, from its files, so that runs made
without ``--record`` can be seen too.

What a run folder gives (:mod:`scslam.slam.outputs`): both trajectories with the sequence's times
(``trajectory_{f2f,opt}.tum``), ``keyframes.json`` (frames and both poses of every keyframe),
``loops.json`` (every verified candidate, used or not), ``ground_truth.txt``, ``mesh.ply`` /
``cloud.ply``, ``config.yaml`` (from which the sequence is opened again for its intrinsics and
images, when it is still where it was) and, with ``run.keep_keyframes``, each keyframe's image
and depth in ``keyframes/kf_NNNNNN.npz``. Entities and timelines are those of a live run
(:mod:`scslam.viz.observer`); the graph updates between keyframes are not in the files, so the
optimised path appears whole at the end.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from scslam.config import VizConfig
from scslam.errors import DatasetError, OutputError, ScslamError


def _read_json(path: Path) -> dict | None:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise OutputError(f"{path}: not a readable JSON file ({exc})") from None


def _records(path: Path, key: str, integers: tuple[str, ...], poses: tuple[str, ...] = ()) -> list[dict]:
    """The ``key`` list of a run's JSON file (``keyframes.json``, ``loops.json``): each record a
    mapping with the integer fields ``integers`` and the 4x4 matrices ``poses``; [] when the file
    is absent; OutputError naming the file and the record when it holds anything else."""
    doc = _read_json(path)
    if doc is None:
        return []
    records = doc.get(key) if isinstance(doc, dict) else None
    if not isinstance(records, list):
        raise OutputError(f"{path}: expected an object with a list {key!r}, as scslam run writes it")
    for n, rec in enumerate(records):
        if not isinstance(rec, dict):
            raise OutputError(f"{path}: {key}[{n}] is not an object")
        for field in integers:
            value = rec.get(field)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
                raise OutputError(f"{path}: {key}[{n}] has no integer {field!r}")
        for field in poses:
            try:
                T = np.asarray(rec.get(field), dtype=np.float64)
            except (TypeError, ValueError):
                T = np.zeros(0)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise OutputError(f"{path}: {key}[{n}] has no 4x4 pose {field!r}")
    return records


def _tracked_pose(kf: dict) -> np.ndarray:
    """A ``keyframes.json`` record's tracked pose (``T_world_cam_tracked``), or its
    frame-to-frame one where a run folder has no finite 4x4 tracked pose."""
    try:
        T = np.asarray(kf.get("T_world_cam_tracked"), dtype=np.float64)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        T = np.asarray(kf["T_world_cam_f2f"], dtype=np.float64)
    return T


def _trajectories(run: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(timestamps (N,), f2f (N, 4, 4), opt (N, 4, 4))`` of a run folder."""
    from scslam.trajectory import read_kitti_poses, read_tum

    f2f_tum, opt_tum = run / "trajectory_f2f.tum", run / "trajectory_opt.tum"
    if f2f_tum.is_file() and opt_tum.is_file():
        stamps, f2f = read_tum(f2f_tum)
        _, opt = read_tum(opt_tum)
    elif (run / "trajectory_f2f.txt").is_file() and (run / "trajectory_opt.txt").is_file():
        f2f, opt = read_kitti_poses(run / "trajectory_f2f.txt"), read_kitti_poses(run / "trajectory_opt.txt")
        stamps = np.arange(len(f2f), dtype=np.float64)
    else:
        raise OutputError(f"{run}: no trajectory_f2f/opt files: not a run folder of scslam run (or it tracked nothing)")
    if len(f2f) != len(opt):
        raise OutputError(f"{run}: trajectory_f2f has {len(f2f)} poses but trajectory_opt {len(opt)}")
    return stamps, f2f, opt


def _sequence(run: Path, warnings: list[str]) -> Any:
    """The run's sequence, opened again from its ``config.yaml`` (None, with a warning, when it
    cannot be)."""
    from scslam.config import load_config
    from scslam.datasets import open_from_config

    if not (run / "config.yaml").is_file():
        warnings.append(f"{run / 'config.yaml'}: missing, so no images and no camera intrinsics")
        return None
    try:
        return open_from_config(load_config([run / "config.yaml"]).data)
    except ScslamError as exc:
        warnings.append(f"the run's sequence cannot be opened again, so no images ({' '.join(str(exc).split())})")
        return None


def _depth_of(run: Path, kf_id: int) -> tuple[np.ndarray | None, np.ndarray | None]:
    path = run / "keyframes" / f"kf_{kf_id:06d}.npz"
    if not path.is_file():
        return None, None
    with np.load(path) as data:
        return data["image"], data["depth"]


def replay_run(run_dir: str | os.PathLike, record: str | os.PathLike | None = None, viewer: bool = False,
               config: VizConfig | None = None, images: bool = True) -> dict:
    """Log the run folder ``run_dir`` to ``record`` (``.rrd``) and/or a viewer.

    Args:
        images: read the sequence again for its images (when it is still there).

    Returns:
        ``{"frames", "keyframes", "loops", "map": "mesh"|"cloud"|None, "warnings": [...]}``.

    Raises:
        OutputError: not a run folder, unreadable files; VizError: rerun-sdk missing.
    """
    from scslam.viz.observer import RerunObserver, default_blueprint
    from scslam.viz.stream import import_rerun, open_stream

    import_rerun("scslam view")  # the missing extra before anything else
    run = Path(run_dir)
    if not run.is_dir():
        raise OutputError(f"scslam view {run}: no such folder")
    cfg = config or VizConfig()
    warnings: list[str] = []
    files = _read_run(run, warnings)
    stream = open_stream("scslam", record=record, viewer=viewer, memory_limit=cfg.memory_limit,
                         blueprint=default_blueprint())
    observer = RerunObserver(stream, cfg, rate=False)
    try:
        if files.seq is not None:
            observer.start(files.seq.K, files.seq.image_size, None, files.gt)
        else:
            observer.gt = files.gt
        _replay_frames(observer, run, files, cfg, images, warnings)
        observer.solved(SimpleNamespace(
            f2f=files.f2f, opt=files.opt,
            keyframe_poses={int(k["id"]): np.asarray(k["T_world_cam_opt"], dtype=np.float64)
                            for k in files.kf_records},
            loops=[SimpleNamespace(candidate=SimpleNamespace(i=int(r["i"]), j=int(r["j"])), used=bool(r.get("used")))
                   for r in files.loop_records],
        ))
        shown = _replay_map(observer, run, cfg, warnings)
    finally:
        observer.close()
    return {"frames": len(files.f2f), "keyframes": len(files.keyframes), "loops": len(files.loop_records),
            "map": shown, "warnings": warnings}


def _read_run(run: Path, warnings: list[str]) -> SimpleNamespace:
    """What :func:`replay_run` shows of ``run``: ``stamps``, ``f2f``, ``opt``, ``kf_records``,
    ``loop_records``, ``gt`` (or None), ``seq`` (or None), ``keyframes`` by frame and
    ``loops_at`` by query frame; appends to ``warnings`` what will be missing."""
    from scslam.trajectory import read_kitti_poses

    stamps, f2f, opt = _trajectories(run)
    kf_records = _records(run / "keyframes.json", "keyframes", ("frame", "id"), ("T_world_cam_f2f", "T_world_cam_opt"))
    loop_records = _records(run / "loops.json", "loops", ("frame_j", "i", "j"))
    kf_doc = _read_json(run / "keyframes.json") or {}
    gt = read_kitti_poses(run / "ground_truth.txt") if (run / "ground_truth.txt").is_file() else None
    seq = _sequence(run, warnings)
    if seq is not None and len(seq) != len(f2f) and not (isinstance(kf_doc, dict) and kf_doc.get("skipped_frames")):
        warnings.append(f"the sequence now has {len(seq)} frames, the run {len(f2f)}: images from the first ones")
    keyframes = {int(k["frame"]): k for k in kf_records}
    loops_at: dict[int, list[dict]] = {}
    for rec in loop_records:
        loops_at.setdefault(int(rec["frame_j"]), []).append(rec)
    if not (run / "keyframes").is_dir() and keyframes:
        warnings.append("no keyframe depth: the run did not keep its keyframes (run.keep_keyframes: true keeps them)")
    return SimpleNamespace(stamps=stamps, f2f=f2f, opt=opt, kf_records=kf_records, loop_records=loop_records, gt=gt,
                           seq=seq, keyframes=keyframes, loops_at=loops_at)


def _replay_frames(observer: Any, run: Path, files: SimpleNamespace, cfg: VizConfig, images: bool,
                   warnings: list[str]) -> None:
    """Every frame in order: its f2f pose (and every ``image_every``-th image while the sequence
    reads), at keyframes their depth, and the loops whose query it is."""
    seq, keyframes = files.seq, files.keyframes
    read_images = images and seq is not None and cfg.image_every > 0
    for i in range(len(files.f2f)):
        image = None
        if read_images and i % cfg.image_every == 0 and i < len(seq):
            try:
                image = seq[i].image
            except DatasetError as exc:
                warnings.append(f"frame {i}: {exc}; no more images")
                read_images = False
        # the files keep the tracked chain of the keyframes only: PoseNet's stands in for a frame's
        observer.frame(i, float(files.stamps[i]), image, files.f2f[i], T_world_posenet=files.f2f[i],
                       keyframe=i in keyframes, residual=None)
        kf = keyframes.get(i)
        if kf is not None:
            T = _tracked_pose(kf)
            observer.kf_tracked[int(kf["id"])] = T
            _, depth = _depth_of(run, int(kf["id"]))
            if depth is not None:
                observer.log_depth(T, depth)
            observer.log_keyframes()
        for rec in files.loops_at.get(i, []):
            observer.add_loop(int(rec["i"]), int(rec["j"]), bool(rec.get("used", rec.get("accepted"))))


def _replay_map(observer: Any, run: Path, cfg: VizConfig, warnings: list[str]) -> str | None:
    """Log the run's mesh or cloud as ``cfg.map`` asks; returns which was shown (None: none)."""
    if cfg.map == "none":
        return None
    path = run / ("mesh.ply" if cfg.map == "mesh" else "cloud.ply")
    if not path.is_file():
        warnings.append(f"{path}: missing, so no map")
        return None
    observer.log_map(path, cfg.map)
    return cfg.map
