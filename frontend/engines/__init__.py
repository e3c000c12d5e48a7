"""Inference engines behind :mod:`frontend.inference`'s predictors, and how one is chosen.

``torch`` runs the network itself (eager, channels-last; bf16 through an inference copy);
``openvino`` (:mod:`frontend.engines.openvino_engine`) runs it converted once and cached
(:mod:`frontend.engines.cache`); ``ncnn`` (:mod:`frontend.engines.ncnn_engine`) runs it converted
by pnnx, fp32 with Winograd convolution, cached the same way.

``auto`` (:func:`auto_engine`), per machine and per network:

- not a CPU: torch;
- a network in bf16 or int8 (``runtime.precision``, or ``auto`` resolving to bf16, as for depth
  on AVX512-BF16/AMX CPUs): OpenVINO, the one engine that runs them;
- an fp32 network on a CPU with AVX-512 (``avx512f`` in ``/proc/cpuinfo``): OpenVINO. Measured
  on a 2-core AMD EPYC (Zen 5, AVX-512), 2 threads, ``OMP_WAIT_POLICY=PASSIVE``, engines
  alternated, under other load: PoseResNet-18 33.0 ms/pair (OpenVINO batch 8) against ncnn's
  62.3 at 416x128, 99.9 against 135.2 at 832x256; DispResNet-18 fp32 58.3 against 67.3 and 182
  against 210 (and bf16 depth, the default there, 30.6 and 92.0);
- the fp32 pose network on a CPU without AVX-512 (AVX2): ncnn. Measured on a 2-core AVX2 EPYC,
  quiet (issue 38): PoseResNet-18 batch 1 23.0 ms against OpenVINO's 30.3 at 416x128 and 84
  against 104 at 832x256 (against OpenVINO at batch 8: equal at 416x128, 1.2x at 832x256);
- the fp32 depth network there: OpenVINO, as no measurement on such a CPU shows ncnn faster
  (on the Zen 5 machine on one thread the two were within 4 %).

The rule reads the CPU's flags only: no timing probe at start. Figures and how quiet the
machines were: ``docs/performance.md``. An engine requested or picked but not installed falls
back (ncnn to OpenVINO, OpenVINO to torch), saying so once on the ``frontend.engines`` logger (the
CLI prints that logger's lines); ``auto`` falls back from ncnn silently.

Precision: ``auto`` is fp32, except bf16 for depth where the CPU computes bf16 natively
(AVX512-BF16 or AMX in ``/proc/cpuinfo``, or torch's oneDNN says so) and :mod:`frontend.inference`'s
measured defaults allow it; ``int8`` (OpenVINO only) is opt-in, see ``docs/performance.md``;
ncnn runs fp32 only. Training never uses an engine.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import torch

from frontend.engines.cache import ModelCache, default_cache_dir, weights_digest  # noqa: F401 - re-exported
from frontend.errors import FrontendError

ENGINES = ("auto", "torch", "openvino", "ncnn")
PRECISIONS = ("auto", "fp32", "bf16", "int8")
#: Where engines say what they do (conversions, fallbacks); the CLI prints its records.
logger = logging.getLogger("frontend.engines")


def _cpu_flags(cpuinfo: str) -> set[str]:
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[-1].split())
    return set()


@functools.lru_cache(maxsize=1)
def cpu_bf16_flags(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether the CPU flags include ``avx512_bf16`` or ``amx_bf16`` (False where unreadable)."""
    return bool(_cpu_flags(cpuinfo) & {"avx512_bf16", "amx_bf16"})


