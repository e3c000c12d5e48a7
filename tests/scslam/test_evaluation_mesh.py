"""Mesh quality: F-score on toy point sets, surface sampling and distances, the visibility filter,
and the score of a short synthetic run's mesh against its scene.

The run is a 24-frame straight drive (416x128) with the ground-truth front end (seeded drift),
no loop closure: a straight trajectory is the case where a position-only alignment cannot tell
the map's roll about the road, so it also checks the pose-aware alignment of the map.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from scslam.app.outputs import score_synthetic_map
from scslam.app.run import run_slam
from scslam.config import Config
from scslam.datasets import open_from_config
from scslam.errors import ConfigError, EvaluationError
from scslam.evaluation.alignment import Alignment, fit_alignment
from scslam.evaluation.map_score import (
    fit_map_alignment,
    mesh_vertex_chunks,
    move_points,
    near_triangles,
    score_synthetic_mesh,
)
from scslam.evaluation.mesh import (
    fscore_from_distances,
    mesh_fscore,
    point_to_surface_distance,
    read_mesh,
    sample_surface,
    visible_points,
)
from scslam.slam.frontends import read_depth_png
from scslam.synth import synthesize_sequence
from scslam.trajectory import read_kitti_poses

SEQ = "road"


def plane_grid(n: int = 20, spacing: float = 1.0, z: float = 0.0) -> np.ndarray:
    """``(n * n, 3)`` points on a square grid in the plane ``z``."""
    xs = np.arange(n) * spacing
    x, y = np.meshgrid(xs, xs, indexing="ij")
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def square(x0: float, x1: float, y0: float, y1: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    """Two triangles covering ``[x0, x1] x [y0, y1]`` in the plane ``z``."""
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], dtype=np.float64)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def merge(*meshes: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    vs, fs, offset = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + offset)
        offset += len(v)
    return np.concatenate(vs), np.concatenate(fs)


# ------------------------------------------------------------------------------------------
# F-score of point sets


def test_identical_sets_score_one():
    pts = plane_grid()
    s = mesh_fscore(pts, pts, threshold=0.1)
    assert (s.precision, s.recall, s.fscore) == (1.0, 1.0, 1.0)
    assert s.accuracy == s.completeness == 0.0
    assert s.counts == {"predicted": 400, "reference": 400, "predicted_within": 400, "reference_within": 400}


def test_a_shift_scores_by_the_threshold():
    ref = plane_grid(spacing=1.0)
    near, far = ref + [0.0, 0.0, 0.3], ref + [0.0, 0.0, 0.6]  # the grid spacing (1 m) exceeds both shifts
    s = mesh_fscore(near, ref, threshold=0.5)
    assert s.fscore == 1.0
    assert s.accuracy == pytest.approx(0.3) and s.completeness_median == pytest.approx(0.3)
    s = mesh_fscore(far, ref, threshold=0.5)
    assert (s.precision, s.recall, s.fscore) == (0.0, 0.0, 0.0)
    assert s.accuracy == pytest.approx(0.6)


def test_half_missing_halves_the_recall():
    ref = plane_grid()
    pred = ref[ref[:, 0] < 10]  # half the rows
    s = mesh_fscore(pred, ref, threshold=0.5)
    assert s.precision == 1.0 and s.recall == 0.5
    assert s.fscore == pytest.approx(2 / 3)
    assert s.counts["reference_within"] == 200 and s.counts["predicted"] == 200
    assert s.completeness == pytest.approx(np.mean(np.r_[np.zeros(200), np.repeat(np.arange(1.0, 11.0), 20)]))


def test_distances_at_the_threshold_count_and_empty_predictions_score_zero():
    s = fscore_from_distances([0.0, 0.5, 0.50001, 2.0], [0.1, 0.5], threshold=0.5)
    assert s.precision == 0.5 and s.recall == 1.0 and s.fscore == pytest.approx(2 / 3)
    empty = mesh_fscore(np.zeros((0, 3)), plane_grid(4), threshold=0.5)
    assert (empty.precision, empty.recall, empty.fscore) == (0.0, 0.0, 0.0)
    d = empty.to_dict()
    assert d["accuracy"] is None and d["completeness"] is None  # NaN and inf are not JSON
    json.dumps(d)


@pytest.mark.parametrize("call", [
    lambda: mesh_fscore(plane_grid(3), np.zeros((0, 3)), 0.5),
    lambda: mesh_fscore(plane_grid(3), plane_grid(3), 0.0),
    lambda: mesh_fscore(plane_grid(3)[:, :2], plane_grid(3), 0.5),
    lambda: mesh_fscore(np.full((2, 3), np.nan), plane_grid(3), 0.5),
    lambda: fscore_from_distances([0.1], [np.nan], 0.5),
])
def test_bad_inputs_are_evaluation_errors(call):
    with pytest.raises(EvaluationError):
        call()


# ------------------------------------------------------------------------------------------
# Surfaces


def test_surface_samples_are_seeded_on_the_mesh_and_spread_by_area():
    small = (np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 2]]))  # area 0.5
    big = (np.array([[0.0, 0, 5], [3, 0, 5], [0, 1, 5]]), np.array([[0, 1, 2]]))  # area 1.5
    v, f = merge(small, big)
    a = sample_surface(v, f, 40000, seed=1)
    np.testing.assert_array_equal(a, sample_surface(v, f, 40000, seed=1))
    assert not np.array_equal(a, sample_surface(v, f, 40000, seed=2))
    on_big = np.isclose(a[:, 2], 5.0, rtol=0, atol=1e-12)
    assert np.all(on_big | (a[:, 2] == 0.0))
    assert on_big.mean() == pytest.approx(0.75, abs=0.01)
    lo = a[~on_big]
    assert np.all((lo[:, 0] >= 0) & (lo[:, 1] >= 0) & (lo[:, 0] + lo[:, 1] <= 1 + 1e-12))
    # uniform inside a triangle: its centroid is the samples' mean
    np.testing.assert_allclose(lo[:, :2].mean(axis=0), [1 / 3, 1 / 3], atol=0.01)


def test_point_to_surface_distance_is_exact_far_from_the_origin():
    v, f = square(0.0, 1.0, 0.0, 1.0, 0.0)
    pts = np.array([[0.5, 0.5, 2.0], [2.0, 0.5, 0.0], [0.25, 0.75, 0.0], [-3.0, -4.0, 0.0]])
    want = [2.0, 1.0, 0.0, 5.0]
    np.testing.assert_allclose(point_to_surface_distance(pts, v, f), want, atol=1e-6)
    offset = np.array([3e4, -2e4, 1e4])  # float32 about the origin would lose millimetres here
    np.testing.assert_allclose(point_to_surface_distance(pts + offset, v + offset, f), want, atol=1e-4)
    assert np.all(np.isinf(point_to_surface_distance(pts, v, np.zeros((0, 3), int))))


def test_near_triangles_keeps_those_within_reach():
    v, f = merge(square(0, 1, 0, 1, 0), square(50, 51, 0, 1, 0))
    keep = near_triangles(v, f, np.array([[0.5, 0.5, 3.0]]), radius=5.0)
    np.testing.assert_array_equal(keep, [True, True, False, False])


# ------------------------------------------------------------------------------------------
# Visibility


W, H = 200, 100
K = np.array([[100.0, 0.0, 99.5], [0.0, 100.0, 49.5], [0.0, 0.0, 1.0]])  # +-45 deg across, +-26.6 deg down


def render_depth(vertices: np.ndarray, triangles: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """``(H, W)`` z-depth of a mesh seen from ``T_world_cam`` (0 where no surface)."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32)))
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], axis=-1)
    dirs = rays_cam @ T_world_cam[:3, :3].T
    origin = np.broadcast_to(T_world_cam[:3, 3], dirs.shape)
    rays = o3d.core.Tensor(np.concatenate([origin, dirs], axis=-1).astype(np.float32))
    t = scene.cast_rays(rays)["t_hit"].numpy()
    return np.where(np.isfinite(t), t, 0.0).astype(np.float32)  # t along (x, y, 1) rays is z-depth


