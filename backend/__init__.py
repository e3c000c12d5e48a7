"""scslam's back end: numpy + gtsam + open3d (pose graph, loop closure, TSDF map).

This package never imports ``scslam`` or ``frontend``; between layers travel numpy float64 4x4
poses and float32 depth maps.
"""
