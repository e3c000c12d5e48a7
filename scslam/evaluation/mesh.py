"""Mesh quality against a scene's true geometry: accuracy, completeness and F-score.

For a distance threshold ``tau`` (metres):

- *precision*: share of predicted points within ``tau`` of the reference,
- *recall*: share of reference points within ``tau`` of the prediction,
- *F-score*: their harmonic mean ``2 P R / (P + R)``,
- *accuracy* / *completeness*: mean (and median) of those two sets of distances.

:func:`mesh_fscore` scores two point sets by nearest neighbours; the pieces a scene score is made
of are here too: exact point-to-surface distances, area-uniform surface samples, the visibility
of points from depth maps, and reading meshes. Scoring a run's fused map against a synthetic
scene is :mod:`scslam.evaluation.map_score`.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from scslam.errors import EvaluationError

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


def check_points(points: np.ndarray, what: str) -> np.ndarray:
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

    pred = check_points(pred_points, "predicted points")
    ref = check_points(ref_points, "reference points")
    if len(ref) == 0:
        raise EvaluationError("mesh score: the reference holds no points")
    pred_to_ref = cKDTree(ref).query(pred, k=1)[0] if len(pred) else np.zeros(0)
    ref_to_pred = cKDTree(pred).query(ref, k=1)[0] if len(pred) else np.full(len(ref), np.inf)
    return fscore_from_distances(pred_to_ref, ref_to_pred, threshold)


def check_mesh(vertices: np.ndarray, triangles: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    v = check_points(vertices, f"{what} vertices")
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

    p = check_points(points, "points")
    v, f = check_mesh(vertices, triangles, "mesh")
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
    v, f = check_mesh(vertices, triangles, "mesh")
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

    p = check_points(points, "points")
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
