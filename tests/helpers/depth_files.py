"""Tiny ground-truth depth folders in data-set formats, for the depth evaluation tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_7scenes_like(tmp_path: Path) -> tuple[Path, Path]:
    """A millimetre PNG as 7-Scenes writes it: 0 and 65535 are no measurement, 12 m is past the
    10 m cap; the prediction (metres) is 0.1 m too far on every scored pixel, so RMSE = 0.1 m."""
    import cv2

    pred_dir, gt_dir = tmp_path / "pred", tmp_path / "gt"
    pred_dir.mkdir()
    gt_dir.mkdir()
    mm = np.array([[1000, 2000, 3000, 4500], [0, 65535, 12000, 800]], dtype=np.uint16)
    assert cv2.imwrite(str(gt_dir / "frame-000000.png"), mm)
    pred = np.where((mm > 0) & (mm < 10000), mm / 1000.0 + 0.1, 5.0).astype(np.float32)
    np.save(pred_dir / "frame-000000.npy", pred)
    return pred_dir, gt_dir

