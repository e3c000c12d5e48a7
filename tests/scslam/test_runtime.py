import pytest
import torch

from scslam.errors import ConfigError
from scslam.runtime import resolve_device, seed_everything, set_threads


def test_auto_resolves_to_an_available_device():
    dev = resolve_device("auto")
    assert dev in ("cpu", "cuda", "mps")
    torch.zeros(1, device=dev)


def test_bad_device_names():
    with pytest.raises(ConfigError, match="runtime.device"):
        resolve_device("tpu-ish")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="sees no CUDA GPU"):
            resolve_device("cuda")


def test_seed_repeats():
    seed_everything(5)
    a = torch.rand(3)
    seed_everything(5)
    assert torch.equal(a, torch.rand(3))


def test_negative_threads():
    with pytest.raises(ConfigError, match="runtime.threads"):
        set_threads(-1)
