"""What a run writes beside the library's files (:mod:`scslam.slam.outputs`): the names of a run
folder's files, the partial trajectory kept while a run tracks, the batch solver's figures for
``metrics.json``, and the score of the map (:func:`score_map`): against the scene of a synthetic
sequence, or against the measured depth of a real one (7-Scenes, folder input with
``data.depth``) with a picture of both.

Every file is written atomically (:mod:`scslam.io`, :mod:`scslam.trajectory`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from scslam.app.settings import mesh_eval_settings
from scslam.config import Config
from scslam.datasets import Sequence
from scslam.errors import DatasetError
from scslam.slam.frontends import read_depth_png
from scslam.slam.system import Solution

#: The map beside the reference it was scored against (:func:`score_depth_map_of_run`).
MAP_COMPARISON_FILE = "map_vs_reference.png"
#: Files :func:`scslam.slam.run.run_slam` writes besides the report's (:data:`scslam.report.REPORT_FILES`).
RUN_FILES = (
    "config.yaml", "trajectory_f2f.txt", "trajectory_opt.txt", "trajectory_f2f.tum", "trajectory_opt.tum",
    "ground_truth.txt", "ground_truth.tum", "keyframes.json", "loops.json", "mesh.ply", "cloud.ply",
    MAP_COMPARISON_FILE,
)


#: The frame-to-frame trajectory of the frames tracked so far (KITTI and TUM), rewritten every
#: ``run.partial_every`` frames while a run tracks: what a run killed outright (SIGKILL, a power
#: cut) keeps. Removed once the run's trajectories are written.
PARTIAL_FILES = ("trajectory_f2f.partial.txt", "trajectory_f2f.partial.tum")


def score_synthetic_map(
    cfg: Config, seq: Sequence, sol: Solution, gt: np.ndarray, mesh_path: Path, depth_max: float,
) -> dict | None:
    """The mesh F-score against the scene of a synthetic sequence (``scene.ply`` beside its
    images, see :func:`scslam.synth.synthesize_sequence`), for ``metrics.json``'s ``map``.

    The mesh is moved into the ground-truth world by the ``eval.align`` similarity of the
    optimised trajectory onto ``gt`` (``(N, 4, 4)``), fitted to positions and orientations
    (:func:`scslam.evaluation.map_score.fit_map_alignment`); the reference is what the fused keyframes
    saw of the scene (their ground-truth poses and depth maps, up to the map's fusion depth
    ``depth_max``, in run units).

    Returns:
        :meth:`scslam.evaluation.map_score.MeshEvaluation.to_dict` plus ``scene``, ``{"scene", "error"}``
        when it cannot be scored (nothing of the scene visible, a depth map missing), or None for
        a sequence without a scene mesh.
    """
    from scslam.datasets import SubSequence
    from scslam.datasets.kitti_odometry import sequence_name
    from scslam.errors import EvaluationError
    from scslam.evaluation.map_score import (
        fit_map_alignment,
        mesh_vertex_chunks,
        score_synthetic_mesh,
    )
    from scslam.evaluation.mesh import read_mesh

    if cfg.data.kind != "kitti_odometry":
        return None
    seq_dir = Path(cfg.data.root) / "sequences" / sequence_name(cfg.data.sequence)
    scene, depth_dir = seq_dir / "scene.ply", seq_dir / f"depth_{cfg.data.camera}"
    base, index = (seq.parent, seq.indices) if isinstance(seq, SubSequence) else (seq, range(len(seq)))
    files = getattr(base, "files", None)
    if not scene.is_file() or not depth_dir.is_dir() or files is None:
        return None
    threshold, samples = mesh_eval_settings(cfg)
    fused = sol.keyframes[:: max(1, int(cfg.tsdf.every))]
    poses = gt[[k.frame for k in fused]]
    depths = (read_depth_png(depth_dir / f"{files[index[k.frame]].stem}.png", seq.image_size) for k in fused)
    medians = [k.depth_median for k in fused if math.isfinite(k.depth_median) and k.depth_median > 0]
    try:
        alignment = fit_map_alignment(gt, sol.opt, cfg.eval.align, float(np.median(medians)) if medians else 1.0)
        # the score uses the mesh's vertices only, read from the file a chunk at a time
        vertices = mesh_vertex_chunks(mesh_path)
        scene_v, scene_f = read_mesh(scene)
        result = score_synthetic_mesh(
            vertices, np.empty((0, 3), np.int64), scene_v, scene_f, poses, depths, seq.K, alignment,
            float(depth_max) * alignment.scale, threshold=threshold, samples=samples, seed=cfg.runtime.seed,
        ).to_dict()
    except (EvaluationError, DatasetError) as exc:  # a run's outputs stand without the score; say why
        return {"scene": str(scene), "error": str(exc)}
    return {"scene": str(scene), **result}


#: Size ``(W, H)`` of each of its three panels.
MAP_COMPARISON_PANEL = (480, 360)


def score_map(
    cfg: Config, seq: Sequence, sol: Solution, gt: np.ndarray, positions: np.ndarray, mesh_path: Path,
    depth_max: float,
) -> dict | None:
    """``metrics.json``'s ``map``: :func:`score_synthetic_map` for a synthetic sequence, else
    :func:`score_depth_map_of_run` where the input has measured depth; None when neither.
    ``positions (N,)``: each trajectory row's position in ``seq``."""
    synthetic = score_synthetic_map(cfg, seq, sol, gt, mesh_path, depth_max)
    if synthetic is not None:
        return synthetic
    return score_depth_map_of_run(cfg, seq, sol, gt, positions, mesh_path)


