"""End to end: ``run_slam`` on a synthetic loop and on the real KITTI frames, compare and export.

The synthetic loop is a circle of 20 m radius driven at 2.5 m per frame: 60 frames, about 1.2
laps, so the last ~10 frames revisit the first ones. The ground-truth-driven front end reads the
exact poses and depth of the sequence and corrupts the odometry with seeded drift.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from frontend.networks import build_depth_net, build_pose_net
from frontend.networks.checkpoints import save_checkpoint
from scslam.app.run import default_run_dir, run_slam
from scslam.app.settings import resolve_run_config
from scslam.config import Config, load_config
from scslam.errors import DatasetError, EvaluationError, OutputError
from scslam.export import export
from scslam.report import F2F, OPT, compare_runs
from scslam.slam.frontends import GroundTruthFrontEnd, build_front_end
from scslam.synth import synthesize_sequence
from scslam.synth.trajectories import circle_poses
from scslam.trajectory import read_kitti_poses, read_tum, write_kitti_poses

REPO = Path(__file__).resolve().parents[3]
SEQ = "loop"
SIZE = (416, 128)  # ORB needs rows beyond its 31-pixel border: loops are verified at this size
EVERY_OUTPUT = [
    "config.yaml", "trajectory_f2f.txt", "trajectory_opt.txt", "trajectory_f2f.tum", "trajectory_opt.tum",
    "ground_truth.txt", "keyframes.json", "loops.json", "mesh.ply", "cloud.ply", "metrics.json", "report.md",
    "trajectory_top_view.png", "segment_errors.png", "mesh_top_view.png",
]



@pytest.fixture(scope="module")
def loop_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    write_kitti_poses(root / "circle.txt", circle_poses())
    synthesize_sequence(root, SEQ, trajectory=str(root / "circle.txt"), size=SIZE, seed=1)
    return root


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """Randomly initialised DispResNet-18 and PoseResNet-18 in scslam's own weights format."""
    import torch

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("weights") / "random.pth"
    return save_checkpoint(path, {"depth": build_depth_net(), "pose": build_pose_net()})


def loop_config(root, **sections) -> Config:
    """configs/run_synth.yaml on the loop, with stronger rotation drift and short KITTI segments."""
    cfg = resolve_run_config(load_config([REPO / "configs" / "run_synth.yaml"]), sequence=SEQ, kitti_root=root)
    assert (cfg.data.camera, (cfg.data.width, cfg.data.height), cfg.run.front_end) == (2, SIZE, "ground_truth")
    cfg.run.gt_rotation_noise_deg = 0.5
    cfg.eval.segment_lengths = [20.0, 40.0]
    cfg.tsdf.voxels_per_depth = 32.0
    for dotted, value in sections.items():
        section, key = dotted.split("__")
        assert hasattr(getattr(cfg, section), key), dotted
        setattr(getattr(cfg, section), key, value)
    return cfg


def ate(metrics: dict, name: str) -> float:
    return metrics["trajectories"][name]["ate"]["rmse"]


