"""The OpenMP wait policy of torch's thread pool, chosen once for the command line and the API alike.

torch's CPU thread pool is OpenMP (GNU ``libgomp`` in the Linux wheels). After each parallel
region its idle threads spin for a while unless ``OMP_WAIT_POLICY=PASSIVE``; on two busy cores the
spinning threads take the cores from OpenVINO's inference threads, from the loop detector and the
frame reader, and from other processes (the networks of a 200-frame API run took 12.8 s instead of
2.6 s). The runtime reads the variable once, when it loads (``import torch``), so it is set when
``scslam`` is imported (:func:`prefer_passive_wait`); where torch was imported first, the OpenVINO
engine keeps torch's work on the calling thread instead (:func:`engine_torch_threads`).

Only the standard library here: ``import scslam`` stays light.
"""

from __future__ import annotations

import os
import sys

#: OpenMP wait policy set for torch unless the environment gives one (read when torch loads).
#: Spinning threads stall whenever another thread wants the core (the run's reader and loop
#: detector, OpenVINO's threads, any other process): on 2 busy cores the plain VO loop fell from
#: 12 to 1 frames/s.
OMP_WAIT_POLICY = "PASSIVE"
#: Shared libraries of OpenMP runtimes (GNU, LLVM, Intel), as they appear in ``/proc/self/maps``.
_RUNTIMES = ("libgomp", "libomp.", "libiomp")

#: What :func:`prefer_passive_wait` found the first time it ran (:func:`thread_settings`).
_first: dict[str, object] = {}


def openmp_loaded(maps: str = "/proc/self/maps") -> bool:
    """Whether an OpenMP runtime is loaded in this process (so it has read its environment).

    Reads ``maps`` on Linux; elsewhere, whether torch is imported (its runtime loads with it).
    """
    try:
        with open(maps, encoding="utf-8", errors="replace") as f:
            text = f.read()
    except OSError:
        return "torch" in sys.modules
    return any(name in text for name in _RUNTIMES)


def prefer_passive_wait() -> bool:
    """Set ``OMP_WAIT_POLICY`` to :data:`OMP_WAIT_POLICY` unless the environment gives one.

    Returns:
        Whether the policy in the environment is the one torch's OpenMP runtime runs with: False
        when the runtime was loaded (torch imported) before the variable was set here.
    """
    loaded = openmp_loaded()
    given = "OMP_WAIT_POLICY" in os.environ
    os.environ.setdefault("OMP_WAIT_POLICY", OMP_WAIT_POLICY)
    if not _first:
        _first["loaded_before"] = loaded and not given
    return not _first["loaded_before"]


def wait_policy_in_effect() -> str | None:
    """The wait policy torch's OpenMP threads run with: the environment's ``OMP_WAIT_POLICY``
    when it was set before the runtime loaded, else None (the runtime's default: spin, then sleep)."""
    if _first.get("loaded_before"):
        return None
    return os.environ.get("OMP_WAIT_POLICY")


def engine_torch_threads() -> int:
    """torch's threads around an OpenVINO network (:class:`frontend.inference.DepthPredictor`'s
    ``engine_torch_threads``): 0 (the caller's count) where the passive policy is in effect, else
    1, so that torch's OpenMP threads never wake to spin against the engine's threads."""
    return 0 if wait_policy_in_effect() == OMP_WAIT_POLICY else 1


def thread_settings() -> dict[str, object]:
    """The thread settings the networks run with: ``omp_wait_policy`` (:func:`wait_policy_in_effect`),
    ``torch_threads`` (torch's intra-op threads), ``torch_interop_threads`` and
    ``engine_torch_threads`` (:func:`engine_torch_threads`)."""
    import torch

    return {"omp_wait_policy": wait_policy_in_effect(), "torch_threads": torch.get_num_threads(),
            "torch_interop_threads": torch.get_num_interop_threads(), "engine_torch_threads": engine_torch_threads()}


__all__ = ["OMP_WAIT_POLICY", "engine_torch_threads", "openmp_loaded", "prefer_passive_wait", "thread_settings", "wait_policy_in_effect"]
