"""``scslam run``'s options onto the config (:func:`scslam.app.settings.resolve_run_config`): the
KITTI root from the option, then the config, then ``KITTI_ODOMETRY_ROOT``; own footage needs
intrinsics; contradicting options are one clear error."""

from __future__ import annotations

import pytest

from scslam.app.settings import resolve_run_config
from scslam.config import Config
from scslam.errors import ConfigError


def test_kitti_root_from_option_then_config_then_environment(tmp_path):
    env = {"KITTI_ODOMETRY_ROOT": "/from/env"}
    cfg = Config()
    assert resolve_run_config(cfg, sequence="06", environ=env).data.root == "/from/env"
    cfg.data.root = "/from/config"
    got = resolve_run_config(cfg, sequence="06", environ=env)
    assert (got.data.root, got.data.sequence, got.data.kind) == ("/from/config", "06", "kitti_odometry")
    assert resolve_run_config(cfg, sequence="06", kitti_root="/from/option", environ=env).data.root == "/from/option"
    assert cfg.data.sequence == "09" and cfg.data.root == "/from/config"  # the input is not modified
    with pytest.raises(ConfigError) as err:
        resolve_run_config(Config(), sequence="06", environ={})
    assert all(s in str(err.value) for s in ("--kitti-root", "data.root", "KITTI_ODOMETRY_ROOT"))
    assert resolve_run_config(Config(), weights="w.pth", environ=env).run.weights == "w.pth"


def test_own_footage_needs_intrinsics(tmp_path):
    (tmp_path / "images").mkdir()
    video = tmp_path / "clip.mp4"
    video.write_bytes(b"")
    got = resolve_run_config(Config(), input_path=tmp_path / "images", intrinsics="cam.yaml")
    assert (got.data.kind, got.data.root, got.data.intrinsics) == ("folder", str(tmp_path / "images"), "cam.yaml")
    assert resolve_run_config(Config(), input_path=video, intrinsics="cam.yaml").data.kind == "video"
    with pytest.raises(ConfigError, match="--intrinsics"):
        resolve_run_config(Config(), input_path=video)
    with pytest.raises(ConfigError, match="not both"):
        resolve_run_config(Config(), input_path=video, intrinsics="cam.yaml", sequence="09")
    with pytest.raises(ConfigError, match="no such"):
        resolve_run_config(Config(), input_path=tmp_path / "missing", intrinsics="cam.yaml")
    with pytest.raises(ConfigError, match="only used with --input"):
        resolve_run_config(Config(), sequence="09", intrinsics="cam.yaml", environ={"KITTI_ODOMETRY_ROOT": "x"})
