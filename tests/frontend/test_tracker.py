import math

import numpy as np
import pytest
from helpers.motion import path, rot_y

from frontend.errors import FrontendError
from frontend.tracker import Tracker, TrackerConfig, average_poses, rotation_angle_deg


def gt_path(n, step=1.0, turn_deg=2.0):
    return path(n, step, turn_deg, sideways=0.0)


def frame(i, h=8, w=12):
    img = np.zeros((h, w, 3), np.uint8)
    img[0, 0, 0], img[0, 0, 1] = i % 256, i // 256
    return img


def index_of(img):
    return int(img[0, 0, 0]) + 256 * int(img[0, 0, 1])


class GroundTruthFrontEnd:
    """Poses and depths read from ground truth by the frame index encoded in the image."""

    def __init__(self, poses, depth=10.0, nan_pose_at=(), nan_depth_at=()):
        self.poses, self.depth = poses, depth
        self.nan_pose_at, self.nan_depth_at = set(nan_pose_at), set(nan_depth_at)
        self.pose_calls, self.depth_calls = [], []

    def pose_fn(self, tgt, ref):
        self.pose_calls.append(len(tgt))
        out = []
        for a, b in zip(tgt, ref):
            i, j = index_of(a), index_of(b)
            T = np.linalg.inv(self.poses[j]) @ self.poses[i]  # T_ref_tgt
            if j in self.nan_pose_at:
                T = np.full((4, 4), np.nan)
            out.append(T)
        return np.array(out)

    def depth_fn(self, images):
        self.depth_calls.append(len(images))
        d = np.full((len(images),) + images.shape[1:3], self.depth, np.float32)
        for k, img in enumerate(images):
            if index_of(img) in self.nan_depth_at:
                d[k] = np.nan
        return d, np.ones((len(images), 4), np.float32)


def run(tracker, n):
    out = []
    for i in range(n):
        out += tracker.track(frame(i))
    return out + tracker.finish()


@pytest.mark.parametrize("window", [1, 3, 8])
def test_chain_reproduces_ground_truth(window):
    poses = gt_path(30)
    fe = GroundTruthFrontEnd(poses)
    res = run(Tracker(TrackerConfig(window=window, keyframe_mode="every", keyframe_every=4), fe.pose_fn, fe.depth_fn), 30)
    assert [r.index for r in res] == list(range(30))
    np.testing.assert_allclose(np.array([r.T_world_cam for r in res]), poses, atol=1e-9)
    assert [r.index for r in res if r.is_keyframe] == list(range(0, 30, 4))
    assert [r.keyframe_id for r in res if r.is_keyframe] == list(range(8))
    assert all((r.depth is not None) == r.is_keyframe for r in res)
    assert max(fe.pose_calls) <= window  # batched by window


@pytest.mark.parametrize("window", [1, 5])
def test_sequence_pose_function_replaces_the_pairs(window):
    poses = gt_path(23)
    fe = GroundTruthFrontEnd(poses, nan_pose_at=(9,))
    chains = []

    def sequence_fn(images):  # consecutive frames: what pose_fn gives for their pairs
        chains.append([index_of(img) for img in images])
        return fe.pose_fn(images[:-1], images[1:])

    cfg = TrackerConfig(window=window, keyframe_mode="every", keyframe_every=4)
    pairs = run(Tracker(cfg, fe.pose_fn, fe.depth_fn), 23)
    calls = len(fe.pose_calls)
    chained = run(Tracker(cfg, fe.pose_fn, fe.depth_fn, sequence_fn), 23)
    assert len(fe.pose_calls) == 2 * calls  # every pose call now comes through the sequence function
    flat = [i for c in chains for i in c]
    assert chains[0][0] == 0 and all(c == list(range(c[0], c[0] + len(c))) for c in chains)
    assert len(flat) == 22 + len(chains)  # each chain starts at the last frame of the one before
    np.testing.assert_array_equal([r.T_world_cam for r in chained], [r.T_world_cam for r in pairs])
    assert [r.fallback for r in chained] == [r.fallback for r in pairs] and chained[9].fallback == ("pose",)


