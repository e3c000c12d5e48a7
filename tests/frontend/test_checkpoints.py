"""Weights files: official layouts load strictly and reproduce a reference forward; scslam's own
format round-trips exactly; broken files raise CheckpointError naming the file and the keys."""

from __future__ import annotations

import argparse
import os
import sys
import types
from pathlib import Path

import pytest
import torch
from test_networks import (
    dispnet_layout,
    dispresnet_cc_layout,
    dispresnet_layout,
    double_state,
    posenet_layout,
    poseresnet_layout,
    random_state,
    ref_depth_decoder,
    ref_dispnet,
    ref_pose_head,
    ref_posenet,
    ref_resnet,
)

from frontend.errors import CheckpointError
from frontend.networks import DispResNet, build_depth_net, build_pose_net
from frontend.networks.checkpoints import (
    average_weights,
    detect_net,
    export_weights,
    inspect_weights,
    load_depth_net,
    load_pose_net,
    save_checkpoint,
)

GEN = torch.Generator().manual_seed(11)
X = torch.randn(1, 3, 64, 64, generator=GEN, dtype=torch.float64)
Y = torch.randn(1, 3, 64, 64, generator=GEN, dtype=torch.float64)


def _assert_same_outputs(depth_a, depth_b, pose_a, pose_b):
    """Both depth networks and both pose networks give bit-identical outputs on X (and Y)."""
    x, y = X.float(), Y.float()
    with torch.no_grad():
        assert torch.equal(depth_a(x), depth_b(x))
        assert torch.equal(pose_a(x, y), pose_b(x, y))


def _save_release(path, state, legacy=True):
    """As SC-SfMLearner-Release's save_checkpoint: {'epoch', 'state_dict'}; PyTorch 1.0 wrote the
    legacy (non-zip) format."""
    torch.save({"epoch": 7, "state_dict": state}, path, _use_new_zipfile_serialization=not legacy)
    return path


def _params(state, skip=()):
    return sum(
        v.numel()
        for k, v in state.items()
        if k not in skip and not k.endswith(("running_mean", "running_var", "num_batches_tracked"))
    )


def _check_loaded(model, state, ignored=()):
    loaded = model.state_dict()
    for k, v in state.items():
        if k in ignored:
            assert k not in loaded
        else:
            assert torch.equal(loaded[k], v), k


def _meta_state(layout):
    return {k: torch.empty(s, device="meta") for k, s in layout}


@pytest.mark.parametrize(
    "layout, expected",
    [
        (
            lambda: dispresnet_layout(18, "sc_v1"),
            ("depth", {"arch": "dispresnet", "num_layers": 18, "decoder": "sc_v1"}),
        ),
        (
            lambda: dispresnet_layout(50, "sc_v1"),
            ("depth", {"arch": "dispresnet", "num_layers": 50, "decoder": "sc_v1"}),
        ),
        (
            lambda: dispresnet_layout(50, "sc_depth_pl"),
            ("depth", {"arch": "dispresnet", "num_layers": 50, "decoder": "sc_depth_pl"}),
        ),
        (
            lambda: poseresnet_layout(18, "sc_v1"),
            ("pose", {"arch": "poseresnet", "num_layers": 18, "decoder": "sc_v1"}),
        ),
        (
            lambda: poseresnet_layout(50, "sc_depth_pl"),
            ("pose", {"arch": "poseresnet", "num_layers": 50, "decoder": "sc_depth_pl"}),
        ),
        (dispnet_layout, ("depth", {"arch": "dispnet", "num_layers": None, "decoder": None})),
        (
            dispresnet_cc_layout,
            ("depth", {"arch": "dispresnet_cc", "num_layers": None, "decoder": None}),
        ),
        (
            lambda: posenet_layout(1),
            ("pose", {"arch": "posenet", "num_layers": None, "decoder": None, "nb_ref_imgs": 1}),
        ),
    ],
    ids=[
        "dispresnet18",
        "dispresnet50",
        "dispresnet50_pl",
        "poseresnet18",
        "poseresnet50_pl",
        "dispnet",
        "dispresnet_cc",
        "posenet",
    ],
)
def test_architecture_detection(layout, expected):
    kind, config, _ = detect_net(_meta_state(layout()))
    assert (kind, config) == expected


