"""Inference engines behind :mod:`frontend.inference`'s predictors, and how one is chosen.

``torch`` runs the network itself (eager, channels-last; bf16 through an inference copy);
``openvino`` (:mod:`frontend.engines.openvino_engine`) runs it converted once and cached
(:mod:`frontend.engines.cache`). ``auto`` picks OpenVINO on a CPU and torch on a GPU; where
OpenVINO is not installed it falls back to torch, saying so once on the ``frontend.engines``
logger (the CLI prints that logger's lines).

Precision: ``auto`` is fp32, except bf16 for depth where the CPU computes bf16 natively
(AVX512-BF16 or AMX in ``/proc/cpuinfo``, or torch's oneDNN says so) and :mod:`frontend.inference`'s
measured defaults allow it; ``int8`` (OpenVINO only) is opt-in, see ``docs/performance.md``.
Training never uses an engine.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import torch

from frontend.engines.cache import ModelCache, default_cache_dir, weights_digest  # noqa: F401 - re-exported
from frontend.errors import FrontendError

ENGINES = ("auto", "torch", "openvino")
PRECISIONS = ("auto", "fp32", "bf16", "int8")
#: Where engines say what they do (conversions, fallbacks); the CLI prints its records.
logger = logging.getLogger("frontend.engines")


@functools.lru_cache(maxsize=1)
def cpu_bf16_flags(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether the CPU flags include ``avx512_bf16`` or ``amx_bf16`` (False where unreadable)."""
    try:
        text = Path(cpuinfo).read_text(errors="replace")
    except OSError:
        return False
    flags = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags.update(line.split(":", 1)[-1].split())
            break
    return bool(flags & {"avx512_bf16", "amx_bf16"})


_said: set[str] = set()


def _say_once(level: int, text: str) -> None:
    if text not in _said:
        _said.add(text)
        logger.log(level, text)


def openvino_available() -> bool:
    from frontend.engines.openvino_engine import available

    return available()


def resolve_engine(name: str, device: torch.device | str) -> str:
    """``runtime.engine`` on ``device`` -> ``"torch"`` or ``"openvino"``.

    ``auto``: OpenVINO on a CPU, torch elsewhere. OpenVINO requested (or chosen by ``auto``) but
    not importable, or on a non-CPU device: torch, with one line on :data:`logger`.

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
        _say_once(logging.WARNING, f"runtime.engine openvino runs on the CPU only: the networks run in torch on {device}")
        return "torch"
    if not openvino_available():
        _say_once(logging.WARNING, "OpenVINO is not installed: the networks run in torch "
                                   "(pip install openvino for 1.5-2x faster CPU inference)")
        return "torch"
    return "openvino"


def resolve_precision(precision: str, bf16: bool, engine: str) -> str:
    """``runtime.precision`` -> ``"fp32"``, ``"bf16"`` or ``"int8"``; ``auto`` follows ``bf16``
    (the predictor's resolved bf16 choice, :func:`frontend.inference.resolve_bf16`).

    Raises:
        FrontendError: an unknown precision, or int8 with the torch engine.
    """
    precision = (precision or "auto").strip().lower()
    if precision not in PRECISIONS:
        raise FrontendError(f"runtime.precision: expected one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision == "auto":
        return "bf16" if bf16 else "fp32"
    if precision == "int8" and engine != "openvino":
        raise FrontendError("runtime.precision int8 needs runtime.engine openvino (OpenVINO and NNCF installed)")
    return precision


def build_engine(model, kind: str, size: tuple[int, int], precision: str, cache_dir: str | None = None,
                 threads: int = 0):
    """An :class:`~frontend.engines.openvino_engine.OpenVINOEngine` for ``model`` (converted or
    read from the cache on its first call)."""
    from frontend.engines.openvino_engine import OpenVINOEngine

    return OpenVINOEngine(model, kind, size, precision, ModelCache(cache_dir or None), threads=threads,
                          log=lambda text: logger.info(text))
