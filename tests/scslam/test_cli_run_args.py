"""What `scslam run` says when it is not told what to run, or told a camera the sequence lacks."""

from __future__ import annotations

import pytest

from scslam.cli import main


def one_line_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    return err[0]


def test_bare_run_does_not_mean_sequence_09(capsys, monkeypatch):
    monkeypatch.setenv("KITTI_ODOMETRY_ROOT", "/nonexistent")
    line = one_line_error(capsys, ["run"])
    assert "nothing to run" in line and "--sequence" in line and "--input" in line and "scslam demo" in line


def test_unknown_kitti_root_names_the_other_ways_in(capsys, monkeypatch):
    monkeypatch.delenv("KITTI_ODOMETRY_ROOT", raising=False)
    line = one_line_error(capsys, ["run", "--sequence", "09"])
    assert "KITTI odometry root unknown" in line and "--input" in line and "scslam demo" in line


def test_a_missing_colour_camera_suggests_the_one_the_sequence_has(shared_data, capsys, tmp_path):
    root = shared_data / "kitti_odometry"  # sequence 06 has the grey camera 0 only
    line = one_line_error(capsys, ["run", "--sequence", "06", "--kitti-root", str(root), "--out", str(tmp_path / "r"),
                                   "--weights", "weights/none.pth"])
    assert "image_2: folder not found" in line and "--camera 0" in line and "data.camera=0" in line


def test_camera_flag_reaches_the_config(monkeypatch, tmp_path, capsys):
    import scslam.app.run
    from scslam.errors import DatasetError

    seen = {}

    def fake_run(cfg, out, **kwargs):
        seen["camera"] = cfg.data.camera
        raise DatasetError("stopped by the test")

    monkeypatch.setattr(scslam.app.run, "run_slam", fake_run)
    line = one_line_error(capsys, ["run", "--sequence", "06", "--kitti-root", str(tmp_path), "--camera", "0",
                                   "--out", str(tmp_path / "r")])
    assert seen["camera"] == 0 and "stopped by the test" in line


def test_run_help_has_examples_and_the_most_used_settings(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = capsys.readouterr().out
    assert "examples:" in out and "scslam run --input" in out and "tracker.refine" in out
    assert "run_<sequence>" in out  # the --out default as default_run_dir makes it


def test_the_settings_line_and_the_adaptation_record_name_only_what_the_input_reads(tmp_path):
    """Issue 37.12: a video's settings line said "camera 2", a 7-Scenes folder's adaptation
    record "sequence: 09" (KITTI's keys, which those inputs do not read)."""
    from scslam.cli.commands import _settings_summary
    from scslam.config import Config
    from scslam.training.adapt_record import input_identity

    cfg = Config()
    cfg.data.kind, cfg.data.root = "video", str(tmp_path / "clip.mp4")
    assert "camera" not in _settings_summary(cfg).splitlines()[0]
    cfg.data.kind, cfg.data.root = "7scenes", str(tmp_path / "seq-01")
    identity = input_identity(cfg)
    assert identity["sequence"] is None and identity["camera"] is None and identity["kind"] == "7scenes"
    cfg.data.kind, cfg.data.root, cfg.data.sequence, cfg.data.camera = "kitti_odometry", str(tmp_path), "06", 0
    assert "sequence 06 of" in _settings_summary(cfg) and ", camera 0," in _settings_summary(cfg)
    assert (input_identity(cfg)["sequence"], input_identity(cfg)["camera"]) == ("06", 0)


def test_size_is_one_flag_for_the_frames_and_the_networks(monkeypatch, tmp_path, capsys):
    """Issue 36: one image size for a run: ``--size WxH`` sets the frames' read size and the
    networks' size together, is shown in ``scslam run --help``, and a bad value is one line."""
    import scslam.app.run
    from scslam.errors import DatasetError

    seen = {}

    def fake_run(cfg, out, **kwargs):
        seen["sizes"] = (cfg.data.width, cfg.data.height, cfg.run.network_size)
        raise DatasetError("stopped by the test")

    monkeypatch.setattr(scslam.app.run, "run_slam", fake_run)
    argv = ["run", "--sequence", "06", "--kitti-root", str(tmp_path), "--out", str(tmp_path / "r")]
    one_line_error(capsys, argv + ["--size", "832x256"])
    assert seen["sizes"] == (832, 256, [832, 256])
    seen.clear()
    one_line_error(capsys, argv)  # without it: the frames 128 high at the input's aspect, networks at the weights'
    assert seen["sizes"] == (0, 128, [])
    seen.clear()
    for bad, says in (("832", "expected WIDTHxHEIGHT"), ("0x128", "positive"), ("100x50", "multiples of 32")):
        line = one_line_error(capsys, argv + ["--size", bad])
        assert line.startswith(f"scslam run: error: --size {bad}: ") and says in line, line
    assert "sizes" not in seen  # refused before the run
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    assert "--size WxH" in capsys.readouterr().out


def test_size_with_the_ground_truth_front_end_needs_no_network_multiple():
    from scslam.app.settings import resolve_run_config
    from scslam.config import load_config

    cfg = resolve_run_config(load_config([], ["run.front_end=ground_truth"]), sequence="09", kitti_root="/k",
                             size="100x50")
    assert (cfg.data.width, cfg.data.height, cfg.run.network_size) == (100, 50, [100, 50])
