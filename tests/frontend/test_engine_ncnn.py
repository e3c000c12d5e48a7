"""The ncnn engine: fp32 outputs against torch for every network family, its cache entries,
a failed conversion, and how ``auto`` and the fallbacks choose it (those run without ncnn)."""

from __future__ import annotations

import logging
import threading

import numpy as np
import pytest
import torch
from engine_checks import perturbed_bn, random_images, relative_error

from frontend import engines
from frontend.engines import auto_engine, resolve_engine, resolve_precision
from frontend.engines.cache import MANIFEST
from frontend.errors import FrontendError
from frontend.inference import DepthPredictor, PosePredictor
from frontend.networks import build_depth_net, build_pose_net

SIZE = (64, 64)  # the smallest a DispResNet takes: conversions stay short


def _need_ncnn():
    pytest.importorskip("ncnn", reason="ncnn is not installed")
    pytest.importorskip("pnnx", reason="pnnx is not installed")


def _images(n, size=SIZE, seed=0):
    return random_images(n, size, seed)


@pytest.mark.slow
@pytest.mark.parametrize("arch,layers", [("dispresnet", 18), ("dispresnet", 50), ("dispnet", 18), ("dispresnet_cc", 18)])
def test_depth_ncnn_matches_torch(arch, layers, tmp_path):
    _need_ncnn()
    torch.manual_seed(0)
    net = perturbed_bn(build_depth_net(arch, layers))
    imgs = _images(3)
    ref = DepthPredictor(net, SIZE, bf16=False, batch_size=2)
    fast = DepthPredictor(net, SIZE, bf16=False, batch_size=2, engine="ncnn", cache_dir=tmp_path)
    assert fast.engine == "ncnn" and fast.precision == "fp32"
    d_ref, desc_ref = ref.predict_with_descriptors(imgs)
    d_fast, desc_fast = fast.predict_with_descriptors(imgs)  # batches of 2 and 1, image by image
    assert d_fast.shape == d_ref.shape == (3, SIZE[1], SIZE[0])
    assert relative_error(d_fast, d_ref) < 1e-4
    if arch == "dispresnet":
        assert desc_fast.shape == desc_ref.shape and relative_error(desc_fast, desc_ref) < 1e-4
    else:
        assert desc_fast is None and desc_ref is None
    assert any(m.inplace for m in net.modules() if hasattr(m, "inplace"))  # the converted copy changed, not net


@pytest.mark.slow
@pytest.mark.parametrize("arch,layers", [("poseresnet", 18), ("poseresnet", 50), ("posenet", 18)])
def test_pose_ncnn_matches_torch(arch, layers, tmp_path):
    _need_ncnn()
    torch.manual_seed(1)
    net = perturbed_bn(build_pose_net(arch, layers))
    imgs = _images(4, seed=1)
    ref = PosePredictor(net, SIZE, bf16=False, batch_size=2)
    fast = PosePredictor(net, SIZE, bf16=False, batch_size=2, engine="ncnn", cache_dir=tmp_path)
    assert fast.engine == "ncnn"
    vec_ref, vec_fast = ref.predict(imgs[:-1], imgs[1:]), fast.predict(imgs[:-1], imgs[1:])
    assert vec_fast.shape == (3, 6)
    assert relative_error(vec_fast, vec_ref) < 1e-4
    assert relative_error(fast.predict_sequence(imgs), ref.predict_sequence(imgs)) < 1e-4


def _entries(root):
    return sorted(p for p in root.iterdir() if not p.name.startswith(".tmp-"))


@pytest.mark.slow
def test_ncnn_cache_reads_the_second_time_and_keeps_only_the_model(tmp_path):
    _need_ncnn()
    torch.manual_seed(2)
    net = build_pose_net("posenet").eval()
    imgs = _images(3)
    first = PosePredictor(net, SIZE, engine="ncnn", cache_dir=tmp_path)
    first.prepare()
    assert first.engine_runner().converted
    (entry,) = _entries(tmp_path)
    assert sorted(p.name for p in entry.iterdir()) == [MANIFEST, "model.bin", "model.param", "outputs.json"]
    assert not list(tmp_path.glob(".tmp-*"))  # pnnx's side files went with the temporary folder
    again = PosePredictor(net, SIZE, engine="ncnn", cache_dir=tmp_path)
    again.prepare()
    assert not again.engine_runner().converted  # read from the cache
    before = again.predict(imgs[:2], imgs[1:])
    again.release()  # read again from the same entry, not converted
    assert np.array_equal(again.predict(imgs[:2], imgs[1:]), before)
    assert not again.engine_runner().converted and len(_entries(tmp_path)) == 1
    with torch.no_grad():  # new weights: a new key, a new conversion, new outputs
        net.pose_pred.weight.mul_(3.0)
    after = again.predict(imgs[:2], imgs[1:])
    assert again.engine_runner().converted and len(_entries(tmp_path)) == 2
    assert relative_error(after, PosePredictor(net, SIZE, bf16=False).predict(imgs[:2], imgs[1:])) < 1e-4
    assert not np.allclose(before, after)
    other_size = PosePredictor(net, (96, 64), engine="ncnn", cache_dir=tmp_path)
    other_size.prepare()  # another size: another entry
    assert other_size.engine_runner().converted and len(_entries(tmp_path)) == 3