def camera_at(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


@pytest.fixture(scope="module")
def wall_scene():
    """A wall 10 m ahead and a 2x2 m board 5 m ahead of a camera at the origin looking along +z."""
    wall, board = square(-30, 30, -30, 30, 10.0), square(-1, 1, -1, 1, 5.0)
    v, f = merge(wall, board)
    wall_pts = plane_grid(121, 0.5, 10.0) - [30.0, 30.0, 0.0]  # every 0.5 m over the wall
    return v, f, wall_pts


def _away_from(x: np.ndarray, edges, band: float = 0.3) -> np.ndarray:
    return np.all([np.abs(np.abs(x) - e) > band for e in edges], axis=0)


def test_visibility_excludes_the_unseen_and_the_occluded(wall_scene):
    v, f, pts = wall_scene
    T = camera_at(0.0)
    seen = visible_points(pts, [(T, render_depth(v, f, T))], K, max_depth=50.0)
    x, y = pts[:, 0], pts[:, 1]
    clear = _away_from(x, (2.0, 10.0)) & _away_from(y, (2.0, 5.0))  # not on the edges of the view or shadow
    in_view = (np.abs(x) < 10) & (np.abs(y) < 5)
    shadow = (np.abs(x) < 2) & (np.abs(y) < 2)  # the board's shadow on the wall
    assert clear.sum() > 10000 and (in_view & shadow & clear).sum() > 20
    np.testing.assert_array_equal(seen[clear], (in_view & ~shadow)[clear])
    # the board itself is seen; beyond max_depth the wall is not
    board = plane_grid(5, 0.5, 5.0) - [1.0, 1.0, 0.0]
    board = board[np.all(np.abs(board[:, :2]) < 0.9, axis=1)]
    near = visible_points(np.concatenate([board, pts]), [(T, render_depth(v, f, T))], K, max_depth=8.0)
    assert near[: len(board)].all() and not near[len(board):].any()
    # points in front of the surface (free space) or behind the camera are not seen
    free = pts[in_view & ~shadow & clear] * [1.0, 1.0, 0.7]
    assert not visible_points(free, [(T, render_depth(v, f, T))], K, 50.0).any()
    assert not visible_points(pts * [1, 1, -1], [(T, render_depth(v, f, T))], K, 50.0).any()


def test_a_second_view_sees_behind_the_occluder(wall_scene):
    v, f, pts = wall_scene
    views = [(camera_at(x), render_depth(v, f, camera_at(x))) for x in (0.0, 6.0)]
    seen = visible_points(pts, iter(views), K, max_depth=50.0)  # views may be a one-pass iterator
    x, y = pts[:, 0], pts[:, 1]
    clear = _away_from(x, (2.0, 10.0)) & _away_from(y, (2.0, 5.0))
    shadow = (np.abs(x) < 2) & (np.abs(y) < 2) & clear
    assert seen[shadow].all()  # the camera 6 m to the right sees what the board hides from the first
    right = (x > 10.3) & (x < 15.7) & (np.abs(y) < 4.7)  # only the second camera's view reaches there
    assert right.sum() > 50 and seen[right].all()


def test_scoring_what_no_keyframe_saw_is_an_error(wall_scene):
    v, f, _ = wall_scene
    away = np.diag([-1.0, 1.0, -1.0, 1.0])  # turned round: the camera looks along -z, at nothing
    with pytest.raises(EvaluationError, match="visible"):
        score_synthetic_mesh(v, f, v, f, away[None], [render_depth(v, f, away)], K, Alignment("none"), 50.0,
                             samples=1000)


# ------------------------------------------------------------------------------------------
# A synthetic run


def road_config(root: Path) -> Config:
    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", str(root), SEQ, 2
    cfg.run.front_end = "ground_truth"
    cfg.run.gt_rotation_noise_deg = 0.2
    cfg.tracker.refine = "none"  # the seeded drift stays in the trajectory the map is fused along
    cfg.loops.enabled = False
    cfg.eval.segment_lengths = [10.0, 20.0]
    return cfg


@pytest.fixture(scope="module")
def road(tmp_path_factory):
    """A rendered 24-frame straight road and the run of the system on it."""
    root = tmp_path_factory.mktemp("synth")
    synthesize_sequence(root, SEQ, trajectory="straight", frames=24, size=(416, 128), seed=2)
    result = run_slam(road_config(root), tmp_path_factory.mktemp("runs") / "road")
    return root, result


@pytest.mark.slow
def test_the_fused_mesh_matches_the_scene(road):
    _, result = road
    score = result.metrics["map"]
    assert score is not None and "error" not in score, score
    # measured: F 0.847, precision 0.991, recall 0.739 (far, sparsely seen ground is the gap)
    assert score["fscore"] > 0.75 and score["precision"] > 0.95 and score["recall"] > 0.65
    assert score["threshold"] == 0.5 and score["alignment"]["mode"] == "7dof"
    ref = score["reference"]
    assert ref["views"] == result.keyframes and 1000 < ref["visible"] < ref["samples"] == 100000
    assert score["counts"]["reference"] == ref["visible"]
    assert json.loads((result.out_dir / "metrics.json").read_text())["map"] == score
    report = (result.out_dir / "report.md").read_text()
    assert "## Map" in report and f"mesh F-score against the synthetic scene: {score['fscore']:.3f}" in report


def _score_with(root: Path, result, alignment: Alignment) -> float:
    out, seq_dir = result.out_dir, root / "sequences" / SEQ
    kfs = json.loads((out / "keyframes.json").read_text())["keyframes"]
    gt = read_kitti_poses(out / "ground_truth.txt")
    poses = gt[[k["frame"] for k in kfs]]
    depths = (read_depth_png(seq_dir / "depth_2" / f"{k['frame']:06d}.png") for k in kfs)
    mesh, scene = read_mesh(out / "mesh.ply"), read_mesh(seq_dir / "scene.ply")
    max_depth = result.metrics["map"]["reference"]["max_depth_m"]
    K = np.array(json.loads((seq_dir / "synth.json").read_text())["K"])
    return score_synthetic_mesh(*mesh, *scene, poses, depths, K, alignment, max_depth, samples=20000).score.fscore


@pytest.mark.slow
def test_a_misaligned_mesh_scores_far_lower(road):
    root, result = road
    m = np.array(result.metrics["map"]["alignment"]["matrix"])
    s = result.metrics["map"]["alignment"]["scale"]
    good = Alignment("7dof", s, m[:3, :3] / s, m[:3, 3])
    assert _score_with(root, result, good) == pytest.approx(result.metrics["map"]["fscore"], abs=0.03)
    # 1 m sideways and 1 m up (a shift along one axis would slide the road or the facades
    # along themselves)
    shifted = Alignment("7dof", s, m[:3, :3] / s, m[:3, 3] + [1.0, -1.0, 0.0])
    assert _score_with(root, result, shifted) < 0.2  # measured: 0.11 (1 m sideways alone: 0.55)


def test_the_map_alignment_pins_the_roll_about_a_straight_road(road):
    """Camera positions on a line leave a position-only fit free to turn about it."""
    root, result = road
    out = result.out_dir
    gt, opt = read_kitti_poses(out / "ground_truth.txt"), read_kitti_poses(out / "trajectory_opt.txt")
    positions_only = fit_alignment(gt, opt, "7dof")
    assert _score_with(root, result, positions_only) < 0.5  # measured: 0.15
    arm = float(np.median([k["median_depth"] for k in json.loads((out / "keyframes.json").read_text())["keyframes"]]))
    posed = fit_map_alignment(gt, opt, "7dof", arm)
    np.testing.assert_allclose(posed.matrix, np.array(result.metrics["map"]["alignment"]["matrix"]), atol=1e-9)
    angle = np.degrees(np.arccos(np.clip((np.trace(posed.rotation.T @ positions_only.rotation) - 1) / 2, -1, 1)))
    assert angle > 1.0  # the two fits differ by a visible roll
    assert posed.scale == pytest.approx(1.0, abs=0.01)


def test_the_visible_reference_agrees_with_the_rendered_depth(road):
    """Points on a rendered frame's surface are seen; the same rays 2 m further (occluded) or
    2 m nearer (free space) are not."""
    root, result = road
    seq = open_from_config(road_config(root).data)
    i = json.loads((result.out_dir / "keyframes.json").read_text())["keyframes"][3]["frame"]
    T = seq.gt_poses[i]
    depth = read_depth_png(root / "sequences" / SEQ / "depth_2" / f"{i:06d}.png")
    h, w = depth.shape
    v, u = np.mgrid[2:h - 2:7, 3:w - 3:11]
    v, u = v.ravel(), u.ravel()
    z = depth[v, u].astype(np.float64)
    keep = (z > 2.5) & (z < 30.0)
    rays = np.stack([(u - seq.K[0, 2]) / seq.K[0, 0], (v - seq.K[1, 2]) / seq.K[1, 1], np.ones(u.size)], axis=1)[keep]
    z = z[keep]
    assert len(z) > 300

    def world(depths):
        return (rays * depths[:, None]) @ T[:3, :3].T + T[:3, 3]

    views = [(T, depth)]
    assert visible_points(world(z), views, seq.K, 40.0).mean() > 0.97
    assert visible_points(world(z + 2.0), views, seq.K, 40.0).mean() < 0.03
    assert visible_points(world(z - 2.0), views, seq.K, 40.0).mean() < 0.03


def test_no_scene_mesh_no_score_and_bad_settings_fail_first(road, tmp_path):
    root, result = road
    cfg = road_config(root)
    seq = open_from_config(cfg.data)
    elsewhere = road_config(tmp_path)  # a folder without sequences/road/scene.ply
    assert score_synthetic_map(elsewhere, seq, None, None, result.out_dir / "mesh.ply", 1.0) is None
    cfg.eval.mesh_threshold = 0.0
    with pytest.raises(ConfigError, match="eval.mesh_threshold"):
        run_slam(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def test_reading_a_mesh_without_its_triangles_gives_the_same_vertices(road):
    _, result = road
    v, f = read_mesh(result.out_dir / "mesh.ply")
    v_only, none = read_mesh(result.out_dir / "mesh.ply", triangles=False)
    assert len(f) > 0 and none.shape == (0, 3)
    assert np.array_equal(v, v_only)


def test_meshes_read_without_open3d_are_what_open3d_reads(road):
    import open3d as o3d

    root, result = road
    for path in (result.out_dir / "mesh.ply", root / "sequences" / SEQ / "scene.ply"):
        v, f = read_mesh(path)
        ref = o3d.io.read_triangle_mesh(str(path))
        assert f.dtype == np.int64 and v.dtype == np.float64
        assert np.array_equal(v, np.asarray(ref.vertices)) and np.array_equal(f, np.asarray(ref.triangles))
        v_only, none = read_mesh(path, triangles=False)
        assert np.array_equal(v_only, v) and none.shape == (0, 3)


@pytest.mark.slow
def test_a_mesh_scored_a_chunk_at_a_time_scores_as_at_once(road, monkeypatch):
    import scslam.evaluation.map_score as mesh_module

    root, result = road
    out, seq_dir = result.out_dir, root / "sequences" / SEQ
    kfs = json.loads((out / "keyframes.json").read_text())["keyframes"]
    poses = read_kitti_poses(out / "ground_truth.txt")[[k["frame"] for k in kfs]]
    K = np.array(json.loads((seq_dir / "synth.json").read_text())["K"])
    m, s = np.array(result.metrics["map"]["alignment"]["matrix"]), result.metrics["map"]["alignment"]["scale"]
    alignment = Alignment("7dof", s, m[:3, :3] / s, m[:3, 3])
    (vertices, _), scene = read_mesh(out / "mesh.ply", triangles=False), read_mesh(seq_dir / "scene.ply")
    max_depth = result.metrics["map"]["reference"]["max_depth_m"]

    def score(source, samples=20000):
        depths = (read_depth_png(seq_dir / "depth_2" / f"{k['frame']:06d}.png") for k in kfs)
        return score_synthetic_mesh(source, np.empty((0, 3), np.int64), *scene, poses, depths, K, alignment,
                                    max_depth, samples=samples).score

    assert len(vertices) > 20000  # some vertices are left out of the precision
    whole = score(vertices)  # one chunk: one tree of every vertex, as the score was made
    monkeypatch.setattr(mesh_module, "SCORE_CHUNK", 999)
    for source in (vertices, mesh_vertex_chunks(out / "mesh.ply")):
        assert score(source) == whole
    assert score(mesh_vertex_chunks(out / "mesh.ply"), samples=10**7) == score(vertices, samples=10**7)
    assert whole.counts["predicted"] == 20000
    assert np.array_equal(read_mesh(out / "mesh.ply", triangles=False)[0], vertices)  # not moved in place


def test_points_are_moved_a_chunk_at_a_time_as_at_once(monkeypatch):
    import scslam.evaluation.map_score as map_score

    monkeypatch.setattr(map_score, "MOVE_CHUNK", 7)
    rng = np.random.default_rng(0)
    p = rng.normal(size=(100, 3)) * 1e3
    A, t = rng.normal(size=(3, 3)), rng.normal(size=3)
    expected = p @ A.T + t
    assert np.array_equal(move_points(p, A, t), expected)
    q = p.copy()
    assert move_points(q, A, t, out=q) is q and np.array_equal(q, expected)
