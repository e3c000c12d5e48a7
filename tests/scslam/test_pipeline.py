"""Pieces of the pipeline: config mapping, front ends, the streaming system, loop truth."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from backend.loop_closure import LoopCandidate
from frontend.epipolar import EpipolarConfig
from scslam.config import Config
from scslam.datasets import Frame
from scslam.errors import ConfigError, DatasetError
from scslam.pipeline import (
    GroundTruthFrontEnd,
    LoopRecord,
    NetworkFrontEnd,
    SlamSystem,
    default_run_dir,
    drifting_odometry,
    loop_closure_config,
    pose_graph_config,
    refine_config,
    resolve_run_config,
    tracker_config,
    tsdf_config,
)
from scslam.report import loop_truth

W, H = 32, 24
K = np.array([[30.0, 0.0, 16.0], [0.0, 30.0, 12.0], [0.0, 0.0, 1.0]])


def rot_y(deg: float) -> np.ndarray:
    a = math.radians(deg)
    T = np.eye(4)
    T[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    return T


def path(n: int, step: float = 1.0, turn_deg: float = 3.0) -> np.ndarray:
    poses = [np.eye(4)]
    for _ in range(n - 1):
        T = rot_y(turn_deg)
        T[:3, 3] = [0.1, 0.0, step]
        poses.append(poses[-1] @ T)
    return np.array(poses)


def frames(n: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        depth = rng.uniform(5.0, 20.0, (H, W)).astype(np.float32)
        out.append(Frame(i, f"{i:06d}", rng.integers(0, 256, (H, W, 3), dtype=np.uint8), i / 10, K, None, depth))
    return out


# ----------------------------------------------------------------------------------------------
# configuration


def test_config_sections_reach_the_backend_dataclasses():
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.window, cfg.tracker.fb_average = "every", 3, True
    cfg.pose_graph.similarity, cfg.pose_graph.loop_sigmas = True, [0.5] * 6
    cfg.loops.min_inliers, cfg.loops.ratio = 77, 0.7
    cfg.tsdf.voxel_size, cfg.tsdf.max_depth, cfg.tsdf.min_observations = 0.25, 0.0, 2
    cfg.tracker.refine, cfg.tracker.refine_points, cfg.tracker.refine_iterations = "direct", 1234, [3, 2]
    align = refine_config(cfg)
    mapped = [(cfg.tracker, tracker_config(cfg)), (cfg.pose_graph, pose_graph_config(cfg)),
              (cfg.loops, loop_closure_config(cfg)), (cfg.tsdf, tsdf_config(cfg))]
    own = {"online", "enabled", "descriptor", "every", "background", "max_blocks", "refine"}  # used by the pipeline itself
    for section, target in mapped:
        for f in dataclasses.fields(section):
            if f.name in own:
                continue
            value = getattr(section, f.name)
            # tracker.refine_* go to the aligner's settings (frontend.align.AlignConfig),
            # tracker.epipolar_* to the epipolar refiner's (below)
            if f.name.startswith("epipolar_"):
                continue
            got = getattr(align, f.name[len("refine_"):]) if f.name.startswith("refine_") else getattr(target, f.name)
            if f.name in ("voxel_size", "max_depth") and value == 0:
                assert got is None, f.name  # 0 = relative to the first keyframe's depth
            else:
                assert (list(got) if isinstance(got, tuple) else got) == value, f.name
    assert loop_closure_config(cfg).seed == cfg.runtime.seed
    cfg.tracker.refine, cfg.tracker.epipolar_scale, cfg.tracker.epipolar_features = "epipolar", "posenet", 321
    cfg.tracker.epipolar_lk_window, cfg.tracker.epipolar_ransac_threshold, cfg.tracker.epipolar_min_parallax = 13, 0.7, 2.5
    epi = refine_config(cfg)
    assert isinstance(epi, EpipolarConfig)
    for f in dataclasses.fields(cfg.tracker):
        if f.name.startswith("epipolar_"):
            assert getattr(epi, f.name[len("epipolar_"):]) == getattr(cfg.tracker, f.name), f.name


def test_bad_section_values_name_the_key():
    cfg = Config()
    cfg.tsdf.every = 0
    with pytest.raises(ConfigError, match="tsdf.every"):
        tsdf_config(cfg)
    cfg = Config()
    cfg.tsdf.voxel_size = -1.0
    with pytest.raises(ConfigError, match="tsdf.voxel_size"):
        tsdf_config(cfg)


def test_kitti_root_from_option_then_config_then_environment(tmp_path):
    env = {"KITTI_ODOMETRY_ROOT": "/from/env"}
    cfg = Config()
    assert resolve_run_config(cfg, sequence="06", environ=env).data.root == "/from/env"
    cfg.data.root = "/from/config"
    got = resolve_run_config(cfg, sequence="06", environ=env)
    assert (got.data.root, got.data.sequence, got.data.kind) == ("/from/config", "06", "kitti_odometry")
    assert resolve_run_config(cfg, sequence="06", kitti_root="/from/option", environ=env).data.root == "/from/option"
    assert cfg.data.sequence == "09" and cfg.data.root == "/from/config"  # the input is not modified
    with pytest.raises(ConfigError) as err:
        resolve_run_config(Config(), sequence="06", environ={})
    assert all(s in str(err.value) for s in ("--kitti-root", "data.root", "KITTI_ODOMETRY_ROOT"))
    assert resolve_run_config(Config(), weights="w.pth", environ=env).run.weights == "w.pth"


def test_own_footage_needs_intrinsics(tmp_path):
    (tmp_path / "images").mkdir()
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"")
    got = resolve_run_config(Config(), input_path=tmp_path / "images", intrinsics="cam.yaml")
    assert (got.data.kind, got.data.root, got.data.intrinsics) == ("folder", str(tmp_path / "images"), "cam.yaml")
    assert resolve_run_config(Config(), input_path=video, intrinsics="cam.yaml").data.kind == "video"
    with pytest.raises(ConfigError, match="--intrinsics"):
        resolve_run_config(Config(), input_path=video)
    with pytest.raises(ConfigError, match="not both"):
        resolve_run_config(Config(), input_path=video, intrinsics="cam.yaml", sequence="09")
    with pytest.raises(ConfigError, match="no such"):
        resolve_run_config(Config(), input_path=tmp_path / "missing", intrinsics="cam.yaml")
    with pytest.raises(ConfigError, match="only used with --input"):
        resolve_run_config(Config(), sequence="09", intrinsics="cam.yaml", environ={"KITTI_ODOMETRY_ROOT": "x"})


def test_default_run_dir_names_the_sequence_or_input():
    cfg = Config()
    cfg.output.dir = "runs"
    assert str(default_run_dir(cfg)) == "runs/run_09"
    cfg.data.kind, cfg.data.root = "video", "/videos/my clip.mp4"
    assert str(default_run_dir(cfg)) == "runs/run_my_clip"


# ----------------------------------------------------------------------------------------------
# front ends


def test_drifting_odometry_is_seeded_and_exact_without_noise():
    gt = path(30)
    poses, scales = drifting_odometry(gt, 0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(poses, gt, atol=1e-9)
    np.testing.assert_array_equal(scales, 1.0)
    a, sa = drifting_odometry(gt, 3, 0.5, 0.05, 0.01)
    b, sb = drifting_odometry(gt, 3, 0.5, 0.05, 0.01)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa, sb)
    np.testing.assert_allclose(a[0], gt[0])
    assert np.linalg.norm(a[-1, :3, 3] - gt[-1, :3, 3]) > 0.05 and np.ptp(sa) > 0
    c, _ = drifting_odometry(gt, 4, 0.5, 0.05, 0.01)
    assert not np.allclose(a, c)


def test_ground_truth_front_end_serves_registered_frames():
    gt, fs = path(6), frames(6)
    front = GroundTruthFrontEnd(gt, (W, H), seed=0, rotation_noise_deg=0.0, translation_noise=0.0, scale_drift=0.05)
    for i, f in enumerate(fs):
        front.register(i, f)
    tgt = np.stack([fs[1].image, fs[4].image])
    ref = np.stack([fs[2].image, fs[0].image])
    T = front.pose_fn(tgt, ref)  # T_ref_tgt
    assert T.shape == (2, 4, 4)
    p = front.poses
    np.testing.assert_allclose(T[0], np.linalg.inv(p[2]) @ p[1], atol=1e-12)
    np.testing.assert_allclose(T[1], np.linalg.inv(p[0]) @ p[4], atol=1e-12)
    # rotations are exact without rotation noise; translations carry the drifting scale
    np.testing.assert_allclose(p[:, :3, :3], gt[:, :3, :3], atol=1e-12)
    depth, desc = front.depth_fn(np.stack([fs[3].image, fs[5].image]))
    assert desc is None and depth.shape == (2, H, W) and depth.dtype == np.float32
    np.testing.assert_allclose(depth[0], fs[3].depth * front.scales[3], rtol=1e-6)
    np.testing.assert_allclose(depth[1], fs[5].depth * front.scales[5], rtol=1e-6)
    with pytest.raises(DatasetError, match="not registered"):
        front.pose_fn(np.zeros((1, H, W, 3), np.uint8), tgt[:1])


def test_ground_truth_front_end_reads_depth_pngs(tmp_path):
    import cv2

    f = frames(1)[0]
    cv2.imwrite(str(tmp_path / f"{f.name}.png"), np.full((2 * H, 2 * W), 2560, np.uint16))  # 10 m, twice the size
    front = GroundTruthFrontEnd(path(1), (W, H), depth_dir=tmp_path, rotation_noise_deg=0.0,
                                translation_noise=0.0, scale_drift=0.0)
    front.register(0, dataclasses.replace(f, depth=None))
    depth, _ = front.depth_fn(f.image[None])
    assert depth.shape == (1, H, W)
    np.testing.assert_allclose(depth, 10.0)


def test_network_front_end_gives_depth_and_pooled_encoder_descriptors():
    import torch

    from frontend.inference import DepthPredictor, PosePredictor
    from frontend.networks import build_depth_net, build_pose_net

    torch.manual_seed(0)
    depth = DepthPredictor(build_depth_net(), size=(96, 64), bf16=False)
    pose = PosePredictor(build_pose_net(), size=(96, 64))
    images = np.random.default_rng(0).integers(0, 256, (3, 40, 60, 3), dtype=np.uint8)
    d, desc = NetworkFrontEnd(depth, pose, descriptors=True).depth_fn(images)
    assert d.shape == (3, 64, 96) and np.all(d > 0)
    assert desc.shape == (3, 512) and desc.dtype == np.float32 and np.all(np.isfinite(desc))
    assert not np.allclose(desc[0], desc[1])
    d2, none = NetworkFrontEnd(depth, pose).depth_fn(images)
    assert none is None
    np.testing.assert_allclose(d2, d, rtol=1e-5)  # the hook does not change the depth
    T = NetworkFrontEnd(depth, pose).pose_fn(images[:2], images[1:])
    assert T.shape == (2, 4, 4) and np.allclose(T[:, 3], [0, 0, 0, 1])


# ----------------------------------------------------------------------------------------------
# the streaming system


def make_system(tmp_path, gt, fs, every=3, optimizer="gnc", **noise):
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every, cfg.tracker.window = "every", every, 4
    cfg.pose_graph.optimizer = optimizer
    noise = {"rotation_noise_deg": 0.3, "translation_noise": 0.02, "scale_drift": 0.0, **noise}
    front = GroundTruthFrontEnd(gt, (W, H), seed=1, **noise)
    system = SlamSystem(K, front, tracker_config(cfg), pose_graph_config(cfg), None, tmp_path)
    for f in fs:
        system.add_frame(f)
    system.flush()
    return system, front


def test_frames_between_keyframes_follow_their_odometry(tmp_path):
    gt, fs = path(14), frames(14)
    system, front = make_system(tmp_path, gt, fs)
    sol = system.solve()
    assert [k.frame for k in sol.keyframes] == [0, 3, 6, 9, 12]
    np.testing.assert_allclose(sol.f2f, front.poses, atol=1e-9)
    np.testing.assert_allclose(sol.opt, sol.f2f, atol=1e-6)  # no loop: the graph keeps the chain
    for k in sol.keyframes:  # spilled image and depth, read back for the map
        with np.load(k.path) as data:
            np.testing.assert_array_equal(data["image"], fs[k.frame].image)
            assert data["depth"].shape == (H, W)


def test_solve_rebuilds_a_graph_that_missed_an_update(tmp_path):
    gt, fs = path(14), frames(14)
    system, _ = make_system(tmp_path, gt, fs, rotation_noise_deg=0.0, translation_noise=0.0)
    live = system.graph
    # a loop 0 <- 4 recorded as accepted but never handed to the graph (Ctrl-C between the two)
    T_0_4 = np.linalg.inv(gt[0]) @ gt[12]
    c = LoopCandidate(0, 4, 1.0, 100, 90, 0.9, True, T_0_4, 1.0, 1.0, "accepted")
    system.loops.append(LoopRecord(c, 0, 12))
    sol = system.solve()
    assert system.graph is not live and system.graph.num_loops == 1
    np.testing.assert_allclose(sol.opt, gt, atol=1e-5)  # exact odometry and loop: exact result
    assert sol.loops[0].gnc_weight == pytest.approx(1.0, abs=1e-3) and sol.loops[0].used


def test_frames_between_corrected_keyframes_have_no_jumps(tmp_path):
    gt, fs = path(21), frames(21)
    system, _ = make_system(tmp_path, gt, fs, every=4, optimizer="lm", rotation_noise_deg=2.0)
    T_0_5 = np.linalg.inv(gt[0]) @ gt[20]  # keyframe 5 (frame 20) seen again from keyframe 0
    system.loops.append(LoopRecord(LoopCandidate(0, 5, 1.0, 100, 90, 0.9, True, T_0_5, 1.0, 1.0, "accepted"), 0, 20))
    sol = system.solve()
    assert np.linalg.norm(sol.opt[20, :3, 3] - gt[20, :3, 3]) < 0.8 * np.linalg.norm(sol.f2f[20, :3, 3] - gt[20, :3, 3])
    for k in sol.keyframes:
        np.testing.assert_allclose(sol.opt[k.frame], sol.keyframe_poses[k.id], atol=1e-9)

    def motion_error(P):  # how far each frame-to-frame motion departs from the odometry's
        rel = np.linalg.inv(P[:-1]) @ P[1:]
        odo = np.linalg.inv(sol.f2f[:-1]) @ sol.f2f[1:]
        return np.linalg.norm(rel[:, :3, 3] - odo[:, :3, 3], axis=1)

    # placed from the keyframe before only, frames would jump where the next keyframe begins;
    # blended, the correction is spread over the frames between keyframes
    before = np.array([sol.keyframe_poses[k] @ T for k, T in zip(system.frame_keyframe, system.T_kf_frame)])
    jumps = motion_error(before)
    assert jumps.max() > 0.01 and np.count_nonzero(jumps > 1e-6) == 5
    assert motion_error(sol.opt).max() < 0.5 * jumps.max()


def test_solve_leaves_out_keyframes_whose_frame_was_not_tracked(tmp_path):
    gt, fs = path(8), frames(8)
    system, _ = make_system(tmp_path, gt, fs)
    system.f2f.pop()  # as if Ctrl-C came between the keyframe's record and its frame's pose
    system.frame_keyframe.pop()
    system.T_kf_frame.pop()
    assert system.keyframes[-1].frame == 6
    sol = system.solve()
    assert len(sol.opt) == 7 and [k.frame for k in sol.keyframes] == [0, 3, 6]
    system.f2f = system.f2f[:6]
    sol = system.solve()
    assert len(sol.opt) == 6 and [k.frame for k in sol.keyframes] == [0, 3]


# ----------------------------------------------------------------------------------------------
# loop truth


def test_loop_truth_counts_precision_and_recall():
    gt = path(40, step=1.0, turn_deg=0.0)
    gt[30:] = gt[:10]  # frames 30..39 revisit frames 0..9, 3 m to the side
    gt[30:, 0, 3] += 3.0
    kf = list(range(0, 40, 2))
    exact = np.linalg.inv(gt[0]) @ gt[30]
    wrong = exact.copy()
    wrong[:3, 3] += [2.0, 0.0, 0.0]

    def record(i, j, fi, fj, T, accepted=True, weight=None):
        c = LoopCandidate(i, j, 0.9, 50, 40, 0.8, accepted, T, 1.0, 1.0, "accepted" if accepted else "few inliers")
        return LoopRecord(c, fi, fj, weight)

    scaled = exact.copy()
    scaled[:3, 3] /= 2.0  # in units of half a metre
    loops = [record(0, 15, 0, 30, scaled), record(1, 16, 2, 32, wrong, weight=0.0),
             record(2, 17, 4, 34, None, accepted=False)]
    truth = loop_truth(loops, kf, gt, exclude_recent=5, scale=2.0)
    assert truth.true == [True, False, False]
    assert (truth.accepted, truth.true_accepted, truth.used, truth.true_used) == (2, 1, 1, 1)
    assert truth.precision == pytest.approx(0.5)
    assert truth.revisit_queries == 5  # keyframes at frames 30, 32, ..., 38
    assert truth.recall == pytest.approx(1 / 5)
    assert loop_truth(loops, kf, gt, exclude_recent=5, scale=1.0).true[0] is False  # wrong units