@functools.lru_cache(maxsize=1)
def cpu_avx512_flags(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether the CPU flags include ``avx512f`` (False where unreadable, as on a non-x86 CPU)."""
    return "avx512f" in _cpu_flags(cpuinfo)


_said: set[str] = set()


def _say_once(level: int, text: str) -> None:
    if text not in _said:
        _said.add(text)
        logger.log(level, text)


def openvino_available() -> bool:
    from frontend.engines.openvino_engine import available

    return available()


def ncnn_available() -> bool:
    from frontend.engines.ncnn_engine import available

    return available()


def auto_engine(kind: str = "", precision: str = "auto", bf16: bool = False) -> str:
    """The CPU engine ``auto`` picks for a network of ``kind`` (``"depth"``/``"pose"``) at
    ``runtime.precision`` ``precision`` and the resolved bf16 choice ``bf16``: ``"ncnn"`` or
    ``"openvino"``, before checking what is installed (the rule of this module's docstring)."""
    if not kind or precision in ("bf16", "int8") or (precision == "auto" and bf16):
        return "openvino"  # ncnn runs fp32 only; without a network named, the engine of every network
    if kind != "pose" or cpu_avx512_flags():
        return "openvino"  # depth: ncnn unmeasured on AVX2; AVX-512: OpenVINO measured faster
    return "ncnn"


def resolve_engine(name: str, device: torch.device | str, kind: str = "", precision: str = "auto",
                   bf16: bool = False) -> str:
    """``runtime.engine`` on ``device`` -> ``"torch"``, ``"openvino"`` or ``"ncnn"``.

    ``auto``: torch off the CPU; on a CPU :func:`auto_engine` for the network (``kind``
    ``"depth"``/``"pose"``, ``runtime.precision`` and the resolved bf16 choice). An engine requested (or chosen by ``auto``) but not importable: ncnn falls back
    to OpenVINO, OpenVINO to torch, with one line on :data:`logger`; on a non-CPU device: torch.

    Raises:
        FrontendError: an unknown engine name.
    """
    name = (name or "auto").strip().lower()
    if name not in ENGINES:
        raise FrontendError(f"runtime.engine: expected one of {', '.join(ENGINES)}, got {name!r}")
    device = torch.device(device)
    if name == "torch" or (name == "auto" and device.type != "cpu"):
        return "torch"
    if device.type != "cpu":
        _say_once(logging.WARNING, f"runtime.engine {name} runs on the CPU only: the networks run in torch on {device}")
        return "torch"
    explicit = name != "auto"
    if name == "auto":
        name = auto_engine(kind, (precision or "auto").strip().lower(), bf16)
    if name == "ncnn":
        if ncnn_available():
            return "ncnn"
        if explicit:
            _say_once(logging.WARNING, "ncnn is not installed: the networks run in OpenVINO (or torch) "
                                       "(pip install --no-deps ncnn pnnx for Winograd convolution)")
        name = "openvino"
    if not openvino_available():
        _say_once(logging.WARNING, "OpenVINO is not installed: the networks run in torch "
                                   "(pip install openvino for 1.5-2x faster CPU inference)")
        return "torch"
    return "openvino"


def resolve_precision(precision: str, bf16: bool, engine: str) -> str:
    """``runtime.precision`` -> ``"fp32"``, ``"bf16"`` or ``"int8"``; ``auto`` follows ``bf16``
    (the predictor's resolved bf16 choice, :func:`frontend.inference.resolve_bf16`), except on
    ncnn, which runs fp32 only.

    Raises:
        FrontendError: an unknown precision, int8 with the torch engine, bf16 or int8 with ncnn.
    """
    precision = (precision or "auto").strip().lower()
    if precision not in PRECISIONS:
        raise FrontendError(f"runtime.precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    if engine == "ncnn":
        if precision not in ("auto", "fp32"):
            raise FrontendError(f"runtime.precision {precision} needs runtime.engine openvino or torch "
                                "(the ncnn engine runs fp32 only)")
        return "fp32"
    if precision == "auto":
        return "bf16" if bf16 else "fp32"
    if precision == "int8" and engine != "openvino":
        raise FrontendError("runtime.precision int8 needs runtime.engine openvino (OpenVINO and NNCF installed)")
    return precision


def build_engine(model, kind: str, size: tuple[int, int], precision: str, cache_dir: str | None = None,
                 threads: int = 0, engine: str = "openvino"):
    """An engine for ``model`` (converted or read from the cache on its first call):
    :class:`~frontend.engines.openvino_engine.OpenVINOEngine` or, with ``engine="ncnn"``,
    :class:`~frontend.engines.ncnn_engine.NcnnEngine`."""
    if engine == "ncnn":
        from frontend.engines.ncnn_engine import NcnnEngine

        return NcnnEngine(model, kind, size, precision, ModelCache(cache_dir or None), threads=threads,
                          log=lambda text: logger.info(text))
    from frontend.engines.openvino_engine import OpenVINOEngine

    return OpenVINOEngine(model, kind, size, precision, ModelCache(cache_dir or None), threads=threads,
                          log=lambda text: logger.info(text))