def test_sc_sfmlearner_depth_file_loads_strictly_and_matches_reference(tmp_path):
    layers = 18
    state = random_state(dispresnet_layout(layers, "sc_v1"), seed=layers)
    path = _save_release(tmp_path / "dispnet_model_best.pth.tar", state)
    model, meta = load_depth_net(path)
    assert (meta["format"], meta["arch"], meta["num_layers"], meta["decoder"]) == (
        "sc_sfmlearner",
        "dispresnet",
        layers,
        "sc_v1",
    )
    assert meta["kind"] == "depth" and not model.training and meta["epoch"] == 7
    fc = ["encoder.encoder.fc.bias", "encoder.encoder.fc.weight"]
    assert meta["ignored_keys"] == fc
    assert meta["num_params"] == _params(state, fc)
    _check_loaded(model, state, fc)
    sd64 = double_state(state)
    ref = ref_depth_decoder(ref_resnet(X, sd64, layers), sd64, "sc_v1")[0]
    torch.testing.assert_close(model.double()(X), ref, rtol=1e-10, atol=1e-10)


def test_dataparallel_prefix_and_new_zip_format(tmp_path):
    state = random_state(dispresnet_layout(18, "sc_v1"), seed=1)
    path = _save_release(
        tmp_path / "dp.pth.tar", {"module." + k: v for k, v in state.items()}, legacy=False
    )
    model, _ = load_depth_net(path)
    _check_loaded(model, state, ["encoder.encoder.fc.bias", "encoder.encoder.fc.weight"])


@pytest.mark.parametrize("variant", ["sc_v1", "sc_depth_pl"])
def test_pose_file_loads_strictly_and_matches_reference(tmp_path, variant):
    state = random_state(poseresnet_layout(18, variant), seed=2)
    path = _save_release(tmp_path / "exp_pose_model_best.pth.tar", state)
    model, meta = load_pose_net(path)
    assert (meta["arch"], meta["num_layers"], meta["decoder"]) == ("poseresnet", 18, variant)
    _check_loaded(model, state, ["encoder.encoder.fc.bias", "encoder.encoder.fc.weight"])
    sd64 = double_state(state)
    ref = ref_pose_head(ref_resnet(torch.cat([X, Y], 1), sd64, 18)[-1], sd64, variant)
    torch.testing.assert_close(model.double()(X, Y), ref, rtol=1e-10, atol=1e-12)


@pytest.fixture
def lightning_ckpt(tmp_path):
    """A sc_depth_pl checkpoint: prefixed nets (+ a V2 rectify_net), hyper-parameters pickled in
    a class of a package that is absent when the file is read (Lightning's AttributeDict)."""
    names = [
        "pytorch_lightning",
        "pytorch_lightning.utilities",
        "pytorch_lightning.utilities.parsing",
    ]
    for n in names:
        sys.modules[n] = types.ModuleType(n)
    attribute_dict = type("AttributeDict", (dict,), {"__module__": names[-1]})
    sys.modules[names[-1]].AttributeDict = attribute_dict
    depth = random_state(dispresnet_layout(18, "sc_depth_pl"), seed=3)
    pose = random_state(poseresnet_layout(18, "sc_depth_pl"), seed=4)
    state = {
        **{"depth_net." + k: v for k, v in depth.items()},
        **{"pose_net." + k: v for k, v in pose.items()},
    }
    state["rectify_net.decoder.conv_squeeze.weight"] = torch.zeros(256, 512, 1, 1)
    hparams = argparse.Namespace(resnet_layers=18, dataset_name="ddad", model_version="v3", lr=1e-4)
    ckpt = {
        "epoch": 93,
        "global_step": 1000,
        "pytorch-lightning_version": "1.9.5",
        "state_dict": state,
        "hyper_parameters": attribute_dict(hparams=hparams),
        "optimizer_states": [{"state": {}, "param_groups": [{"lr": 1e-4}]}],
    }
    path = tmp_path / "epoch=93-val_loss=0.1384.ckpt"
    try:
        torch.save(ckpt, path)
    finally:
        for n in names:
            del sys.modules[n]
    return path, depth, pose


