"""The public streaming API (``scslam.Slam``): ten synthetic frames in, trajectories, loops,
keyframes and a map in memory out, files on request; bad input is one clear error."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from helpers.motion import WallFrontEnd, random_images

import scslam
from scslam.config import Config
from scslam.errors import ConfigError, DatasetError, OutputError, ScslamError, SlamInputError
from scslam.trajectory import read_kitti_poses, read_tum

W, H = 64, 48
K = np.array([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]])
N = 10


def straight(n: int = N) -> np.ndarray:
    """``T_world_cam`` 0.5 m apart, turning 2 degrees a frame."""
    poses = [np.eye(4)]
    for _ in range(n - 1):
        a = math.radians(2.0)
        T = np.eye(4)
        T[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
        T[:3, 3] = [0.0, 0.0, 0.5]
        poses.append(poses[-1] @ T)
    return np.array(poses)



def images(n: int = N, seed: int = 0) -> list[np.ndarray]:
    return random_images(n, (W, H), seed)


def config() -> Config:
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every, cfg.tracker.window = "every", 3, 4
    cfg.loops.enabled = False
    return cfg


def make_slam(**kwargs) -> scslam.Slam:
    front = WallFrontEnd(straight(), (W, H), seed=2, rotation_noise_deg=0.0, translation_noise=0.0, scale_drift=0.0)
    return scslam.Slam(front, K, config=config(), **kwargs)


@pytest.fixture(scope="module")
def result() -> scslam.SlamResult:
    slam = make_slam()
    for t, image in enumerate(images()):
        slam.track(image, 0.1 * t)
    assert slam.num_frames == N
    return slam.finish()


def test_ten_frames_give_both_trajectories_and_keyframes(result):
    assert result.f2f.shape == result.opt.shape == (N, 4, 4)
    np.testing.assert_allclose(result.timestamps, 0.1 * np.arange(N))
    np.testing.assert_allclose(result.f2f, straight(), atol=1e-9)  # exact odometry, no drift
    np.testing.assert_allclose(result.opt, result.f2f, atol=1e-6)  # no loop: the graph keeps the chain
    assert [k.frame for k in result.keyframes] == [0, 3, 6, 9] and result.loops == []
    assert all(k.path is None for k in result.keyframes)  # kept in memory, no spill folder
    assert result.summary is not None and set(result.keyframe_poses) == {0, 1, 2, 3}


def test_the_map_is_an_open3d_mesh_in_memory(result):
    import open3d as o3d

    mesh = result.mesh()
    assert isinstance(mesh, o3d.geometry.TriangleMesh) and len(mesh.triangles) > 0
    V = np.asarray(mesh.vertices)
    assert np.all(np.isfinite(V)) and np.median(V[:, 2]) > 5.0  # the wall ahead of the first frames
    assert len(result.point_cloud().points) > 0
    assert result.mesh() is not mesh and result.fused_map() is result.fused_map()  # fused once


def test_save_writes_every_file_and_refuses_a_full_folder(result, tmp_path):
    out = tmp_path / "run"
    written = result.save(out)
    names = {"trajectory_f2f.txt", "trajectory_opt.txt", "trajectory_f2f.tum", "trajectory_opt.tum",
             "keyframes.json", "loops.json", "mesh.ply", "cloud.ply"}
    assert {p.name for p in written.values()} == names == {p.name for p in out.iterdir()}
    np.testing.assert_allclose(read_kitti_poses(out / "trajectory_opt.txt"), result.opt, atol=1e-6)
    stamps, poses = read_tum(out / "trajectory_f2f.tum")
    np.testing.assert_allclose(stamps, result.timestamps, atol=1e-6)
    kf = json.loads((out / "keyframes.json").read_text())
    assert kf["count"] == 4 and [k["frame"] for k in kf["keyframes"]] == [0, 3, 6, 9]
    assert json.loads((out / "loops.json").read_text())["verified"] == 0
    with pytest.raises(OutputError, match=r"not empty \(use save\(\.\.\., overwrite=True\)\)") as refused:
        result.save(out)
    assert "--overwrite" not in str(refused.value)  # a Python caller has no command line (issue 37.12)
    result.save(out, overwrite=True)


def test_save_streams_the_map_when_it_was_not_built(tmp_path):
    slam = make_slam()
    for image in images():
        slam.track(image)  # no time: the frame's index
    fresh = slam.finish()
    np.testing.assert_array_equal(fresh.timestamps, np.arange(N))
    fresh.save(tmp_path / "a")
    fresh.fused_map()
    fresh.save(tmp_path / "b")  # now from memory: the same bytes
    for name in ("mesh.ply", "cloud.ply"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_keyframes_spill_to_disk_as_an_option(tmp_path):
    slam = make_slam(spill_dir=tmp_path)
    for image in images():
        slam.track(image)
    res = slam.finish()
    assert sorted(p.name for p in tmp_path.glob("kf_*.npz")) == [f"kf_{i:06d}.npz" for i in range(4)]
    assert all(k.path is not None and k.path.is_file() for k in res.keyframes)
    assert len(res.mesh().triangles) > 0


def test_bad_input_is_one_clear_error():
    with pytest.raises(SlamInputError, match="3x3"):
        scslam.Slam(None, np.eye(4))
    with pytest.raises(SlamInputError, match="positive focal"):
        scslam.Slam(None, np.zeros((3, 3)))
    gt_cfg = Config()
    gt_cfg.run.front_end = "ground_truth"
    with pytest.raises(ConfigError, match="run.front_end=ground_truth"):
        scslam.Slam.from_config(gt_cfg, K)
    with pytest.raises(SlamInputError, match="3x3"):
        scslam.Slam.from_weights("missing.pth", [[1.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ConfigError, match="weights file not found"):
        scslam.Slam.from_weights("missing.pth", K, size=(W, H))
    with pytest.raises(SlamInputError, match="size"):
        make_slam(size=(0, 10))
    slam = make_slam(size=(W, H))
    good = images(1)[0]
    for bad, what in [(good.astype(np.float32), "dtype float32"), (good[..., 0], r"shape \(48, 64\)"),
                      (good[:, :32].copy(), "like the first frame"), (good.tolist(), "numpy")]:
        with pytest.raises(SlamInputError, match=what):
            slam.track(bad)
    with pytest.raises(SlamInputError, match="finite"):
        slam.track(good, float("nan"))
    with pytest.raises(SlamInputError, match="must be a number"):
        slam.track(good, "noon")
    assert slam.num_frames == 0  # nothing was tracked


def test_finish_once_and_no_frame_after_it():
    slam = make_slam()
    for image in images(4):
        slam.track(image)
    slam.finish()
    with pytest.raises(scslam.SlamStateError, match="twice"):
        slam.finish()
    with pytest.raises(scslam.SlamStateError, match="finished"):
        slam.track(images(1)[0])
    assert issubclass(scslam.SlamStateError, ScslamError)


def test_no_frame_gives_an_empty_result_without_a_map(tmp_path):
    res = make_slam().finish()
    assert res.f2f.shape == (0, 4, 4) and res.timestamps.shape == (0,)
    with pytest.raises(ConfigError, match="keyframe"):
        res.mesh()
    assert {p.name for p in res.save(tmp_path).values()} == {"keyframes.json", "loops.json"}
    cfg = config()
    cfg.tsdf.enabled = False
    front = WallFrontEnd(straight(), (W, H), seed=2)
    slam = scslam.Slam(front, K, config=cfg)
    for image in images(4):
        slam.track(image)
    res = slam.finish()
    assert len(res.opt) == 4
    with pytest.raises(ConfigError, match="tsdf.enabled"):
        res.mesh()
    assert "mesh" not in res.save(tmp_path / "no_map")


def test_import_scslam_stays_light():
    import subprocess
    import sys

    code = ("import sys, scslam; heavy = [m for m in ('torch', 'gtsam', 'open3d', 'cv2') if m in sys.modules]; "
            "print(heavy, scslam.__version__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.startswith("[] ")


def test_times_must_increase_as_in_a_timestamps_file(tmp_path):
    """Issue 37.11: Slam.track keeps the rule of data.timestamps (each time later than the one
    before), so the TUM file it writes has increasing stamps."""
    from scslam.datasets.folder import read_timestamps

    frames = images(4)
    slam = make_slam()
    slam.track(frames[0], 0.0)
    with pytest.raises(SlamInputError, match=r"frame 1: time \(0\.0\) is the same as the time of the frame before"):
        slam.track(frames[1], 0.0)
    with pytest.raises(SlamInputError, match=r"frame 1: time \(-1\.0\) is before the time of the frame before it"):
        slam.track(frames[1], -1.0)
    assert slam.num_frames == 1  # neither was tracked
    slam.track(frames[1], 0.2)
    slam.track(frames[2], 0.3)
    result = slam.finish()
    stamps, _ = read_tum(result.save(tmp_path / "run")["trajectory_opt_tum"])
    assert np.all(np.diff(stamps) > 0)
    for text, what in (("0\n0\n1\n", r"timestamp 2 \(0\.0\) is the same as"), ("0\n-1\n1\n", r"timestamp 2 \(-1\.0\) is before")):
        (tmp_path / "times.txt").write_text(text)
        with pytest.raises(DatasetError, match=what):
            read_timestamps(tmp_path / "times.txt", 3, "3 images")


def test_result_warns_when_it_rests_on_dark_or_few_frames(result):
    assert result.warnings == []  # ten frames of noise: sound
    slam = make_slam()
    for t, image in enumerate(images()):
        slam.track((image * 0.03).astype(np.uint8), 0.1 * t)  # 3 % of the brightness
    dark = slam.finish()
    assert len(dark.warnings) == 1 and dark.warnings[0].startswith(f"{N} of {N} frames are nearly black")
    slam = make_slam()
    for t, image in enumerate(images(2)):
        slam.track(image, 0.1 * t)
    assert slam.finish().warnings == ["only 2 frames tracked: too few for a meaningful trajectory or ATE "
                                      "(at least 5)"]


def test_track_returns_each_frame_s_pose_once_as_soon_as_its_window_is_tracked():
    """Window 4: frames 0-3 come with frame 3, 4-7 with frame 7, 8-9 from flush; each frame once,
    in order, with its time, the tracker's pose, PoseNet's and whether it became a keyframe."""
    slam = make_slam()
    got = {}
    for t, image in enumerate(images()):
        out = slam.track(image, 0.1 * t)
        assert [f.index for f in out] == ([t - 3, t - 2, t - 1, t] if t in (3, 7) else [])
        got.update((f.index, (t, f)) for f in out)
    rest = slam.flush()
    assert [f.index for f in rest] == [8, 9] and slam.flush() == []
    got.update((f.index, (None, f)) for f in rest)
    res = slam.finish()
    assert sorted(got) == list(range(N))
    for i, (_, f) in got.items():
        assert f.t == pytest.approx(0.1 * i)
        np.testing.assert_allclose(f.T_world_posenet, res.f2f[i], atol=1e-12)
        np.testing.assert_allclose(f.T_world_cam, straight()[i], atol=1e-6)  # noise-free ground truth
    assert [i for i, (_, f) in sorted(got.items()) if f.keyframe] == [k.frame for k in res.keyframes]
    latest = {i: max(k.id for k in res.keyframes if k.frame <= i) for i in range(N)}
    assert all(f.keyframe_id == latest[i] for i, (_, f) in got.items())


def test_poses_follow_the_live_graph_and_keyframe_depth_is_public(tmp_path, monkeypatch):
    from backend.pose_graph import PoseGraph

    slam = make_slam(spill_dir=tmp_path)
    for image in images():
        slam.track(image)
    slam.flush()
    now = slam.poses()
    assert now.shape == (N, 4, 4)
    np.testing.assert_allclose(now[:, :3, 3], straight()[:, :3, 3], atol=1e-4)
    # the live estimate moved: every frame moves with its keyframe, by the same rigid motion
    shift = np.eye(4)
    shift[:3, 3] = [1.0, 0.0, 0.0]
    moved = {k: shift @ T for k, T in slam.system.graph.estimate.items()}
    assert len(moved) == 4
    monkeypatch.setattr(PoseGraph, "estimate", property(lambda self: moved))
    np.testing.assert_allclose(slam.poses()[:, :3, 3], now[:, :3, 3] + [1.0, 0.0, 0.0], atol=1e-9)
    image, depth = slam.keyframe_depth(1)
    assert image.shape == (H, W, 3) and depth.shape == (H, W) and np.allclose(depth, 6.0, rtol=1e-3)
    with pytest.raises(scslam.SlamStateError, match="no keyframe 99"):
        slam.keyframe_depth(99)
    slam.finish()
