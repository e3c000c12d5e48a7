"""The pipeline's fast paths: frames read ahead on a thread, loops detected on a thread, stage
timings split by network, network precision from the config. Each must leave results unchanged."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from backend.loop_closure import LoopCandidate, LoopClosureConfig
from scslam.config import Config
from scslam.datasets import Frame
from scslam.errors import ConfigError
from scslam.pipeline import (
    LOOP_BACKLOG,
    GroundTruthFrontEnd,
    NetworkFrontEnd,
    Prefetcher,
    SlamSystem,
    heap_trimmer,
    network_precision,
    pose_graph_config,
    tracker_config,
)

W, H = 32, 24
K = np.array([[30.0, 0.0, 16.0], [0.0, 30.0, 12.0], [0.0, 0.0, 1.0]])


def circle(n: int, radius: float = 10.0) -> np.ndarray:
    """``T_world_cam`` once round a circle in the x-z plane, so the last frames revisit the first."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i, a in enumerate(np.linspace(0.0, 2 * np.pi, n, endpoint=False)):
        fwd = np.array([-np.sin(a), 0.0, np.cos(a)])
        poses[i, :3, 0], poses[i, :3, 1], poses[i, :3, 2] = [fwd[2], 0.0, -fwd[0]], [0.0, 1.0, 0.0], fwd
        poses[i, :3, 3] = [radius * np.cos(a) - radius, 0.0, radius * np.sin(a)]
    return poses


def frames(n: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    return [
        Frame(i, f"{i:06d}", rng.integers(0, 256, (H, W, 3), dtype=np.uint8), i / 10, K, None,
              rng.uniform(5.0, 20.0, (H, W)).astype(np.float32))
        for i in range(n)
    ]


# ----------------------------------------------------------------------------------------------
# reading ahead


def test_prefetcher_keeps_order_and_raises_the_source_error_in_turn():
    assert list(Prefetcher(range(50), 3)) == list(range(50))

    def failing():
        yield from range(5)
        raise ValueError("frame 5: unreadable")

    frames = Prefetcher(failing(), 2)
    assert [next(frames) for _ in range(5)] == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="frame 5"):
        next(frames)
    with pytest.raises(StopIteration):  # and it stays finished
        next(frames)


def test_prefetcher_reads_ahead_at_most_its_depth_and_close_stops_it():
    produced = []

    def endless():
        i = 0
        while True:
            produced.append(i)
            yield i
            i += 1

    pre = Prefetcher(endless(), 4)
    assert next(pre) == 0
    time.sleep(0.3)
    # one item consumed, four queued, at most one more read while the thread waits to queue it
    assert 5 <= len(produced) <= 6
    pre.close()
    assert not pre._thread.is_alive()
    stopped = len(produced)
    time.sleep(0.1)
    assert len(produced) == stopped
    with pytest.raises(StopIteration):
        next(pre)
    with pytest.raises(ConfigError, match="runtime.prefetch"):
        Prefetcher([], 0)


# ----------------------------------------------------------------------------------------------
# loops on a background thread


class ScriptedDetector:
    """Stands in for the loop detector: keyframe ``j`` in ``loops`` closes an exact loop to
    keyframe 0; every call sleeps a seeded random time, so background work finishes out of step
    with the frame loop."""

    def __init__(self, kf_poses: dict[int, np.ndarray], loops: set[int], seed: int = 0):
        self.kf_poses, self.loops = kf_poses, loops
        self.rng = np.random.default_rng(seed)
        self.threads: set[str] = set()
        self.order: list[int] = []

    def add_keyframe(self, index, image, depth, descriptor=None, pose=None):
        time.sleep(float(self.rng.uniform(0.0, 0.02)))
        self.threads.add(threading.current_thread().name)
        self.order.append(index)
        if index == 0:
            return []
        if index not in self.loops:
            return [LoopCandidate(0, index, 0.1, 5, 0, 0.0, False, None, float("nan"), None, "few inliers")]
        T_0_j = np.linalg.inv(self.kf_poses[0]) @ self.kf_poses[index]
        return [LoopCandidate(0, index, 0.9, 100, 90, 0.9, True, T_0_j, 1.0, 1.0, "accepted")]


class SlowFrontEnd(GroundTruthFrontEnd):
    """Ground-truth front end whose networks take a known time (pose 2 ms, depth 5 ms per call);
    raises KeyboardInterrupt in the pose call at frame ``interrupt_at`` (as Ctrl-C would)."""

    interrupt_at: int | None = None

    def pose_fn(self, tgt, ref):
        time.sleep(0.002)
        if self.interrupt_at is not None and self._lookup(ref[-1]) >= self.interrupt_at:
            raise KeyboardInterrupt
        return super().pose_fn(tgt, ref)

    def depth_fn(self, images):
        time.sleep(0.005)
        return super().depth_fn(images)


