"""Run-time settings resolved once, at the edge: the packages a command needs, device, threads
and seeds."""

from __future__ import annotations

import importlib
import random
import re
from collections.abc import Callable, Iterable
from importlib import metadata
from types import ModuleType

import numpy as np

from scslam.errors import ConfigError, DependencyError

#: Module -> (pip distribution, minimum version), as pyproject.toml requires them.
REQUIREMENTS: dict[str, tuple[str, str]] = {
    "torch": ("torch", "2.1"),
    "gtsam": ("gtsam", "4.2"),
    "open3d": ("open3d", "0.18"),
    "cv2": ("opencv-python-headless", "4.8"),
    "evo": ("evo", "1.25"),
}

#: Shared libraries the binary wheels load -> the Debian/Ubuntu package that provides them.
SYSTEM_PACKAGES: dict[str, str] = {
    "libusb-1.0.so.0": "libusb-1.0-0",
    "libGL.so.1": "libgl1",
    "libEGL.so.1": "libegl1",
    "libGLX.so.0": "libglx0",
    "libGLdispatch.so.0": "libglvnd0",
    "libX11.so.6": "libx11-6",
    "libgomp.so.1": "libgomp1",
    "libglib-2.0.so.0": "libglib2.0-0",
}

_SHARED_LIBRARY = re.compile(r"(lib[A-Za-z0-9_.+-]*?\.so(?:\.[0-9]+)*)")


def _version_tuple(text: str) -> tuple[int, ...]:
    """``"2.13.0+cpu"`` -> ``(2, 13, 0)``; ``"v1.38.1"`` -> ``(1, 38, 1)``; ``()`` when unreadable."""
    m = re.match(r"\s*v?(\d+(?:\.\d+)*)", str(text))
    return tuple(int(v) for v in m.group(1).split(".")) if m else ()


def module_version(module: ModuleType, dist: str) -> str | None:
    """The version of an imported module: its ``__version__``, else its distribution's metadata."""
    version = getattr(module, "__version__", None)
    if isinstance(version, str) and _version_tuple(version):
        return version
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def _import_problem(name: str, dist: str, minimum: str, exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    lib = _SHARED_LIBRARY.search(text)
    if lib and ("cannot open shared object" in text or "No such file" in text or "not found" in text):
        soname = lib.group(1)
        package = SYSTEM_PACKAGES.get(soname)
        how = f"apt-get install {package}" if package else f"install the system package that provides {soname}"
        return f"{name} cannot be imported: the system library {soname} is missing ({how})"
    if isinstance(exc, ModuleNotFoundError) and (exc.name or "").split(".")[0] == name:
        return f"{name} is not installed (pip install '{dist}>={minimum}')"
    return f"{name} cannot be imported ({text}); reinstall it: pip install --force-reinstall '{dist}>={minimum}'"


#: The importer :func:`check_dependencies` uses (tests replace it).
_import: Callable[[str], ModuleType] = importlib.import_module


def check_dependencies(modules: Iterable[str], command: str = "") -> dict[str, str | None]:
    """Import each module of :data:`REQUIREMENTS` named in ``modules`` and check its version.

    Args:
        modules: module names (``"torch"``, ``"gtsam"``, ``"open3d"``, ``"cv2"``, ``"evo"``).
        command: the command that needs them, named in the message.

    Returns:
        ``{module: version or None}`` (None when the version cannot be read; not an error).

    Raises:
        DependencyError: a module is missing, cannot be imported (e.g. open3d without the
            ``libusb-1.0-0`` system package) or older than its minimum; the message says what
            to install.
    """
    found: dict[str, str | None] = {}
    for name in modules:
        if name not in REQUIREMENTS:
            raise ValueError(f"unknown requirement {name!r}")  # a bug of the caller, not the user's
        dist, minimum = REQUIREMENTS[name]
        needed_by = f" ({command} needs {name} >= {minimum})" if command else ""
        try:
            module = _import(name)
        except (ImportError, OSError) as exc:
            raise DependencyError(_import_problem(name, dist, minimum, exc) + needed_by) from None
        version = module_version(module, dist)
        if version is not None and _version_tuple(version) < _version_tuple(minimum):
            raise DependencyError(
                f"{name} {version} is too old{needed_by or f' (needs >= {minimum})'}: "
                f"pip install --upgrade '{dist}>={minimum}'"
            )
        found[name] = version
    return found


def resolve_device(name: str) -> str:
    """Turn ``auto`` into ``cuda`` when a GPU is present (else ``cpu``); check other names.

    Returns a string suitable for ``torch.device``.
    """
    import torch

    name = (name or "auto").strip().lower()
    if name == "auto":
        if torch.cuda.is_available():
            return "cuda"
        if getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            return "mps"
        return "cpu"
    try:
        dev = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"runtime.device: expected auto, cpu, cuda, cuda:N or mps, got {name!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"runtime.device: {name} requested but torch {torch.__version__} sees no CUDA GPU")
    if dev.type == "cuda" and dev.index is not None and dev.index >= torch.cuda.device_count():
        raise ConfigError(f"runtime.device: {name} requested but only {torch.cuda.device_count()} GPU(s) exist")
    return str(dev)


def seed_everything(seed: int) -> None:
    """Seed Python's, numpy's and torch's generators."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def set_threads(threads: int) -> None:
    """Set torch's CPU thread count (0 keeps torch's default)."""
    if threads < 0:
        raise ConfigError(f"runtime.threads: expected 0 or a positive number, got {threads}")
    if threads:
        import torch

        torch.set_num_threads(threads)


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``; else the platform's), for benchmark figures."""
    from pathlib import Path

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or "unknown CPU"
