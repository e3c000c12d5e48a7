"""The map scored against measured depth (scslam.evaluation.map_reference), on the shared real
frames: a mesh fused from the measured depth itself scores near 1, a shifted copy near 0, and a
short 7-Scenes run writes the score into metrics.json and report.md."""

from __future__ import annotations

import json

import numpy as np
import pytest

from backend.config import TSDFConfig
from backend.mapping import TSDFMap
from scslam.config import Config
from scslam.errors import DatasetError, EvaluationError
from scslam.evaluation.alignment import Alignment
from scslam.evaluation.map_reference import (
    DepthView,
    DepthViews,
    folder_depth_views,
    run_depth_views,
    score_depth_map,
    seen_mask,
)

KITCHEN_FRAMES = range(0, 60, 6)  # ten frames of the shared kitchen, two seconds of a handheld sweep


@pytest.fixture(scope="module")
def kitchen(shared_data):
    """Ten kitchen frames as :class:`DepthViews` (rows 0..9), their ground-truth poses, and a mesh
    fused from their measured depth at 3 cm (another voxel than the reference's 2 cm)."""
    from scslam.datasets.sevenscenes import SevenScenes

    folder = shared_data / "7scenes_redkitchen"
    seq = SevenScenes(folder)
    views = run_depth_views("7scenes", seq, list(KITCHEN_FRAMES))
    gt = seq.gt_poses[list(KITCHEN_FRAMES)]
    tsdf = TSDFMap(TSDFConfig(voxel_size=0.03, max_depth=6.0))
    for view in views.views:
        depth, image = view.load()
        tsdf.integrate(image, depth, views.K, gt[view.row])
    return views, gt, tsdf.extract_mesh()


def test_a_mesh_of_the_measured_depth_scores_near_one(kitchen):
    views, gt, mesh = kitchen
    evaluation, reference = score_depth_map(mesh.vertices, views, gt, Alignment("none"), samples=20000,
                                            keep_reference=True)
    at5, at10 = evaluation.scores
    # measured: F 0.98 / 0.99 at 5 / 10 cm (a 3 cm fusion against the 2 cm reference)
    assert at5.threshold == 0.05 and at10.threshold == 0.10
    assert at5.fscore > 0.9 and at10.fscore > 0.95, (at5, at10)
    assert at5.accuracy_median < 0.02 and at5.completeness_median < 0.03
    d = evaluation.to_dict()
    assert d["reference"]["views"] == 10 and d["fscore"] == at5.fscore and [a["threshold"] for a in d["at"]] == [0.05, 0.1]
    assert d["predicted"]["seen"] <= d["predicted"]["sampled"] == min(20000, len(mesh.vertices))
    assert reference is not None and len(reference.faces) == d["reference"]["triangles"]


def test_a_shifted_copy_scores_near_zero(kitchen):
    views, gt, mesh = kitchen
    # 0.2 m along the cameras' mean viewing direction: towards the surfaces they saw
    look = gt[:, :3, 2].mean(axis=0)
    shifted = Alignment("6dof", scale=1.0, rotation=np.eye(3), translation=0.2 * look / np.linalg.norm(look))
    evaluation, _ = score_depth_map(mesh.vertices, views, gt, shifted, samples=20000)
    at5, at10 = evaluation.scores
    # measured: F 0.10 at 5 cm, 0.50 at 10 cm (oblique surfaces, the floor, move less than 0.2 m off themselves)
    assert at5.fscore < 0.15 and at10.fscore < 0.6 and at5.accuracy_median > 0.08, (at5, at10)
    assert np.linalg.norm(np.asarray(evaluation.to_dict()["alignment"]["matrix"])[:3, 3]) == pytest.approx(0.2)


def test_seen_mask():
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    depth = np.full((80, 100), 2.0, np.float32)
    depth[:, :50] = 0.0  # nothing measured on the left half
    points = np.array([[0.5, 0.0, 2.0], [-0.5, 0.0, 2.0], [0.5, 0.0, -2.0], [5.0, 0.0, 2.0], [0.5, 0.0, 9.0]])
    # right and measured; left, unmeasured; behind; outside the image; behind the measured surface (seen)
    assert seen_mask(points, np.eye(4), depth, K).tolist() == [True, False, False, False, True]


def test_errors_are_one_line(tmp_path):
    with pytest.raises(DatasetError, match="data.depth"):
        folder_depth_views([tmp_path / "a.png"], [0], tmp_path / "nowhere", np.eye(3), (10, 10))
    (tmp_path / "depth").mkdir()
    with pytest.raises(DatasetError, match="none of the run's 1 images"):
        folder_depth_views([tmp_path / "a.png"], [0], tmp_path / "depth", np.eye(3), (10, 10))
    K = np.array([[10.0, 0, 5], [0, 10.0, 5], [0, 0, 1]])
    empty = DepthViews([DepthView(0, "frame 0", lambda: (np.zeros((10, 10), np.float32), None))], K, "zeros")
    with pytest.raises(EvaluationError, match="no valid depth|no surface"):
        score_depth_map(np.zeros((5, 3)), empty, np.eye(4)[None], Alignment("none"))
    with pytest.raises(EvaluationError, match="no frame with measured depth"):
        score_depth_map(np.zeros((5, 3)), DepthViews([], K, "none"), np.eye(4)[None], Alignment("none"))


def test_hololens_depth_every_fifth_image(shared_data):
    from scslam.datasets.folder import ImageFolder

    root = shared_data / "hololens"
    seq = ImageFolder(root / "images", root / "camera.yaml", size=(270, 180))
    views = folder_depth_views(seq.files, range(len(seq)), root / "depth", seq.K_native, seq.native_size)
    names = sorted(p.name for p in (root / "depth").glob("*.png"))
    assert [v.name for v in views.views] == names and len(names) == 40
    depth, image = views.views[0].load()
    assert depth.shape == image.shape[:2] == (360, 540) and 0.5 < float(np.median(depth[depth > 0])) < 3.0
    assert np.allclose(views.K, seq.K_native)  # the depth maps are at the images' native size


def test_a_short_7scenes_run_scores_its_map(shared_data, tmp_path):
    from scslam.app.run import run_slam

    cfg = Config()
    cfg.data.kind, cfg.data.root, cfg.data.max_frames = "7scenes", str(shared_data / "7scenes_redkitchen"), 30
    cfg.run.front_end = "ground_truth"
    cfg.loops.enabled = False
    cfg.eval.mesh_samples = 20000
    result = run_slam(cfg, tmp_path / "run")
    score = result.metrics["map"]
    assert score is not None and "error" not in score, score
    assert score["reference_kind"] == "depth" and [a["threshold"] for a in score["at"]] == [0.05, 0.1]
    # the ground-truth front end's depth is the measured depth at the run's 160x128, its poses
    # the truth with a little noise: measured F 0.95 at 5 cm, 1.00 at 10 cm
    assert score["at"][0]["fscore"] > 0.85 and score["at"][1]["fscore"] > 0.95, score["at"]
    assert json.loads((result.out_dir / "metrics.json").read_text())["map"] == score
    assert (result.out_dir / score["image"]).is_file()
    report = (result.out_dir / "report.md").read_text()
    assert "| 0.05 m |" in report and "map_vs_reference.png" in report
