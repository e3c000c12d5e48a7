"""scslam installs like a library: a wheel built from the checkout, installed into a fresh virtual
environment outside it, runs ``scslam demo`` with the weights it carries; ``pip install .`` (not
editable) installs the same package data."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def run(cmd: list[str], cwd: Path, env: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{out.stdout[-3000:]}\n{out.stderr[-3000:]}"
    return out


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    """A copy of the working tree: setuptools builds in the source's build/, where files of
    packages since renamed or removed would stay and go into what it builds."""
    source = tmp_path_factory.mktemp("source") / "scslam"
    shutil.copytree(REPO, source, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", ".venv", "build", "dist", "runs", "*.egg-info", "__pycache__", ".pytest_cache", ".mypy_cache"))
    return source


@pytest.fixture(scope="module")
def wheel(source, tmp_path_factory) -> Path:
    """The wheel of the checkout (built without build isolation: the registry is not needed)."""
    folder = tmp_path_factory.mktemp("wheel")
    run([sys.executable, "-m", "pip", "wheel", str(source), "--no-deps", "--no-build-isolation", "-q", "-w", str(folder)],
        cwd=folder)
    (whl,) = folder.glob("scslam-*.whl")
    return whl


@pytest.mark.slow
def test_the_wheel_carries_the_shipped_weights_the_reference_config_and_its_type_marker(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        info = {n: z.getinfo(n).file_size for n in names}
    assert info.get("scslam/weights/scslam-synth-r18-224x64.pth", 0) == (REPO / "weights" / "scslam-synth-r18-224x64.pth").stat().st_size
    assert info.get("scslam/config/default.yaml", 0) == (REPO / "configs" / "default.yaml").stat().st_size
    assert "scslam/py.typed" in names
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert tops <= {"scslam", "frontend", "backend", "scslam_common"}, tops


def fresh_venv(folder: Path) -> tuple[Path, Path]:
    """``(python, site-packages)`` of a new venv in ``folder`` whose dependencies come from this
    environment's site-packages through a ``.pth`` file, so nothing is downloaded."""
    venv = folder / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=folder)
    py = venv / "bin" / "python"
    site = Path(run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=folder)
                .stdout.strip())
    here = Path(sysconfig.get_paths()["purelib"])
    # the dependencies, but not this checkout's editable scslam (its finder is a .pth in `here`,
    # and .pth files of a folder named in a .pth are not read)
    (site / "deps.pth").write_text(f"{here}\n")
    return py, site


def installed_files(py: Path, site: Path, work: Path, env: dict) -> None:
    """scslam imports from the venv, and finds its shipped weights and reference config there."""
    where = run([str(py), "-c", "import scslam, scslam.config as c; print(scslam.__file__); print(c.SHIPPED_WEIGHTS); "
                 "print(c.DEFAULT_YAML)"], cwd=work, env=env).stdout.split()
    assert all(Path(p).is_relative_to(site) and Path(p).is_file() for p in where), where


@pytest.mark.slow
def test_pip_install_dot_installs_the_weights_and_the_config(source, tmp_path):
    """``pip install .`` (a regular install, not editable) of the checkout into a fresh venv: the
    package data is there, read from outside the checkout."""
    py, site = fresh_venv(tmp_path)
    run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-build-isolation",
         "--no-index", "-q", "."], cwd=source)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    installed_files(py, site, work, env)


@pytest.mark.slow
def test_an_installed_wheel_runs_the_demo_outside_the_checkout(wheel, tmp_path):
    """A fresh venv with the wheel installed; the demo runs from a folder outside the checkout,
    imports scslam from the venv and finds the shipped weights there."""
    py, site = fresh_venv(tmp_path)
    venv = py.parent.parent
    run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q", str(wheel)],
        cwd=tmp_path)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    installed_files(py, site, work, env)
    run([str(venv / "bin" / "scslam"), "demo", "-q", "--frames", "120", "--out", "demo"], cwd=work, env=env)
    metrics = json.loads((work / "demo" / "run" / "metrics.json").read_text())
    assert Path(metrics["run"]["weights"]).is_relative_to(site)
    assert metrics["trajectories"]["optimised"]["ate"]["rmse"] > 0
