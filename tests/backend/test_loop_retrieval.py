"""Loop retrieval by ORB feature votes (``loops.descriptor: orb``): the index on constructed
descriptors (votes, once per descriptor and keyframe, exact and inverted file alike) and the
detector on real 7-Scenes frames, where votes find the kitchen's revisits that the thumbnail
descriptor misses."""

from __future__ import annotations

import numpy as np
import pytest

from backend.errors import BackendError
from backend.loop_closure import LoopClosureConfig, LoopDetector
from backend.loop_retrieval import VoteIndex, strongest

K = np.array([[585.0, 0.0, 320.0], [0.0, 585.0, 240.0], [0.0, 0.0, 1.0]])
VGA = {"reprojection_error": 4.0, "ransac_iterations": 500}


def noisy(d: np.ndarray, rng: np.random.Generator, bits: int = 8) -> np.ndarray:
    """``d`` with ``bits`` random bits of each 256-bit row flipped."""
    out = np.unpackbits(d, axis=1)
    for row in out:
        row[rng.choice(256, bits, replace=False)] ^= 1
    return np.packbits(out, axis=1)


@pytest.mark.parametrize("ivf_after", [10**9, 2_000])
def test_a_noisy_copy_of_a_keyframe_votes_for_it(ivf_after):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (40, 300, 32), dtype=np.uint8)
    index = VoteIndex(ivf_after=ivf_after, ivf_lists=16, ivf_probes=4)
    for d in frames:
        index.add(d)
    assert index.inverted == (ivf_after < 40 * 300) and len(index) == 40 * 300 and index.keyframes == 40
    for k in (0, 17, 39):
        votes = index.votes(noisy(frames[k], rng))
        assert votes.shape == (40,) and int(np.argmax(votes)) == k
        assert votes[k] >= 0.9 * 300  # nearly every descriptor finds its original
        assert np.delete(votes, k).max() <= 0.05 * 300  # random descriptors lie ~128 bits apart
    assert not index.votes(np.zeros((0, 32), np.uint8)).any()


def test_a_descriptor_votes_once_for_a_keyframe():
    rng = np.random.default_rng(1)
    d = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    index = VoteIndex(neighbours=10)
    index.add(np.concatenate([d] * 5))  # every descriptor five times in keyframe 0
    index.add(rng.integers(0, 256, (50, 32), dtype=np.uint8))
    votes = index.votes(d)
    assert votes[0] == 50 and votes[1] == 0


def test_strongest_keeps_the_highest_responses():
    d = np.arange(10 * 32, dtype=np.uint8).reshape(10, 32)
    response = np.array([0, 9, 1, 8, 2, 7, 3, 6, 4, 5], np.float32)
    np.testing.assert_array_equal(strongest(d, response, 3), d[[1, 3, 5]])
    np.testing.assert_array_equal(strongest(d, None, 3), d[:3])
    assert strongest(d, response, 20).shape == (10, 32)


@pytest.mark.slow
def test_votes_find_the_kitchens_revisits(redkitchen_frame):
    """Every 10th of 500 kitchen frames with the sensor depth: the camera comes back to frames
    ~0-40 at ~210-300 and to ~260-340 at ~480-499. Votes accept loops at both (the thumbnail
    descriptor finds 8 loops here, none of the second revisit's frames 320-345), and every
    accepted loop's pose is right (within 6 degrees and 0.2 m; 7-Scenes colour and depth are not
    registered, which biases colour-based PnP by a few degrees)."""
    detector = LoopDetector(K, LoopClosureConfig(exclude_recent=10, **VGA), retrieval="votes")
    accepted = []
    for j in range(0, 500, 10):
        img, depth, T = redkitchen_frame(j)
        for r in detector.add_keyframe(j, img, depth):
            assert j - r.i > 10 * 10  # the newest 10 keyframes are not in the index
            if r.accepted:
                E = np.linalg.inv(np.linalg.inv(redkitchen_frame(r.i)[2]) @ T) @ r.T_i_j
                rot = np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1)))
                accepted.append((r.i, r.j, rot, float(np.linalg.norm(E[:3, 3]))))
    assert len(accepted) >= 12
    assert all(rot < 6.0 and t < 0.2 for _, _, rot, t in accepted)
    assert any(i <= 40 and 200 <= j <= 300 for i, j, _, _ in accepted)
    assert any(320 <= i <= 345 and j >= 480 for i, j, _, _ in accepted)


def test_retrieval_must_be_named():
    with pytest.raises(BackendError, match="retrieval must be 'descriptor' or 'votes'"):
        LoopDetector(K, retrieval="bow")


def test_without_faiss_the_error_says_what_to_install(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "faiss", None)  # as if it were not installed
    with pytest.raises(BackendError, match=r"loops.descriptor: orb needs faiss \(pip install faiss-cpu\)"):
        LoopDetector(K, retrieval="votes")
    LoopDetector(K)  # the descriptor's retrieval does not need it
