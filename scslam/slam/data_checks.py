"""Warnings for a result that rests on little or degenerate data: frames left out as unreadable,
frames too dark or too flat for the networks to see anything, too few frames for a trajectory.

Each check returns one line (or None); :class:`~scslam.slam.api.SlamResult` and the run's
``warnings`` (``metrics.json``, ``report.md``, the console) carry them.
"""

from __future__ import annotations

import numpy as np

#: A frame whose mean brightness (grey, 0-1) is below this is nearly black.
DARK_BRIGHTNESS = 0.05
#: A frame whose standard deviation of grey (0-1) is below this is nearly flat (no texture).
FLAT_CONTRAST = 0.01
#: Warn when at least this share of the frames is nearly black or flat.
DEGENERATE_SHARE = 0.25
#: Fewer frames than this make no trajectory worth the name, nor a meaningful aligned ATE (the
#: same count as :data:`scslam.evaluation.odometry.MIN_ALIGNED_POSES`; a test keeps them equal).
MIN_FRAMES = 5
#: Samples per image side used for the brightness statistics (a subsampled grid; ~50 us a frame).
_SAMPLES = 64


def frame_statistics(image: np.ndarray) -> tuple[float, float]:
    """``(brightness, contrast)`` of an ``(H, W, 3)`` uint8 RGB image: the mean and the standard
    deviation of its grey level (0-1), on a grid of about :data:`_SAMPLES` pixels a side."""
    h, w = image.shape[:2]
    step = max(1, min(h, w) // _SAMPLES)
    grey = image[::step, ::step].astype(np.float32).mean(axis=2) / 255.0
    return float(grey.mean()), float(grey.std())


class FrameStatistics:
    """Brightness and contrast of every frame tracked (:func:`frame_statistics`), and the warning
    they call for."""

    def __init__(self) -> None:
        self.brightness: list[float] = []
        self.contrast: list[float] = []

    def add(self, image: np.ndarray) -> None:
        b, c = frame_statistics(image)
        self.brightness.append(b)
        self.contrast.append(c)

    def degenerate(self, upto: int | None = None) -> np.ndarray:
        """Per frame (the first ``upto``), whether it is nearly black or nearly flat."""
        b = np.asarray(self.brightness[:upto], dtype=np.float64)
        c = np.asarray(self.contrast[:upto], dtype=np.float64)
        return (b < DARK_BRIGHTNESS) | (c < FLAT_CONTRAST)

    def warning(self, upto: int | None = None) -> str | None:
        """One line when :data:`DEGENERATE_SHARE` or more of the (first ``upto``) frames are
        nearly black or flat; None otherwise."""
        bad = self.degenerate(upto)
        n, k = len(bad), int(bad.sum())
        if n == 0 or k < DEGENERATE_SHARE * n:
            return None
        return (f"{k} of {n} frames are nearly black or featureless (mean brightness under "
                f"{DARK_BRIGHTNESS:.0%} or contrast under {FLAT_CONTRAST:.0%}): the networks see little in them, "
                "so the trajectory may be shrunk or wrong (check the exposure or the input)")


def few_frames_warning(frames: int) -> str | None:
    """One line when fewer than :data:`MIN_FRAMES` frames were tracked."""
    if frames >= MIN_FRAMES:
        return None
    return (f"only {frames} frame{'s' if frames != 1 else ''} tracked: too few for a meaningful trajectory "
            f"or ATE (at least {MIN_FRAMES})")


def skipped_warning(skipped: int, tracked: int) -> str | None:
    """One line when frames were left out as unreadable (``data.on_bad_frame: skip``)."""
    if skipped <= 0:
        return None
    read = skipped + tracked
    return (f"{skipped} of {read} frames ({skipped / read:.0%}) were skipped as unreadable (data.on_bad_frame: skip): "
            f"the result rests on the other {tracked} (metrics.json run.skipped_frames lists them)")


__all__ = ["DARK_BRIGHTNESS", "DEGENERATE_SHARE", "FLAT_CONTRAST", "MIN_FRAMES", "FrameStatistics",
           "few_frames_warning", "frame_statistics", "skipped_warning"]
