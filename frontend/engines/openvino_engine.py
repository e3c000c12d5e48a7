"""The OpenVINO engine: a network converted once (``openvino.convert_model``), cached as IR, and
compiled for the CPU once (batch dimension dynamic).

On the 2-core AVX2 EPYC it runs the ResNet-18 nets 1.5-2x faster than torch eager fp32 with the
same outputs to ~3e-7 (``docs/performance.md``). bf16 is OpenVINO's ``INFERENCE_PRECISION_HINT``
(native on AVX512-BF16/AMX CPUs); int8 is NNCF post-training quantisation of the IR, calibrated on
the first inputs the engine sees (the sequence's own first frames).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from frontend.engines.cache import ModelCache, weights_digest
from frontend.engines.signal_stack import keep_signal_stack
from frontend.errors import FrontendError

#: The IR file inside a cache entry.
MODEL_FILE = "model.xml"
_HINTS = {"fp32": "f32", "bf16": "bf16", "int8": "f32"}


class DepthOutputs(nn.Module):
    """What a depth engine runs: ``x (B, 3, H, W)`` -> ``depth (B, 1, H, W)`` and, for a network
    with a ResNet encoder, the retrieval descriptor ``(B, C)`` (the deepest feature map averaged
    over the image)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net
        self.with_features = getattr(net, "arch", "") == "dispresnet" and hasattr(net, "encoder")

    def forward(self, x: torch.Tensor):
        if not self.with_features:
            return self.net.depth(x)
        features = self.net.encoder(x)
        disp = self.net.decoder(features)[0]
        return 1.0 / disp, features[-1].mean(dim=(2, 3))


