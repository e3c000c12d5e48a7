"""Leaf helpers shared by every layer: the one error root and the one atomic writer.

``scslam_common`` imports nothing of the project (standard library only), so ``frontend``, ``backend``
and ``scslam`` can all build on it without importing each other.
"""
