import dataclasses
import re
from pathlib import Path

import pytest

from scslam.config import Config, config_to_dict, load_config, write_resolved_config
from scslam.errors import ConfigError

REPO = Path(__file__).resolve().parents[2]
DEFAULT_YAML = REPO / "configs" / "default.yaml"


def test_default_yaml_equals_dataclass_defaults():
    assert load_config([DEFAULT_YAML]) == Config()


def _leaf_keys(d: dict, prefix: tuple = ()) -> set:
    keys = set()
    for k, v in d.items():
        keys |= _leaf_keys(v, prefix + (k,)) if isinstance(v, dict) else {prefix + (k,)}
    return keys


def test_default_yaml_lists_every_key_with_a_comment():
    expected = _leaf_keys(config_to_dict(Config()))
    seen, path = set(), []
    for line in DEFAULT_YAML.read_text().splitlines():
        m = re.match(r"^( *)(\w+):\s*(.*)$", line)
        if not m:
            continue
        depth = len(m.group(1)) // 2
        path = path[:depth] + [m.group(2)]
        if depth and "#" not in m.group(3):
            raise AssertionError(f"key {'.'.join(path)} has no comment")
        if depth and not m.group(3).lstrip().startswith("#"):  # a value, not a sub-section
            seen.add(tuple(path))
    assert seen == expected


def test_sections_are_the_library_dataclasses():
    """One home per setting: the app's sections are the front end's and back end's own config
    classes (subclassed), so their defaults cannot disagree."""
    from backend.config import LoopClosureConfig, PoseGraphConfig, TSDFConfig
    from frontend.config import AlignConfig, EpipolarConfig, LossConfig, TrackerConfig, TrainOptions

    cfg = Config()
    pairs = [(cfg.tracker, TrackerConfig), (cfg.tracker.direct, AlignConfig), (cfg.tracker.epipolar, EpipolarConfig),
             (cfg.pose_graph, PoseGraphConfig), (cfg.loops, LoopClosureConfig), (cfg.tsdf, TSDFConfig),
             (cfg.train, TrainOptions), (cfg.train.loss, LossConfig)]
    for section, lib in pairs:
        assert isinstance(section, lib)
        for f in dataclasses.fields(lib):
            assert getattr(section, f.name) == getattr(lib(), f.name), (lib.__name__, f.name)


