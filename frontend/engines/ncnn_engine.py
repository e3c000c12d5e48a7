"""The ncnn engine: a network converted once by pnnx into an ncnn model, cached, and run by
``ncnn.Net`` in fp32 with Winograd convolution on.

Why ncnn: its 3x3 stride-1 convolutions (most of a ResNet-18) use Winograd transforms (F(2,3),
F(4,3) or F(6,3) by its own choice per layer), which do 2.25-4x fewer multiplications than direct
convolution, in fp32. Where that beats OpenVINO is measured, per CPU, network and size, in
``docs/performance.md``; :func:`frontend.engines.resolve_engine` holds the rule.

Conversion: the network's wrapper (:class:`~frontend.engines.openvino_engine.DepthOutputs`,
:class:`~frontend.engines.openvino_engine.PoseOutputs`) is traced at batch 1 and handed to pnnx's
converter with the options ``pnnx.export(model, path, inputs=x, fp16=False)`` gives it (fp32
weights; pnnx's default, fp16, costs 4-6e-4 relative). The converter is run directly rather than
through ``pnnx.export``, whose wrapper ignores the converter's exit status and then imports the
torch module it generated: run directly, a failed conversion is one error line and the
converter's log stays out of the user's terminal. Of what pnnx writes (a TorchScript file, the
pnnx graph, an ONNX copy, two Python scripts, the ncnn model) the cache entry keeps only the
ncnn model (``model.param``, ``model.bin``) and the output shapes (``outputs.json``).

Batches: the model is converted for one image (ncnn's blobs have no batch dimension); a batch is
run image by image and stacked, which on a CPU costs no more per image than a batched run of
this engine would (ncnn parallelises inside each layer).

Precision: fp32 only, with ncnn's fp16 and bf16 storage and arithmetic switched off (ncnn turns
fp16 storage on by default).

Threads: the pip wheel of ncnn carries its own GNU OpenMP runtime, which reads
``OMP_WAIT_POLICY`` when ncnn is first imported (here, lazily, at the first conversion or load:
after ``scslam`` has set the passive policy, :mod:`scslam.openmp`). Spinning, its two threads wait
for each other after every layer, and under other load a descheduled one stalls the layer:
PoseResNet-18 at 416x128 took 120-1800 ms a pair instead of ~60 (``docs/performance.md``).
"""

from __future__ import annotations

import contextlib
import copy
import json
import subprocess
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch
from torch import nn

from frontend.engines.cache import ModelCache, weights_digest
from frontend.engines.openvino_engine import DepthOutputs, PoseOutputs
from frontend.errors import FrontendError

#: The files of a cache entry: the ncnn graph and weights, and the output shapes.
PARAM_FILE, BIN_FILE, OUTPUTS_FILE = "model.param", "model.bin", "outputs.json"
#: The conversion's own log, kept in the temporary folder only (named in a failure's message).
LOG_FILE = "pnnx.log"
#: Seconds a conversion may take before it is given up (ResNet-50 at 832x256 takes ~30 s).
CONVERT_TIMEOUT = 900.0


def _ncnn():
    import ncnn

    return ncnn


def _pnnx():
    import pnnx

    return pnnx


def available() -> bool:
    """Whether ncnn (to run) and pnnx (to convert) both import."""
    try:
        _ncnn()
        _pnnx()
    except Exception:  # noqa: BLE001 - any import failure (missing, broken wheel) means "not available"
        return False
    return True


