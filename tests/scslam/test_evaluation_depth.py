"""Eigen depth metrics, median scaling, caps, Garg crop, folder evaluation."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers.depth_files import write_7scenes_like

from scslam.errors import EvaluationError
from scslam.evaluation import (
    DEPTH_METRICS,
    INDOOR_DEPTH_RANGE,
    compute_depth_errors,
    evaluate_depth,
    evaluate_depth_folders,
    format_depth_table,
    garg_crop_mask,
    write_depth_report,
)


def as_dict(res) -> dict:
    return res.errors.to_dict()


def test_metrics_by_hand():
    gt = np.array([[2.0, 4.0], [8.0, 0.0]])  # 0: no measurement
    pred = np.array([[1.0, 4.0], [15.0, 5.0]])
    res = compute_depth_errors(gt, pred, median_scaling=False)
    e = res.errors
    assert res.ratio == 1.0 and res.num_pixels == 3
    assert e.abs_rel == pytest.approx((1 / 2 + 0 + 7 / 8) / 3)
    assert e.sq_rel == pytest.approx((1 / 2 + 0 + 49 / 8) / 3)
    assert e.rmse == pytest.approx(math.sqrt((1 + 0 + 49) / 3))
    assert e.rmse_log == pytest.approx(math.sqrt((math.log(2) ** 2 + math.log(8 / 15) ** 2) / 3))
    # max(gt/pred, pred/gt) = 2, 1, 1.875 against 1.25, 1.5625, 1.953125
    assert (e.a1, e.a2, e.a3) == pytest.approx((1 / 3, 1 / 3, 2 / 3))


def test_median_scaling_by_hand_and_clamping():
    gt = np.array([[2.0, 4.0, 8.0]])
    pred = np.array([[0.5, 1.0, 100.0]])  # median 1 -> ratio 4 -> [2, 4, 400] -> clamped to 80
    res = compute_depth_errors(gt, pred, median_scaling=True)
    assert res.ratio == pytest.approx(4.0)
    assert res.errors.abs_rel == pytest.approx((0 + 0 + 72 / 8) / 3)
    assert res.errors.a1 == pytest.approx(2 / 3)


def test_median_scaling_invariance():
    rng = np.random.default_rng(0)
    gt = rng.uniform(1.0, 70.0, (40, 60))
    gt[rng.random(gt.shape) < 0.3] = 0.0
    pred = gt * rng.lognormal(0.0, 0.2, gt.shape)
    base = compute_depth_errors(gt, pred)
    for k in (0.01, 3.7, 250.0):
        other = compute_depth_errors(gt, pred * k)
        assert other.ratio == pytest.approx(base.ratio / k, rel=1e-12)
        for name in DEPTH_METRICS:
            assert as_dict(other)[name] == pytest.approx(as_dict(base)[name], rel=1e-9), name
    # Without median scaling the scale matters.
    assert compute_depth_errors(gt, pred * 3.7, median_scaling=False).errors.abs_rel > 1.0


def test_depth_caps_select_pixels():
    gt = np.array([[0.05, 0.5, 5.0, 50.0]])
    pred = np.array([[1.0, 1.0, 1.0, 1.0]])
    assert compute_depth_errors(gt, pred, median_scaling=False).num_pixels == 4
    indoor = compute_depth_errors(gt, pred, min_depth=INDOOR_DEPTH_RANGE[0], max_depth=INDOOR_DEPTH_RANGE[1],
                                  median_scaling=False)
    assert indoor.num_pixels == 2
    assert indoor.errors.abs_rel == pytest.approx((0.5 / 0.5 + 4.0 / 5.0) / 2)
    with pytest.raises(EvaluationError, match=r"img7: no ground-truth pixel inside \(0.1, 10.0\)"):
        compute_depth_errors(np.full((2, 2), 20.0), np.ones((2, 2)), min_depth=0.1, max_depth=10.0, name="img7")


def test_garg_crop():
    h, w = 375, 1242
    mask = garg_crop_mask(h, w)
    rows, cols = np.nonzero(mask)
    assert (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1) == (153, 371, 44, 1197)
    assert mask.sum() == (371 - 153) * (1197 - 44)
    # Pixels outside the crop no longer count.
    rng = np.random.default_rng(1)
    gt = rng.uniform(2.0, 60.0, (h, w))
    pred = gt * rng.lognormal(0.0, 0.1, gt.shape)
    pred[~mask] = gt[~mask] * 5.0
    cropped = compute_depth_errors(gt, pred, garg_crop=True, median_scaling=False)
    inside = compute_depth_errors(np.where(mask, gt, 0.0), pred, median_scaling=False)
    assert cropped.num_pixels == mask.sum()
    assert as_dict(cropped) == pytest.approx(as_dict(inside), rel=1e-12)
    assert compute_depth_errors(gt, pred, median_scaling=False).errors.abs_rel > 3 * cropped.errors.abs_rel


def test_prediction_of_another_size_is_resized():
    gt = np.full((64, 96), 10.0)
    small = np.full((32, 48), 2.5)
    res = compute_depth_errors(gt, small, median_scaling=True)
    assert res.ratio == pytest.approx(4.0, rel=1e-5)
    assert res.errors.abs_rel == pytest.approx(0.0, abs=1e-6) and res.num_pixels == 64 * 96


def test_evaluate_depth_averages_over_images():
    rng = np.random.default_rng(2)
    gts = [rng.uniform(1.0, 50.0, (20, 30)) for _ in range(3)]
    preds = [g * rng.lognormal(0.0, s, g.shape) * k for g, s, k in zip(gts, (0.05, 0.2, 0.4), (1.0, 2.0, 8.0))]
    report = evaluate_depth(gts, preds, names=["a", "b", "c"])
    per = [compute_depth_errors(g, p) for g, p in zip(gts, preds)]
    for name in DEPTH_METRICS:
        assert getattr(report.metrics, name) == pytest.approx(np.mean([as_dict(p)[name] for p in per]), rel=1e-12)
    ratios = np.array([p.ratio for p in per])
    assert report.ratio_median == pytest.approx(np.median(ratios))
    assert report.ratio_std == pytest.approx(np.std(ratios / np.median(ratios)))
    assert report.num_images == 3 and [p.name for p in report.per_image] == ["a", "b", "c"]
    with pytest.raises(EvaluationError, match="3 ground-truth depth maps but 2 predictions"):
        evaluate_depth(gts, preds[:2])


def make_folders(tmp_path: Path, rng, n=3, png_stems=("0001",)):
    import cv2

    pred_dir, gt_dir = tmp_path / "pred", tmp_path / "gt"
    pred_dir.mkdir()
    gt_dir.mkdir()
    gts, preds = [], []
    for i in range(n):
        stem = f"{i:04d}"
        gt = np.round(rng.uniform(1.0, 70.0, (24, 32)) * 256.0) / 256.0  # exactly representable in PNG
        gt[rng.random(gt.shape) < 0.75] = 0.0  # sparse, as KITTI's LiDAR (a dense 4:3 map is a depth camera's)
        pred = (gt + 0.3) * 0.1
        if stem in png_stems:
            assert cv2.imwrite(str(gt_dir / f"{stem}.png"), np.round(gt * 256.0).astype(np.uint16))
        else:
            np.save(gt_dir / f"{stem}.npy", gt)
        np.save(pred_dir / f"{stem}.npy", pred.astype(np.float32)[None])  # (1, H, W) is accepted
        gts.append(gt)
        preds.append(pred.astype(np.float32))
    return pred_dir, gt_dir, gts, preds


def test_evaluate_depth_folders(tmp_path):
    pred_dir, gt_dir, gts, preds = make_folders(tmp_path, np.random.default_rng(3))
    report = evaluate_depth_folders(pred_dir, gt_dir, garg_crop=False)
    direct = evaluate_depth(gts, preds, names=["0000", "0001", "0002"])
    assert report.metrics.to_dict() == pytest.approx(direct.metrics.to_dict(), rel=1e-12)
    assert report.ratio_median == pytest.approx(direct.ratio_median, rel=1e-12)
    out = write_depth_report(tmp_path, report)
    data = json.loads(out.read_text())
    assert data["median_scaling"] is True and data["min_depth_m"] == 1e-3 and data["max_depth_m"] == 80.0
    assert data["metrics"]["abs_rel"] == pytest.approx(report.metrics.abs_rel)
    table = format_depth_table(report)
    assert table.splitlines()[0].split(" | ")[0].strip() == "abs_rel"
    assert f"{report.metrics.abs_rel:8.4f}".strip() in table.splitlines()[1]
    assert "median scaling" in table


def test_folder_mismatches_name_the_file(tmp_path):
    pred_dir, gt_dir, _, _ = make_folders(tmp_path, np.random.default_rng(4))
    (gt_dir / "0002.npy").unlink()
    with pytest.raises(EvaluationError, match=r"pred/0002\.npy: no ground truth 0002\.npy or 0002\.png"):
        evaluate_depth_folders(pred_dir, gt_dir)
    np.save(gt_dir / "0002.npy", np.ones((24, 32)))
    np.save(gt_dir / "0009.npy", np.ones((24, 32)))
    with pytest.raises(EvaluationError, match=r"gt/0009\.npy: no prediction 0009\.npy"):
        evaluate_depth_folders(pred_dir, gt_dir)
    (gt_dir / "0009.npy").unlink()
    np.save(gt_dir / "0001.npy", np.ones((24, 32)))  # beside 0001.png
    with pytest.raises(EvaluationError, match="both as .npy and .png"):
        evaluate_depth_folders(pred_dir, gt_dir)
    (gt_dir / "0001.npy").unlink()
    np.save(pred_dir / "0000.npy", np.ones((2, 3, 4)))
    with pytest.raises(EvaluationError, match=r"pred/0000\.npy: expected a float \(H, W\) depth array"):
        evaluate_depth_folders(pred_dir, gt_dir)
    with pytest.raises(EvaluationError, match="prediction folder not found"):
        evaluate_depth_folders(tmp_path / "nope", gt_dir)


def test_real_7scenes_depth_with_scaled_prediction(shared_data):
    import cv2

    root = shared_data / "7scenes_redkitchen"
    raw = cv2.imread(str(root / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16
    gt = raw.astype(np.float64) / 1000.0  # millimetres; 65535 (invalid) -> 65.5 m, beyond the cap
    pred = np.where(raw > 0, gt, 1.0) * 0.37
    res = compute_depth_errors(gt, pred, min_depth=INDOOR_DEPTH_RANGE[0], max_depth=INDOOR_DEPTH_RANGE[1])
    valid = (raw > 100) & (raw < 10000)
    assert res.num_pixels == valid.sum() > 0.5 * raw.size
    assert res.ratio == pytest.approx(1 / 0.37, rel=1e-9)
    assert res.errors.abs_rel < 1e-9 and res.errors.a1 == 1.0


def test_7scenes_preset_reads_millimetres(tmp_path):
    pred_dir, gt_dir = write_7scenes_like(tmp_path)
    report = evaluate_depth_folders(pred_dir, gt_dir, preset="7scenes", median_scaling=False)
    assert report.per_image[0].num_pixels == 5  # 1, 2, 3, 4.5, 0.8 m; not 0, 65535 or 12 m
    assert report.metrics.rmse == pytest.approx(0.1, rel=1e-5)
    assert (report.min_depth, report.max_depth, report.garg_crop, report.png_scale) == (0.1, 10.0, False, 1000.0)
    data = report.to_dict()
    assert data["depth_preset"] == "7scenes" and data["gt_png_value_per_m"] == 1000.0 and data["max_depth_m"] == 10.0
    table = format_depth_table(report)
    assert "preset 7scenes" in table and "metres x 1000" in table and "0.1..10 m" in table
    # The same PNG read as KITTI's metres x 256 is wrong (the reason for the preset): refused ...
    with pytest.raises(EvaluationError, match=r"frame-000000\.png: holds 65535.*--preset 7scenes"):
        evaluate_depth_folders(pred_dir, gt_dir, median_scaling=False, garg_crop=False)
    # ... unless the scale is given: then it is read as told (and wrong) ...
    kitti = evaluate_depth_folders(pred_dir, gt_dir, gt_png_scale=256.0, median_scaling=False, garg_crop=False)
    assert kitti.png_scale == 256.0 and kitti.max_depth == 80.0 and kitti.metrics.rmse > 1.0
    # ... and an explicit scale matches the preset's.
    explicit = evaluate_depth_folders(pred_dir, gt_dir, gt_png_scale=1000.0, min_depth=0.1, max_depth=10.0,
                                      median_scaling=False, garg_crop=False)
    assert explicit.metrics.rmse == pytest.approx(0.1, rel=1e-5) and explicit.png_scale == 1000.0
    with pytest.raises(EvaluationError, match="depth preset 'nyu': expected one of kitti, 7scenes"):
        evaluate_depth_folders(pred_dir, gt_dir, preset="nyu")


def test_real_7scenes_png_folder_with_the_preset(shared_data, tmp_path):
    import shutil

    import cv2

    src = shared_data / "7scenes_redkitchen" / "frame-000000.depth.png"
    (tmp_path / "gt").mkdir()
    (tmp_path / "pred").mkdir()
    shutil.copy(src, tmp_path / "gt" / "frame-000000.png")
    raw = cv2.imread(str(src), cv2.IMREAD_UNCHANGED)
    valid = (raw > 100) & (raw < 10000)  # inside 0.1..10 m; 0 and 65535 are no measurement
    pred = np.where(valid, raw / 1000.0 + 0.05, 1.0).astype(np.float32)
    np.save(tmp_path / "pred" / "frame-000000.npy", pred)
    report = evaluate_depth_folders(tmp_path / "pred", tmp_path / "gt", preset="7scenes", median_scaling=False)
    assert report.per_image[0].num_pixels == valid.sum() > 0.5 * raw.size
    assert report.metrics.rmse == pytest.approx(0.05, rel=1e-4)


def _sevenscenes_pairs(tmp_path, shared_data, n=3):
    """A 7-Scenes folder as the data set has it (colour, depth, pose per frame) and predictions
    named as ``scslam infer`` names them for it (``frame-NNNNNN.color.npy``), 0.05 m too far."""
    import shutil

    import cv2

    src = shared_data / "7scenes_redkitchen"
    gt_dir, pred_dir = tmp_path / "seq", tmp_path / "pred"
    gt_dir.mkdir()
    pred_dir.mkdir()
    raws = []
    for i in range(n):
        for kind in ("color.jpg", "depth.png", "pose.txt"):
            shutil.copy(src / f"frame-{i:06d}.{kind}", gt_dir / f"frame-{i:06d}.{kind}")
        raw = cv2.imread(str(src / f"frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        np.save(pred_dir / f"frame-{i:06d}.color.npy", np.where(raw > 0, raw / 1000.0 + 0.05, 1.0).astype(np.float32))
        raws.append(raw)
    return pred_dir, gt_dir, raws


def test_the_7scenes_preset_pairs_infer_outputs_with_7scenes_depth_files(tmp_path, shared_data):
    """Issue 37.6: frame-NNNNNN.color.npy (infer's) pairs with frame-NNNNNN.depth.png."""
    pred_dir, gt_dir, raws = _sevenscenes_pairs(tmp_path, shared_data)
    report = evaluate_depth_folders(pred_dir, gt_dir, preset="7scenes", median_scaling=False)
    assert [p.name for p in report.per_image] == ["frame-000000", "frame-000001", "frame-000002"]
    valid = (raws[0] > 100) & (raws[0] < 10000)
    assert report.per_image[0].num_pixels == valid.sum()
    assert report.metrics.rmse == pytest.approx(0.05, rel=1e-4)
    (pred_dir / "frame-000002.color.npy").unlink()
    with pytest.raises(EvaluationError, match=r"frame-000002\.depth\.png: no prediction frame-000002\.npy or "
                                              r"frame-000002\.color\.npy"):
        evaluate_depth_folders(pred_dir, gt_dir, preset="7scenes")


def test_kitti_preset_refuses_dense_millimetre_pngs(tmp_path, shared_data):
    """Issue 37.6: the default kitti preset on a depth camera's millimetres is refused, not scored."""
    import shutil

    pred_dir, gt_dir, _ = _sevenscenes_pairs(tmp_path, shared_data)
    with pytest.raises(EvaluationError, match=r"frame-000000\.depth\.png: a 7-Scenes depth map .*--preset 7scenes"):
        evaluate_depth_folders(pred_dir, gt_dir)
    renamed = tmp_path / "renamed"  # the same maps under names that pair with the predictions as they are
    renamed.mkdir()
    for p in sorted(gt_dir.glob("*.depth.png")):
        shutil.copy(p, renamed / p.name.replace(".depth", ".color"))
    with pytest.raises(EvaluationError, match=r"frame-000000\.color\.png: 640x480 depth measured at \d+% of the "
                                              r"pixels.*--preset 7scenes"):
        evaluate_depth_folders(pred_dir, renamed)
    told = evaluate_depth_folders(pred_dir, renamed, gt_png_scale=1000.0, min_depth=0.1, max_depth=10.0,
                                  garg_crop=False, median_scaling=False)  # a scale given is taken as given
    assert told.num_images == 3 and told.metrics.rmse == pytest.approx(0.05, rel=1e-4)


def test_7scenes_preset_refuses_sparse_wide_lidar_pngs(tmp_path):
    import cv2

    rng = np.random.default_rng(5)
    (tmp_path / "gt").mkdir()
    (tmp_path / "pred").mkdir()
    gt = rng.uniform(5.0, 60.0, (40, 132))
    gt[rng.random(gt.shape) < 0.9] = 0.0  # 10 % measured, KITTI's 3.3:1 frame
    assert cv2.imwrite(str(tmp_path / "gt" / "000000.png"), np.round(gt * 256).astype(np.uint16))
    np.save(tmp_path / "pred" / "000000.npy", np.ones((40, 132), np.float32))
    with pytest.raises(EvaluationError, match=r"000000\.png: 132x40 depth measured at 10% .*--preset kitti"):
        evaluate_depth_folders(tmp_path / "pred", tmp_path / "gt", preset="7scenes")
    assert evaluate_depth_folders(tmp_path / "pred", tmp_path / "gt").num_images == 1  # kitti: as it should be
