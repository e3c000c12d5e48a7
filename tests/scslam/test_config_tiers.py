"""Issue 36: the settings in two tiers, and comments that say what a setting does."""

import re
from pathlib import Path

import yaml

from scslam.cli import main
from scslam.config import USER_KEYS, Config, config_to_dict, key_comments, load_config, setting_keys
from scslam.config.dumping import _dump_value

REPO = Path(__file__).resolve().parents[2]
DEFAULT_YAML = REPO / "configs" / "default.yaml"


def _flat(mapping: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in mapping.items():
        if isinstance(value, dict):
            flat.update(_flat(value, f"{prefix}{key}."))
        else:
            flat[prefix + key] = value
    return flat


def _value(cfg, key: str):
    for part in key.split("."):
        cfg = getattr(cfg, part)
    return cfg


def test_the_user_tier_is_few_distinct_existing_keys():
    assert len(USER_KEYS) <= 15
    assert len(set(USER_KEYS)) == len(USER_KEYS)
    every = setting_keys()
    assert len(every) == len(_flat(config_to_dict(Config()))) > 100
    missing = [key for key in USER_KEYS if key not in every]
    assert not missing, f"not settings of Config: {missing}"


def test_config_show_user_prints_exactly_the_tier_resolved_through_files_and_set(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text("runtime:\n  threads: 3\ntracker:\n  refine: epipolar\n  window: 4\n")
    argv = ["config", "show", "--user", "--config", str(f), "--set", "data.height=256", "--set", "tracker.refine=none"]
    assert main(argv) == 0
    out = capsys.readouterr().out
    shown = _flat(yaml.safe_load(out))
    assert sorted(shown) == sorted(USER_KEYS)
    expected = load_config([f], ["data.height=256", "tracker.refine=none"])
    assert shown["data.height"] == 256 and shown["tracker.refine"] == "none" and shown["runtime.threads"] == 3
    for key in USER_KEYS:
        assert shown[key] == yaml.safe_load(_dump_value(_value(expected, key))), key
    comments = key_comments(DEFAULT_YAML)
    for key in USER_KEYS:  # each key with its one-line comment from default.yaml
        leaf = key.split(".")[-1]
        assert f"{leaf}: {_dump_value(_value(expected, key))}  # {comments[tuple(key.split('.'))]}" in out, key
    (tmp_path / "shown.yaml").write_text(out)  # loads again: the tier over the defaults
    assert load_config([tmp_path / "shown.yaml"]).tracker.refine == "none"
    assert "--adapt" in out.splitlines()[1]  # adaptation's switch is a flag, said above the keys


def test_config_show_says_how_many_keys_and_points_to_the_user_tier(capsys):
    assert main(["config", "show"]) == 0
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("#")
    assert f"all {len(setting_keys())} settings" in first and f"--user shows the {len(USER_KEYS)}" in first


def test_docs_configuration_opens_with_the_user_tier_and_its_defaults():
    text = (REPO / "docs" / "configuration.md").read_text()
    sections = re.split(r"^## ", text, flags=re.M)
    assert sections[1].startswith("The user tier")
    rows = re.findall(r"^\| `([\w.]+)` \| `([^`]*)` \|", sections[1], flags=re.M)
    assert [key for key, _ in rows] == list(USER_KEYS)
    defaults = Config()
    for key, default in rows:
        assert default == _dump_value(_value(defaults, key)), key


def test_default_yaml_comments_say_what_a_setting_does_not_what_an_experiment_measured():
    """Figures of experiments (which clip chose a value, what it scored) belong in experiments/."""
    research = re.compile(r"kitchen|KITTI 06|chosen on|\d\s*(?:ms|x) faster|\d+(?:\.\d+)? (?:m )?against \d")
    found = {".".join(key): comment for key, comment in key_comments(DEFAULT_YAML).items() if research.search(comment)}
    assert not found, found
    header = DEFAULT_YAML.read_text().split("\n\n")[0]
    for module in re.findall(r"[\w/]+\.py", header):
        assert (REPO / module).is_file(), f"default.yaml's header names {module}, which does not exist"


def test_a_moved_key_names_its_replacement_in_files_and_set(tmp_path):
    """One key per concept: an old key (a precision of run, a flat optimiser key, eval's depth
    floor) is a one-line error naming the key that replaced it, which exists."""
    import pytest

    from scslam.config.moved import MOVED_KEYS, REMOVED_KEYS
    from scslam.errors import ConfigError

    every = set(setting_keys())
    assert {"run.pose_precision", "run.depth_precision", "eval.depth_min", "train.lr", "adapt.lr"} <= set(MOVED_KEYS)
    for old, (new, _why) in MOVED_KEYS.items():
        assert old not in every and new in every, (old, new)
        with pytest.raises(ConfigError, match=rf"^--set {re.escape(old)}: moved to {re.escape(new)}\b"):
            load_config([], [f"{old}=1"])
        f = tmp_path / "old.yaml"
        *sections, leaf = old.split(".")
        text = "".join(f"{'  ' * i}{name}:\n" for i, name in enumerate(sections)) + f"{'  ' * len(sections)}{leaf}: 1\n"
        f.write_text(text)
        with pytest.raises(ConfigError, match=rf"old\.yaml: {re.escape(old)}: moved to {re.escape(new)}\b") as info:
            load_config([f])
        assert "\n" not in str(info.value)
    for old in REMOVED_KEYS:
        assert old not in every
        with pytest.raises(ConfigError, match=rf"^--set {re.escape(old)}: no longer a setting: "):
            load_config([], [f"{old}=0"])
    with pytest.raises(ConfigError, match=r"--set train\.nope: unknown key"):  # other keys: as before
        load_config([], ["train.nope=1"])


def test_train_and_adapt_share_one_optimiser_block_with_their_own_defaults():
    from frontend.config import OptimOptions

    cfg = Config()
    assert type(cfg.train.optim) is OptimOptions and type(cfg.adapt.optim) is OptimOptions
    assert cfg.train.optim == OptimOptions()
    assert (cfg.adapt.optim.val_samples, cfg.adapt.optim.warmup_steps) == (64, 20)
    assert (cfg.adapt.optim.lr, cfg.adapt.optim.batch_size, cfg.adapt.optim.freeze_bn) == (1e-4, 4, False)
    optim_keys = [k for k in setting_keys() if ".optim." in k]
    assert sorted(optim_keys) == sorted(f"{s}.optim.{f}" for s in ("train", "adapt") for f in OptimOptions.__dataclass_fields__)
    import pytest

    from scslam.errors import ConfigError

    for section in ("train", "adapt"):  # each key checked once, by OptimOptions, named as the key
        with pytest.raises(ConfigError, match=rf"^--set {section}\.optim\.lr: expected > 0"):
            load_config([], [f"{section}.optim.lr=0"])
        with pytest.raises(ConfigError, match=rf"^--set {section}\.optim\.batch_size: expected >= 1"):
            load_config([], [f"{section}.optim.batch_size=0"])
    assert load_config([], ["adapt.optim.val_samples=0"]).adapt.optim.val_samples == 0  # 0 = all, as train's


def test_internal_flags_are_not_settings_but_stay_arguments_of_the_loss():
    from frontend.config import LossConfig

    every = setting_keys()
    assert "train.loss.teacher_weight" not in every and "train.loss.teacher_in_warp" not in every
    assert "adapt.teacher_weight" in every  # the one teacher_weight a user sets
    assert LossConfig(teacher_weight=0.5).teacher_weight == 0.5  # adaptation still passes them to the loss


def test_docs_configuration_lists_every_moved_key():
    from scslam.config.moved import MOVED_KEYS, REMOVED_KEYS

    text = (REPO / "docs" / "configuration.md").read_text()
    table = text.split("| old key | now |", 1)[1].split("\n\n", 1)[0]
    listed = {key for row in table.splitlines() for key in re.findall(r"`([\w.]+)`", row.split("|")[1] if "|" in row else "")}
    assert set(MOVED_KEYS) | set(REMOVED_KEYS) == listed


def test_a_runs_config_from_before_the_keys_moved_still_loads(tmp_path):
    """``scslam compare``, ``scslam view`` and ``--config RUN/config.yaml`` read runs written
    before issue 36: a resolved config's old keys are read as their replacements; in a file of
    the user's own they stay an error."""
    import pytest

    from scslam.config import write_resolved_config
    from scslam.config.moved import RESOLVED_HEADER
    from scslam.errors import ConfigError

    old = ("eval:\n  depth_min: 0.5\n  depth_max: 9.0\ntrain:\n  lr: 0.0003\n  betas: [0.8, 0.99]\n  loss:\n"
           "    teacher_weight: 0.0\n    teacher_in_warp: false\nrun:\n  pose_precision: bf16\n  depth_precision: bf16\n"
           "adapt:\n  lr: 0.0002\n  val_samples: 8\nruntime:\n  precision: auto\n")
    run = tmp_path / "config.yaml"
    run.write_text(RESOLVED_HEADER + "\n" + old)
    cfg = load_config([run])
    assert (cfg.eval.min_depth, cfg.eval.max_depth, cfg.train.optim.lr, cfg.train.optim.betas) == (0.5, 9.0, 3e-4, (0.8, 0.99))
    assert (cfg.adapt.optim.lr, cfg.adapt.optim.val_samples, cfg.runtime.precision) == (2e-4, 8, "bf16")
    assert cfg.train.loss.teacher_weight == 0.0
    run.write_text(RESOLVED_HEADER + "\n" + old.replace("runtime:\n  precision: auto", "runtime:\n  precision: fp32"))
    assert load_config([run]).runtime.precision == "fp32"  # it overrode run's two then too
    run.write_text(RESOLVED_HEADER + "\n" + old.replace("depth_precision: bf16", "depth_precision: auto"))
    with pytest.raises(ConfigError, match=r"config\.yaml: run\.pose_precision / run\.depth_precision bf16 / auto: "
                                          r"one precision for both networks now"):
        load_config([run])
    mine = tmp_path / "mine.yaml"
    mine.write_text(old)
    with pytest.raises(ConfigError, match=r"mine\.yaml: eval\.depth_min: moved to eval\.min_depth"):
        load_config([mine])
    written = write_resolved_config(load_config([], ["train.optim.lr=0.0005"]), tmp_path / "new.yaml")
    assert written.read_text().startswith(RESOLVED_HEADER + "\n")
    assert load_config([written]) == load_config([], ["train.optim.lr=0.0005"])