def test_nested_keys_in_files_and_overrides(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("tracker:\n  refine: direct\n  direct:\n    points: 2000\n    iterations: [3, 2]\n"
                 "train:\n  loss:\n    smooth_weight: 0.01\n")
    cfg = load_config([f], ["tracker.epipolar.features=500", "train.optim.betas=[0.8, 0.99]"])
    assert (cfg.tracker.direct.points, cfg.tracker.direct.iterations) == (2000, (3, 2))
    assert cfg.tracker.epipolar.features == 500 and cfg.train.loss.smooth_weight == 0.01
    assert cfg.train.optim.betas == (0.8, 0.99)
    assert cfg.tracker.direct.levels == Config().tracker.direct.levels  # siblings keep their defaults


@pytest.mark.parametrize(
    "override, message",
    [
        ("tracker.direct.points=0", r"--set tracker\.direct\.points: expected a positive number"),
        ("tracker.window=0", r"--set tracker\.window: expected a positive number"),
        ("pose_graph.robust_threshold=-1", r"--set pose_graph\.robust_threshold: expected a positive number"),
        ("loops.ratio=2", r"--set loops\.ratio: expected a value in"),
        ("tsdf.every=0", r"--set tsdf\.every: expected an integer >= 1"),
        ("train.loss.num_scales=0", r"--set train\.loss\.num_scales: expected >= 1"),
        ("train.average_from=300", r"--set train\.average_from: expected 0 \(off\)"),
        ("eval.mesh_samples=0", r"--set eval\.mesh_samples: expected an integer >= 1"),
        ("runtime.prefetch=-1", r"--set runtime\.prefetch: expected 0"),
        ("tracker.direct=3", r"--set tracker\.direct: expected a mapping of keys"),
        ("tracker.direct.nope=3", r"--set tracker\.direct\.nope: unknown key"),
        ("pose_graph.odometry_sigmas=[1, 2]", r"odometry_sigmas: expected 6 positive"),
        ("loops.thumbnail_size=[16]", r"--set loops\.thumbnail_size: expected list of 2 int"),
        ("loops.seed=3", r"--set loops\.seed: unknown key"),
    ],
)
def test_range_checks_are_the_dataclasses_own_and_name_the_key(override, message):
    with pytest.raises(ConfigError, match=message):
        load_config([], [override])


def test_range_checks_of_settings_changed_in_code():
    from scslam.config import check_config, checked_section

    cfg = Config()
    cfg.tsdf.voxel_size = -1.0
    with pytest.raises(ConfigError, match=r"^tsdf\.voxel_size: expected a positive number or None"):
        checked_section(cfg, "tsdf")
    cfg.tsdf.voxel_size = None
    cfg.tracker.direct.points = 0
    with pytest.raises(ConfigError, match=r"^tracker\.direct\.points"):
        check_config(cfg)


def test_every_config_file_loads():
    for path in sorted((REPO / "configs").glob("*.yaml")):
        load_config([path])
    for overlay in ("stage2", "stage3", "stage4", "rotprior"):  # the shipped recipe's overlays on their base
        load_config([REPO / "configs" / "train_synth.yaml", REPO / "configs" / f"train_synth_{overlay}.yaml"])


def test_experiment_configs_load_unless_they_say_which_commit_ran_them():
    for path in sorted((REPO / "experiments" / "configs").glob("*.yaml")):
        if "no longer loads at the current commit" in path.read_text():
            with pytest.raises(ConfigError, match="unknown key"):
                load_config([path])
        else:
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
    f.write_text("eval:\n  max_depth: 10\ndata:\n  sequence: 06\n")
    cfg = load_config([f])
    assert cfg.eval.max_depth == 10.0 and isinstance(cfg.eval.max_depth, float)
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
    cfg = load_config([], ["data.width=208", "output.overwrite=true", "tracker.direct.iterations=[2, 2]",
                           "loops.thumbnail_size=[8, 6]", "tsdf.voxel_size=0.5", "train.loss.with_gc=false"])
    path = write_resolved_config(cfg, tmp_path / "config.yaml")
    assert load_config([path]) == cfg
    assert "  direct:\n    levels: 3\n" in path.read_text()  # sub-sections as blocks


def test_exponent_without_dot_is_a_float(tmp_path):
    f = tmp_path / "c.yaml"
    f.write_text("eval:\n  min_depth: 1e-3\n  max_depth: 0.8E2\n")
    cfg = load_config([f], ["eval.min_depth=2e-3"])
    assert (cfg.eval.min_depth, cfg.eval.max_depth) == (2e-3, 80.0)


def test_relative_paths_in_a_file_follow_the_file_and_shipped_names_the_shipped_weights(tmp_path, monkeypatch):
    from scslam.config import SHIPPED_WEIGHTS

    sub = tmp_path / "project"
    sub.mkdir()
    (sub / "c.yaml").write_text("data:\n  root: data/kitti\n  intrinsics: ~/cam.yaml\ntrain:\n  init_weights: shipped\n"
                                "  synth_poses: /abs/poses\noutput:\n  dir: runs\n")
    monkeypatch.chdir(tmp_path)  # the config is given relative to another working directory
    cfg = load_config(["project/c.yaml"], ["run.pose_weights=w/pose.pth"])
    assert cfg.data.root == str(sub / "data" / "kitti")
    assert cfg.data.intrinsics == str(Path.home() / "cam.yaml")
    assert cfg.train.init_weights == str(SHIPPED_WEIGHTS) and SHIPPED_WEIGHTS.is_file()
    assert cfg.train.synth_poses == "/abs/poses"
    assert cfg.run.pose_weights == "w/pose.pth"  # --set: relative to the working directory
    assert cfg.output.dir == "runs"  # not a path key: runs go under the working directory
    # a run's resolved config.yaml, loaded from elsewhere, points at the same files
    write_resolved_config(cfg, sub / "resolved.yaml")
    monkeypatch.chdir(sub)
    assert load_config(["resolved.yaml"]).data.root == cfg.data.root


def test_the_repository_configs_point_at_files_that_exist():
    cfg = load_config([REPO / "configs" / "train_synth.yaml"])
    assert Path(cfg.train.synth_poses) == REPO.parent / "shared" / "data" / "kitti_gt_poses"
    assert Path(cfg.train.root) == REPO / "runs" / "synth_kitti_224x64"
    stage2 = load_config([REPO / "configs" / "train_synth.yaml", REPO / "configs" / "train_synth_stage2.yaml"])
    assert Path(stage2.train.init_weights) == REPO / "runs" / "train_synth_224x64" / "best.pth"
    for name in ("train_video.yaml", "train_7scenes.yaml"):
        assert Path(load_config([REPO / "configs" / name]).train.init_weights).is_file()


def test_config_show_keeps_default_yaml_comments_and_loads_again(tmp_path, capsys):
    from scslam.cli import main
    from scslam.config import key_comments

    comments = key_comments(DEFAULT_YAML)
    assert comments[("tracker", "direct", "points")].startswith("direct: keyframe pixels")
    assert main(["config", "show", "--set", "tracker.direct.points=7"]) == 0
    out = capsys.readouterr().out
    assert "    points: 7  # direct: keyframe pixels" in out
    (tmp_path / "shown.yaml").write_text(out)
    assert load_config([tmp_path / "shown.yaml"]) == load_config([], ["tracker.direct.points=7"])


def test_a_value_that_is_not_yaml_is_taken_as_text():
    assert load_config([], ["data.pattern=*.color.*"]).data.pattern == "*.color.*"
    with pytest.raises(ConfigError, match=r"--set data\.width: expected int, got '\*3'"):
        load_config([], ["data.width=*3"])


def test_a_runs_config_records_every_path_key_absolute(tmp_path, monkeypatch):
    """Issue 37.4: paths given relative to the working directory (``--input ../data``, ``--set``,
    code) are written absolute, so the run's config.yaml loads the same files from anywhere."""
    from scslam.config import is_setting

    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    path_keys = ["data.root", "data.intrinsics", "data.timestamps", "data.ground_truth", "data.depth", "runtime.cache_dir", "train.root",
                 "train.synth_poses", "train.encoder_weights", "train.init_weights", "run.weights",
                 "run.pose_weights"]
    cfg = load_config([], [f"{key}=../shared/{key}" for key in path_keys])
    cfg.data.root = "../shared/data/7scenes_redkitchen"  # as resolve_run_config sets it from --input
    (work / "runs" / "kitchen").mkdir(parents=True)
    write_resolved_config(cfg, work / "runs" / "kitchen" / "config.yaml")
    monkeypatch.chdir(tmp_path)  # somewhere else
    again = load_config([work / "runs" / "kitchen" / "config.yaml"])
    assert again.data.root == str(tmp_path / "shared" / "data" / "7scenes_redkitchen")
    for key in path_keys[1:]:
        section, name = key.split(".")
        assert getattr(getattr(again, section), name) == str(tmp_path / "shared" / key), key
    defaults = Config()  # the keys listed are all the path keys there are
    marked = {f"{s}.{f.name}" for s in config_to_dict(defaults) for f in dataclasses.fields(getattr(defaults, s))
              if is_setting(f) and f.metadata.get("path")}
    assert marked == set(path_keys)
    assert again.output.dir == "runs"  # not a path key (runs go under the working directory)


def test_a_value_a_comment_promises_is_accepted():
    """Issue 37.12: a key whose comment in default.yaml says "0 = ..." (or "null = ...") takes 0
    (null); tsdf.voxel_size and tsdf.max_depth said "0 = auto" and refused 0."""
    from scslam.config import key_comments

    promised = {}
    for key, comment in key_comments(DEFAULT_YAML).items():
        for value in ("0", "null"):
            if re.search(rf"(?<![\w.]){value} = ", comment):
                promised[".".join(key) + "=" + value] = comment
    for override, comment in promised.items():
        try:
            load_config([], [override])
        except ConfigError as exc:
            raise AssertionError(f"{override} refused ({exc}) though its comment says: {comment}") from None
    assert "tsdf.voxel_size=null" in promised and "data.max_frames=0" in promised