def _map_arm(sol: Solution) -> float:
    """The median keyframe depth (run units): how far the map lies from the cameras."""
    medians = [k.depth_median for k in sol.keyframes if math.isfinite(k.depth_median) and k.depth_median > 0]
    return float(np.median(medians)) if medians else 1.0


def score_depth_map_of_run(cfg: Config, seq: Sequence, sol: Solution, gt: np.ndarray, positions: np.ndarray,
                           mesh_path: Path) -> dict | None:
    """The mesh scored against the input's measured depth fused with the ground-truth poses
    (:func:`scslam.evaluation.map_reference.score_depth_map`), and :data:`MAP_COMPARISON_FILE`
    beside the mesh (its name under ``image``; a picture that fails is named under
    ``image_error``). None when the input has no measured depth; ``{"reference_kind", "error"}``
    when it cannot be scored."""
    from backend.errors import BackendError
    from backend.mesh_image import write_mesh_comparison
    from scslam.errors import EvaluationError
    from scslam.evaluation.map_reference import DEPTH_MAP_THRESHOLDS, run_depth_views, score_depth_map
    from scslam.evaluation.map_score import fit_map_alignment, mesh_vertex_chunks

    try:
        views = run_depth_views(cfg.data.kind, seq, positions, cfg.data.depth)
        if views is None:
            return None
        _, samples = mesh_eval_settings(cfg)
        alignment = fit_map_alignment(gt, sol.opt, cfg.eval.align, _map_arm(sol))
        evaluation, reference = score_depth_map(mesh_vertex_chunks(mesh_path), views, gt, alignment,
                                                samples=samples, seed=cfg.runtime.seed, keep_reference=True)
    except (EvaluationError, DatasetError) as exc:  # a run's outputs stand without the score; say why
        return {"reference_kind": "depth", "error": " ".join(str(exc).split())}
    result = evaluation.to_dict()
    # the picture looks down the ground truth's up: the cameras' mean "up" (-y) axis
    up = -np.asarray(gt)[:, :3, 1].mean(axis=0)
    try:
        png = write_mesh_comparison(
            (reference.vertices, reference.faces, reference.colors), mesh_path,
            mesh_path.parent / MAP_COMPARISON_FILE, alignment.scale * np.asarray(alignment.rotation),
            np.asarray(alignment.translation), thresholds=DEPTH_MAP_THRESHOLDS[:2], size=MAP_COMPARISON_PANEL,
            up=tuple(up / max(np.linalg.norm(up), 1e-12)))
        result["image"] = png.name
    except BackendError as exc:  # the figures stand without the picture
        result["image_error"] = " ".join(str(exc).split())
    return result


def solver_json(sol: Solution) -> dict | None:
    """The batch solver's figures (``metrics.json``'s ``run.solver``), None when nothing was solved."""
    s = sol.summary
    return None if s is None else {
        "method": s.method, "iterations": s.iterations, "initial_error": s.initial_error,
        "final_error": s.final_error, "seconds": s.seconds,
    }
