"""A run's fused map scored against the synthetic scene it was made from
(:func:`score_synthetic_mesh`, with the F-score of :mod:`scslam.evaluation.mesh`):

1. the reference is :func:`~scslam.evaluation.mesh.sample_surface` of the scene mesh near the
   keyframes (area-uniform, seeded), kept only where
   :func:`~scslam.evaluation.mesh.visible_points` says a keyframe saw it (in front of the camera,
   inside the image, within the map's fusion depth, and not occluded: its depth agrees with the
   ground-truth depth map there), so completeness measures what the camera could map;
2. the predicted mesh is brought into the ground-truth world by the similarity
   ``p -> s R p + t`` of the run's trajectory onto the ground truth, fitted to the camera
   positions and orientations (:func:`fit_map_alignment`);
3. precision uses the exact distance of each predicted vertex to the scene's surface (so it does
   not depend on how densely the scene is sampled), recall the distance of each reference point
   to the nearest predicted vertex (a TSDF mesh's vertices lie a fraction of a voxel apart).

Moving objects are not part of a synthetic scene's mesh: where the map holds them they count
against precision, and the parts of the scene they hide are not in the reference. The mesh's
vertices are moved and searched a chunk at a time (:data:`SCORE_CHUNK`), from the file when it
is a binary PLY, so a long run's mesh costs no more memory than a chunk of it.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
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
from scslam.evaluation.mesh import (
    DEFAULT_SAMPLES,
    DEFAULT_THRESHOLD,
    MeshScore,
    check_mesh,
    check_points,
    fscore_from_distances,
    point_to_surface_distance,
    read_mesh,
    sample_surface,
    visible_points,
)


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

    v, f = check_mesh(vertices, triangles, "mesh")
    c = check_points(centres, "centres")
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
    t0 = time.perf_counter()
    if isinstance(mesh_vertices, np.ndarray) or not hasattr(mesh_vertices, "count"):
        v, _ = check_mesh(mesh_vertices, mesh_triangles, "predicted mesh")
        mesh_vertices = ArrayChunks(v)
    sv, sf = check_mesh(scene_vertices, scene_triangles, "scene mesh")
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) == 0:
        raise EvaluationError(f"mesh score: expected (K, 4, 4) keyframe poses, K >= 1, got shape {poses.shape}")
    R, s, t = np.asarray(alignment.rotation, np.float64), float(alignment.scale), np.asarray(alignment.translation)
    ref = _visible_reference(sv, sf, poses, depth_maps, K, max_depth, samples, seed)
    n = int(mesh_vertices.count)
    rng = np.random.default_rng(seed)
    pick = None if n <= samples else np.sort(rng.choice(n, size=int(samples), replace=False))
    pred, ref_to_pred = _aligned_vertices(mesh_vertices, n, s * R, t, ref, pick)
    pred_to_ref = point_to_surface_distance(pred, sv, sf)
    score = fscore_from_distances(pred_to_ref, ref_to_pred, threshold)
    return MeshEvaluation(score, alignment.to_dict(), len(poses), float(max_depth), int(samples),
                          time.perf_counter() - t0)


def _visible_reference(sv: np.ndarray, sf: np.ndarray, poses: np.ndarray, depth_maps: Iterable[np.ndarray],
                       K: np.ndarray, max_depth: float, samples: int, seed: int) -> np.ndarray:
    """``(M, 3)`` reference points of :func:`score_synthetic_mesh`: ``samples`` seeded points on the
    scene triangles near a keyframe, kept where a keyframe's depth saw them.

    Raises:
        EvaluationError: no scene triangle within ``max_depth`` of a keyframe, or no visible sample.
    """
    near = sf[near_triangles(sv, sf, poses[:, :3, 3], max_depth)]
    if len(near) == 0:
        raise EvaluationError(f"mesh score: no scene triangle within {max_depth:g} m of a keyframe")
    ref = sample_surface(sv, near, samples, seed)
    del near
    ref = ref[visible_points(ref, zip(poses, depth_maps), K, max_depth)]
    if len(ref) == 0:
        raise EvaluationError(f"mesh score: none of {samples} scene samples is visible from the {len(poses)} keyframes")
    return ref


def _aligned_vertices(mesh_vertices: VertexChunks, n: int, A: np.ndarray, t: np.ndarray, ref: np.ndarray,
                      pick: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """``(pred, ref_to_pred)``: the ``pick``-ed vertices (all with None) moved by ``p -> A p + t``,
    and each reference point's distance to the nearest moved vertex, a chunk at a time.

    Raises:
        EvaluationError: the chunks hold other than the ``n`` vertices announced, or bad vertices.
    """
    from scipy.spatial import cKDTree

    ref_to_pred = np.full(len(ref), np.inf)
    parts, start = [], 0
    for chunk in mesh_vertices:
        moved = move_points(check_points(chunk, "predicted mesh vertices"), A, t)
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
    return pred, ref_to_pred
