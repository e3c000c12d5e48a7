"""Loop closure through the whole system on real 7-Scenes frames (issue 35): the kitchen's true
revisit (frames ~480-499 see what ~320-345 saw) is closed from a short clip, and a clip played
forwards then backwards closes loops at its revisits, none of them false (pose off the truth).

The ground-truth front end (sensor depth, seeded drifting odometry) stands in for the networks so
that the tests run without the adapted weights; loops are matched at the input's own 640x480
while the tracker works at 160x128, as in ``scslam run``."""

from __future__ import annotations

import pytest

from scslam import Slam
from scslam.config import Config
from scslam.datasets import SubSequence, open_sequence, played_back
from scslam.evaluation.loops import INDOOR_REVISIT_M, REVISIT_ANGLE_DEG, loop_truth, revisit_pairs
from scslam.slam.frontends import build_front_end


def run(seq, every: int = 0, **loops):
    """``seq`` through a ground-truth Slam; ``every``: a keyframe every this many frames (0: by motion)."""
    cfg = Config()
    cfg.data.kind, cfg.run.front_end, cfg.tsdf.enabled = "7scenes", "ground_truth", False
    if every:
        cfg.tracker.keyframe_mode, cfg.tracker.keyframe_every = "every", every
    for key, value in loops.items():
        setattr(cfg.loops, key, value)
    slam = Slam(build_front_end(cfg, seq), seq.K, config=cfg, size=seq.image_size)
    held = 0
    for position, frame in enumerate(seq):
        assert frame.full_image is not None and frame.full_image.shape == (480, 640, 3)
        slam.add_frame(frame, position)
        held = max(held, len(slam.system._full_images))
    # full-size frames are held only while in the tracker's window, never for the whole run
    assert 0 < held <= cfg.tracker.window + 1
    result = slam.finish()
    assert not slam.system._full_images
    return result, cfg


@pytest.fixture(scope="module")
def kitchen(shared_data):
    return open_sequence("7scenes", root=shared_data / "7scenes_redkitchen", size=(160, 128))


def test_the_kitchen_revisit_is_closed(kitchen):
    clip = SubSequence(kitchen, list(range(320, 346)) + list(range(480, 500)))
    result, cfg = run(clip, every=3, exclude_recent=4)
    gt = clip.gt_poses
    accepted = [r for r in result.loops if r.candidate.accepted]
    revisit = [r for r in accepted if clip[r.frame_i].index <= 345 and clip[r.frame_j].index >= 480]
    assert revisit, [(r.frame_i, r.frame_j, r.candidate.reason, r.candidate.matches, r.candidate.inliers) for r in result.loops if r.frame_j >= 26]
    # matched at 640x480: hundreds of ratio-test matches, not the tens of the 160x128 frames
    assert max(r.candidate.matches for r in revisit) >= 100
    assert revisit_pairs(gt, [r.frame_i for r in accepted], [r.frame_j for r in accepted],
                         INDOOR_REVISIT_M, REVISIT_ANGLE_DEG).all()


@pytest.fixture(scope="module")
def played(kitchen):
    seq = played_back(kitchen[300:360])
    result, cfg = run(seq, every=3)
    return seq, result, cfg


@pytest.mark.slow
def test_a_clip_played_back_closes_its_revisits(played):
    seq, result, cfg = played
    gt = seq.gt_poses
    accepted = [r for r in result.loops if r.candidate.accepted]
    back = [r for r in accepted if r.frame_j >= 60]  # closed on the way back
    assert sum(revisit_pairs(gt, [r.frame_i for r in back], [r.frame_j for r in back],
                             INDOOR_REVISIT_M, REVISIT_ANGLE_DEG)) >= 3
    truth = loop_truth(result.loops, [k.frame for k in result.keyframes], gt, cfg.loops.exclude_recent, 1.0,
                       0.15, 10.0, INDOOR_REVISIT_M)
    assert truth.recall >= 0.5


def test_no_false_loop_on_a_clip_played_back(played):
    """PnP's pose vetted by the epipolar rotation: without the check 5 of 109 loops put the camera
    0.3 m off (a 6-7 degree rotation standing in for the translation); with the epipolar pose
    itself 1 of 89 (frames 51-111) 0.18 m off."""
    seq, result, cfg = played
    truth = loop_truth(result.loops, [k.frame for k in result.keyframes], seq.gt_poses, cfg.loops.exclude_recent,
                       1.0, 0.15, 10.0, INDOOR_REVISIT_M)
    # every accepted pose within 0.15 m and 10 degrees of the truth: 7-Scenes colour and depth are
    # not registered, which biases colour-based PnP by a few degrees (tests/backend/test_loop_closure.py)
    assert truth.precision == 1.0


@pytest.mark.slow
def test_feature_votes_through_the_system_on_the_played_back_clip(kitchen, played):
    """``loops.descriptor: orb``: the detector ranks by ORB feature votes (no encoder descriptors
    asked of the front end) and closes at least the loops of the default retrieval on the
    played-back clip, every pose within 0.15 m and 10 degrees of the truth."""
    seq, default, cfg = played
    result, cfg_orb = run(seq, every=3, descriptor="orb")
    assert cfg_orb.loops.descriptor == "orb"
    assert all(r.candidate.score == int(r.candidate.score) for r in result.loops)  # vote counts, not cosines
    truth = loop_truth(result.loops, [k.frame for k in result.keyframes], seq.gt_poses, cfg.loops.exclude_recent,
                       1.0, 0.15, 10.0, INDOOR_REVISIT_M)
    assert truth.precision == 1.0 and truth.recall >= 0.9
    accepted = sum(r.candidate.accepted for r in result.loops)
    assert accepted >= sum(r.candidate.accepted for r in default.loops)