@pytest.fixture(scope="module")
def gt_run(loop_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "loop"
    return run_slam(loop_config(loop_root), out)


@pytest.mark.slow
def test_loop_closure_cuts_the_drift_of_a_ground_truth_front_end(gt_run):
    m = gt_run.metrics
    assert gt_run.frames == gt_run.total_frames == 60 and not gt_run.interrupted
    assert ate(m, F2F) > 0.3  # the injected drift is visible ...
    assert ate(m, OPT) <= 0.5 * ate(m, F2F)  # ... and the closed loop removes most of it
    truth = m["loops"]["truth"]
    assert gt_run.loops_used >= 5
    assert truth["precision"] >= 0.95
    assert truth["true_used"] == truth["used"]  # whatever the solver kept is a true loop
    assert truth["recall"] > 0.5
    loops = json.loads((gt_run.out_dir / "loops.json").read_text())
    assert loops["accepted"] == gt_run.loops_accepted and len(loops["loops"]) == gt_run.loops_verified
    first = max(loops["loops"], key=lambda r: r["inliers"])
    assert first["accepted"] and first["frame_j"] - first["frame_i"] >= 40  # a revisit, not a neighbour
    # every check's figure is written (the baseline and rotation gap are what the thresholds read)
    assert 0 <= first["baseline"] <= 0.3 and 0 <= first["rotation_gap_deg"] <= 6 and first["parallax_deg"] >= 0
    assert not (gt_run.out_dir / "keyframes").exists()  # spilled keyframes are removed


def test_every_output_of_a_run_is_written_and_consistent(gt_run, loop_root):
    out = gt_run.out_dir
    for name in EVERY_OUTPUT:
        assert (out / name).stat().st_size > 0, name
    f2f, opt, gt = (read_kitti_poses(out / f) for f in ("trajectory_f2f.txt", "trajectory_opt.txt", "ground_truth.txt"))
    assert f2f.shape == opt.shape == gt.shape == (60, 4, 4)
    stamps, tum = read_tum(out / "trajectory_opt.tum")
    np.testing.assert_allclose(tum[:, :3, 3], opt[:, :3, 3], atol=1e-6)
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=1e-6)
    kfs = json.loads((out / "keyframes.json").read_text())
    assert kfs["count"] == gt_run.keyframes == len(kfs["keyframes"])
    for k in kfs["keyframes"]:  # keyframes sit where the trajectories put their frames
        np.testing.assert_allclose(k["T_world_cam_opt"], opt[k["frame"]], atol=1e-6)
        np.testing.assert_allclose(k["T_world_cam_f2f"], f2f[k["frame"]], atol=1e-6)
    assert load_config([out / "config.yaml"]).run.front_end == "ground_truth"
    report = (out / "report.md").read_text()
    for part in ("## Trajectories", "## Loops", "## Timing", "trajectory_top_view.png", "precision",
                 "![mesh, seen from above](mesh_top_view.png)"):
        assert part in report
    import cv2

    picture = cv2.imread(str(out / "mesh_top_view.png"))
    assert picture.shape == (360, 480, 3) and (picture < 250).any()  # something drawn on the white
    assert gt_run.warnings == [] and json.loads((out / "metrics.json").read_text())["warnings"] == []
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    assert len(mesh.triangles) > 1000
    # the map is fused with the optimised poses (world = first camera, as the scene's mesh)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.io.read_triangle_mesh(str(loop_root / "sequences" / SEQ / "scene.ply")))
    vertices = o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32))
    distance = scene.compute_distance(vertices).numpy()
    voxel = np.median([k["median_depth"] for k in kfs["keyframes"]]) / 32.0
    assert np.median(distance) < voxel


def test_without_loops_the_optimised_trajectory_is_the_odometry(loop_root, tmp_path):
    cfg = loop_config(loop_root, loops__enabled=False, tracker__keyframe_mode="every", tracker__keyframe_every=4,
                      tsdf__enabled=False)
    res = run_slam(cfg, tmp_path / "run")
    assert res.keyframes == 15 and res.loops_verified == 0
    f2f, opt = (read_kitti_poses(res.out_dir / f) for f in ("trajectory_f2f.txt", "trajectory_opt.txt"))
    # an odometry-only graph reproduces the chain, and frames between keyframes follow it
    np.testing.assert_allclose(opt, f2f, atol=1e-5)
    assert not (res.out_dir / "mesh.ply").exists()
    front = build_front_end(cfg, _sequence(cfg))
    np.testing.assert_allclose(f2f, front.poses, atol=1e-6)  # the chain is the seeded drift


def _sequence(cfg):
    from scslam.datasets import open_from_config

    return open_from_config(cfg.data)


def test_similarity_graph_absorbs_scale_drift(loop_root, tmp_path):
    cfg = loop_config(loop_root, pose_graph__similarity=True, run__gt_scale_drift=3e-3, tsdf__enabled=False)
    res = run_slam(cfg, tmp_path / "run")
    assert ate(res.metrics, OPT) <= 0.5 * ate(res.metrics, F2F)
    scales = [k["scale"] for k in json.loads((res.out_dir / "keyframes.json").read_text())["keyframes"]]
    assert scales[0] == pytest.approx(1.0) and abs(scales[-1] - 1.0) > 1e-3


