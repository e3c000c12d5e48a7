"""A run's fused map scored against real depth (:func:`score_depth_map`): the measured depth maps
of some of the run's frames, fused with their ground-truth poses, are the reference.

1. The reference is a TSDF mesh (:class:`backend.mapping.TSDFMap`, :data:`REFERENCE_VOXEL`) of
   the ground-truth depth of up to :data:`REFERENCE_VIEWS` of the run's frames, evenly spread
   over them, with their ground-truth poses: the surfaces the camera saw, as well as the sensor
   measured them.
2. The predicted mesh is brought into the ground-truth world by the similarity ``p -> s R p + t``
   of the run's trajectory onto the ground truth (:func:`~scslam.evaluation.map_score.fit_map_alignment`).
3. Precision counts only the predicted vertices some reference view saw: in front of it, inside
   its image, on a pixel where the sensor measured a depth. A vertex behind the measured surface
   (learned depth that reaches past a wall) is seen and counts against precision; one where the
   sensor measured nothing (a window, a black screen, outside every view) is not scored. Its
   distance is the exact distance to the reference surface. Recall: area-uniform samples of the
   reference surface, each to the nearest predicted vertex.

Figures come at each of :data:`DEPTH_MAP_THRESHOLDS` (5 and 10 cm: indoor scenes). The predicted
mesh is read a chunk at a time (:data:`~scslam.evaluation.map_score.SCORE_CHUNK`) and the depth
maps one at a time; the reference volume grows with the area the views saw, not with their number.

Where the depth comes from (:func:`run_depth_views`): a 7-Scenes sequence's ``frame-*.depth.png``
beside its colour images, or, for folder input, ``data.depth``: a folder of uint16 millimetre PNGs
named as the images (``00003.png`` for ``00003.png``; frames without one are left out).
7-Scenes' Kinect depth is not registered to the colour camera; it is used with the colour
intrinsics, as the dataset's own fusion does (an offset of about a centimetre).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from collections.abc import Sequence as Seq
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from scslam.errors import DatasetError, EvaluationError
from scslam.evaluation.alignment import Alignment
from scslam.evaluation.map_score import ArrayChunks, VertexChunks, move_points
from scslam.evaluation.mesh import (
    check_mesh,
    check_points,
    fscore_from_distances,
    point_to_surface_distance,
    sample_surface,
)

#: Voxel edge of the reference TSDF (metres): fine beside the 5 cm threshold, coarse enough for a
#: room fused from 100 VGA depth maps in seconds on two cores.
REFERENCE_VOXEL = 0.02
#: Farthest measured depth fused into the reference (metres; beyond both shared depth sensors).
REFERENCE_MAX_DEPTH = 10.0
#: Most depth maps fused into the reference (evenly spread over the run's frames that have one).
REFERENCE_VIEWS = 100
#: F-score thresholds (metres) of the score against real depth; the first is the headline figure.
DEPTH_MAP_THRESHOLDS = (0.05, 0.10)
#: Points closer to a view than this (metres) are not counted as seen by it.
MIN_VIEW_DEPTH = 0.1


@dataclass(frozen=True)
class DepthView:
    """One frame with measured depth: its ``row`` in the run's trajectories, its name, and
    ``load() -> (depth (H, W) float32 metres (0 = none), image (H, W, 3) uint8 RGB or None)``."""

    row: int
    name: str
    load: Callable[[], tuple[np.ndarray, np.ndarray | None]]


@dataclass(frozen=True)
class DepthViews:
    """The frames of a run that have measured depth, with ``K (3, 3)`` of the depth maps and a
    line saying where the depth comes from."""

    views: list[DepthView]
    K: np.ndarray
    source: str

    def spread(self, count: int = REFERENCE_VIEWS) -> DepthViews:
        """At most ``count`` of the views, evenly spread (first and last kept)."""
        n = len(self.views)
        if n <= count:
            return self
        pick = np.unique(np.round(np.linspace(0, n - 1, int(count))).astype(np.int64))
        return DepthViews([self.views[i] for i in pick], self.K, self.source)


@dataclass(frozen=True)
class DepthMapEvaluation:
    """A fused mesh scored against a reference fused from measured depth (:func:`score_depth_map`).

    Attributes:
        scores: :class:`~scslam.evaluation.mesh.MeshScore` per threshold, in
            :data:`DEPTH_MAP_THRESHOLDS` order.
        alignment: :meth:`Alignment.to_dict` of the similarity that moved the mesh.
        reference: what the reference is made of (views, voxel, its vertices and triangles).
        vertices: the predicted mesh's vertices; picked: those drawn (seeded, at most
            ``samples``) for precision; scored_vertices: the drawn ones a view saw, which are scored.
        seconds: time taken.
    """

    scores: list
    alignment: dict
    reference: dict
    vertices: int
    picked: int
    scored_vertices: int
    seconds: float

    def to_dict(self) -> dict:
        """``metrics.json``'s ``map``: the first threshold's figures at the top level (as the
        synthetic score has them), every threshold's under ``at``."""
        head = self.scores[0].to_dict()
        return {
            "reference_kind": "depth", **head,
            "at": [{k: s.to_dict()[k] for k in ("threshold", "precision", "recall", "fscore")} for s in self.scores],
            "alignment": dict(self.alignment), "reference": dict(self.reference),
            "predicted": {"vertices": self.vertices, "sampled": self.picked, "seen": self.scored_vertices},
            "seconds": round(float(self.seconds), 4),
        }