def test_sc_depth_pl_ckpt_loads_both_nets(lightning_ckpt):
    path, depth, pose = lightning_ckpt
    dnet, dmeta = load_depth_net(path)
    pnet, _ = load_pose_net(path)
    assert (dmeta["format"], dmeta["arch"], dmeta["num_layers"], dmeta["decoder"]) == (
        "sc_depth_pl",
        "dispresnet",
        18,
        "sc_depth_pl",
    )
    assert (dmeta["width"], dmeta["height"]) == (640, 384)  # DDAD training size
    assert (
        dmeta["dataset_name"] == "ddad" and dmeta["model_version"] == "v3" and dmeta["epoch"] == 93
    )
    _check_loaded(dnet, depth, ["encoder.encoder.fc.bias", "encoder.encoder.fc.weight"])
    _check_loaded(pnet, pose, ["encoder.encoder.fc.bias", "encoder.encoder.fc.weight"])
    sd64 = double_state(depth)
    ref_disp = ref_depth_decoder(ref_resnet(X, sd64, 18), sd64, "sc_depth_pl")[0]
    torch.testing.assert_close(
        dnet.double()(X), 1.0 / ref_disp, rtol=1e-10, atol=1e-10
    )  # depth output
    info = inspect_weights(path)
    assert info["format"] == "sc_depth_pl" and set(info["nets"]) == {"depth", "pose"}
    assert info["other_nets"] == ["rectify_net"]
    assert info["nets"]["depth"]["description"] == "dispresnet-18 (sc_depth_pl decoder)"
    assert info["nets"]["pose"]["num_params"] == _params(
        pose, ["encoder.encoder.fc.bias", "encoder.encoder.fc.weight"]
    )


def test_sfmlearner_architectures_load(tmp_path):
    disp = random_state(dispnet_layout(), seed=5)
    model, meta = load_depth_net(_save_release(tmp_path / "dispnet.pth.tar", disp))
    assert meta["arch"] == "dispnet"
    x = X[:1, :, :64, :64]
    torch.testing.assert_close(
        model.double()(x), ref_dispnet(x, double_state(disp))[0], rtol=1e-10, atol=1e-10
    )

    pose = random_state(posenet_layout(2, mask=True), seed=7)
    model, meta = load_pose_net(_save_release(tmp_path / "exp_pose.pth.tar", pose))
    assert meta["arch"] == "posenet" and meta["nb_ref_imgs"] == 2
    assert len(meta["ignored_keys"]) == 18 and all(
        k.startswith(("upconv", "predict_mask")) for k in meta["ignored_keys"]
    )
    out = model.double()(X, Y, X)
    ref = ref_posenet([X, Y, X], double_state(pose)).view(-1, 2, 6)
    torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-12)


def test_own_format_round_trip_is_exact(tmp_path):
    torch.manual_seed(0)
    depth = build_depth_net("dispresnet", 18, "sc_depth_pl").eval()
    pose = build_pose_net("posenet").eval()
    with torch.no_grad():  # make the batch-norm buffers non-trivial
        for m in depth.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
    path = tmp_path / "weights.pt"
    meta = {
        "width": 416,
        "height": 128,
        "step": 1200,
        "dataset": "kitti_odometry",
        "losses": {"photo": 0.12},
    }
    assert save_checkpoint(path, {"depth": depth, "pose": pose}, meta) == path
    assert sorted(p.name for p in tmp_path.iterdir()) == ["weights.pt"]  # no temporary left over
    d2, dmeta = load_depth_net(path)
    p2, pmeta = load_pose_net(path)
    _assert_same_outputs(d2, depth, p2, pose)
    assert (dmeta["format"], dmeta["width"], dmeta["height"], dmeta["step"]) == (
        "scslam",
        416,
        128,
        1200,
    )
    assert (
        dmeta["losses"] == {"photo": 0.12}
        and dmeta["mean"] == [0.45] * 3
        and dmeta["std"] == [0.225] * 3
    )
    assert dmeta["config"] == {"arch": "dispresnet", "num_layers": 18, "decoder": "sc_depth_pl"}
    assert pmeta["arch"] == "posenet"
    info = inspect_weights(path)
    assert set(info["nets"]) == {"depth", "pose"} and info["meta"]["step"] == 1200


@pytest.mark.parametrize("depth_arch,pose_arch", [(("dispnet", 18, "sc_v1"), ("poseresnet", 18, "sc_v1")),
                                                  (("dispresnet", 50, "sc_v1"), ("poseresnet", 50, "sc_depth_pl"))])