class _InterruptingFrontEnd(GroundTruthFrontEnd):
    """Raises KeyboardInterrupt (as Ctrl-C does) in its ``calls``-th pose call."""

    def __init__(self, *args, calls: int, **kwargs):
        super().__init__(*args, **kwargs)
        self.calls_left = calls

    def pose_fn(self, tgt, ref):
        self.calls_left -= 1
        if self.calls_left == 0:
            raise KeyboardInterrupt
        return super().pose_fn(tgt, ref)


def test_ctrl_c_writes_every_output_of_the_frames_so_far(loop_root, tmp_path):
    cfg = loop_config(loop_root)
    seq = _sequence(cfg)
    front = _InterruptingFrontEnd(seq.gt_poses, seq.image_size, loop_root / "sequences" / SEQ / "depth_2", calls=3)
    res = run_slam(cfg, tmp_path / "run", front_end=front)
    window = cfg.tracker.window
    assert res.interrupted and res.frames == 2 * window and res.total_frames == 60
    out = res.out_dir
    assert read_kitti_poses(out / "trajectory_opt.txt").shape == (2 * window, 4, 4)
    assert read_kitti_poses(out / "ground_truth.txt").shape == (2 * window, 4, 4)
    assert not (out / "keyframes").exists()
    for name in ("mesh.ply", "cloud.ply", "mesh_top_view.png", "trajectory_top_view.png", "segment_errors.png"):
        assert (out / name).stat().st_size > 0, name  # the map and the plots of the frames tracked
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["run"]["interrupted"] is True and metrics["run"]["frames"] == 2 * window
    report = (out / "report.md").read_text()
    assert "Interrupted" in report and "mesh_top_view.png" in report and "trajectory_top_view.png" in report