def seen_mask(points: np.ndarray, T_world_cam: np.ndarray, depth: np.ndarray, K: np.ndarray,
              min_depth: float = MIN_VIEW_DEPTH) -> np.ndarray:
    """``(N,)`` bool: points ``(N, 3)`` in front of the view ``T_world_cam (4, 4)`` (beyond
    ``min_depth``), inside its ``depth (H, W)`` map, on a pixel with a measured depth (> 0)."""
    T = np.asarray(T_world_cam, np.float64)
    q = (points - T[:3, 3]) @ T[:3, :3]  # camera coordinates R^T (p - c)
    z = q[:, 2]
    ok = z > min_depth
    zs = np.where(ok, z, 1.0)
    u = np.round(K[0, 0] * q[:, 0] / zs + K[0, 2]).astype(np.int64)
    v = np.round(K[1, 1] * q[:, 1] / zs + K[1, 2]).astype(np.int64)
    H, W = depth.shape
    ok &= (u >= 0) & (u < W) & (v >= 0) & (v < H)
    idx = np.flatnonzero(ok)
    ok[idx] = depth[v[idx], u[idx]] > 0
    return ok


def fuse_reference(views: DepthViews, gt: np.ndarray, voxel: float = REFERENCE_VOXEL,
                   max_depth: float = REFERENCE_MAX_DEPTH,
                   each: Callable[[np.ndarray, np.ndarray], None] | None = None):
    """The reference mesh: ``views``' depth maps fused with their ground-truth poses ``gt[row]``
    (``gt (N, 4, 4)``, the run's rows) into a TSDF of ``voxel`` metres (4 voxels' truncation).
    ``each(T_world_cam, depth)`` is called with every view's pose and depth as it is fused.

    Returns:
        :class:`backend.mapping.MeshArrays` in the ground-truth world (metres).

    Raises:
        EvaluationError: no view, a view outside ``gt``, or nothing fused (no measured depth).
    """
    from backend.config import TSDFConfig
    from backend.errors import BackendError
    from backend.mapping import TSDFMap

    if not views.views:
        raise EvaluationError("map reference: no frame with measured depth")
    tsdf = TSDFMap(TSDFConfig(voxel_size=float(voxel), max_depth=float(max_depth), min_depth=MIN_VIEW_DEPTH,
                              truncation_voxels=4.0, initial_blocks=4096))
    K = np.asarray(views.K, np.float64)
    for view in views.views:
        if not 0 <= view.row < len(gt):
            raise EvaluationError(f"map reference: {view.name} is row {view.row}, outside the {len(gt)} ground-truth poses")
        depth, image = view.load()
        depth = np.asarray(depth, np.float32)
        if image is None:
            image = np.full(depth.shape + (3,), 200, np.uint8)
        try:
            tsdf.integrate(image, depth, K, gt[view.row])
        except BackendError as exc:
            raise EvaluationError(f"map reference: {view.name}: {exc}") from None
        if each is not None:
            each(gt[view.row], depth)
    mesh = tsdf.extract_mesh()
    tsdf.release()
    if len(mesh.faces) == 0:
        raise EvaluationError(f"map reference: the {len(views.views)} depth maps fused into no surface")
    return mesh