def test_networks_built_uninitialised_hold_every_weight_of_the_file(tmp_path, depth_arch, pose_arch):
    """Loading skips the random initialisation (the networks are built on the meta device): every
    parameter and buffer must then come from the file, and the outputs equal the saved networks'."""
    torch.manual_seed(5)
    depth = build_depth_net(*depth_arch).eval()
    pose = build_pose_net(*pose_arch).eval()
    with torch.no_grad():
        for m in depth.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_var.uniform_(0.5, 1.5)
    path = save_checkpoint(tmp_path / "w.pt", {"depth": depth, "pose": pose}, {"width": 64, "height": 64})
    d2, _ = load_depth_net(path)
    p2, _ = load_pose_net(path)
    for a, b in ((depth, d2), (pose, p2)):
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
        assert all(not t.is_meta for t in list(b.parameters()) + list(b.buffers()))
    _assert_same_outputs(d2, depth, p2, pose)


def test_a_buffer_no_file_holds_keeps_its_value(monkeypatch):
    """A network whose constructor sets a buffer that is not in its state dict is built the
    ordinary way, so that loading cannot leave that buffer uninitialised."""
    from frontend.networks.checkpoints import loading

    class WithConstant(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.conv = torch.nn.Conv2d(1, 1, 1)
            self.register_buffer("scale", torch.full((3,), 2.5), persistent=False)

    monkeypatch.setattr(loading, "build_net", lambda kind, config: WithConstant())
    model = loading.rebuild("depth", {}, Path("x.pt"))
    assert torch.equal(model.scale, torch.full((3,), 2.5)) and not model.conv.weight.is_meta


def test_half_precision_file_is_half_the_size_and_close(tmp_path):
    torch.manual_seed(3)
    depth = build_depth_net("dispresnet", 18, "sc_v1").eval()
    pose = build_pose_net("poseresnet", 18).eval()
    full, half = tmp_path / "full.pt", tmp_path / "half.pt"
    save_checkpoint(full, {"depth": depth, "pose": pose}, {"width": 224, "height": 64})
    save_checkpoint(half, {"depth": depth, "pose": pose}, {"width": 224, "height": 64}, half=True)
    ratio = half.stat().st_size / full.stat().st_size
    assert 0.45 < ratio < 0.55
    stored = torch.load(half, weights_only=True)["nets"]["depth"]["state_dict"]
    assert stored["encoder.encoder.conv1.weight"].dtype == torch.float16
    assert stored["encoder.encoder.bn1.running_var"].dtype == torch.float32
    d2, meta = load_depth_net(half)
    p2, _ = load_pose_net(half)
    assert meta["stored_dtype"] == "float16" and next(d2.parameters()).dtype == torch.float32
    x, y = torch.rand(2, 3, 64, 224, generator=GEN), torch.rand(2, 3, 64, 224, generator=GEN)
    with torch.no_grad():
        ref_d, got_d = depth.depth(x), d2.depth(x)
        ref_p, got_p = pose(x, y), p2(x, y)
    assert float(((got_d - ref_d).abs() / ref_d).mean()) < 2e-3
    assert not torch.equal(got_d, ref_d)  # really stored at lower precision
    torch.testing.assert_close(got_p, ref_p, rtol=2e-2, atol=2e-5)


@pytest.mark.slow
def test_export_joins_the_official_pair_into_one_file(tmp_path):
    dstate = random_state(dispresnet_layout(18, "sc_v1"), seed=4)
    pstate = random_state(poseresnet_layout(18, "sc_v1"), seed=5)
    dpath = _save_release(tmp_path / "dispnet_model_best.pth.tar", dstate)
    ppath = _save_release(tmp_path / "exp_pose_model_best.pth.tar", pstate)
    out = tmp_path / "joined.pt"
    info = export_weights([dpath, ppath], out, meta={"width": 832, "height": 256})
    assert info["format"] == "scslam" and set(info["nets"]) == {"depth", "pose"}
    assert info["meta"]["width"] == 832 and info["meta"]["exported_from"] == {
        "depth": "dispnet_model_best.pth.tar", "pose": "exp_pose_model_best.pth.tar"}
    d_ref, _ = load_depth_net(dpath)
    d_new, _ = load_depth_net(out)
    p_ref, _ = load_pose_net(ppath)
    p_new, _ = load_pose_net(out)
    _assert_same_outputs(d_new, d_ref, p_new, p_ref)
    with pytest.raises(CheckpointError, match="also holds a depth network"):
        export_weights([dpath, dpath], tmp_path / "twice.pt")
    assert not (tmp_path / "twice.pt").exists()


@pytest.mark.slow
def test_average_weights_is_the_mean_of_the_files(tmp_path):
    paths, states = [], []
    for seed in (1, 2, 3):
        torch.manual_seed(seed)
        depth, pose = build_depth_net("dispresnet", 18, "sc_v1").eval(), build_pose_net("poseresnet", 18).eval()
        with torch.no_grad():
            for m in depth.modules():
                if isinstance(m, torch.nn.BatchNorm2d):
                    m.running_var.uniform_(0.5, 1.5)
                    m.num_batches_tracked.fill_(seed)
        paths.append(save_checkpoint(tmp_path / f"epoch_00{seed}.pth", {"depth": depth, "pose": pose},
                                     {"width": 224, "height": 64, "epoch": seed, "val": {"abs_rel": 0.1}}))
        states.append({"depth": depth.state_dict(), "pose": pose.state_dict()})
    out = tmp_path / "average.pth"
    info = average_weights(paths, out)
    assert set(info["nets"]) == {"depth", "pose"}
    meta = info["meta"]
    assert meta["averaged_from"] == ["epoch_001.pth", "epoch_002.pth", "epoch_003.pth"]
    assert meta["width"] == 224 and "epoch" not in meta and "val" not in meta  # one file's, not the average's
    for kind, load in (("depth", load_depth_net), ("pose", load_pose_net)):
        got = load(out)[0].state_dict()
        for k, v in got.items():
            if v.is_floating_point():
                expect = sum(s[kind][k].double() for s in states) / 3
                torch.testing.assert_close(v.double(), expect, rtol=1e-6, atol=1e-7)
            else:  # batch-norm counters: the last file's
                assert torch.equal(v, states[-1][kind][k]), k
    half = average_weights(paths, tmp_path / "half.pth", half=True)
    assert half["meta"]["stored_dtype"] == "float16"
    # refused: a single file, differing architectures, differing kinds; nothing written
    with pytest.raises(CheckpointError, match="at least two weights files, got 1"):
        average_weights(paths[:1], tmp_path / "one.pth")
    other = save_checkpoint(tmp_path / "r50.pth", {"depth": build_depth_net("dispresnet", 50, "sc_v1"),
                                                   "pose": build_pose_net("poseresnet", 18)})
    with pytest.raises(CheckpointError, match=r"r50.pth: its depth network is dispresnet-50.*same architecture"):
        average_weights([paths[0], other], tmp_path / "mixed.pth")
    depth_only = save_checkpoint(tmp_path / "depth_only.pth", build_depth_net("dispresnet", 18, "sc_v1"))
    with pytest.raises(CheckpointError, match="depth_only.pth: holds the depth network"):
        average_weights([paths[0], depth_only], tmp_path / "kinds.pth")
    assert not any((tmp_path / n).exists() for n in ("one.pth", "mixed.pth", "kinds.pth"))


def test_save_single_net_and_overwrite(tmp_path):
    path = tmp_path / "depth.pt"
    net = build_depth_net("dispnet").eval()
    save_checkpoint(path, net, {"width": 416, "height": 128})
    save_checkpoint(path, net, {"width": 832, "height": 256})
    _, meta = load_depth_net(path)
    assert (meta["width"], meta["height"]) == (832, 256)
    with pytest.raises(
        CheckpointError, match=r"depth.pt: holds a depth network, not a pose network"
    ):
        load_pose_net(path)


def test_save_rejects_bad_targets_and_meta(tmp_path):
    net = build_pose_net()
    with pytest.raises(CheckpointError, match="does not exist"):
        save_checkpoint(tmp_path / "missing" / "w.pt", net)
    with pytest.raises(CheckpointError, match=r"meta meta.when: expected a number"):
        save_checkpoint(tmp_path / "w.pt", net, {"when": object()})
    assert not (tmp_path / "w.pt").exists()


def test_missing_and_unexpected_keys_are_listed(tmp_path):
    state = random_state(dispresnet_layout(18, "sc_v1"), seed=8)
    dropped = [k for k in state if k.startswith("decoder.decoder.1")][:7]  # in the network's order
    broken = {k: v for k, v in state.items() if k not in dropped}
    broken["decoder.extra_head.weight"] = torch.zeros(1)
    path = _save_release(tmp_path / "mismatch.pth.tar", broken)
    with pytest.raises(CheckpointError) as err:
        load_depth_net(path)
    msg = str(err.value)
    assert "mismatch.pth.tar" in msg and "\n" not in msg
    assert "missing 7 key(s): " + ", ".join(dropped[:5]) + ", ... (+2 more)" in msg
    assert "unexpected 1 key(s): decoder.extra_head.weight" in msg
    with pytest.raises(CheckpointError, match="missing 7 key"):
        inspect_weights(path)


def test_shape_mismatch_is_reported(tmp_path):
    state = random_state(poseresnet_layout(18, "sc_v1"), seed=9)
    state["decoder.net.3.weight"] = torch.zeros(12, 256, 1, 1)  # two-pose head
    state["decoder.net.3.bias"] = torch.zeros(12)
    path = _save_release(tmp_path / "pose.pth.tar", state)
    with pytest.raises(
        CheckpointError,
        match=r"pose.pth.tar.*2 shape mismatch\(es\): decoder.net.3.weight \(12, 256, 1, 1\) vs \(6, 256, 1, 1\)",
    ):
        load_pose_net(path)


def test_corrupt_truncated_and_foreign_files(tmp_path):
    good = tmp_path / "good.pt"
    save_checkpoint(good, build_pose_net("posenet"))
    data = good.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(bytes(range(256)) * 10)
    for path in (truncated, garbage):
        with pytest.raises(CheckpointError, match=rf"{path.name}: corrupt"):
            load_pose_net(path)
    legacy_truncated = tmp_path / "legacy.pth.tar"
    _save_release(legacy_truncated, random_state(posenet_layout(1), seed=1))
    legacy_truncated.write_bytes(legacy_truncated.read_bytes()[:5000])
    with pytest.raises(CheckpointError, match="legacy.pth.tar: corrupt"):
        inspect_weights(legacy_truncated)
    with pytest.raises(CheckpointError, match="not found"):
        load_depth_net(tmp_path / "nope.pt")
    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {"backbone.weight": torch.zeros(3)}}, foreign)
    with pytest.raises(
        CheckpointError,
        match=r"foreign.pt: not a known depth or pose network \(first keys: backbone.weight\)",
    ):
        load_depth_net(foreign)
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="no state_dict"):
        inspect_weights(tmp_path / "list.pt")