def test_a_keyboard_interrupt_raised_while_finishing_leaves_after_the_trajectories(loop_root, tmp_path,
                                                                                  monkeypatch):
    # raised by code (a handler of the caller's), not a signal: those are recorded while the run
    # finishes (tests/scslam/test_interruptions.py)
    import scslam.app.run

    def ctrl_c(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(scslam.app.run, "_write_map", ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        run_slam(loop_config(loop_root, data__max_frames=12, loops__enabled=False), tmp_path / "run")
    assert read_kitti_poses(tmp_path / "run" / "trajectory_opt.txt").shape == (12, 4, 4)  # written first
    assert not (tmp_path / "run" / "keyframes").exists()  # the spill no map will be fused from
    assert not (tmp_path / "run" / "report.md").exists()


def test_a_mesh_picture_that_fails_is_a_warning_not_a_lost_report(loop_root, tmp_path, monkeypatch):
    import backend.mapping

    def broken(*args, **kwargs):
        raise RuntimeError("no\nray casting today")

    monkeypatch.setattr(backend.mapping, "write_mesh_image", broken)
    res = run_slam(loop_config(loop_root, data__max_frames=12, loops__enabled=False), tmp_path / "run")
    out = res.out_dir
    assert (out / "mesh.ply").is_file() and not (out / "mesh_top_view.png").exists()
    assert res.warnings == [f"{out / 'mesh_top_view.png'}: mesh picture not written (RuntimeError: no ray casting today)"]
    assert json.loads((out / "metrics.json").read_text())["warnings"] == res.warnings
    report = (out / "report.md").read_text()
    assert "## Warnings" in report and "mesh picture not written" in report and "![mesh" not in report


def test_progress_overwrite_and_stale_outputs(loop_root, tmp_path):
    calls = []
    cfg = loop_config(loop_root, data__max_frames=10, loops__enabled=False)
    run_slam(cfg, tmp_path / "run", progress=lambda done, total: calls.append((done, total)))
    assert calls == [(i, 10) for i in range(1, 11)]
    with pytest.raises(OutputError, match="not empty"):
        run_slam(cfg, tmp_path / "run")
    cfg.tsdf.enabled = False
    run_slam(cfg, tmp_path / "run", overwrite=True)
    assert not (tmp_path / "run" / "mesh.ply").exists()  # the first run's mesh does not survive


@pytest.mark.slow
def test_network_front_end_run_writes_every_output(loop_root, weights, tmp_path):
    cfg = loop_config(loop_root, data__width=160, data__height=64, data__max_frames=20, run__front_end="network",
                      loops__descriptor="encoder", loops__exclude_recent=2, tracker__keyframe_mode="every",
                      tracker__keyframe_every=2)
    res = run_slam(cfg, tmp_path / "run", weights=weights)
    assert res.loops_verified > 0  # retrieval by pooled encoder features runs end to end
    for name in EVERY_OUTPUT:
        assert (res.out_dir / name).stat().st_size > 0, name
    assert read_kitti_poses(res.out_dir / "trajectory_opt.txt").shape == (20, 4, 4)
    metrics = json.loads((res.out_dir / "metrics.json").read_text())
    assert metrics["run"]["front_end"] == "network" and metrics["run"]["weights"] == str(weights)
    assert set(metrics["timing"]["seconds"]) >= {"read", "networks", "loops", "graph", "map"}
    assert metrics["timing"]["seconds"]["networks"] > 0


@pytest.mark.slow
def test_own_footage_without_ground_truth(loop_root, weights, tmp_path):
    import shutil

    import yaml

    from scslam.synth import kitti_intrinsics

    images = tmp_path / "images"
    images.mkdir()
    for src in sorted((loop_root / "sequences" / SEQ / "image_2").glob("*.png"))[:12]:
        shutil.copy(src, images / src.name)
    K = kitti_intrinsics(SIZE)
    (tmp_path / "cam.yaml").write_text(yaml.safe_dump({"fx": float(K[0, 0]), "fy": float(K[1, 1]),
                                                       "cx": float(K[0, 2]), "cy": float(K[1, 2])}))
    cfg = resolve_run_config(Config(), input_path=images, intrinsics=tmp_path / "cam.yaml", weights=weights)
    cfg.data.width, cfg.data.height = 160, 64
    res = run_slam(cfg, tmp_path / "run")
    out = res.out_dir
    for name in set(EVERY_OUTPUT) - {"ground_truth.txt", "segment_errors.png"}:
        assert (out / name).stat().st_size > 0, name
    assert not (out / "ground_truth.txt").exists() and not (out / "segment_errors.png").exists()
    assert res.table is None and res.metrics["trajectories"] is None
    assert "No ground truth" in (out / "report.md").read_text()
    assert read_kitti_poses(out / "trajectory_opt.txt").shape == (12, 4, 4)
    with pytest.raises(EvaluationError, match="ground_truth.txt"):
        compare_runs([out])


@pytest.mark.slow
def test_real_kitti_frames_run_through(shared_data, weights, tmp_path):
    root = shared_data / "kitti_odometry"
    cfg = Config()
    cfg.data.root, cfg.data.sequence, cfg.data.camera = str(root), "06", 0
    cfg.data.width, cfg.data.height = 224, 64  # the networks at a quarter of 416x128 keep the test short
    res = run_slam(cfg, tmp_path / "run06", weights=weights)
    assert res.frames == 51 and res.keyframes >= 5
    for name in EVERY_OUTPUT:
        assert (res.out_dir / name).stat().st_size > 0, name
    assert read_kitti_poses(res.out_dir / "trajectory_opt.txt").shape == (51, 4, 4)
    gt = read_kitti_poses(res.out_dir / "ground_truth.txt")
    np.testing.assert_allclose(gt, read_kitti_poses(root / "poses" / "06.txt"), atol=1e-6)


def test_ground_truth_front_end_needs_depth(shared_data):
    cfg = Config()
    cfg.data.root, cfg.data.sequence, cfg.data.camera = str(shared_data / "kitti_odometry"), "06", 0
    cfg.run.front_end = "ground_truth"
    with pytest.raises(DatasetError, match="depth_0"):
        build_front_end(cfg, _sequence(cfg))


def test_compare_runs_scores_both_trajectories(gt_run, loop_root, tmp_path):
    cmp = compare_runs([gt_run.out_dir])
    assert list(cmp.reports) == [F2F, OPT]
    assert cmp.reports[OPT].ate.rmse == pytest.approx(ate(gt_run.metrics, OPT), rel=1e-6)
    assert cmp.reports[F2F].ate.rmse == pytest.approx(ate(gt_run.metrics, F2F), rel=1e-6)
    kitti = gt_run.metrics["trajectories"][OPT]["kitti"]
    assert cmp.reports[OPT].kitti.t_err == pytest.approx(kitti["t_err_percent"], rel=1e-6)  # the run's segments
    assert "7dof" in cmp.table and "ATE rmse" in cmp.table and "KITTI t_err" in cmp.table
    other = run_slam(loop_config(loop_root, loops__enabled=False, tsdf__enabled=False), tmp_path / "noloops")
    two = compare_runs([gt_run.out_dir, other.out_dir], align="scale")
    assert list(two.reports) == ["loop/f2f", "loop/opt", "noloops/f2f", "noloops/opt"]
    assert {r.alignment.mode for r in two.reports.values()} == {"scale"}
    assert two.reports["loop/opt"].ate.rmse < two.reports["noloops/opt"].ate.rmse
    (tmp_path / "empty").mkdir()
    with pytest.raises(EvaluationError, match="trajectory_f2f.txt"):
        compare_runs([tmp_path / "empty"])


def test_export_mesh_cloud_and_trajectories(gt_run, tmp_path):
    import open3d as o3d

    out = gt_run.out_dir
    obj = export(out / "mesh.ply", tmp_path / "mesh.obj")
    src = o3d.io.read_triangle_mesh(str(out / "mesh.ply"))
    got = o3d.io.read_triangle_mesh(str(obj))
    assert len(got.triangles) == len(src.triangles) > 0
    xyz = export(out / "cloud.ply", tmp_path / "cloud.xyz")
    assert len(xyz.read_text().splitlines()) == len(o3d.io.read_point_cloud(str(out / "cloud.ply")).points)
    tum = export(out / "trajectory_opt.txt", tmp_path / "opt.tum")  # timestamps from trajectory_opt.tum
    (t_new, p_new), (t_run, p_run) = read_tum(tum), read_tum(out / "trajectory_opt.tum")
    np.testing.assert_array_equal(t_new, t_run)
    np.testing.assert_allclose(p_new, p_run, atol=1e-6)
    kitti = export(tum, tmp_path / "opt.txt")
    np.testing.assert_allclose(read_kitti_poses(kitti), read_kitti_poses(out / "trajectory_opt.txt"), atol=1e-6)
    # the ground truth too (issue 37.12: the hint named a ground_truth.tum that runs did not write)
    gt_tum = export(out / "ground_truth.txt", tmp_path / "gt.tum")
    t_gt, p_gt = read_tum(gt_tum)
    np.testing.assert_array_equal(t_gt, t_run)
    np.testing.assert_allclose(p_gt, read_kitti_poses(out / "ground_truth.txt"), atol=1e-6)
    with pytest.raises(OutputError, match="exists"):
        export(out / "mesh.ply", obj)
    with pytest.raises(OutputError, match="mesh is written as"):
        export(out / "mesh.ply", tmp_path / "mesh.stl")
    (tmp_path / "lone.txt").write_text((out / "trajectory_opt.txt").read_text())
    with pytest.raises(DatasetError, match="timestamps"):
        export(tmp_path / "lone.txt", tmp_path / "lone.tum")


def test_cli_run_without_any_kitti_root_names_all_three(tmp_path, capsys, monkeypatch):
    from scslam.cli import main

    monkeypatch.delenv("KITTI_ODOMETRY_ROOT", raising=False)
    assert main(["run", "--sequence", "09", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert "--kitti-root" in err and "data.root" in err and "KITTI_ODOMETRY_ROOT" in err


@pytest.mark.slow
def test_cli_run_writes_every_output(loop_root, weights, tmp_path, capsys):
    from scslam.cli import main

    out = tmp_path / "cli"
    args = ["run", "--sequence", SEQ, "--kitti-root", str(loop_root), "--weights", str(weights), "--out", str(out),
            "--set", "data.camera=2", "--set", "data.width=160", "--set", "data.height=64",
            "--set", "data.max_frames=12"]
    assert main(args) == 0
    for name in EVERY_OUTPUT:
        assert (out / name).stat().st_size > 0, name
    printed = capsys.readouterr()
    log = (out / "log.txt").read_text()
    for line in printed.out.splitlines():  # the log holds what was printed ...
        assert line in log
    assert "settings: front end network" in log and "seconds per stage:" in log  # ... and the details
    assert "settings:" not in printed.out and f"  log: {out / 'log.txt'}" in printed.out
    assert main(args) == 2  # an existing run folder is refused without --overwrite
    assert main(["compare", str(out)]) == 0
    assert main(["export", str(out / "mesh.ply"), str(tmp_path / "mesh.obj")]) == 0
    assert (tmp_path / "mesh.obj").stat().st_size > 0
    assert main(["export", str(out / "trajectory_opt.txt"), str(tmp_path / "opt.tum")]) == 0
    assert len((tmp_path / "opt.tum").read_text().splitlines()) == 12
    capsys.readouterr()
    assert main(["--quiet"] + args + ["--overwrite"]) == 0  # only the run folder, no progress bar
    printed = capsys.readouterr()
    assert printed.out.strip() == f"run folder: {out}" and printed.err == ""
    assert "time per stage" in (out / "log.txt").read_text()  # the log keeps the whole story
    assert main(args + ["--overwrite", "--verbose"]) == 0
    shown = capsys.readouterr().out
    assert "settings: data kitti_odometry" in shown and "seconds per stage: setup" in shown


@pytest.mark.slow
def test_heap_is_handed_back_between_the_steps_after_the_frame_loop(loop_root, tmp_path, monkeypatch):
    from scslam.slam import threads

    if threads.heap_trimmer() is None:
        pytest.skip("no malloc_trim in this C library (glibc only)")
    out = tmp_path / "run"
    seen = []  # which outputs existed at each trim
    monkeypatch.setattr(threads, "heap_trimmer", lambda: lambda: seen.append(
        ((out / "trajectory_opt.txt").exists(), (out / "mesh.ply").exists(), (out / "metrics.json").exists())))
    cfg = loop_config(loop_root, loops__enabled=False, runtime__trim_memory=True)
    run_slam(cfg, out)
    after_loop = [s for s in seen if s[0]]
    # after the trajectories, after the map files (before its picture), after the map, after the
    # mesh score; all before the report
    assert after_loop == [(True, False, False), (True, True, False), (True, True, False), (True, True, False)]

    seen.clear()
    run_slam(loop_config(loop_root, loops__enabled=False, runtime__trim_memory=False), tmp_path / "off")
    assert seen == []


def test_the_front_end_is_released_before_the_map_and_the_scores(loop_root, tmp_path, monkeypatch):
    import scslam.app.run as run_module
    from scslam.datasets import open_from_config

    cfg = loop_config(loop_root, loops__enabled=False, data__max_frames=12)
    front = build_front_end(cfg, open_from_config(cfg.data))
    events = []
    front.release = lambda: events.append("release")
    write_map = run_module._write_map
    monkeypatch.setattr(run_module, "_write_map", lambda *a: (events.append("map"), write_map(*a))[1])
    track = run_module._track
    monkeypatch.setattr(run_module, "_track", lambda *a: (track(*a), events.append("tracked"))[0])
    res = run_slam(cfg, tmp_path / "run", front_end=front)
    assert events == ["tracked", "release", "map"] and res.metrics["map"] is not None


def test_default_run_dir_names_the_sequence_or_input():
    cfg = Config()
    cfg.output.dir = "runs"
    assert str(default_run_dir(cfg)) == "runs/run_09"
    cfg.data.kind, cfg.data.root = "video", "/videos/my clip.mp4"
    assert str(default_run_dir(cfg)) == "runs/run_my_clip"