def score_depth_map(
    mesh_vertices: np.ndarray | VertexChunks, views: DepthViews, gt: np.ndarray, alignment: Alignment,
    thresholds: Seq[float] = DEPTH_MAP_THRESHOLDS, samples: int = 100_000, seed: int = 0,
    voxel: float = REFERENCE_VOXEL, keep_reference: bool = False,
) -> tuple[DepthMapEvaluation, object | None]:
    """Score a run's fused mesh against the reference fused from measured depth (module docstring).

    Args:
        mesh_vertices: ``(V, 3)`` vertices of the run's mesh in the run's frame, or
            :class:`~scslam.evaluation.map_score.VertexChunks` of them (a PLY file, chunk by chunk).
        views: the frames with measured depth (:func:`run_depth_views`); spread to
            :data:`REFERENCE_VIEWS` of them.
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam`` of the run's rows.
        alignment: the run's frame onto the ground truth (``p -> s R p + t``).
        thresholds: F-score thresholds in metres.
        samples: points sampled on the reference surface, and the most predicted vertices drawn
            (seeded) for precision.
        voxel: the reference's voxel edge in metres.
        keep_reference: also return the reference mesh (for the picture); else None with it.

    Returns:
        ``(evaluation, reference MeshArrays or None)``.

    Raises:
        EvaluationError: no view, no measured surface, an empty mesh, or bad inputs.
    """
    t0 = time.perf_counter()
    mesh_vertices, gt, ths, n = _checked_inputs(mesh_vertices, gt, thresholds)
    views = views.spread()
    A, t = float(alignment.scale) * np.asarray(alignment.rotation, np.float64), np.asarray(alignment.translation)
    rng = np.random.default_rng(seed)
    pick = None if n <= samples else np.sort(rng.choice(n, size=int(samples), replace=False))
    seen = _SeenVertices(_drawn_vertices(mesh_vertices, n, pick, A, t), np.asarray(views.K, np.float64))
    ref = fuse_reference(views, gt, voxel, each=seen.mark)
    ref_v, ref_f = check_mesh(ref.vertices, ref.faces, "reference mesh")
    pred_to_ref = point_to_surface_distance(seen.pred[seen.seen], ref_v, ref_f)
    ref_points = sample_surface(ref_v, ref_f, samples, seed)
    ref_to_pred = _nearest_vertex_distances(mesh_vertices, A, t, ref_points)
    scores = [fscore_from_distances(pred_to_ref, ref_to_pred, th) for th in ths]
    reference = {
        "source": views.source, "views": len(views.views), "voxel_m": float(voxel),
        "max_depth_m": REFERENCE_MAX_DEPTH, "vertices": int(len(ref_v)), "triangles": int(len(ref_f)),
        "samples": int(len(ref_points)),
    }
    evaluation = DepthMapEvaluation(scores, alignment.to_dict(), reference, n, len(seen.seen), int(seen.seen.sum()),
                                    time.perf_counter() - t0)
    return evaluation, (ref if keep_reference else None)


