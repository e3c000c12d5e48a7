"""The public API type-checks (issue 36): mypy, with the settings of ``[tool.mypy]`` in
pyproject.toml, passes on the modules a user imports, every function there annotated; so the
``py.typed`` the package ships promises types that hold."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

#: The modules of the public API: ``scslam`` and what it exports from the streaming library.
PUBLIC_API = [
    "scslam/__init__.py", "scslam/errors.py", "scslam/config", "scslam/slam/__init__.py", "scslam/slam/api.py",
    "scslam/slam/observer.py", "scslam/slam/keyframes.py", "scslam/slam/system.py", "scslam/slam/frontends.py",
    "scslam/slam/mapping.py", "scslam/slam/timing.py",
]


def mypy_settings() -> dict:
    return tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["mypy"]


def test_mypy_checks_every_public_api_module_strictly_and_no_error_is_silenced():
    settings = mypy_settings()
    assert set(PUBLIC_API) <= set(settings["files"])
    assert all((REPO / f).exists() for f in settings["files"]), settings["files"]
    assert settings["disallow_untyped_defs"] and settings["check_untyped_defs"]
    assert not settings.get("ignore_errors") and not settings.get("ignore_missing_imports")
    for override in settings.get("overrides", []):
        assert not override.get("ignore_errors"), override  # no module's errors are hidden wholesale


@pytest.mark.slow
def test_mypy_passes_on_the_public_api(pytestconfig):
    if importlib.util.find_spec("mypy") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("mypy is not installed, and CI installs the test extra (scripts/install.sh)")
        pytest.skip("mypy is not installed (pip install -e '.[test]' installs it)")
    cache = pytestconfig.cache.mkdir("mypy") if getattr(pytestconfig, "cache", None) is not None else REPO / ".mypy_cache"
    out = subprocess.run([sys.executable, "-m", "mypy", "--cache-dir", str(cache)], cwd=REPO,
                         capture_output=True, text=True, timeout=600, check=False)
    report = out.stdout + out.stderr
    assert out.returncode == 0, report[-4000:]
    assert "Success: no issues found" in report, report[-4000:]
