"""Inference engines: OpenVINO against torch for every network family, the conversion cache,
engine and precision choice, and the fallback to torch."""

from __future__ import annotations

import logging
import threading

import numpy as np
import pytest
import torch
from engine_checks import perturbed_bn, random_images, relative_error

from frontend import engines
from frontend.engines import cache as cache_mod
from frontend.engines import cpu_bf16_flags, resolve_engine, resolve_precision
from frontend.engines.cache import MANIFEST, ModelCache, weights_digest
from frontend.errors import FrontendError
from frontend.inference import DepthPredictor, PosePredictor
from frontend.networks import build_depth_net, build_pose_net

ov = pytest.importorskip("openvino", reason="OpenVINO is not installed")

SIZE = (128, 64)


def _images(n, size=SIZE, seed=0):
    return random_images(n, size, seed)


@pytest.mark.slow
@pytest.mark.parametrize("arch,layers", [("dispresnet", 18), ("dispresnet", 50), ("dispnet", 18), ("dispresnet_cc", 18)])
def test_depth_engine_matches_torch(arch, layers, tmp_path):
    torch.manual_seed(0)
    net = perturbed_bn(build_depth_net(arch, layers))
    imgs = _images(3)
    ref = DepthPredictor(net, SIZE, bf16=False, batch_size=2)
    fast = DepthPredictor(net, SIZE, bf16=False, batch_size=2, engine="openvino", precision="fp32", cache_dir=tmp_path)
    assert fast.engine == "openvino" and fast.precision == "fp32"
    d_ref, desc_ref = ref.predict_with_descriptors(imgs)
    d_fast, desc_fast = fast.predict_with_descriptors(imgs)
    assert d_fast.shape == d_ref.shape == (3, SIZE[1], SIZE[0])
    assert relative_error(d_fast, d_ref) < 1e-4
    if arch == "dispresnet":
        assert desc_fast.shape == desc_ref.shape and relative_error(desc_fast, desc_ref) < 1e-4
    else:
        assert desc_fast is None and desc_ref is None


@pytest.mark.slow
@pytest.mark.parametrize("arch,layers", [("poseresnet", 18), ("poseresnet", 50), ("posenet", 18)])
def test_pose_engine_matches_torch(arch, layers, tmp_path):
    torch.manual_seed(1)
    net = perturbed_bn(build_pose_net(arch, layers))
    imgs = _images(4, seed=1)
    ref = PosePredictor(net, SIZE, bf16=False, batch_size=2).predict_sequence(imgs)
    fast = PosePredictor(net, SIZE, bf16=False, batch_size=2, engine="openvino", cache_dir=tmp_path)
    out = fast.predict_sequence(imgs)
    assert out.shape == (3, 4, 4)
    vec_ref = PosePredictor(net, SIZE, bf16=False).predict(imgs[:-1], imgs[1:])
    vec_fast = fast.predict(imgs[:-1], imgs[1:])
    assert relative_error(vec_fast, vec_ref) < 1e-4
    assert relative_error(out, ref) < 1e-4


@pytest.fixture
def pose_net():
    torch.manual_seed(2)
    return build_pose_net("poseresnet", 18).eval()


def _entries(root):
    return sorted(p.name for p in root.iterdir() if not p.name.startswith(".tmp-"))


@pytest.mark.slow
def test_cache_reuse_and_key_change_on_weights(pose_net, tmp_path):
    imgs = _images(3)
    first = PosePredictor(pose_net, SIZE, engine="openvino", cache_dir=tmp_path)
    first.prepare()
    assert first.engine_runner().converted
    assert len(_entries(tmp_path)) == 1
    again = PosePredictor(pose_net, SIZE, engine="openvino", cache_dir=tmp_path)
    again.prepare()
    assert not again.engine_runner().converted  # read from the cache
    assert len(_entries(tmp_path)) == 1
    before = again.predict(imgs[:2], imgs[1:])
    with torch.no_grad():  # new weights: a new key, a new conversion, new outputs
        [w for w in pose_net.decoder.parameters() if w.ndim == 4][-1].mul_(3.0)
    after = again.predict(imgs[:2], imgs[1:])
    assert again.engine_runner().converted and len(_entries(tmp_path)) == 2
    torch_after = PosePredictor(pose_net, SIZE, bf16=False).predict(imgs[:2], imgs[1:])
    assert relative_error(after, torch_after) < 1e-4 and not np.allclose(before, after)


