"""The streaming system (:mod:`scslam.slam.system`): frames placed between keyframes, graphs rebuilt
after an interruption, loops detected on a background thread, stage timings, heap trimming."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from helpers.motion import H, K, W, frames, path

from backend.loop_closure import LoopCandidate, LoopClosureConfig
from scslam.config import Config
from scslam.datasets import Frame
from scslam.slam import threads
from scslam.slam.frontends import GroundTruthFrontEnd
from scslam.slam.keyframes import KeyframeStore
from scslam.slam.settings import pose_graph_config, tracker_config
from scslam.slam.system import LOOP_BACKLOG, LoopRecord, SlamSystem


def loop_frames(n: int, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    return [
        Frame(i, f"{i:06d}", rng.integers(0, 256, (H, W, 3), dtype=np.uint8), i / 10, K, None,
              rng.uniform(5.0, 20.0, (H, W)).astype(np.float32))
        for i in range(n)
    ]


def circle(n: int, radius: float = 10.0) -> np.ndarray:
    """``T_world_cam`` once round a circle in the x-z plane, so the last frames revisit the first."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i, a in enumerate(np.linspace(0.0, 2 * np.pi, n, endpoint=False)):
        fwd = np.array([-np.sin(a), 0.0, np.cos(a)])
        poses[i, :3, 0], poses[i, :3, 1], poses[i, :3, 2] = [fwd[2], 0.0, -fwd[0]], [0.0, 1.0, 0.0], fwd
        poses[i, :3, 3] = [radius * np.cos(a) - radius, 0.0, radius * np.sin(a)]
    return poses


# ----------------------------------------------------------------------------------------------
# frames placed between keyframes


def make_system(tmp_path, gt, fs, every=3, optimizer="gnc", spill=True, **noise):
    """A system on ``fs`` with the ground-truth front end, its keyframes spilled to ``tmp_path``
    (kept in memory unless ``spill``)."""
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every, cfg.tracker.window = "every", every, 4
    cfg.pose_graph.optimizer = optimizer
    noise = {"rotation_noise_deg": 0.3, "translation_noise": 0.02, "scale_drift": 0.0, **noise}
    front = GroundTruthFrontEnd(gt, (W, H), seed=1, **noise)
    store = KeyframeStore(tmp_path) if spill else None
    system = SlamSystem(K, front, tracker_config(cfg), pose_graph_config(cfg), None, store)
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