def _checked_inputs(mesh_vertices: np.ndarray | VertexChunks, gt: np.ndarray, thresholds: Seq[float],
                    ) -> tuple[VertexChunks, np.ndarray, list[float], int]:
    """``(vertex chunks, gt as float64, thresholds as floats, vertex count)`` of
    :func:`score_depth_map`, once checked.

    Raises:
        EvaluationError: bad vertices, poses that are not ``(N, 4, 4)``, no or non-positive
            thresholds, or a mesh without vertices.
    """
    if isinstance(mesh_vertices, np.ndarray) or not hasattr(mesh_vertices, "count"):
        mesh_vertices = ArrayChunks(check_points(mesh_vertices, "predicted mesh vertices"))
    gt = np.asarray(gt, np.float64)
    if gt.ndim != 3 or gt.shape[1:] != (4, 4):
        raise EvaluationError(f"map score: expected (N, 4, 4) ground-truth poses, got shape {gt.shape}")
    ths = [float(t) for t in thresholds]
    if not ths or not all(math.isfinite(t) and t > 0 for t in ths):
        raise EvaluationError(f"map score: expected positive thresholds in metres, got {list(thresholds)}")
    n = int(mesh_vertices.count)
    if n == 0:
        raise EvaluationError("map score: the mesh has no vertices")
    return mesh_vertices, gt, ths, n


def _drawn_vertices(mesh_vertices: VertexChunks, n: int, pick: np.ndarray | None, A: np.ndarray,
                    t: np.ndarray) -> np.ndarray:
    """Pass 1 over the mesh: the vertices drawn for precision (``pick``; all with None), moved
    into the ground truth by ``p -> A p + t``. Raises EvaluationError when the chunks do not
    hold the ``n`` vertices announced."""
    parts, start = [], 0
    for chunk in mesh_vertices:
        chunk = check_points(chunk, "predicted mesh vertices")
        stop = start + len(chunk)
        if pick is not None:
            lo, hi = np.searchsorted(pick, [start, stop])
            chunk = chunk[pick[lo:hi] - start]
        parts.append(move_points(chunk, A, t))
        start = stop
    if start != n:
        raise EvaluationError(f"map score: {start} vertices read of the {n} announced")
    return np.concatenate(parts)


class _SeenVertices:
    """Which of the drawn vertices ``pred`` some reference view saw (:func:`seen_mask`), marked
    view by view while the reference is fused."""

    def __init__(self, pred: np.ndarray, K: np.ndarray) -> None:
        self.pred, self.K = pred, K
        self.seen = np.zeros(len(pred), dtype=bool)

    def mark(self, T: np.ndarray, depth: np.ndarray) -> None:
        """Mark the vertices not yet seen that the view ``T_world_cam`` with ``depth`` sees."""
        todo = np.flatnonzero(~self.seen)
        self.seen[todo[seen_mask(self.pred[todo], T, depth, self.K)]] = True


def _nearest_vertex_distances(mesh_vertices: VertexChunks, A: np.ndarray, t: np.ndarray,
                              ref_points: np.ndarray) -> np.ndarray:
    """Pass 2 over the mesh: each reference point's distance to its nearest moved vertex."""
    from scipy.spatial import cKDTree

    ref_to_pred = np.full(len(ref_points), np.inf)
    for chunk in mesh_vertices:
        moved = move_points(check_points(chunk, "predicted mesh vertices"), A, t)
        if len(moved):
            np.minimum(ref_to_pred, cKDTree(moved).query(ref_points, k=1)[0], out=ref_to_pred)
    return ref_to_pred


def _read_mm_png(path: Path) -> np.ndarray:
    from scslam.datasets.sevenscenes import read_depth_png

    return read_depth_png(path)


