"""Every command checks the packages it needs before it starts, and only those; a missing, broken
or old package is one line that says what to install."""

from __future__ import annotations

import sys
import types

import numpy as np
import pytest

import scslam.runtime as runtime
from scslam.cli import build_parser, main
from scslam.errors import DependencyError
from scslam.runtime import REQUIREMENTS, check_dependencies
from scslam.trajectory import write_kitti_poses

HEAVY = ("torch", "gtsam", "open3d", "cv2", "evo")


def block(monkeypatch, *names: str) -> None:
    """Make ``import NAME`` fail as if the package were not installed."""
    for name in names:
        monkeypatch.setitem(sys.modules, name, None)


def one_line(capsys, argv: list[str]) -> str:
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def test_installed_versions_are_found():
    found = check_dependencies(HEAVY)
    assert set(found) == set(HEAVY)
    for name, version in found.items():
        assert runtime._version_tuple(version) >= runtime._version_tuple(REQUIREMENTS[name][1]), (name, version)


def test_version_parsing():
    assert runtime._version_tuple("2.13.0+cpu") == (2, 13, 0)
    assert runtime._version_tuple("v1.38.1") == (1, 38, 1)
    assert runtime._version_tuple("4.3a0") == (4, 3)
    assert runtime._version_tuple("unknown") == ()


def test_missing_package_says_what_to_pip_install(monkeypatch):
    block(monkeypatch, "gtsam")
    with pytest.raises(DependencyError) as err:
        check_dependencies(["torch", "gtsam"], "scslam run")
    assert str(err.value) == "gtsam is not installed (pip install 'gtsam>=4.2') (scslam run needs gtsam >= 4.2)"


def test_missing_system_library_says_what_to_apt_get_install(monkeypatch):
    def importer(name):
        if name == "open3d":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")
        return __import__(name)

    monkeypatch.setattr(runtime, "_import", importer)
    with pytest.raises(DependencyError, match=r"^open3d cannot be imported: the system library libusb-1\.0\.so\.0 "
                                              r"is missing \(apt-get install libusb-1\.0-0\)"):
        check_dependencies(["open3d"])

    def unknown_library(name):
        raise OSError("libfoo.so.3: cannot open shared object file: No such file or directory")

    monkeypatch.setattr(runtime, "_import", unknown_library)
    with pytest.raises(DependencyError, match="install the system package that provides libfoo.so.3"):
        check_dependencies(["gtsam"])


def test_broken_and_old_packages(monkeypatch):
    def broken(name):
        raise ImportError("numpy.core.multiarray failed to import")

    monkeypatch.setattr(runtime, "_import", broken)
    with pytest.raises(DependencyError, match=r"torch cannot be imported \(numpy.core.multiarray failed to import\); "
                                              r"reinstall it: pip install --force-reinstall 'torch>=2.1'"):
        check_dependencies(["torch"])
    monkeypatch.setattr(runtime, "_import", lambda name: types.SimpleNamespace(__version__="0.17.1"))
    with pytest.raises(DependencyError, match=r"open3d 0\.17\.1 is too old \(scslam run needs open3d >= 0\.18\): "
                                              r"pip install --upgrade 'open3d>=0\.18'"):
        check_dependencies(["open3d"], "scslam run")
    with pytest.raises(ValueError):
        check_dependencies(["not_a_requirement"])


def test_run_without_open3d_is_one_line_before_any_work(monkeypatch, capsys, tmp_path):
    def importer(name):
        if name == "open3d":
            raise ImportError("libusb-1.0.so.0: cannot open shared object file: No such file or directory")
        return __import__(name)

    monkeypatch.setattr(runtime, "_import", importer)
    out = tmp_path / "run"
    line = one_line(capsys, ["run", "--kitti-root", str(tmp_path), "--sequence", "00", "--out", str(out)])
    assert line == ("scslam run: error: open3d cannot be imported: the system library libusb-1.0.so.0 is missing "
                    "(apt-get install libusb-1.0-0) (scslam run needs open3d >= 0.18)")
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, missing",
    [
        (["run", "--sequence", "00"], "gtsam"),
        (["demo"], "torch"),
        (["weights", "inspect", "w.pth"], "torch"),
        (["infer", "--input", "x", "--weights", "w", "--out", "o"], "torch"),
        (["synth", "--out", "o", "--name", "n"], "open3d"),
        (["export", "mesh.ply", "mesh.obj"], "open3d"),
        (["compare", "runA"], "evo"),
        (["eval-odom", "--gt", "a.txt", "--est", "b.txt"], "evo"),
        (["eval-depth", "--pred", "p", "--gt", "g"], "cv2"),
        (["train", "--set", "train.dataset=synth"], "open3d"),
    ],
)
def test_each_command_checks_what_it_needs(monkeypatch, capsys, argv, missing):
    block(monkeypatch, missing)
    line = one_line(capsys, argv)
    assert line.startswith(f"scslam {argv[0]}: error: {missing} is not installed (pip install '"), line


def test_commands_that_do_not_need_the_heavy_packages_run_without_them(monkeypatch, capsys, tmp_path):
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 2, 3] = np.arange(5.0)
    write_kitti_poses(tmp_path / "a.txt", poses)
    block(monkeypatch, *HEAVY)
    assert main(["config", "show"]) == 0
    assert "data:" in capsys.readouterr().out
    # a trajectory export needs none of them either
    assert main(["export", str(tmp_path / "a.txt"), str(tmp_path / "b.txt")]) == 0
    assert (tmp_path / "b.txt").read_text() == (tmp_path / "a.txt").read_text()


def test_every_command_declares_what_it_needs():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():
        needs = p.get_default("needs")
        assert needs is not None, name
        if not callable(needs):
            assert set(needs) <= set(REQUIREMENTS), (name, needs)
    assert sub.choices["config"].get_default("needs") == ()
