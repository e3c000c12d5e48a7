import re
from pathlib import Path

import pytest

from scslam.config import Config, config_to_dict, load_config, write_resolved_config
from scslam.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]
DEFAULT_YAML = REPO / "configs" / "default.yaml"


def test_default_yaml_equals_dataclass_defaults():
    assert load_config([DEFAULT_YAML]) == Config()


def test_default_yaml_lists_every_key_with_a_comment():
    text = DEFAULT_YAML.read_text().splitlines()
    expected = {(s, k) for s, keys in config_to_dict(Config()).items() for k in keys}
    seen, section = set(), None
    for line in text:
        if m := re.match(r"^(\w+):\s*$", line):
            section = m.group(1)
        elif m := re.match(r"^  (\w+):\s*(.*)$", line):
            assert "#" in m.group(2), f"key {section}.{m.group(1)} has no comment"
            seen.add((section, m.group(1)))
    assert seen == expected


def test_every_config_file_loads():
    for path in sorted((REPO / "configs").glob("*.yaml")):
        load_config([path])


def test_layering_files_then_overrides(tmp_path):
    a = tmp_path / "a.yaml"
    a.write_text("data:\n  width: 832\n  height: 256\nruntime:\n  seed: 3\n")
    b = tmp_path / "b.yaml"
    b.write_text("data:\n  height: 64\n")
    cfg = load_config([a, b], ["data.width=208", "eval.align=scale", "eval.segment_lengths=[100, 200]"])
    assert (cfg.data.width, cfg.data.height, cfg.runtime.seed) == (208, 64, 3)
    assert cfg.eval.align == "scale"
    assert cfg.eval.segment_lengths == [100.0, 200.0]
    assert cfg.data.kind == Config().data.kind  # untouched keys keep their defaults


def test_int_accepted_for_float_and_sequence_kept_as_string(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("eval:\n  depth_max: 10\ndata:\n  sequence: 06\n")
    cfg = load_config([f])
    assert cfg.eval.depth_max == 10.0 and isinstance(cfg.eval.depth_max, float)
    assert cfg.data.sequence == "06"


@pytest.mark.parametrize(
    "yaml_text, message",
    [
        ("data:\n  widht: 3\n", r"c\.yaml: data\.widht: unknown key"),
        ("dta:\n  width: 3\n", r"c\.yaml: unknown section 'dta'"),
        ("data:\n  width: wide\n", r"c\.yaml: data\.width: expected int, got 'wide'"),
        ("data:\n  width: 3.5\n", r"c\.yaml: data\.width: expected int"),
        ("eval:\n  garg_crop: 1\n", r"c\.yaml: eval\.garg_crop: expected bool"),
        ("eval:\n  align: 9dof\n", r"c\.yaml: eval\.align: expected one of none, scale, 6dof, 7dof"),
        ("eval:\n  segment_lengths: [100, x]\n", r"eval\.segment_lengths\[1\]: expected float"),
        ("data: [1, 2]\n", r"section 'data' must be a mapping"),
        ("- 1\n", r"expected a mapping of sections"),
        ("data:\n  width: [\n", r"c\.yaml:\d+: not valid YAML"),
    ],
)
def test_bad_files_name_key_and_file(tmp_path, yaml_text, message):
    f = tmp_path / "c.yaml"
    f.write_text(yaml_text)
    with pytest.raises(ConfigError, match=message):
        load_config([f])


@pytest.mark.parametrize(
    "override, message",
    [
        ("data.width", r"expected section\.key=value"),
        ("width=3", r"expected section\.key=value"),
        ("data.nope=3", r"--set data\.nope: unknown key"),
        ("data.width=abc", r"--set data\.width: expected int"),
    ],
)
def test_bad_overrides(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config([], [override])


def test_missing_file():
    with pytest.raises(ConfigError, match=r"nope\.yaml: config file not found"):
        load_config(["nope.yaml"])


def test_resolved_config_round_trips(tmp_path):
    cfg = load_config([], ["data.width=208", "output.overwrite=true"])
    path = write_resolved_config(cfg, tmp_path / "config.yaml")
    assert load_config([path]) == cfg


def test_exponent_without_dot_is_a_float(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("eval:\n  depth_min: 1e-3\n  depth_max: 0.8E2\n")
    cfg = load_config([f], ["eval.depth_min=2e-3"])
    assert (cfg.eval.depth_min, cfg.eval.depth_max) == (2e-3, 80.0)