def test_weights_digest_follows_contents(pose_net):
    a = weights_digest(pose_net)
    clone = build_pose_net("poseresnet", 18)
    clone.load_state_dict(pose_net.state_dict())
    assert weights_digest(clone) == a  # same bytes, another object
    with torch.no_grad():
        next(clone.parameters()).view(-1)[0] += 1e-3
    assert weights_digest(clone) != a


def test_half_written_entry_is_ignored(pose_net, tmp_path):
    engine = engines.build_engine(pose_net, "pose", SIZE, "fp32", str(tmp_path))
    key = ModelCache.key(**engine._key_parts())
    (tmp_path / key).mkdir(parents=True)  # a folder at the entry's name, never completed
    (tmp_path / key / "model.xml").write_text("<truncated")
    (tmp_path / ".tmp-deadbeef").mkdir()  # a run killed mid-write
    (tmp_path / ".tmp-deadbeef" / "model.xml").write_text("<half")
    assert engine.cache.lookup(key) is None
    engine.load()
    assert engine.converted and (tmp_path / key / MANIFEST).is_file()
    imgs = _images(2)
    x = PosePredictor(pose_net, SIZE).preprocess(imgs)
    out = engine(x[:1].numpy(), x[1:].numpy())[0]
    with torch.no_grad():
        ref = pose_net(x[:1], x[1:]).numpy()
    assert relative_error(out, ref) < 1e-4


def test_cache_concurrent_writers_one_entry(tmp_path):
    cache = ModelCache(tmp_path)
    built, results, errors = [], [], []
    barrier = threading.Barrier(4)

    def build(folder):
        barrier.wait(timeout=10)  # all four write at the same time
        (folder / "model.xml").write_text("x" * 1000)
        built.append(folder)

    def worker():
        try:
            results.append(cache.get_or_create("k", {"a": 1}, build))
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(built) == 4
    assert {r[0] for r in results} == {tmp_path / "k"}
    assert sum(r[1] for r in results) >= 1
    assert _entries(tmp_path) == ["k"] and not list(tmp_path.glob(".tmp-*"))
    assert (tmp_path / "k" / "model.xml").read_text() == "x" * 1000


def test_stale_temporary_folders_removed(tmp_path, monkeypatch):
    (tmp_path / ".tmp-old").mkdir()
    monkeypatch.setattr(cache_mod, "STALE_SECONDS", -1.0)
    ModelCache(tmp_path).get_or_create("k", {}, lambda folder: (folder / "f").write_text("1"))
    assert not (tmp_path / ".tmp-old").exists()