def run_system(tmp_path, background: bool, interrupt_at: int | None = None, n: int = 40, trim: bool = False):
    gt, fs = circle(n), frames(n)
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every, cfg.tracker.window = "every", 2, 4
    cfg.pose_graph.optimizer = "lm"
    front = SlowFrontEnd(gt, (W, H), seed=3, rotation_noise_deg=1.0, translation_noise=0.02, scale_drift=0.0)
    front.interrupt_at = interrupt_at
    spill = tmp_path / ("bg" if background else "fg")
    spill.mkdir()
    system = SlamSystem(K, front, tracker_config(cfg), pose_graph_config(cfg), LoopClosureConfig(), spill,
                        background_loops=background, trim_memory=trim)
    kf_poses = {i // 2: gt[i] for i in range(0, n, 2)}  # loops measure the true motion
    system.detector = ScriptedDetector(kf_poses, loops={17, 18, 19})
    backlog = []
    try:
        for f in fs:
            system.add_frame(f)
            backlog.append(len(system._waiting))
        system.flush()
    except KeyboardInterrupt:
        pass
    try:
        return system, system.solve(), backlog
    finally:
        system.close()


def test_background_loop_detection_gives_the_same_solution(tmp_path):
    fg_system, fg, _ = run_system(tmp_path, background=False)
    bg_system, bg, backlog = run_system(tmp_path, background=True)
    assert fg_system.detector.threads == {threading.current_thread().name}
    assert bg_system.detector.threads == {"scslam-loops_0"}
    assert bg_system.detector.order == list(range(20))
    assert 1 <= max(backlog) <= LOOP_BACKLOG  # work was pending, never too much
    assert [(r.candidate.i, r.candidate.j, r.frame_j) for r in bg.loops] == \
        [(r.candidate.i, r.candidate.j, r.frame_j) for r in fg.loops]
    assert sum(r.used for r in bg.loops) == 3
    assert bg_system.graph.num_loops == 3 and bg_system.graph.keyframes == list(range(20))
    np.testing.assert_allclose(bg.opt, fg.opt, rtol=0, atol=1e-9)
    np.testing.assert_allclose(bg.f2f, fg.f2f, rtol=0, atol=0)
    # the loops pulled the drifting chain back: the last frame lands nearer the truth
    gt = circle(40)
    assert np.linalg.norm(bg.opt[-1, :3, 3] - gt[-1, :3, 3]) < 0.5 * np.linalg.norm(bg.f2f[-1, :3, 3] - gt[-1, :3, 3])
    t = bg_system.timer.seconds
    assert t["loops_work"] > 0.05  # ~10 ms per keyframe, on the background thread


def test_interrupted_run_with_background_loops_keeps_every_tracked_keyframe(tmp_path):
    system, sol, _ = run_system(tmp_path, background=True, interrupt_at=38)
    n = len(sol.f2f)
    assert 30 <= n < 38
    assert [k.frame for k in sol.keyframes] == list(range(0, n, 2))
    assert {r.candidate.j for r in sol.loops} == {k.id for k in sol.keyframes if k.id > 0}
    assert len(sol.opt) == n and np.all(np.isfinite(sol.opt))
    assert not system._waiting


def test_network_time_is_split_into_pose_and_depth(tmp_path):
    system, _, _ = run_system(tmp_path, background=False, n=16)
    t = system.timer.seconds
    assert t["pose_net"] >= 0.002 * 4 and t["depth_net"] >= 0.005 * 4  # 4 windows of 4 frames
    assert t["networks"] == pytest.approx(t["pose_net"] + t["depth_net"])
    assert t["memory"] == 0.0


@pytest.mark.skipif(heap_trimmer() is None, reason="no malloc_trim in this C library (glibc only)")
def test_heap_is_trimmed_after_every_window(tmp_path, monkeypatch):
    from scslam import pipeline

    calls = []
    trim = heap_trimmer()
    monkeypatch.setattr(pipeline, "heap_trimmer", lambda: lambda: calls.append(trim()))
    system, sol, _ = run_system(tmp_path, background=False, n=16, trim=True)
    assert len(calls) == 4 and set(calls) <= {0, 1}  # one per window of 4 frames; malloc_trim returns 0 or 1
    assert system.timer.seconds["memory"] > 0 and len(sol.opt) == 16


# ----------------------------------------------------------------------------------------------
# precision of the networks


def test_network_precision_reaches_the_predictors(tmp_path):
    import torch

    from frontend.networks import build_depth_net, build_pose_net
    from frontend.networks.checkpoints import save_checkpoint

    cfg = Config()
    assert network_precision(cfg) == (None, None)
    cfg.run.pose_precision, cfg.run.depth_precision = "bf16", "fp32"
    assert network_precision(cfg) == (True, False)
    torch.manual_seed(0)
    path = save_checkpoint(tmp_path / "w.pth", {"depth": build_depth_net(), "pose": build_pose_net()})
    front = NetworkFrontEnd.from_weights(path, size=(64, 64), pose_bf16=True, depth_bf16=False)
    assert front.pose.bf16 and not front.depth.bf16
    front = NetworkFrontEnd.from_weights(path, size=(64, 64), pose_bf16=False, depth_bf16=True)
    assert not front.pose.bf16 and front.depth.bf16
    images = np.random.default_rng(1).integers(0, 256, (6, 64, 64, 3), dtype=np.uint8)
    chained = front.pose_sequence_fn(images)  # each frame prepared once
    assert chained.shape == (5, 4, 4)
    np.testing.assert_allclose(chained, front.pose_fn(images[:-1], images[1:]), rtol=1e-6, atol=1e-9)


# ----------------------------------------------------------------------------------------------
# the map in bounded memory


def wall_keyframes(tmp_path, n: int = 40):
    """Keyframes 1 m apart sliding along a textured wall about 5 m ahead, slightly tilted
    (spilled as the pipeline does)."""
    from scslam.pipeline import KeyframeRecord

    Kw = np.array([[50.0, 0.0, 32.0], [0.0, 50.0, 24.0], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, (48, 64 + 8 * n, 3), dtype=np.uint8)
    records, poses = [], {}
    for k in range(n):
        T = np.eye(4)
        T[0, 3] = float(k)
        path = tmp_path / f"kf_{k:06d}.npz"
        depth = np.repeat(5.0 + 0.02 * (np.arange(48, dtype=np.float32)[:, None] - 24), 64, axis=1)
        np.savez(path, image=np.ascontiguousarray(texture[:, 8 * k: 8 * k + 64]), depth=depth)
        records.append(KeyframeRecord(k, 3 * k, T, 5.0, (), path))
        poses[k] = T
    return records, poses, Kw


def test_map_in_submaps_bounds_the_volume_and_writes_their_union(tmp_path):
    import open3d as o3d

    from backend.mapping import TSDFConfig
    from scslam.pipeline import build_map

    records, poses, Kw = wall_keyframes(tmp_path)
    scales = dict.fromkeys(poses, 1.0)
    config = TSDFConfig(voxels_per_depth=64.0)
    one = build_map(records, poses, scales, Kw, (64, 48), config, tmp_path / "one.ply", tmp_path / "one_cloud.ply")
    parts = build_map(records, poses, scales, Kw, (64, 48), config, tmp_path / "parts.ply",
                      tmp_path / "parts_cloud.ply", max_blocks=one.max_blocks // 3)
    assert one.submaps == 1 and parts.submaps >= 3
    assert parts.max_blocks < one.max_blocks / 2  # the budget plus what one keyframe added
    single = o3d.io.read_triangle_mesh(str(tmp_path / "one.ply"))
    union = o3d.io.read_triangle_mesh(str(tmp_path / "parts.ply"))
    V, F = np.asarray(union.vertices), np.asarray(union.triangles)
    assert (len(V), len(F)) == (parts.vertices, parts.faces) and len(F) >= len(single.triangles)
    np.testing.assert_allclose(V[:, 2], 5.0, atol=0.7)  # every submap's surface is the wall
    # together the submaps cover the wall as far as the single volume does
    ext_single = np.asarray(single.vertices)[:, 0].min(), np.asarray(single.vertices)[:, 0].max()
    assert V[:, 0].min() == pytest.approx(ext_single[0], abs=0.1)
    assert V[:, 0].max() == pytest.approx(ext_single[1], abs=0.1)
    cloud = o3d.io.read_point_cloud(str(tmp_path / "parts_cloud.ply"))
    assert len(cloud.points) == parts.points > 0


def test_command_line_lets_openmp_threads_sleep_unless_told_otherwise(monkeypatch):
    import os

    from scslam.cli import main

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    with pytest.raises(SystemExit):
        main(["--version"])
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    with pytest.raises(SystemExit):
        main(["--version"])
    assert os.environ["OMP_WAIT_POLICY"] == "ACTIVE"