@pytest.mark.slow
def test_ncnn_concurrent_conversions_and_a_half_written_entry(tmp_path):
    _need_ncnn()
    from frontend.engines.cache import ModelCache
    from frontend.engines.ncnn_engine import NcnnEngine

    torch.manual_seed(3)
    net = build_pose_net("posenet").eval()
    probe = NcnnEngine(net, "pose", SIZE, cache=ModelCache(tmp_path))
    key = ModelCache.key(**probe._key_parts())
    (tmp_path / key).mkdir(parents=True)  # a folder at the entry's name, never completed
    (tmp_path / key / "model.param").write_text("7767517\n")
    (tmp_path / ".tmp-deadbeef").mkdir()  # a run killed mid-write
    engines_ = [NcnnEngine(net, "pose", SIZE, cache=ModelCache(tmp_path)) for _ in range(2)]
    errors: list[BaseException] = []

    def load(engine):
        try:
            engine.load()
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=load, args=(e,)) for e in engines_]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    assert [p.name for p in _entries(tmp_path)] == [key] and (tmp_path / key / MANIFEST).is_file()
    x = PosePredictor(net, SIZE).preprocess(_images(2))
    assert not x.is_contiguous()  # channels-last: the engine runs on its own contiguous copies
    a, b = (e(x[:1].numpy(), x[1:].numpy())[0] for e in engines_)
    with torch.no_grad():
        ref = net(x[:1], x[1:]).numpy()
    assert np.array_equal(a, b) and relative_error(a, ref) < 1e-4


def test_failed_conversion_is_one_line_and_leaves_no_entry(monkeypatch, tmp_path):
    _need_ncnn()
    import pnnx

    monkeypatch.setattr(pnnx, "EXEC_PATH", "/bin/false")  # a converter that fails
    pred = PosePredictor(build_pose_net("posenet").eval(), SIZE, engine="ncnn", cache_dir=tmp_path)
    with pytest.raises(FrontendError, match=r"pnnx could not convert the pose network \(exit status 1") as err:
        pred.prepare()
    assert "\n" not in str(err.value)
    assert not list(tmp_path.iterdir())  # neither an entry nor a temporary folder


def test_ncnn_is_fp32_only():
    assert resolve_precision("auto", True, "ncnn") == "fp32"  # auto's bf16 depth does not apply
    assert resolve_precision("fp32", False, "ncnn") == "fp32"
    for precision in ("bf16", "int8"):
        with pytest.raises(FrontendError, match=f"runtime.precision {precision} needs runtime.engine openvino"):
            resolve_precision(precision, False, "ncnn")


def test_fallbacks_without_ncnn(monkeypatch, caplog):
    monkeypatch.setattr(engines, "ncnn_available", lambda: False)
    monkeypatch.setattr(engines, "openvino_available", lambda: True)
    monkeypatch.setattr(engines, "_said", set())
    with caplog.at_level(logging.INFO, logger="frontend.engines"):
        assert resolve_engine("ncnn", "cpu", kind="pose") == "openvino"
        assert resolve_engine("ncnn", "cpu", kind="depth") == "openvino"
    lines = [r.getMessage() for r in caplog.records if r.name == "frontend.engines"]
    assert len(lines) == 1 and "ncnn is not installed" in lines[0]  # once per run, not per network
    monkeypatch.setattr(engines, "openvino_available", lambda: False)
    with caplog.at_level(logging.INFO, logger="frontend.engines"):
        assert resolve_engine("ncnn", "cpu") == "torch"
    assert resolve_engine("ncnn", "meta") == "torch"  # not a CPU


def test_auto_rule(monkeypatch):
    monkeypatch.setattr(engines, "ncnn_available", lambda: True)
    monkeypatch.setattr(engines, "openvino_available", lambda: True)
    for avx512, pick in ((True, "openvino"), (False, "ncnn")):
        monkeypatch.setattr(engines, "cpu_avx512_flags", lambda avx512=avx512: avx512)
        assert auto_engine("pose") == pick
        assert resolve_engine("auto", "cpu", kind="pose") == pick
        assert auto_engine("pose", precision="fp32", bf16=True) == pick  # fp32 asked: bf16's default does not apply
        assert auto_engine("depth", bf16=False) == "openvino"  # ncnn not measured faster for depth
        # bf16 and int8 run on OpenVINO; without a network named, OpenVINO as before
        assert auto_engine("pose", bf16=True) == "openvino"
        assert auto_engine("pose", precision="int8") == "openvino"
        assert resolve_engine("auto", "cpu") == "openvino"
    assert resolve_engine("auto", "meta", kind="pose") == "torch"
    monkeypatch.setattr(engines, "ncnn_available", lambda: False)  # auto's ncnn missing: OpenVINO, silently
    monkeypatch.setattr(engines, "_said", set())
    assert resolve_engine("auto", "cpu", kind="pose") == "openvino" and not engines._said


def test_cpu_avx512_flags(tmp_path):
    engines.cpu_avx512_flags.cache_clear()
    try:
        avx2 = tmp_path / "avx2"
        avx2.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 fma\n")
        avx512 = tmp_path / "avx512"
        avx512.write_text("processor\t: 0\nflags\t\t: fpu avx2 fma avx512f avx512bw\n")
        assert not engines.cpu_avx512_flags(str(avx2))
        assert engines.cpu_avx512_flags(str(avx512))
        assert not engines.cpu_avx512_flags(str(tmp_path / "missing"))
    finally:
        engines.cpu_avx512_flags.cache_clear()
