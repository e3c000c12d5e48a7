"""Work beside the frame loop (:mod:`scslam.slam.threads`): frames read ahead on a thread, and the
OpenMP threads of the command line."""

from __future__ import annotations

import time

import pytest

from scslam.errors import ConfigError
from scslam.slam.threads import Prefetcher


def test_prefetcher_keeps_order_and_raises_the_source_error_in_turn():
    assert list(Prefetcher(range(50), 3)) == list(range(50))

    def failing():
        yield from range(5)
        raise ValueError("frame 5: unreadable")

    frames = Prefetcher(failing(), 2)
    assert [next(frames) for _ in range(5)] == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="frame 5"):
        next(frames)
    with pytest.raises(StopIteration):  # and it stays finished
        next(frames)


def test_prefetcher_reads_ahead_at_most_its_depth_and_close_stops_it():
    produced = []

    def endless():
        i = 0
        while True:
            produced.append(i)
            yield i
            i += 1

    pre = Prefetcher(endless(), 4)
    assert next(pre) == 0
    time.sleep(0.3)
    # one item consumed, four queued, at most one more read while the thread waits to queue it
    assert 5 <= len(produced) <= 6
    pre.close()
    assert not pre._thread.is_alive()
    stopped = len(produced)
    time.sleep(0.1)
    assert len(produced) == stopped
    with pytest.raises(StopIteration):
        next(pre)
    with pytest.raises(ConfigError, match="runtime.prefetch"):
        Prefetcher([], 0)


def test_command_line_lets_openmp_threads_sleep_unless_told_otherwise(monkeypatch):
    import os

    from scslam.cli import main

    monkeypatch.delenv("OMP_WAIT_POLICY", raising=False)
    with pytest.raises(SystemExit):
        main(["--version"])
    assert os.environ["OMP_WAIT_POLICY"] == "PASSIVE"
    monkeypatch.setenv("OMP_WAIT_POLICY", "ACTIVE")
    with pytest.raises(SystemExit):
        main(["--version"])
    assert os.environ["OMP_WAIT_POLICY"] == "ACTIVE"


_SETTINGS = """
import json, os, sys
{setup}
import torch
from scslam.openmp import engine_torch_threads, openmp_loaded
print(json.dumps({{"OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY"), "torch_threads": torch.get_num_threads(),
                  "interop_threads": torch.get_num_interop_threads(), "openmp_loaded": openmp_loaded(),
                  "engine_torch_threads": engine_torch_threads()}}))
"""
_API = "import scslam\nscslam.Slam  # the API loaded, as a script's first use of it does"
_CLI = ("from scslam.cli import main\ntry:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
        "sys.stdout.flush()")


def _thread_settings(setup: str) -> dict:
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMP_", "GOMP_", "KMP_"))}
    out = subprocess.run([sys.executable, "-c", _SETTINGS.format(setup=setup)], env=env, capture_output=True,
                         text=True, timeout=300, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.slow
def test_python_api_runs_with_the_thread_settings_of_the_command_line():
    """A script that imports scslam gets the OpenMP wait policy the command line sets, before
    torch's OpenMP runtime reads it (a fresh process each, the environment without OMP_*)."""
    api, cli = _thread_settings(_API), _thread_settings(_CLI)
    assert api == cli
    assert api["OMP_WAIT_POLICY"] == "PASSIVE" and api["openmp_loaded"]
    assert api["engine_torch_threads"] == 0  # the policy is in effect: torch keeps its threads


@pytest.mark.slow
def test_wait_policy_in_effect_knows_when_torch_was_loaded_first():
    setup = "import torch\nimport scslam\nfrom scslam.openmp import wait_policy_in_effect"
    code = _SETTINGS.format(setup=setup).replace('"openmp_loaded": openmp_loaded()',
                                                 '"in_effect": wait_policy_in_effect()')
    import json
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMP_", "GOMP_", "KMP_"))}
    first = json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                      timeout=300, check=True).stdout.strip().splitlines()[-1])
    assert first["in_effect"] is None  # the runtime read its environment before scslam could set it
    assert first["engine_torch_threads"] == 1  # so torch's work around OpenVINO stays on one thread
    env["OMP_WAIT_POLICY"] = "ACTIVE"  # a user's own choice is kept and, set before torch, in effect
    given = json.loads(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                      timeout=300, check=True).stdout.strip().splitlines()[-1])
    assert given["OMP_WAIT_POLICY"] == "ACTIVE" and given["in_effect"] == "ACTIVE"
    assert given["engine_torch_threads"] == 1


@pytest.mark.parametrize("engine_threads", [1, 0])
def test_openvino_engine_keeps_torch_work_on_the_calling_thread(monkeypatch, engine_threads):
    """With the OpenVINO engine torch's OpenMP threads would only wake for the small tensor work
    around the network and then spin against OpenVINO's threads (where torch was imported before
    scslam could set the wait policy): with ``engine_torch_threads=1`` that work runs on one
    thread, OpenVINO gets the caller's thread count, and the caller's count is back afterwards;
    0 leaves torch's count alone."""
    import numpy as np
    import torch
    from torch import nn

    import frontend.inference as inference
    from frontend.engines import openvino_available

    if not openvino_available():
        pytest.skip("OpenVINO is not installed")
    seen: dict = {}

    class FakeEngine:
        loaded = True

        def __call__(self, *arrays):
            seen.setdefault("during", []).append(torch.get_num_threads())
            return [np.zeros((len(arrays[0]), 6), np.float32)]

    def build(model, kind, size, precision, cache_dir=None, threads=0, engine="openvino"):
        seen["engine_threads"] = threads
        return FakeEngine()

    monkeypatch.setattr(inference, "build_engine", build)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        pred = inference.PosePredictor(nn.Conv2d(6, 6, 1), size=(64, 32), engine="openvino", batch_size=2,
                                       engine_torch_threads=engine_threads)
        assert pred.engine == "openvino"
        images = np.zeros((3, 32, 64, 3), np.uint8)
        assert pred.predict(images, images).shape == (3, 6)
        assert pred.predict_sequence(images).shape == (2, 4, 4)
        assert seen["engine_threads"] == 2
        assert seen["during"] == [engine_threads or 2] * 3  # two batches, then one
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
