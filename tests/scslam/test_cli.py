import subprocess
import sys

import yaml

from scslam.cli import main


def test_config_show_layers(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text("data:\n  width: 832\n")
    assert main(["config", "show", "--config", str(f), "--set", "data.height=256"]) == 0
    shown = yaml.safe_load(capsys.readouterr().out)
    assert shown["data"]["width"] == 832 and shown["data"]["height"] == 256


def test_user_error_is_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text("data:\n  widht: 832\n")
    assert main(["config", "show", "--config", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "c.yaml: data.widht: unknown key" in err[0]
    assert "Traceback" not in err[0]


def test_console_script_entry_point():
    out = subprocess.run([sys.executable, "-m", "scslam.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0
    assert "eval-odom" in out.stdout


def test_eval_odom_writes_metrics_and_plots(shared_data, tmp_path, capsys):
    import json

    from scslam.trajectory import read_kitti_poses, write_kitti_poses

    gt = read_kitti_poses(shared_data / "kitti_gt_poses" / "10.txt")
    est = gt.copy()
    est[:, :3, 3] *= 0.5  # a monocular estimate with the wrong global scale
    est_path = tmp_path / "est.txt"
    write_kitti_poses(est_path, est)
    out = tmp_path / "out"
    args = ["eval-odom", "--gt", str(shared_data / "kitti_gt_poses" / "10.txt"), "--est", str(est_path)]
    assert main(args + ["--align", "7dof", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "t_err" in printed
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["kitti"]["t_err_percent"] < 1e-6  # the scale is removed exactly by 7-DoF alignment
    assert (out / "trajectory_top_view.png").stat().st_size > 0
    assert (out / "segment_errors.png").stat().st_size > 0
    # without alignment the halved scale costs half of each segment's chord (chord <= path length)
    assert main(args + ["--align", "none", "--out", str(out), "--overwrite"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert 35.0 < metrics["kitti"]["t_err_percent"] <= 50.0
    # an existing output folder is refused without --overwrite
    assert main(args + ["--out", str(out)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err


def test_eval_depth_folders(tmp_path, capsys):
    import json

    import cv2
    import numpy as np

    rng = np.random.default_rng(0)
    pred, gt = tmp_path / "pred", tmp_path / "gt"
    pred.mkdir()
    gt.mkdir()
    for i in range(3):
        depth = rng.uniform(2.0, 60.0, size=(40, 132)).astype(np.float32)  # KITTI's wide frame (dense 3:2 reads as mm)
        cv2.imwrite(str(gt / f"{i:06d}.png"), np.round(depth * 256).astype(np.uint16))
        np.save(pred / f"{i:06d}.npy", depth * 0.37)  # right shape, wrong global scale
    out = tmp_path / "out"
    args = ["eval-depth", "--pred", str(pred), "--gt", str(gt), "--no-garg-crop", "--out", str(out)]
    assert main(args) == 0
    assert "abs_rel" in capsys.readouterr().out
    metrics = json.loads((out / "depth_metrics.json").read_text())
    flat = json.dumps(metrics)
    assert metrics["metrics"]["abs_rel"] < 1e-3, flat  # median scaling removes the 0.37
    assert main(args + ["--no-median-scaling", "--overwrite"]) == 0
    metrics = json.loads((out / "depth_metrics.json").read_text())
    assert abs(metrics["metrics"]["abs_rel"] - 0.63) < 1e-3
    (pred / "000001.npy").unlink()
    assert main(args + ["--overwrite"]) == 2
    assert "000001" in capsys.readouterr().err


def test_eval_depth_7scenes_preset(tmp_path, capsys):
    import json

    from helpers.depth_files import write_7scenes_like

    pred, gt = write_7scenes_like(tmp_path)
    out = tmp_path / "out"
    base = ["eval-depth", "--pred", str(pred), "--gt", str(gt), "--no-median-scaling"]
    assert main(base + ["--preset", "7scenes", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "preset 7scenes" in printed and "metres x 1000" in printed and "0.1..10 m" in printed
    metrics = json.loads((out / "depth_metrics.json").read_text())
    assert abs(metrics["metrics"]["rmse"] - 0.1) < 1e-5 and metrics["gt_png_value_per_m"] == 1000.0
    # the same through the config keys, and --depth-scale on top of the kitti preset
    assert main(base + ["--set", "eval.depth_preset=7scenes"]) == 0
    assert "preset 7scenes" in capsys.readouterr().out
    assert main(base + ["--depth-scale", "1000", "--max-depth", "10", "--min-depth", "0.1", "--no-garg-crop"]) == 0
    printed = capsys.readouterr().out
    assert "metres x 1000" in printed and "preset kitti" in printed


def test_a_binary_trajectory_is_one_line_for_eval_odom_and_export(tmp_path, capsys):
    """Issue 37.7: a binary --est (or export source) is the same one-line error as a binary --gt."""
    gt = tmp_path / "gt.tum"
    gt.write_text("".join(f"{i} {i} 0 0 0 0 0 1\n" for i in range(5)))
    for name in ("binary.bin", "binary.txt", "binary.tum"):
        binary = tmp_path / name
        binary.write_bytes(b"\x89\xff\xfe\x00\x01 binary")
        for argv in (["eval-odom", "--gt", str(gt), "--est", str(binary)],
                     ["eval-odom", "--gt", str(binary), "--est", str(gt)],
                     ["export", str(binary), str(tmp_path / "out.tum")],
                     ["export", str(binary), str(tmp_path / "out.txt")]):
            assert main(argv) == 2, argv
            err = capsys.readouterr().err.strip().splitlines()
            assert len(err) == 1 and f"{name}: " in err[0] and "not text" in err[0], (argv, err)
    assert not (tmp_path / "out.tum").exists() and not (tmp_path / "out.txt").exists()
