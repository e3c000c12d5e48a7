"""scslam: monocular SLAM with a self-supervised, scale-consistent learned front end (SC-Depth)."""

__version__ = "0.1.0"