def test_non_finite_weights_are_rejected(tmp_path):
    state = random_state(posenet_layout(1), seed=10)
    state["conv3.0.bias"][0] = float("nan")
    with pytest.raises(CheckpointError, match="NaN or Inf in conv3.0.bias"):
        load_pose_net(_save_release(tmp_path / "nan.pth.tar", state))


def test_old_files_without_batch_norm_counters_load(tmp_path):
    state = random_state(dispresnet_layout(18, "sc_v1"), seed=12)
    old = {k: v for k, v in state.items() if not k.endswith("num_batches_tracked")}
    model, _ = load_depth_net(_save_release(tmp_path / "old.pth.tar", old))
    assert torch.equal(
        model.state_dict()["decoder.decoder.13.conv.weight"],
        state["decoder.decoder.13.conv.weight"],
    )
    assert isinstance(model, DispResNet)


def test_saved_weights_get_normal_permissions(tmp_path):
    import os

    from frontend.networks import build_pose_net
    from frontend.networks.checkpoints import save_checkpoint

    old = os.umask(0o022)
    try:
        path = save_checkpoint(tmp_path / "w.pth", {"pose": build_pose_net()})
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.pth"]  # no temporary left behind




class _Payload:
    """Unpickling this calls ``func(*args)`` (a stand-in for any code a file could run)."""

    def __init__(self, func, *args):
        self.func, self.args = func, args

    def __reduce__(self):
        return (self.func, self.args)


def test_a_file_that_would_run_code_when_unpickled_does_not_run_it(tmp_path):
    """A file weights-only loading refuses (it pickles calls of functions, a builtin among them)
    is read by the placeholder unpickler: nothing is called, the network still loads."""
    depth = random_state(dispresnet_layout(18, "sc_depth_pl"), seed=3)
    made, written = tmp_path / "made", tmp_path / "written.txt"
    payloads = [_Payload(os.makedirs, str(made)), _Payload(exec, f"open({str(written)!r}, 'w').write('ran')")]
    bad = tmp_path / "bad.ckpt"
    torch.save({"state_dict": {"depth_net." + k: v for k, v in depth.items()}, "callbacks": payloads}, bad)
    dnet, meta = load_depth_net(bad)
    assert not made.exists() and not written.exists() and meta["format"] == "sc_depth_pl"
    _check_loaded(dnet, depth, ["encoder.encoder.fc.bias", "encoder.encoder.fc.weight"])