class PoseOutputs(nn.Module):
    """What a pose engine runs: ``(tgt, ref)`` -> ``(B, 6)`` pose vectors of ``T_ref_tgt``."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, tgt: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        return self.net(tgt, ref)


def _openvino():
    import openvino

    return openvino


def available() -> bool:
    """Whether OpenVINO imports."""
    try:
        _openvino()
    except Exception:  # noqa: BLE001 - any import failure (missing, broken wheel) means "not available"
        return False
    return True


class OpenVINOEngine:
    """A network of ``kind`` (``"depth"``/``"pose"``) on OpenVINO's CPU plug-in.

    Args:
        model: the torch network (float32, on the CPU; not modified).
        kind: ``"depth"`` or ``"pose"``.
        size: network input ``(W, H)``.
        precision: ``"fp32"``, ``"bf16"`` or ``"int8"``.
        cache: the conversion cache.
        threads: CPU threads (0 = OpenVINO's default).
        log: called with one line when a conversion (not a cache hit) happens.
    """

    name = "openvino"

    def __init__(self, model: nn.Module, kind: str, size: tuple[int, int], precision: str = "fp32",
                 cache: ModelCache | None = None, threads: int = 0, log: Callable[[str], None] | None = None):
        if precision not in _HINTS:
            raise FrontendError(f"runtime.precision: expected fp32, bf16 or int8, got {precision!r}")
        self.kind, self.size, self.precision = kind, tuple(size), precision
        self.cache = cache or ModelCache()
        self.threads, self.log = int(threads), log
        self.converted = False  # whether the last load converted (a cache miss)
        self._model = model
        self._digest = weights_digest(model)
        self._ov_model = None
        self._compiled = None
        self._request = None
        self._entry: Path | None = None  # the cache entry the last load read
        self.n_outputs = 0

    @property
    def loaded(self) -> bool:
        """Whether the model is read (or converted) and compiled."""
        return self._request is not None

    @property
    def wrapper(self) -> nn.Module:
        return DepthOutputs(self._model) if self.kind == "depth" else PoseOutputs(self._model)

    def _example(self, batch: int = 1) -> tuple[torch.Tensor, ...]:
        w, h = self.size
        x = torch.zeros(batch, 3, h, w)
        return (x,) if self.kind == "depth" else (x, x)

    def _key_parts(self, calibration: str = "") -> dict:
        ov = _openvino()
        return {"engine": "openvino", "openvino": ov.__version__, "kind": self.kind, "weights": self._digest,
                "size": list(self.size), "batch": "dynamic", "precision": self.precision,
                "calibration": calibration}

    def _convert(self, folder: Path, calibration: Sequence[tuple[np.ndarray, ...]] | None) -> None:
        ov = _openvino()
        wrapper = self.wrapper
        was_training = self._model.training
        self._model.eval()
        try:
            w, h = self.size
            shapes = [ov.PartialShape([-1, 3, h, w])] * (1 if self.kind == "depth" else 2)
            with torch.no_grad(), warnings.catch_warnings():
                warnings.simplefilter("ignore")  # torch.jit.trace's deprecation and tracer notes
                ov_model = ov.convert_model(wrapper, example_input=self._example(2), input=shapes)
        finally:
            self._model.train(was_training)
        if self.precision == "int8":
            ov_model = self._quantize(ov_model, calibration or [])
        ov.save_model(ov_model, folder / MODEL_FILE, compress_to_fp16=False)

    def _quantize(self, ov_model, calibration: Sequence[tuple[np.ndarray, ...]]):
        try:
            import nncf
        except ImportError:
            raise FrontendError("runtime.precision int8 needs NNCF: pip install 'nncf>=2.10'") from None
        if not calibration:
            raise FrontendError("runtime.precision int8: no calibration frames")
        samples = [tuple(a[i : i + 1] for a in arrays) for arrays in calibration for i in range(len(arrays[0]))]
        data = nncf.Dataset(samples, lambda s: s[0] if len(s) == 1 else list(s))
        nncf.set_log_level(logging.ERROR)
        with open(os.devnull, "w") as null, contextlib.redirect_stdout(null), contextlib.redirect_stderr(null):
            return nncf.quantize(ov_model, data, subset_size=len(samples), preset=nncf.QuantizationPreset.MIXED)

    def load(self, calibration: Sequence[tuple[np.ndarray, ...]] | None = None) -> None:
        """Read (or convert and cache) the IR; ``calibration`` (int8 only): input batches."""
        _openvino()
        tag = ""
        if self.precision == "int8":
            h = hashlib.blake2b(digest_size=12)
            for arrays in calibration or []:
                for a in arrays:
                    h.update(np.ascontiguousarray(a).tobytes())
            tag = h.hexdigest()
        parts = self._key_parts(tag)
        key = ModelCache.key(**parts)
        if self.cache.lookup(key) is None and self.log is not None:
            w, h_ = self.size
            self.log(f"converting the {self.kind} network for OpenVINO ({w}x{h_}, {self.precision}; once, "
                     f"cached in {self.cache.root})")
        entry, self.converted = self.cache.get_or_create(key, parts, lambda folder: self._convert(folder, calibration))
        self._read(entry)

    def _read(self, entry: Path) -> None:
        ov = _openvino()
        self._ov_model = ov.Core().read_model(entry / MODEL_FILE)
        self.n_outputs = len(self._ov_model.outputs)
        self._compile()
        self._ov_model = None  # the compiled model holds what it needs; the IR's weights would stay resident
        self._entry = entry

    def release(self) -> None:
        """Drop the compiled network and its buffers (its weights, the inference request's
        tensors); the next call compiles it again from the cache entry it was read from (an int8
        network keeps its calibration)."""
        with keep_signal_stack():  # the plug-in frees the signal stack it gave this thread
            self._compiled = self._request = None

    def _compile(self) -> None:
        """Compile the model once, batch dimension dynamic (as fast as per-batch static models
        here, without a compilation for each new window length)."""
        ov = _openvino()
        # no pinning: on a shared CPU (and beside this process's own reader and loop-detector threads)
        # pinned threads wait for their core; PoseResNet-18 batch 8 under load: 148 against 248 ms a frame
        config = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_PRECISION_HINT": _HINTS[self.precision],
                  "ENABLE_CPU_PINNING": False}
        if self.threads:
            config["INFERENCE_NUM_THREADS"] = self.threads
        with keep_signal_stack():  # the plug-in gives this thread a signal stack it frees later
            self._compiled = ov.Core().compile_model(self._ov_model, "CPU", config)
            self._request = self._compiled.create_infer_request()

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        """Run on float32 ``(B, 3, H, W)`` arrays; the outputs as float32 arrays (copies)."""
        if self._request is None:
            if self._entry is not None and (self._entry / MODEL_FILE).is_file():
                self._read(self._entry)  # after release(): the same converted network, not converted again
                self.converted = False
            else:
                self.load([tuple(inputs)] if self.precision == "int8" else None)
        request = self._request
        # shared: the request reads the (C-contiguous float32) arrays in place rather than copying
        # them into its own tensors first; its results are read below, not copied into a dict first
        request.infer([np.ascontiguousarray(a, dtype=np.float32) for a in inputs], share_inputs=True,
                      share_outputs=True)
        return [np.array(request.get_output_tensor(i).data, dtype=np.float32) for i in range(self.n_outputs)]
