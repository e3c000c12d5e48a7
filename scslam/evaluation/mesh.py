"""Mesh quality against a scene's true geometry: accuracy, completeness and F-score.

For a distance threshold ``tau`` (metres):

- *precision*: share of predicted points within ``tau`` of the reference,
- *recall*: share of reference points within ``tau`` of the prediction,
- *F-score*: their harmonic mean ``2 P R / (P + R)``,
- *accuracy* / *completeness*: mean (and median) of those two sets of distances.

:func:`mesh_fscore` scores two point sets by nearest neighbours. On a synthetic run,
:func:`score_synthetic_mesh` scores the fused mesh against the scene's mesh:

1. the reference is :func:`sample_surface` of the scene mesh near the keyframes (area-uniform,
   seeded), kept only where :func:`visible_points` says a keyframe saw it (in front of the
   camera, inside the image, within the map's fusion depth, and not occluded: its depth agrees
   with the ground-truth depth map there), so completeness measures what the camera could map;
2. the predicted mesh is brought into the ground-truth world by the similarity
   ``p -> s R p + t`` of the run's trajectory onto the ground truth, fitted to the camera
   positions and orientations (:func:`fit_map_alignment`);
3. precision uses the exact distance of each predicted vertex to the scene's surface (so it does
   not depend on how densely the scene is sampled), recall the distance of each reference point
   to the nearest predicted vertex (a TSDF mesh's vertices lie a fraction of a voxel apart).

Moving objects are not part of a synthetic scene's mesh: where the map holds them they count
against precision, and the parts of the scene they hide are not in the reference.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from scslam.errors import EvaluationError
from scslam.evaluation.alignment import (
    Alignment,
    check_pose_pair,
    fit_alignment,
    umeyama,
)

#: Default F-score threshold in metres (street scenes).
DEFAULT_THRESHOLD = 0.5
#: Default number of points sampled on the scene mesh (before the visibility filter).
DEFAULT_SAMPLES = 100_000
#: A reference point agrees with a depth map when its depth lies within the depths of the 2x2
#: pixels around its projection, widened by ``abs + rel * depth`` metres.
DEPTH_TOLERANCE_ABS = 0.05
DEPTH_TOLERANCE_REL = 0.01
#: Points closer to a camera than this (metres) are not counted as seen by it.
MIN_VIEW_DEPTH = 0.1


@dataclass(frozen=True)
class MeshScore:
    """Precision, recall and F-score at ``threshold``, with the distances behind them.

    Attributes:
        accuracy, accuracy_median: mean and median distance of the predicted points to the
            reference (NaN when the prediction is empty).
        completeness, completeness_median: mean and median distance of the reference points to
            the prediction (inf when the prediction is empty).
        precision, recall, fscore: fractions in ``[0, 1]``.
        threshold: the distance threshold, in the units of the points.
        counts: ``predicted``, ``reference``, ``predicted_within``, ``reference_within``.
    """

    accuracy: float
    completeness: float
    accuracy_median: float
    completeness_median: float
    precision: float
    recall: float
    fscore: float
    threshold: float
    counts: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready figures (NaN and inf written as null)."""

        def num(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {
            "threshold": float(self.threshold), "precision": float(self.precision), "recall": float(self.recall),
            "fscore": float(self.fscore), "accuracy": num(self.accuracy), "accuracy_median": num(self.accuracy_median),
            "completeness": num(self.completeness), "completeness_median": num(self.completeness_median),
            "counts": {k: int(v) for k, v in self.counts.items()},
        }


def _check_points(points: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise EvaluationError(f"{what}: expected (N, 3) points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise EvaluationError(f"{what}: points hold NaN or Inf")
    return p


def _check_threshold(threshold: float) -> float:
    t = float(threshold)
    if not (math.isfinite(t) and t > 0):
        raise EvaluationError(f"mesh threshold: expected a positive distance, got {threshold!r}")
    return t


def fscore_from_distances(pred_to_ref: np.ndarray, ref_to_pred: np.ndarray, threshold: float) -> MeshScore:
    """A :class:`MeshScore` from the two sets of distances.

    Args:
        pred_to_ref: ``(N,)`` distance of each predicted point to the reference (N may be 0).
        ref_to_pred: ``(M,)`` distance of each reference point to the prediction (M >= 1; inf
            where there is no prediction).
        threshold: distance at which a point counts as matched (``<=``).

    Raises:
        EvaluationError: no reference distances, a bad threshold, NaN or negative distances.
    """
    t = _check_threshold(threshold)
    a = np.asarray(pred_to_ref, dtype=np.float64).ravel()
    c = np.asarray(ref_to_pred, dtype=np.float64).ravel()
    if c.size == 0:
        raise EvaluationError("mesh score: the reference holds no points")
    for what, d in (("predicted-to-reference", a), ("reference-to-predicted", c)):
        if np.isnan(d).any() or (d < 0).any():
            raise EvaluationError(f"mesh score: {what} distances hold NaN or negative values")
    pred_in, ref_in = int(np.count_nonzero(a <= t)), int(np.count_nonzero(c <= t))
    precision = pred_in / a.size if a.size else 0.0
    recall = ref_in / c.size
    f = 2.0 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return MeshScore(
        accuracy=float(a.mean()) if a.size else math.nan, completeness=float(c.mean()),
        accuracy_median=float(np.median(a)) if a.size else math.nan, completeness_median=float(np.median(c)),
        precision=precision, recall=recall, fscore=f, threshold=t,
        counts={"predicted": int(a.size), "reference": int(c.size), "predicted_within": pred_in,
                "reference_within": ref_in},
    )


def mesh_fscore(pred_points: np.ndarray, ref_points: np.ndarray, threshold: float = DEFAULT_THRESHOLD) -> MeshScore:
    """Score predicted points against reference points by nearest neighbours (``cKDTree``).

    Point-to-point distances overstate the error by up to the sampling spacing of the other
    set: sample both much more densely than ``threshold``, or measure the distances to a
    surface (:func:`point_to_surface_distance`) and use :func:`fscore_from_distances`.

    Args:
        pred_points: ``(N, 3)`` predicted points (mesh vertices or samples; N may be 0).
        ref_points: ``(M, 3)`` reference points, M >= 1, same units and frame.
        threshold: match distance (metres for a metric reference).

    Returns:
        A :class:`MeshScore`.

    Raises:
        EvaluationError: bad shapes, NaN, an empty reference or a non-positive threshold.
    """
    from scipy.spatial import cKDTree

    pred = _check_points(pred_points, "predicted points")
    ref = _check_points(ref_points, "reference points")
    if len(ref) == 0:
        raise EvaluationError("mesh score: the reference holds no points")
    pred_to_ref = cKDTree(ref).query(pred, k=1)[0] if len(pred) else np.zeros(0)
    ref_to_pred = cKDTree(pred).query(ref, k=1)[0] if len(pred) else np.full(len(ref), np.inf)
    return fscore_from_distances(pred_to_ref, ref_to_pred, threshold)


def _check_mesh(vertices: np.ndarray, triangles: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    v = _check_points(vertices, f"{what} vertices")
    f = np.asarray(triangles)
    if f.ndim != 2 or f.shape[1] != 3 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise EvaluationError(f"{what}: expected (F, 3) integer triangles, got {f.dtype} {f.shape}")
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        raise EvaluationError(f"{what}: triangle indices outside its {len(v)} vertices")
    return v, f.astype(np.int64, copy=False)


def point_to_surface_distance(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Exact distance of each point to a triangle mesh (open3d ``RaycastingScene``).

    Args:
        points: ``(N, 3)``.
        vertices: ``(V, 3)``; triangles: ``(F, 3)`` vertex indices.

    Returns:
        ``(N,)`` float64 distances (inf everywhere for a mesh without triangles). Computed in
        float32 about the points' centroid, so large world coordinates keep their precision.
    """
    import open3d as o3d

    p = _check_points(points, "points")
    v, f = _check_mesh(vertices, triangles, "mesh")
    if len(f) == 0:
        return np.full(len(p), np.inf)
    if len(p) == 0:
        return np.zeros(0)
    origin = p.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.ascontiguousarray(v - origin, dtype=np.float32)),
        o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)),
    )
    query = o3d.core.Tensor(np.ascontiguousarray(p - origin, dtype=np.float32))
    return scene.compute_distance(query).numpy().astype(np.float64)


def sample_surface(vertices: np.ndarray, triangles: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """``count`` points spread uniformly over a mesh's area, the same for the same ``seed``.

    Args:
        vertices: ``(V, 3)``; triangles: ``(F, 3)``.

    Returns:
        ``(count, 3)`` float64 points.

    Raises:
        EvaluationError: a mesh without area or ``count < 1``.
    """
    v, f = _check_mesh(vertices, triangles, "mesh")
    if int(count) < 1:
        raise EvaluationError(f"sample_surface: expected a count >= 1, got {count}")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = float(area.sum())
    if not total > 0:
        raise EvaluationError("sample_surface: the mesh has no area")
    rng = np.random.default_rng(seed)
    tri = np.minimum(np.searchsorted(np.cumsum(area) / total, rng.random(int(count)), side="right"), len(f) - 1)
    r1, r2 = np.sqrt(rng.random(int(count)))[:, None], rng.random(int(count))[:, None]
    return (1.0 - r1) * a[tri] + r1 * (1.0 - r2) * b[tri] + r1 * r2 * c[tri]


def visible_points(
    points: np.ndarray, views: Iterable[tuple[np.ndarray, np.ndarray]], K: np.ndarray, max_depth: float,
    tolerance_abs: float = DEPTH_TOLERANCE_ABS, tolerance_rel: float = DEPTH_TOLERANCE_REL,
    min_depth: float = MIN_VIEW_DEPTH,
) -> np.ndarray:
    """Which points at least one view saw.

    A view sees a point when the point is in front of it (``min_depth < z <= max_depth``),
    projects inside the image, and is not occluded: the depths of the 2x2 pixels around its
    projection (those with a surface, depth > 0) bracket ``z`` within
    ``tolerance_abs + tolerance_rel * z``. The bracket lets grazing surfaces, whose depth changes
    fast from pixel to pixel, pass without a loose tolerance.

    Args:
        points: ``(M, 3)`` world points.
        views: ``(T_world_cam (4, 4), depth (H, W) metres, 0 = no surface)`` pairs, read lazily.
        K: ``(3, 3)`` intrinsics of the depth maps.
        max_depth: farthest depth counted as seen (metres).

    Returns:
        ``(M,)`` bool.
    """
    from scipy.spatial import cKDTree

    p = _check_points(points, "points")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise EvaluationError(f"visible_points: K must be (3, 3), got {K.shape}")
    if not (math.isfinite(max_depth) and max_depth > min_depth):
        raise EvaluationError(f"visible_points: max_depth must exceed {min_depth}, got {max_depth}")
    seen = np.zeros(len(p), dtype=bool)
    if len(p) == 0:
        return seen
    tree = cKDTree(p)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    for T, depth in views:
        T = np.asarray(T, dtype=np.float64)
        depth = np.asarray(depth, dtype=np.float32)
        if T.shape != (4, 4) or depth.ndim != 2:
            raise EvaluationError(f"visible_points: expected a (4, 4) pose and an (H, W) depth map, "
                                  f"got {T.shape} and {depth.shape}")
        H, W = depth.shape
        idx = np.asarray(tree.query_ball_point(T[:3, 3], max_depth, return_sorted=False), dtype=np.int64)
        idx = idx[~seen[idx]]
        if idx.size == 0:
            continue
        q = (p[idx] - T[:3, 3]) @ T[:3, :3]  # camera coordinates R^T (p - c)
        z = q[:, 2]
        front = (z > min_depth) & (z <= max_depth)
        idx, q, z = idx[front], q[front], z[front]
        u, v = fx * q[:, 0] / z + cx, fy * q[:, 1] / z + cy
        inside = (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
        idx, u, v, z = idx[inside], u[inside], v[inside], z[inside]
        u0 = np.clip(np.floor(u).astype(np.int64), 0, W - 1)
        v0 = np.clip(np.floor(v).astype(np.int64), 0, H - 1)
        u1, v1 = np.minimum(u0 + 1, W - 1), np.minimum(v0 + 1, H - 1)
        d = np.stack([depth[v0, u0], depth[v0, u1], depth[v1, u0], depth[v1, u1]], axis=1).astype(np.float64)
        valid = d > 0
        lo = np.where(valid, d, np.inf).min(axis=1)
        hi = np.where(valid, d, -np.inf).max(axis=1)
        tol = tolerance_abs + tolerance_rel * z
        seen[idx[valid.any(axis=1) & (z >= lo - tol) & (z <= hi + tol)]] = True
    return seen


def read_mesh(path: str | os.PathLike, triangles: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(vertices (V, 3) float64, triangles (F, 3) int64)`` of a PLY (or other open3d) mesh.

    ``triangles=False`` reads the vertices only (triangles ``(0, 3)``): what scoring a predicted
    mesh needs, without holding a long run's faces in memory.
    """
    import open3d as o3d

    from backend.errors import BackendError
    from backend.ply import read_ply

    path = Path(path)
    if not path.is_file():
        raise EvaluationError(f"{path}: mesh file not found")
    try:  # a binary PLY straight into these arrays (Open3D's own copies of a long run's mesh are large)
        arrays = read_ply(path, colors=False, faces=triangles)
    except BackendError as exc:
        raise EvaluationError(str(exc)) from None
    if arrays is not None:
        vertices, _, faces = arrays
        if not triangles or faces is None:
            return vertices, np.empty((0, 3), dtype=np.int64)
        return vertices, faces.astype(np.int64)
    if not triangles:
        cloud = o3d.io.read_point_cloud(str(path))
        return np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3), np.empty((0, 3), dtype=np.int64)
    mesh = o3d.io.read_triangle_mesh(str(path))
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.triangles, dtype=np.int64).reshape(-1, 3)


@dataclass(frozen=True)
class MeshEvaluation:
    """A fused mesh scored against a synthetic scene (see :func:`score_synthetic_mesh`).

    Attributes:
        score: the :class:`MeshScore` (metres).
        alignment: :meth:`Alignment.to_dict` of the similarity that moved the mesh into the scene.
        views: keyframes used for the visibility filter.
        max_depth: fusion depth of the map in metres (the visibility filter's range).
        samples: points sampled on the scene mesh; the visible ones are the reference.
        seconds: time taken.
    """

    score: MeshScore
    alignment: dict
    views: int
    max_depth: float
    samples: int
    seconds: float

    def to_dict(self) -> dict:
        return {
            **self.score.to_dict(), "alignment": dict(self.alignment), "reference": {
                "source": "scene mesh, area-uniform samples seen by a keyframe", "samples": self.samples,
                "visible": self.score.counts.get("reference", 0), "views": self.views,
                "max_depth_m": round(float(self.max_depth), 4),
            },
            "seconds": round(float(self.seconds), 4),
        }


def fit_map_alignment(gt: np.ndarray, est: np.ndarray, mode: str, arm: float) -> Alignment:
    """The alignment ``mode`` of a run's frame onto the ground truth, fitted to the camera
    positions *and orientations*, for moving a map.

    A fit to positions alone (:func:`~scslam.evaluation.alignment.fit_alignment`, what the
    trajectory metrics use) leaves the rotation about a straight trajectory undetermined, and a
    map tilts with it. Here each pose also contributes the points ``arm`` along its three camera
    axes (``s * arm`` in the ground truth, ``s`` the position fit's scale), so the orientations
    pin that rotation; on a well-spread trajectory both fits nearly agree.

    Args:
        gt: ``(N, 4, 4)`` ground-truth ``T_world_cam``; est: ``(N, 4, 4)`` estimate.
        mode: ``none | scale | 6dof | 7dof``; ``none`` and ``scale`` fit no rotation and are
            returned as :func:`fit_alignment` gives them.
        arm: a length in the estimate's units, about the depth of the scene (the map lies that
            far from the cameras).
    """
    if mode in ("none", "scale"):
        return fit_alignment(gt, est, mode)
    gt, est = check_pose_pair(gt, est)
    if not (math.isfinite(arm) and arm > 0):
        raise EvaluationError(f"map alignment: arm must be a positive length, got {arm}")
    scale = fit_alignment(gt, est, mode).scale
    src = [est[:, :3, 3]] + [est[:, :3, 3] + arm * est[:, :3, k] for k in range(3)]
    dst = [gt[:, :3, 3]] + [gt[:, :3, 3] + scale * arm * gt[:, :3, k] for k in range(3)]
    R, t, s = umeyama(np.concatenate(src), np.concatenate(dst), with_scale=(mode == "7dof"))
    return Alignment(mode, scale=s, rotation=R, translation=t)


#: Points moved at a time by :func:`move_points`.
MOVE_CHUNK = 1 << 16
#: Mesh vertices moved and searched at a time by :func:`score_synthetic_mesh`.
SCORE_CHUNK = 1 << 18


class VertexChunks(Protocol):
    """A mesh's vertices in consecutive chunks, re-iterable: ``count`` of them in all, each
    iteration yielding ``(n, 3)`` arrays in order (:class:`ArrayChunks`, :func:`mesh_vertex_chunks`)."""

    count: int

    def __iter__(self) -> Iterator[np.ndarray]: ...


class ArrayChunks:
    """An ``(N, 3)`` array as :class:`VertexChunks` of ``chunk`` rows (views, not copies)."""

    def __init__(self, vertices: np.ndarray, chunk: int | None = None):
        self.vertices, self.count = vertices, len(vertices)
        self.chunk = SCORE_CHUNK if chunk is None else max(1, int(chunk))

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(0, self.count, self.chunk):
            yield self.vertices[i : i + self.chunk]


def mesh_vertex_chunks(path: str | os.PathLike) -> VertexChunks:
    """The vertices of a mesh file as :class:`VertexChunks`: read from the file chunk by chunk
    at every iteration when it is a binary PLY (:func:`backend.ply.ply_vertices`; nothing of
    them stays in memory), else read at once (:func:`read_mesh`)."""
    from backend.ply import ply_vertices

    path = Path(path)
    if not path.is_file():
        raise EvaluationError(f"{path}: mesh file not found")
    chunks = ply_vertices(path, SCORE_CHUNK)
    return _FileChunks(chunks) if chunks is not None else ArrayChunks(read_mesh(path, triangles=False)[0])


class _FileChunks:
    """:class:`backend.ply.PlyVertices` whose read errors are :class:`EvaluationError`."""

    def __init__(self, chunks):
        self._chunks, self.count = chunks, chunks.count

    def __iter__(self) -> Iterator[np.ndarray]:
        from backend.errors import BackendError

        try:
            yield from self._chunks
        except BackendError as exc:
            raise EvaluationError(str(exc)) from None


def move_points(points: np.ndarray, A: np.ndarray, t: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``points @ A.T + t`` for ``points (N, 3)`` float64, ``A (3, 3)``, ``t (3,)``, a chunk of
    rows at a time: into ``out`` (which may be ``points`` itself), else into one new array."""
    A, t = np.asarray(A, np.float64), np.asarray(t, np.float64)
    if out is None:
        out = np.empty_like(points, dtype=np.float64)
    for i in range(0, len(points), MOVE_CHUNK):
        block = out[i : i + MOVE_CHUNK]
        np.matmul(points[i : i + MOVE_CHUNK], A.T, out=block)
        block += t
    return out


def near_triangles(vertices: np.ndarray, triangles: np.ndarray, centres: np.ndarray, radius: float) -> np.ndarray:
    """``(F,)`` bool: triangles with a point possibly within ``radius`` of one of ``centres``
    ``(K, 3)`` (their bounding sphere about the centroid reaches that far)."""
    from scipy.spatial import cKDTree

    v, f = _check_mesh(vertices, triangles, "mesh")
    c = _check_points(centres, "centres")
    if len(f) == 0 or len(c) == 0:
        return np.zeros(len(f), dtype=bool)
    corners = v[f]
    centroid = corners.mean(axis=1)
    reach = np.linalg.norm(corners - centroid[:, None], axis=2).max(axis=1)
    return cKDTree(c).query(centroid, k=1)[0] <= radius + reach


def score_synthetic_mesh(
    mesh_vertices: np.ndarray | VertexChunks, mesh_triangles: np.ndarray, scene_vertices: np.ndarray,
    scene_triangles: np.ndarray, poses: np.ndarray, depth_maps: Iterable[np.ndarray], K: np.ndarray,
    alignment: Alignment, max_depth: float, threshold: float = DEFAULT_THRESHOLD, samples: int = DEFAULT_SAMPLES,
    seed: int = 0,
) -> MeshEvaluation:
    """Score a run's fused mesh against the synthetic scene it was made from.

    The reference is ``samples`` area-uniform points on the scene triangles within ``max_depth``
    of a keyframe, kept where :func:`visible_points` says a keyframe saw them. Precision: the
    distance of each predicted vertex (at most ``samples`` of them, seeded) to the scene's
    surface, exactly. Recall: the distance of each reference point to the nearest predicted
    vertex; a TSDF mesh has a vertex on every voxel edge the surface crosses, so this exceeds
    the distance to its surface by a fraction of a voxel.

    The mesh's vertices are moved and searched a chunk at a time (:data:`SCORE_CHUNK` rows: the
    nearest vertex is the nearest of each chunk's nearest), so a long run's mesh costs no more
    memory than a chunk of it, and nothing at all when the vertices come from a file as
    :class:`VertexChunks`.

    Args:
        mesh_vertices: ``(V, 3)`` vertices of the run's mesh in the run's frame, or
            :class:`VertexChunks` of them (e.g. :func:`mesh_vertex_chunks` of a PLY file).
        mesh_triangles: ``(F, 3)`` its triangles (checked against an array's vertices only; the
            score uses the vertices; ``(0, 3)`` will do).
        scene_vertices, scene_triangles: the scene's mesh (metres, ground-truth world).
        poses: ``(K, 4, 4)`` ground-truth ``T_world_cam`` of the fused keyframes.
        depth_maps: their ``(H, W)`` ground-truth depth in metres (0 = no surface), in the
            same order; read one at a time.
        K: ``(3, 3)`` intrinsics of those depth maps.
        alignment: :class:`~scslam.evaluation.alignment.Alignment` of the run's frame onto the
            ground truth (``p -> s R p + t``, see :func:`fit_map_alignment`), applied to the mesh.
        max_depth: the map's fusion depth in metres.
        threshold: F-score threshold in metres.
        samples: points sampled on the scene before the visibility filter, and the most
            predicted vertices scored for precision.
        seed: sampling seed.

    Raises:
        EvaluationError: no scene point is visible from the keyframes, or bad inputs.
    """
    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    if isinstance(mesh_vertices, np.ndarray) or not hasattr(mesh_vertices, "count"):
        v, _ = _check_mesh(mesh_vertices, mesh_triangles, "predicted mesh")
        mesh_vertices = ArrayChunks(v)
    sv, sf = _check_mesh(scene_vertices, scene_triangles, "scene mesh")
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise EvaluationError(f"mesh score: expected (K, 4, 4) keyframe poses, K >= 1, got shape {poses.shape}")
    R, s, t = np.asarray(alignment.rotation, np.float64), float(alignment.scale), np.asarray(alignment.translation)
    near = sf[near_triangles(sv, sf, poses[:, :3, 3], max_depth)]
    if len(near) == 0:
        raise EvaluationError(f"mesh score: no scene triangle within {max_depth:g} m of a keyframe")
    ref = sample_surface(sv, near, samples, seed)
    del near
    ref = ref[visible_points(ref, zip(poses, depth_maps), K, max_depth)]
    if len(ref) == 0:
        raise EvaluationError(f"mesh score: none of {samples} scene samples is visible from the {len(poses)} keyframes")
    n = int(mesh_vertices.count)
    rng = np.random.default_rng(seed)
    pick = None if n <= samples else np.sort(rng.choice(n, size=int(samples), replace=False))
    ref_to_pred = np.full(len(ref), np.inf)
    parts, start = [], 0
    for chunk in mesh_vertices:
        moved = move_points(_check_points(chunk, "predicted mesh vertices"), s * R, t)
        stop = start + len(moved)
        if len(moved):
            np.minimum(ref_to_pred, cKDTree(moved).query(ref, k=1)[0], out=ref_to_pred)
        if pick is None:
            parts.append(moved)
        else:
            lo, hi = np.searchsorted(pick, [start, stop])
            parts.append(moved[pick[lo:hi] - start])
        start = stop
    if start != n:
        raise EvaluationError(f"mesh score: {start} vertices read of the {n} announced")
    pred = np.concatenate(parts) if parts else np.zeros((0, 3))
    del parts
    pred_to_ref = point_to_surface_distance(pred, sv, sf)
    score = fscore_from_distances(pred_to_ref, ref_to_pred, threshold)
    return MeshEvaluation(score, alignment.to_dict(), len(poses), float(max_depth), int(samples),
                          time.perf_counter() - t0)