def test_default_cache_dir(monkeypatch, tmp_path):
    monkeypatch.delenv(cache_mod.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert cache_mod.default_cache_dir() == tmp_path / "scslam"
    monkeypatch.setenv(cache_mod.CACHE_ENV, str(tmp_path / "mine"))
    assert cache_mod.default_cache_dir() == tmp_path / "mine"


def test_fallback_to_torch_without_openvino(monkeypatch, pose_net, caplog):
    monkeypatch.setattr(engines, "openvino_available", lambda: False)
    monkeypatch.setattr(engines, "_said", set())
    with caplog.at_level(logging.INFO, logger="frontend.engines"):
        assert resolve_engine("auto", "cpu") == "torch"
        pred = PosePredictor(pose_net, SIZE, engine="openvino")
    lines = [r.getMessage() for r in caplog.records if r.name == "frontend.engines"]
    assert len(lines) == 1 and "OpenVINO is not installed" in lines[0]
    assert pred.engine == "torch"
    assert pred.predict(_images(1), _images(1, seed=3)).shape == (1, 6)


def test_engine_and_precision_choice(monkeypatch):
    monkeypatch.setattr(engines, "openvino_available", lambda: True)
    assert resolve_engine("auto", "cpu") == "openvino"
    assert resolve_engine("auto", "meta") == "torch"  # not a CPU: torch (as on a GPU)
    assert resolve_engine("torch", "cpu") == "torch"
    with pytest.raises(FrontendError, match="runtime.engine"):
        resolve_engine("tensorrt", "cpu")
    assert resolve_precision("auto", False, "openvino") == "fp32"
    assert resolve_precision("auto", True, "openvino") == "bf16"
    assert resolve_precision("bf16", False, "torch") == "bf16"
    assert resolve_precision("int8", False, "openvino") == "int8"
    with pytest.raises(FrontendError, match="int8"):
        resolve_precision("int8", False, "torch")
    with pytest.raises(FrontendError, match="runtime.precision"):
        resolve_precision("fp16", False, "openvino")


def test_cpu_bf16_flags(tmp_path):
    cpu_bf16_flags.cache_clear()
    try:
        avx2 = tmp_path / "avx2"
        avx2.write_text("processor\t: 0\nflags\t\t: fpu sse avx2 fma\n")
        amx = tmp_path / "amx"
        amx.write_text("flags\t\t: avx2 avx512f amx_bf16 amx_tile\n")
        assert not cpu_bf16_flags(str(avx2)) and cpu_bf16_flags(str(amx))
        assert not cpu_bf16_flags(str(tmp_path / "missing"))
    finally:
        cpu_bf16_flags.cache_clear()


def test_int8_calibrates_on_first_inputs(pose_net, tmp_path):
    pytest.importorskip("nncf", reason="NNCF is not installed")
    imgs = _images(5, seed=4)
    fast = PosePredictor(pose_net, (64, 64), engine="openvino", precision="int8", cache_dir=tmp_path)
    assert fast.precision == "int8"
    out = fast.predict(imgs[:-1], imgs[1:])  # the first batch calibrates
    ref = PosePredictor(pose_net, (64, 64), bf16=False).predict(imgs[:-1], imgs[1:])
    assert out.shape == ref.shape and np.isfinite(out).all()
    assert relative_error(out, ref) < 0.2  # quantised: close, not equal
    assert not np.array_equal(out, ref)
    entries = _entries(tmp_path)
    assert len(entries) == 1
    other = PosePredictor(pose_net, (64, 64), engine="openvino", precision="int8", cache_dir=tmp_path)
    other.predict(imgs[1:], imgs[:-1])  # other calibration frames: another entry
    assert len(_entries(tmp_path)) == 2


def test_release_frees_the_compiled_network_and_the_next_call_rebuilds_it(pose_net, tmp_path):
    imgs = _images(3)
    fast = PosePredictor(pose_net, SIZE, engine="openvino", cache_dir=tmp_path)
    fast.prepare()
    before = fast.predict(imgs[:2], imgs[1:])
    engine = fast.engine_runner()
    fast.release()
    assert not engine.loaded and engine._compiled is None  # the network and its buffers are gone
    again = fast.predict(imgs[:2], imgs[1:])
    assert fast.engine_runner() is engine and engine.loaded and not engine.converted
    assert np.array_equal(again, before) and len(_entries(tmp_path)) == 1


def test_a_released_int8_network_keeps_its_calibration(pose_net, tmp_path):
    pytest.importorskip("nncf", reason="NNCF is not installed")
    imgs = _images(5, seed=4)
    fast = PosePredictor(pose_net, (64, 64), engine="openvino", precision="int8", cache_dir=tmp_path)
    out = fast.predict(imgs[:-1], imgs[1:])
    fast.release()
    fast.predict(imgs[1:], imgs[:-1])  # other frames: no new calibration, the same network
    assert len(_entries(tmp_path)) == 1
    assert np.array_equal(fast.predict(imgs[:-1], imgs[1:]), out)


@pytest.mark.slow
@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="sigaltstack's stack_t layout is Linux's")
def test_networks_released_in_the_order_compiled_leave_the_thread_its_signal_stack(tmp_path):
    # OpenVINO's CPU plug-in gives the compiling thread a signal stack per model and frees it with
    # the model; released depth first, then pose (as the front end does after the frame loop), the
    # thread was left with the depth network's freed stack, and the next signal handled on it
    # (a second Ctrl-C while a run finished) ended the process with a segmentation fault
    from frontend.engines.signal_stack import signal_stack

    torch.manual_seed(0)
    before = signal_stack()
    assert before is not None
    depth = DepthPredictor(build_depth_net("dispresnet", 18).eval(), SIZE, engine="openvino", cache_dir=tmp_path)
    pose = PosePredictor(build_pose_net("posenet").eval(), SIZE, engine="openvino", cache_dir=tmp_path)
    imgs = _images(2)
    depth.predict(imgs)
    pose.predict(imgs[:1], imgs[1:])
    assert signal_stack() == before
    depth.release()
    pose.release()
    assert signal_stack() == before