def test_motion_keyframes_follow_thresholds():
    # 1 m per frame, depth 10: translation threshold 0.25 -> a keyframe every 3 frames
    poses = gt_path(20, step=1.0, turn_deg=0.0)
    fe = GroundTruthFrontEnd(poses, depth=10.0)
    cfg = TrackerConfig(keyframe_translation=0.25, keyframe_rotation_deg=100, keyframe_max_gap=100, window=1)
    kfs = [r.index for r in run(Tracker(cfg, fe.pose_fn, fe.depth_fn), 20) if r.is_keyframe]
    assert kfs == [0, 3, 6, 9, 12, 15, 18]
    # rotation threshold: 2 deg per frame, 5 deg -> every 3 frames
    poses = gt_path(12, step=0.0, turn_deg=2.0)
    fe = GroundTruthFrontEnd(poses)
    cfg = TrackerConfig(keyframe_translation=10, keyframe_rotation_deg=5, keyframe_max_gap=100)
    kfs = [r.index for r in run(Tracker(cfg, fe.pose_fn, fe.depth_fn), 12) if r.is_keyframe]
    assert kfs == [0, 3, 6, 9]


def test_max_gap_forces_keyframes():
    poses = np.tile(np.eye(4), (12, 1, 1))  # standing still
    fe = GroundTruthFrontEnd(poses)
    kfs = [r.index for r in run(Tracker(TrackerConfig(keyframe_max_gap=5), fe.pose_fn, fe.depth_fn), 12) if r.is_keyframe]
    assert kfs == [0, 5, 10]


def test_non_finite_outputs_fall_back_and_are_recorded():
    poses = gt_path(10, turn_deg=0.0)
    fe = GroundTruthFrontEnd(poses, nan_pose_at=[4], nan_depth_at=[6])
    tr = Tracker(TrackerConfig(keyframe_mode="every", keyframe_every=2, window=4), fe.pose_fn, fe.depth_fn)
    res = run(tr, 10)
    # constant velocity: frame 4 moves like frame 3 did, so the chain still matches here
    np.testing.assert_allclose(res[4].T_prev_cur, res[3].T_prev_cur)
    assert res[4].fallback == ("pose",)
    assert res[6].fallback == ("depth",) and np.all(np.isfinite(res[6].depth))
    assert tr.fallback_frames == [(4, "pose"), (6, "depth")]


def test_forward_backward_average_of_consistent_estimates_is_unchanged():
    poses = gt_path(6)
    fe = GroundTruthFrontEnd(poses)
    res = run(Tracker(TrackerConfig(fb_average=True), fe.pose_fn, fe.depth_fn), 6)
    np.testing.assert_allclose(np.array([r.T_world_cam for r in res]), poses, atol=1e-9)


def test_average_poses_is_the_midpoint():
    A, B = rot_y(10), rot_y(30)
    A[:3, 3], B[:3, 3] = [0, 0, 1], [0, 0, 3]
    M = average_poses(A, B)
    assert rotation_angle_deg(np.linalg.inv(A) @ M) == pytest.approx(10.0)
    assert rotation_angle_deg(np.linalg.inv(M) @ B) == pytest.approx(10.0)
    np.testing.assert_allclose(M[:3, 3], [0, 0, 2])


def test_bad_frames_and_config():
    fe = GroundTruthFrontEnd(gt_path(3))
    tr = Tracker(TrackerConfig(), fe.pose_fn, fe.depth_fn)
    tr.track(frame(0))
    with pytest.raises(FrontendError, match="differs from the first frame"):
        tr.track(frame(1, h=9))
    with pytest.raises(FrontendError, match="uint8"):
        tr.track(np.zeros((8, 12, 3), np.float32))
    with pytest.raises(FrontendError, match="keyframe_mode"):
        TrackerConfig(keyframe_mode="sometimes")


@pytest.mark.parametrize("window", [1, 4])
def test_refined_poses_leave_the_posenet_chain_alone(window):
    """A refiner's poses become ``T_world_cam`` (what the graph is built on); ``T_world_posenet``
    stays the pose function's own chain, the paper's visual odometry."""
    from types import SimpleNamespace

    poses = gt_path(20)
    fe = GroundTruthFrontEnd(poses)
    nudge = np.eye(4)
    nudge[0, 3] = 0.05

    def refine(key, kf_image, kf_depth, cur_image, T_cur_kf):
        return SimpleNamespace(T_cur_kf=nudge @ T_cur_kf, accepted=True, reason="")

    cfg = TrackerConfig(window=window, keyframe_mode="every", keyframe_every=5)
    res = run(Tracker(cfg, fe.pose_fn, fe.depth_fn, refine_fn=refine), 20)
    np.testing.assert_allclose(np.array([r.T_world_posenet for r in res]), poses, atol=1e-9)
    moved = np.array([r.T_world_cam for r in res])
    assert np.abs(moved[1:, :3, 3] - poses[1:, :3, 3]).max() > 0.04  # the refiner's poses were taken
    assert sum(r.refined for r in res) == 19


