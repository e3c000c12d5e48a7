"""Synthetic KITTI-like street sequences with exact depth, poses and moving-object masks.

``synthesize_sequence`` writes a sequence in the KITTI odometry layout (plus ground-truth depth,
moving-object masks and the scene mesh); ``SyntheticSequence`` renders the same frames in memory.
"""

from scslam.synth.sequence import (
    DEPTH_SCALE,
    KITTI_K,
    SyntheticSequence,
    SynthSummary,
    depth_to_png,
    kitti_intrinsics,
    synthesize_sequence,
    write_sequence,
)

__all__ = [
    "DEPTH_SCALE",
    "KITTI_K",
    "SynthSummary",
    "SyntheticSequence",
    "depth_to_png",
    "kitti_intrinsics",
    "synthesize_sequence",
    "write_sequence",
]
