"""Fuzzing with hypothesis: the calibration, pose, times, intrinsics and config parsers raise only
scslam's own errors (one line, naming the file) on arbitrary text and bytes, never crash.

Examples are text built from the parsers' own vocabulary (keys, numbers, NaN, Inf, colons,
comments) mixed with arbitrary text and bytes, so most of them get past the first check.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scslam.config import Config, config_to_dict, load_config
from scslam.datasets.folder import read_intrinsics_yaml
from scslam.datasets.kitti_odometry import camera_offset, read_odometry_calib
from scslam.datasets.sevenscenes import read_pose_txt
from scslam.datasets.textfiles import read_matrix, read_scalars
from scslam.errors import ConfigError, DatasetError, ScslamError
from scslam.trajectory import read_kitti_poses, read_tum

FUZZ = settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])

_WORDS = ["P0:", "P1:", "P2:", "P3:", "Tr:", "R_rect_00:", ":", "#", "nan", "NaN", "inf", "-inf", "1e999",
          "-0", "0", "1", "x", "0x10", "1_0", "\t", ",", "--", "1.5.2"]
number = st.floats(allow_nan=True, allow_infinity=True).map(repr) | st.integers(-10**6, 10**6).map(str)
token = number | st.sampled_from(_WORDS) | st.text(max_size=4)
line = st.lists(token, max_size=14).map(" ".join)
structured_text = st.lists(line, max_size=8).map("\n".join)
any_text = structured_text | st.text(max_size=300)
any_content = any_text.map(lambda s: s.encode("utf-8", "surrogatepass")) | st.binary(max_size=300)


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """One folder for every example of the module (each example overwrites its file)."""
    return tmp_path_factory.mktemp("fuzz")


def _write(folder: Path, content: bytes, name: str) -> Path:
    path = folder / name
    path.write_bytes(content)
    return path


def _only_own_errors(fn, path: Path, *errors):
    """Call ``fn(path)``; a raised error must be one of ``errors``, on one line naming the file."""
    try:
        return fn(path)
    except errors as exc:
        msg = str(exc)
        assert "\n" not in msg and path.name in msg, msg
        return None


def _safe_bytes(text: str) -> bytes:
    return text.encode("utf-8", "replace")


@FUZZ
@given(any_content)
def test_calibration_parser(folder, content):
    path = _write(folder, content, "calib.txt")

    def parse(p):
        for key, P in read_odometry_calib(p).items():
            assert P.shape == (3, 4) and np.all(np.isfinite(P))
            if key != "Tr":
                K, t = camera_offset(P, p, key)
                assert K[0, 0] > 0 and K[1, 1] > 0 and np.all(np.isfinite(t))

    _only_own_errors(parse, path, DatasetError)


@FUZZ
@given(any_content)
def test_kitti_pose_parser(folder, content):
    poses = _only_own_errors(read_kitti_poses, _write(folder, content, "00.txt"), DatasetError)
    if poses is not None:
        assert poses.ndim == 3 and poses.shape[1:] == (4, 4) and np.all(np.isfinite(poses))


@FUZZ
@given(any_content)
def test_tum_pose_parser(folder, content):
    parsed = _only_own_errors(read_tum, _write(folder, content, "traj.tum"), DatasetError)
    if parsed is not None:
        stamps, poses = parsed
        assert len(stamps) == len(poses) and np.all(np.isfinite(poses))


@FUZZ
@given(any_content)
def test_times_and_matrix_parsers(folder, content):
    path = _write(folder, content, "times.txt")
    _only_own_errors(lambda p: read_scalars(p, "times"), path, DatasetError)
    _only_own_errors(lambda p: read_matrix(p, 3, 3, "intrinsics"), path, DatasetError)
    _only_own_errors(read_pose_txt, path, DatasetError)


# ------------------------------------------------------------------------------------------------
# YAML: intrinsics and config files

_yaml_leaf = (st.none() | st.booleans() | st.integers(-10**12, 10**12) | st.floats(allow_nan=True)
              | st.text(max_size=8))
_yaml_value = st.recursive(_yaml_leaf, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c,
                                                                                           max_size=4), max_leaves=10)
_intrinsics_keys = st.sampled_from(["fx", "fy", "cx", "cy", "width", "height", "fps", "distortion", "k1"])
intrinsics_yaml = st.dictionaries(_intrinsics_keys, _yaml_value | number.map(float), max_size=8).map(yaml.safe_dump)


@FUZZ
@given(intrinsics_yaml.map(_safe_bytes) | any_content)
def test_intrinsics_parser(folder, content):
    cam = _only_own_errors(read_intrinsics_yaml, _write(folder, content, "cam.yaml"), DatasetError)
    if cam is not None:
        assert cam.fx > 0 and cam.fy > 0 and np.all(np.isfinite(cam.K))


_DEFAULTS = config_to_dict(Config())
_section = st.sampled_from(sorted(_DEFAULTS) + ["nope"])


@st.composite
def config_yaml(draw) -> str:
    """A config file: real sections and keys (and some unknown ones) with values of any type."""
    out = {}
    for section in draw(st.lists(_section | st.text(max_size=6), max_size=4)):
        keys = sorted(_DEFAULTS.get(section, {"key": 0}))
        values = draw(st.dictionaries(st.sampled_from(keys) | st.text(max_size=6), _yaml_value | number, max_size=4))
        out[section] = values if draw(st.booleans()) else draw(_yaml_value)
    return yaml.safe_dump(out)


@FUZZ
@given(config_yaml().map(_safe_bytes) | any_content)
def test_config_file_parser(folder, content):
    cfg = _only_own_errors(lambda p: load_config([p]), _write(folder, content, "run.yaml"), ConfigError)
    if cfg is not None:
        assert isinstance(cfg, Config)


@FUZZ
@given(st.lists(st.sampled_from(sorted(_DEFAULTS)) | st.text(max_size=6), min_size=1, max_size=3).map(".".join),
       st.text(max_size=12) | number)
def test_config_override_parser(dotted, value):
    try:
        load_config([], [f"{dotted}={value}"])
    except ConfigError as exc:
        assert "\n" not in str(exc) and str(exc).startswith("--set ")


def test_the_fuzzers_reach_valid_inputs(tmp_path):
    """The strategies are not only noise: a well-formed example of each file parses."""
    (tmp_path / "calib.txt").write_text("P2: 7 0 3 0 0 7 2 0 0 0 1 0\n")
    K, _ = camera_offset(read_odometry_calib(tmp_path / "calib.txt")["P2"], tmp_path / "calib.txt", "P2")
    assert K[0, 0] == 7
    (tmp_path / "cam.yaml").write_text(yaml.safe_dump({"fx": 5.0, "fy": 5.0, "cx": 1.0, "cy": 1.0}))
    assert read_intrinsics_yaml(tmp_path / "cam.yaml").fx == 5.0
    (tmp_path / "c.yaml").write_text(yaml.safe_dump({"data": {"width": 64}}))
    assert load_config([tmp_path / "c.yaml"]).data.width == 64
    with pytest.raises(ScslamError):
        read_kitti_poses(tmp_path / "cam.yaml")


def test_zero_quaternion_is_named(tmp_path):
    path = tmp_path / "t.tum"
    path.write_text("# t x y z qx qy qz qw\n0 0 0 0 0 0 0 1\n0.1 0 0 0 0 0 0 0\n")
    with pytest.raises(DatasetError, match=r"t\.tum:3: TUM pose line has a zero quaternion"):
        read_tum(path)