def test_track_results_carry_what_the_refiner_measured():
    """Each refined frame's outcome and costs are those the refiner returned; frames before the
    first keyframe's depth is known are not refined and say so."""
    from types import SimpleNamespace

    poses = gt_path(12)
    fe = GroundTruthFrontEnd(poses)
    # frame index -> (accepted, cost_before, cost_after, reason), chosen per frame
    plan = {i: (i % 3 != 0, 0.1 + 0.01 * i, 0.05 + 0.002 * i, "" if i % 3 else "cost lowered too little")
            for i in range(12)}

    def refine(key, kf_image, kf_depth, cur_image, T_cur_kf):
        accepted, before, after, reason = plan[index_of(cur_image)]
        return SimpleNamespace(T_cur_kf=T_cur_kf, accepted=accepted, reason=reason, cost_before=before,
                               cost_after=after)

    cfg = TrackerConfig(window=4, keyframe_mode="every", keyframe_every=4)
    res = run(Tracker(cfg, fe.pose_fn, fe.depth_fn, refine_fn=refine), 12)
    assert res[0].refine_outcome == "" and not res[0].refined and math.isnan(res[0].refine_gain)
    for r in res[1:]:
        accepted, before, after, reason = plan[r.index]
        assert r.refined == accepted
        assert r.refine_outcome == ("accepted" if accepted else reason)
        assert r.refine_cost_before == pytest.approx(before) and r.refine_cost_after == pytest.approx(after)
        assert r.refine_gain == pytest.approx(1 - after / before)


@pytest.mark.parametrize("window", [1, 4, 8])
def test_a_turn_posenet_underestimates_makes_keyframes_from_the_refined_motion(window):
    """The camera turns 2 degrees a frame; PoseNet says 0.5 and the refiner finds the truth.
    Keyframes (rotation threshold 5 degrees) then follow the refined turn, at most 3 frames
    apart (exactly every 3 frame by frame; within a window PoseNet's decisions for the frames
    after a promoted keyframe were measured from the one before it, which can add one), with
    consecutive ids, their depth and descriptor, and every frame refined against a keyframe at
    most 6 degrees away; with a refiner that keeps PoseNet's pose nothing is added."""
    from types import SimpleNamespace

    truth = gt_path(25, step=0.0, turn_deg=2.0)
    fe = GroundTruthFrontEnd(gt_path(25, step=0.0, turn_deg=0.5))
    seen = []

    def refine(key, kf_image, kf_depth, cur_image, T_cur_kf):
        T = np.linalg.inv(truth[index_of(cur_image)]) @ truth[key]
        seen.append(rotation_angle_deg(T))
        return SimpleNamespace(T_cur_kf=T, accepted=True, reason="")

    cfg = TrackerConfig(window=window, keyframe_translation=10, keyframe_rotation_deg=5, keyframe_max_gap=100)
    tracker = Tracker(cfg, fe.pose_fn, fe.depth_fn, refine_fn=refine)
    res = run(tracker, 25)
    kfs = [r for r in res if r.is_keyframe]
    gaps = np.diff([r.index for r in kfs])
    assert gaps.max() <= 3 and (window > 1 or [r.index for r in kfs] == list(range(0, 25, 3)))
    assert [r.keyframe_id for r in kfs] == list(range(len(kfs)))
    assert all(r.depth is not None and r.descriptor is not None for r in kfs)
    assert max(seen) <= 6.0 + 1e-6
    assert tracker.refined_keyframes  # most of them came from the refined motion, not PoseNet's
    np.testing.assert_allclose(np.array([r.T_world_cam for r in res]), truth, atol=1e-9)

    def keep(key, kf_image, kf_depth, cur_image, T_cur_kf):
        return SimpleNamespace(T_cur_kf=T_cur_kf, accepted=True, reason="")

    fe = GroundTruthFrontEnd(gt_path(25, step=0.0, turn_deg=0.5))
    tracker = Tracker(cfg, fe.pose_fn, fe.depth_fn, refine_fn=keep)
    kfs = [r.index for r in run(tracker, 25) if r.is_keyframe]
    assert kfs == list(range(0, 25, 11)) and not tracker.refined_keyframes  # PoseNet's 0.5 deg a frame
