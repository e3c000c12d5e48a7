"""The default refinement on real hand-held footage: the HoloLens walk turns 4 degrees a frame
(up to 13), motion the shipped networks never saw. ``tracker.refine: direct`` keeps PoseNet's
lost rotations (its checks refuse to move them that far); ``hybrid`` takes the epipolar pose of
the input's own 540x360 frames there. Both runs through ``scslam run`` as a user types it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import scslam
from scslam.cli import main

REPO = Path(__file__).resolve().parents[3]
SHIPPED = REPO / "weights" / "scslam-synth-r18-224x64.pth"


def _run(holo: Path, out: Path, refine: str) -> dict:
    code = main(["run", "--input", str(holo / "images"), "--intrinsics", str(holo / "camera.yaml"),
                 "--weights", str(SHIPPED), "--out", str(out), "--set", f"data.ground_truth={holo / 'poses.txt'}",
                 "--set", "data.max_frames=60", "--set", "loops.enabled=false", "--set", "tsdf.enabled=false",
                 "--set", f"tracker.refine={refine}"])
    assert code == 0
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.slow
def test_hybrid_tracks_a_fast_hand_held_walk_where_posenet_and_direct_are_lost(shared_data, tmp_path):
    holo = shared_data / "hololens"
    direct = _run(holo, tmp_path / "direct", "direct")
    hybrid = _run(holo, tmp_path / "hybrid", "hybrid")
    ate = {name: m["trajectories"]["optimised"]["ate"]["rmse"] for name, m in (("direct", direct), ("hybrid", hybrid))}
    assert ate["hybrid"] < 0.5 * ate["direct"], ate  # measured: 0.31 against 1.19 m
    assert ate["hybrid"] < 0.6, ate
    assert hybrid["run"]["refinement_method"] == "hybrid"
    assert hybrid["run"]["refinement_epipolar"] >= 20  # measured: 48 of 59 frames
    # the turns PoseNet underestimates make keyframes from the refined pose (measured: 13 of 32)
    assert hybrid["run"]["keyframes_from_refined_turns"] >= 5
    assert direct["run"]["refinement_epipolar"] is None
    # PoseNet's own chain is the same in both: the refinement never touches trajectory_f2f
    f2f = [m["trajectories"]["frame_to_frame"]["ate"]["rmse"] for m in (direct, hybrid)]
    assert f2f[0] == pytest.approx(f2f[1], rel=1e-9)


def test_the_api_checks_a_full_size_frame():
    K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    with scslam.Slam.from_weights(SHIPPED, K) as slam:
        image = np.zeros((48, 64, 3), np.uint8)
        with pytest.raises(scslam.SlamInputError, match="full_image: expected the frame at its own size"):
            slam.track(image, full_image=np.zeros((24, 32, 3), np.uint8))
        with pytest.raises(scslam.SlamInputError, match="full_image: expected a numpy"):
            slam.track(image, full_image=np.zeros((96, 128, 3), np.float32))
        assert slam.track(image, 0.0, full_image=np.zeros((96, 128, 3), np.uint8)) == []
