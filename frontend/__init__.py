"""scslam's learned front end: torch only (geometry, networks, losses, training, tracker).

This package never imports ``scslam`` or ``backend``; it takes plain arrays and its own small
config dataclasses.
"""