def folder_depth_views(files: Seq[Path], rows_to_index: Seq[int], depth_dir: Path, K_native: np.ndarray,
                       native_size: tuple[int, int]) -> DepthViews:
    """The frames of a folder input with a depth map in ``depth_dir`` (uint16 millimetre PNGs named
    as the images: ``<stem>.png``). ``rows_to_index[r]`` is the image of the run's row ``r``;
    ``K_native`` the intrinsics of the images at ``native_size (W, H)`` (scaled to the depth maps').

    Raises:
        DatasetError: ``depth_dir`` is not a folder, or no image of the run has a depth map there.
    """
    depth_dir = Path(depth_dir)
    if not depth_dir.is_dir():
        raise DatasetError(f"{depth_dir}: folder not found (data.depth: depth PNGs named as the images)")
    have = {p.stem: p for p in depth_dir.glob("*.png")}
    views = []
    for row, index in enumerate(rows_to_index):
        image_path = Path(files[index])
        path = have.get(image_path.stem)
        if path is not None:
            views.append(DepthView(row, image_path.name, _folder_loader(path, image_path)))
    if not views:
        raise DatasetError(f"{depth_dir}: none of the run's {len(rows_to_index)} images has a depth PNG of its name")
    depth0 = views[0].load()[0]
    h, w = depth0.shape
    W, H = native_size
    K = np.asarray(K_native, np.float64).copy()
    K[0] *= w / W
    K[1] *= h / H
    return DepthViews(views, K, f"depth PNGs (mm) in {depth_dir}")


def _folder_loader(depth_path: Path, image_path: Path) -> Callable[[], tuple[np.ndarray, np.ndarray | None]]:
    def load() -> tuple[np.ndarray, np.ndarray | None]:
        from scslam.datasets.base import read_rgb, resize_image

        depth = _read_mm_png(depth_path)
        image = read_rgb(image_path)
        h, w = depth.shape
        return depth, resize_image(image, (w, h))

    return load


def sevenscenes_depth_views(folder: Path, rows_to_index: Seq[int]) -> DepthViews:
    """The frames of a 7-Scenes sequence folder (each has a ``.depth.png``), read at their native size."""
    from scslam.datasets.sevenscenes import SevenScenes

    native = SevenScenes(folder)
    if not native.has_depth:
        raise DatasetError(f"{folder}: no frame-*.depth.png beside the colour images")

    def loader(index: int) -> Callable[[], tuple[np.ndarray, np.ndarray | None]]:
        def load() -> tuple[np.ndarray, np.ndarray | None]:
            frame = native[index]
            return frame.depth, frame.image

        return load

    views = [DepthView(row, f"frame {index}", loader(index)) for row, index in enumerate(rows_to_index)]
    return DepthViews(views, native.K, f"7-Scenes Kinect depth in {folder}")


def run_depth_views(kind: str, seq, positions: Seq[int], depth_dir: str = "") -> DepthViews | None:
    """The measured depth of a run's frames, or None when its input has none.

    Args:
        kind: ``data.kind``; ``7scenes`` reads the sequence's own depth, ``folder`` the PNGs in
            ``depth_dir`` (``data.depth``; "" = none).
        seq: the run's :class:`~scslam.datasets.Sequence` (a view of a reader, or the reader).
        positions: ``(N,)`` each trajectory row's position in ``seq``.
    """
    from scslam.datasets import SubSequence

    rows_to_index = [int(p) for p in positions]
    base = seq
    while isinstance(base, SubSequence):  # a view of a view: positions in the reader itself
        rows_to_index = [int(base.indices[i]) for i in rows_to_index]
        base = base.parent
    if kind == "7scenes" and getattr(base, "has_depth", False):
        return sevenscenes_depth_views(base.folder, rows_to_index)
    if kind == "folder" and depth_dir and hasattr(base, "files"):
        return folder_depth_views(base.files, rows_to_index, Path(depth_dir), base.K_native, base.native_size)
    return None