def versions() -> dict[str, str]:
    """ncnn's and pnnx's versions (part of the cache key: a new converter makes a new entry)."""
    from importlib import metadata

    out = {}
    for dist in ("ncnn", "pnnx"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = getattr(_ncnn() if dist == "ncnn" else _pnnx(), "__version__", "unknown")
    return out


def _without_inplace(model: nn.Module) -> nn.Module:
    """A copy of ``model`` whose activations are not in place: pnnx 20261020's converter crashes
    on a traced in-place ELU (``aten::elu_``), which DispResNet's decoder uses."""
    clone = copy.deepcopy(model)
    for module in clone.modules():
        if isinstance(getattr(module, "inplace", None), bool):
            module.inplace = False
    return clone


def fp32_options(opt, threads: int, blocktime_ms: int = 20, winograd: bool = True) -> None:
    """Set an ``ncnn.Option`` for fp32 with Winograd: every fp16/bf16 storage and arithmetic
    option off, the Winograd F(2,3)/F(4,3)/F(6,3) kernels on (off with ``winograd=False``, for
    the benchmarks' comparison), ``threads`` threads (0: ncnn's count of the big cores) and
    ``openmp_blocktime`` ``blocktime_ms`` (ncnn's default, 20; an LLVM OpenMP setting, which the
    wheel's GNU runtime ignores in favour of ``OMP_WAIT_POLICY``)."""
    opt.num_threads = int(threads) or _ncnn().get_big_cpu_count()
    opt.openmp_blocktime = int(blocktime_ms)
    opt.use_fp16_storage = opt.use_fp16_packed = opt.use_fp16_arithmetic = False
    opt.use_bf16_storage = opt.use_bf16_packed = False
    opt.use_int8_inference = False
    opt.use_vulkan_compute = False
    opt.use_winograd_convolution = bool(winograd)
    opt.use_winograd23_convolution = opt.use_winograd43_convolution = opt.use_winograd63_convolution = bool(winograd)
    opt.use_sgemm_convolution = True
    opt.use_packing_layout = True


class NcnnEngine:
    """A network of ``kind`` (``"depth"``/``"pose"``) on ncnn's CPU kernels, fp32.

    The interface of :class:`~frontend.engines.openvino_engine.OpenVINOEngine`: ``load()``,
    ``loaded``, ``release()``, ``converted`` and ``engine(*arrays) -> list of arrays``.

    Args:
        model: the torch network (float32, on the CPU; not modified).
        kind: ``"depth"`` or ``"pose"``.
        size: network input ``(W, H)``.
        precision: ``"fp32"`` (the only one ncnn runs here).
        cache: the conversion cache.
        threads: CPU threads (0 = ncnn's count of big cores).
        log: called with one line when a conversion (not a cache hit) happens.
        blocktime_ms: ncnn's ``openmp_blocktime`` (see :func:`fp32_options`; the thread policy
            that matters with the pip wheel is ``OMP_WAIT_POLICY``, see the module docstring).
        winograd: Winograd convolution on (the point of this engine; off for comparisons).
    """

    name = "ncnn"

    def __init__(self, model: nn.Module, kind: str, size: tuple[int, int], precision: str = "fp32",
                 cache: ModelCache | None = None, threads: int = 0, log: Callable[[str], None] | None = None,
                 blocktime_ms: int = 20, winograd: bool = True):
        if precision != "fp32":
            raise FrontendError(f"runtime.precision: the ncnn engine runs fp32 only, got {precision!r} "
                                "(use runtime.engine openvino for bf16 or int8)")
        if kind not in ("depth", "pose"):
            raise FrontendError(f"engine kind: expected depth or pose, got {kind!r}")
        self.kind, self.size, self.precision = kind, tuple(int(v) for v in size), precision
        self.cache = cache or ModelCache()
        self.threads, self.log, self.blocktime_ms = int(threads), log, int(blocktime_ms)
        self.winograd = bool(winograd)
        self.converted = False  # whether the last load converted (a cache miss)
        self._model = model
        self._digest = weights_digest(model)
        self._net = None
        self._entry: Path | None = None  # the cache entry the last load read
        self._shapes: list[list[int]] = []  # each output's shape for one image, batch dimension dropped
        self.n_outputs = 0

    @property
    def loaded(self) -> bool:
        """Whether the ncnn model is read (converted first if it was not cached)."""
        return self._net is not None

    @property
    def wrapper(self) -> nn.Module:
        return DepthOutputs(self._model) if self.kind == "depth" else PoseOutputs(self._model)

    def _key_parts(self) -> dict:
        return {"engine": "ncnn", **versions(), "kind": self.kind, "weights": self._digest,
                "size": list(self.size), "batch": 1, "precision": self.precision}

    def load(self, calibration: Sequence[tuple[np.ndarray, ...]] | None = None) -> None:
        """Read (or convert and cache) the ncnn model; ``calibration`` is ignored (fp32 only)."""
        _ncnn()
        parts = self._key_parts()
        key = ModelCache.key(**parts)
        if self.cache.lookup(key) is None and self.log is not None:
            w, h = self.size
            self.log(f"converting the {self.kind} network for ncnn ({w}x{h}, fp32; once, cached in {self.cache.root})")
        entry, self.converted = self.cache.get_or_create(key, parts, self._convert)
        self._read(entry)

    def _convert(self, folder: Path) -> None:
        """Trace the wrapper at batch 1 and convert it with pnnx into ``folder``; keep the ncnn
        model and the output shapes, delete the rest of what pnnx wrote."""
        pnnx = _pnnx()
        w, h = self.size
        wrapper = self.wrapper
        wrapper.net = _without_inplace(self._model).eval()
        inputs = tuple(torch.zeros(1, 3, h, w) for _ in range(1 if self.kind == "depth" else 2))
        work = folder / "pnnx"
        work.mkdir()
        traced = work / "model.pt"
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the tracer's notes on list outputs and constants
            outputs = wrapper(*inputs)
            torch.jit.trace(wrapper, inputs, check_trace=False).save(str(traced))
        outputs = outputs if isinstance(outputs, tuple) else (outputs,)
        shape = ",".join(f"[1,3,{h},{w}]f32" for _ in inputs)
        command = [pnnx.EXEC_PATH, str(traced), f"inputshape={shape}", "device=cpu", "optlevel=2", "fp16=0",
                   f"pnnxparam={work / 'model.pnnx.param'}", f"pnnxbin={work / 'model.pnnx.bin'}",
                   f"pnnxpy={work / 'model_pnnx.py'}", f"pnnxonnx={work / 'model.pnnx.onnx'}",
                   f"ncnnparam={folder / PARAM_FILE}", f"ncnnbin={folder / BIN_FILE}", f"ncnnpy={work / 'model_ncnn.py'}"]
        with open(work / LOG_FILE, "w") as log:
            try:
                done = subprocess.run(command, cwd=work, stdout=log, stderr=subprocess.STDOUT, timeout=CONVERT_TIMEOUT)
            except subprocess.TimeoutExpired:
                raise FrontendError(f"ncnn engine: pnnx did not convert the {self.kind} network within "
                                    f"{CONVERT_TIMEOUT:.0f} s") from None
        if done.returncode != 0 or not (folder / PARAM_FILE).is_file() or not (folder / BIN_FILE).is_file():
            tail = (work / LOG_FILE).read_text(errors="replace").strip().splitlines()[-1:] or ["no output"]
            raise FrontendError(f"ncnn engine: pnnx could not convert the {self.kind} network "
                                f"(exit status {done.returncode}; its last line: {tail[0][:200]}); "
                                "use runtime.engine openvino or torch")
        shapes = [list(o.shape[1:]) for o in outputs]
        (folder / OUTPUTS_FILE).write_text(json.dumps({"shapes": shapes}))
        for path in sorted(work.iterdir()):
            path.unlink()
        work.rmdir()

    def _read(self, entry: Path) -> None:
        ncnn = _ncnn()
        try:
            self._shapes = json.loads((entry / OUTPUTS_FILE).read_text())["shapes"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise FrontendError(f"ncnn engine: {entry / OUTPUTS_FILE} is unreadable ({exc}); "
                                "delete that cache folder to convert again") from None
        net = ncnn.Net()
        fp32_options(net.opt, self.threads, self.blocktime_ms, self.winograd)
        if net.load_param(str(entry / PARAM_FILE)) != 0 or net.load_model(str(entry / BIN_FILE)) != 0:
            raise FrontendError(f"ncnn engine: cannot read the model in {entry}; delete that cache folder to convert again")
        self.n_outputs = len(self._shapes)
        self._net, self._entry = net, entry

    def release(self) -> None:
        """Drop the ncnn network (its weights and buffers); the next call reads it again from the
        cache entry it was read from."""
        net, self._net = self._net, None
        if net is not None:
            with contextlib.suppress(Exception):
                net.clear()

    def _run_one(self, images: Sequence[np.ndarray]) -> list[np.ndarray]:
        ncnn = _ncnn()
        # ncnn.Mat(array) wraps the array's memory without copying it: the arrays stay referenced
        # here until the outputs are extracted (a temporary contiguous copy would be freed first)
        arrays = [np.ascontiguousarray(image, dtype=np.float32) for image in images]
        with self._net.create_extractor() as ex:
            for i, array in enumerate(arrays):
                ex.input(f"in{i}", ncnn.Mat(array))
            out = []
            for i, shape in enumerate(self._shapes):
                ret, mat = ex.extract(f"out{i}")
                if ret != 0:
                    raise FrontendError(f"ncnn engine: the {self.kind} network produced no output {i} (status {ret})")
                out.append(np.array(mat, dtype=np.float32).reshape(shape))
        return out

    def __call__(self, *inputs: np.ndarray) -> list[np.ndarray]:
        """Run on float32 ``(B, 3, H, W)`` arrays, image by image; the outputs as float32 arrays
        ``(B, ...)`` shaped as the torch network's."""
        if self._net is None:
            if self._entry is not None and (self._entry / PARAM_FILE).is_file():
                self._read(self._entry)  # after release(): the same converted network, not converted again
                self.converted = False
            else:
                self.load()
        batch = inputs[0].shape[0]
        per_image = [self._run_one([a[b] for a in inputs]) for b in range(batch)]
        return [np.stack([outs[i] for outs in per_image]) for i in range(self.n_outputs)]