def test_keyframes_stay_in_memory_without_a_spill_folder(tmp_path):
    gt, fs = path(14), frames(14)
    system, _ = make_system(tmp_path, gt, fs, spill=False)
    sol = system.solve()
    assert system.store.spill_dir is None and system.store.loop_feature_dir is None
    assert len(system.store) == len(sol.keyframes) == 5 and not list(tmp_path.iterdir())
    for k in sol.keyframes:
        assert k.path is None
        image, depth = system.store.load(k.id)
        np.testing.assert_array_equal(image, fs[k.frame].image)
        assert depth.shape == (H, W) and depth.dtype == np.float32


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
    gt, fs = circle(n), loop_frames(n)
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every, cfg.tracker.window = "every", 2, 4
    cfg.pose_graph.optimizer = "lm"
    front = SlowFrontEnd(gt, (W, H), seed=3, rotation_noise_deg=1.0, translation_noise=0.02, scale_drift=0.0)
    front.interrupt_at = interrupt_at
    spill = tmp_path / ("bg" if background else "fg")
    spill.mkdir()
    system = SlamSystem(K, front, tracker_config(cfg), pose_graph_config(cfg), LoopClosureConfig(), KeyframeStore(spill),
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


@pytest.mark.skipif(threads.heap_trimmer() is None, reason="no malloc_trim in this C library (glibc only)")


def test_heap_is_trimmed_every_32_frames_after_a_window(tmp_path, monkeypatch):
    calls = []
    trim = threads.heap_trimmer()
    monkeypatch.setattr(threads, "heap_trimmer", lambda: lambda: calls.append(trim()))
    system, sol, _ = run_system(tmp_path, background=False, n=72, trim=True)
    # 18 windows of 4 frames: a trim after every 8th; malloc_trim returns 0 or 1
    assert threads.TRIM_EVERY_FRAMES == 32 and len(calls) == 2 and set(calls) <= {0, 1}
    assert system.timer.seconds["memory"] > 0 and len(sol.opt) == 72


def test_every_nth_runs_on_every_nth_call_only():
    ran = []
    fn = threads.every_nth(lambda: ran.append(len(ran)) or "done", 3)
    assert [fn() for _ in range(7)] == [None, None, "done", None, None, "done", None]
    assert ran == [0, 1]
    assert [threads.every_nth(lambda: 1, 1)() for _ in range(2)] == [1, 1]


# ----------------------------------------------------------------------------------------------
# odometry edges weighed by the refinement


@pytest.mark.parametrize("similarity", [False, True])
def test_refined_keyframe_pairs_get_posenet_motion_beside_them(tmp_path, similarity):
    """Where the refiner accepted a frame between two keyframes, PoseNet's motion enters the graph
    beside the refined one (two edges, weighed by the acceptance share); elsewhere one edge. The
    graph rebuilt after an interruption holds the same edges and gives the same solution, and the
    keyframe sits between the two chains."""
    from types import SimpleNamespace

    gt, fs = path(19), frames(19)
    cfg = Config()
    cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every, cfg.tracker.window = "every", 3, 4
    cfg.pose_graph.optimizer, cfg.pose_graph.similarity = "lm", similarity
    front = GroundTruthFrontEnd(gt, (W, H), seed=1, rotation_noise_deg=0.3, translation_noise=0.02, scale_drift=0.0)
    system = SlamSystem(K, front, tracker_config(cfg), pose_graph_config(cfg), None, KeyframeStore(tmp_path))
    nudge = np.eye(4)
    nudge[0, 3] = 0.03
    calls = []

    def refine(key, kf_image, kf_depth, cur_image, T_cur_kf):
        # accepted on frames 4-6 only (the keyframe pair 3-6), a fixed nudge off PoseNet's pose
        i = len(calls) + 1  # frames 1.. are refined in order
        calls.append(i)
        ok = 4 <= i <= 6
        return SimpleNamespace(T_cur_kf=nudge @ T_cur_kf if ok else T_cur_kf, accepted=ok,
                               reason="" if ok else "cost lowered too little", cost_before=0.1, cost_after=0.05)

    system.tracker.refine_fn = refine
    for f in fs:
        system.add_frame(f)
    system.flush()
    kfs = system.keyframes
    assert [k.frame for k in kfs] == [0, 3, 6, 9, 12, 15, 18]
    assert system.graph.num_odometry == len(kfs) - 1 + 1  # one pair (3, 6) holds two edges
    live = system.solve()
    rebuilt = system._graph_for(kfs[:-1], [])  # a different keyframe set: built anew
    assert rebuilt is not system.graph and rebuilt.num_odometry == len(kfs) - 2 + 1
    system.graph = type(system.graph)(system.graph_config)  # lose the live graph: solve rebuilds it
    again = system.solve()
    np.testing.assert_allclose(again.opt, live.opt, atol=1e-9)
    # keyframe 6's motion from keyframe 3 lies between PoseNet's and the refined one
    T_refined = np.linalg.inv(kfs[1].T_world_tracked) @ kfs[2].T_world_tracked
    T_posenet = np.linalg.inv(system.f2f[3]) @ system.f2f[6]
    T_opt = np.linalg.inv(live.keyframe_poses[1]) @ live.keyframe_poses[2]
    lo, hi = sorted([T_refined[0, 3], T_posenet[0, 3]])
    assert hi - lo > 0.02 and lo < T_opt[0, 3] < hi
