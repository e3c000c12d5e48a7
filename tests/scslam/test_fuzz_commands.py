"""Every command's file arguments, fuzzed: whatever a file (or folder) named on the command line
holds, or wherever an output is asked to go, ``scslam`` ends with its own one-line error (or
succeeds), never a traceback (issue 37.8).

Each file argument of each command, the others valid, gets: a missing path, an empty file,
arbitrary bytes and text (hypothesis), a folder where a file is expected and a file where a
folder is expected; each output argument a place that cannot be written (under a file, under
``/proc``). A run folder (``compare``, ``view``, ``run --config RUN/config.yaml``) gets each of its
files replaced by such content in turn. The parsers themselves are fuzzed in
``test_fuzz_parsers.py``.
"""

from __future__ import annotations

import os
import shutil
import uuid
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from scslam.cli import main

FUZZ = settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                      HealthCheck.function_scoped_fixture])

content = (st.binary(max_size=200)
           | st.text(max_size=200).map(lambda s: s.encode("utf-8", "surrogatepass"))
           | st.sampled_from([b"", b"\x89PNG\r\n\x1a\n\x00\x00", b"\xff\xd8\xff", b"0 0 0 0 0 0 0 1\n", b"{}",
                              b"- 1\n- 2\n", b"data: 3\n", b"PK\x03\x04", b"\x93NUMPY"]))

def _unwritable(w: Path, name: str) -> list[Path]:
    """Places no output can go: under a regular file, in a folder that does not exist and cannot
    be made, in a read-only folder (for root too: /proc; a folder without write permission
    besides, which root may write all the same)."""
    read_only = w / "read_only"
    if not read_only.is_dir():
        read_only.mkdir()
        read_only.chmod(0o555)
    tag = f"{name}-{uuid.uuid4().hex[:8]}"
    places = [w / "a_file" / tag, Path("/proc") / "scslam-fuzz" / tag, Path("/proc") / tag]
    return places + ([read_only / tag] if not os.access(read_only, os.W_OK) else [])


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """Valid inputs for every command: a 7-Scenes-like folder (colour, depth, poses), an image
    folder and its intrinsics, trajectories, depth folders, and a run folder of ``scslam run``."""
    w = tmp_path_factory.mktemp("world")
    (w / "a_file").write_text("a file, not a folder\n")
    rng = np.random.default_rng(0)
    seq = w / "seq"
    seq.mkdir()
    (w / "images").mkdir()
    base = cv2.resize(rng.integers(0, 256, (12, 16, 3), dtype=np.uint8), (64, 48), interpolation=cv2.INTER_LINEAR)
    for i in range(8):
        img = np.roll(base, 2 * i, axis=1)
        assert cv2.imwrite(str(seq / f"frame-{i:06d}.color.png"), img)
        assert cv2.imwrite(str(w / "images" / f"{i:06d}.png"), img)
        assert cv2.imwrite(str(seq / f"frame-{i:06d}.depth.png"), np.full((48, 64), 2000, np.uint16))
        (seq / f"frame-{i:06d}.pose.txt").write_text(f"1 0 0 {0.02 * i}\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (w / "cam.yaml").write_text("fx: 60\nfy: 60\ncx: 32\ncy: 24\n")
    (w / "gt.tum").write_text("".join(f"{i / 30} {0.02 * i} 0 0 0 0 0 1\n" for i in range(8)))
    (w / "gt.txt").write_text("".join(f"1 0 0 {0.02 * i} 0 1 0 0 0 0 1 0\n" for i in range(8)))
    (w / "times.txt").write_text("".join(f"{i / 30}\n" for i in range(8)))
    for d in ("pred", "gtdepth"):
        (w / d).mkdir()
    for i in range(2):
        np.save(w / "pred" / f"{i:04d}.npy", np.full((48, 64), 1.0, np.float32))
        gt = np.zeros((40, 132), np.uint16)
        gt[::3, ::3] = 2560
        assert cv2.imwrite(str(w / "gtdepth" / f"{i:04d}.png"), gt)
    code = main(["run", "--input", str(seq), "--set", "run.front_end=ground_truth", "--set", "data.width=64",
                 "--set", "data.height=48", "--out", str(w / "run"), "-q"])
    assert code == 0 and (w / "run" / "trajectory_opt.tum").is_file()
    return w


def _expect_no_traceback(argv: list[str], capsys) -> int:
    """Run the command in this process: an exception other than argparse's exit fails the test;
    a failure is one line ``scslam ...: error: ...`` (argparse: ``scslam ...: error: ...`` too)."""
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse refusing an argument: its usage and one error line
        code = exc.code
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    if code != 0:
        last = err.strip().splitlines()[-1] if err.strip() else ""
        assert last.startswith("scslam") and ": error: " in last, (argv, err)
    return code


def _fresh(w: Path, name: str) -> Path:
    d = w / "cases" / uuid.uuid4().hex[:8]
    d.mkdir(parents=True)
    return d / name


#: (command id, file argument, what it names, argv with {X} for the fuzzed path).
CASES = [
    ("config", "--config", "file", ["config", "show", "--config", "{X}"]),
    ("eval-odom", "--gt", "file", ["eval-odom", "--gt", "{X}", "--est", "{w}/gt.tum"]),
    ("eval-odom", "--est", "file", ["eval-odom", "--gt", "{w}/gt.tum", "--est", "{X}"]),
    ("eval-odom", "--est.txt", "file.txt", ["eval-odom", "--gt", "{w}/gt.txt", "--est", "{X}"]),
    ("eval-depth", "--pred", "dir.npy", ["eval-depth", "--pred", "{X}", "--gt", "{w}/gtdepth"]),
    ("eval-depth", "--gt", "dir.png", ["eval-depth", "--pred", "{w}/pred", "--gt", "{X}"]),
    ("eval-depth", "--gt.npy", "dir.npy", ["eval-depth", "--pred", "{w}/pred", "--gt", "{X}"]),
    ("export", "src", "file.txt", ["export", "{X}", "{out}/out.tum"]),
    ("export", "src.tum", "file.tum", ["export", "{X}", "{out}/out.txt"]),
    ("export", "src.ply", "file.ply", ["export", "{X}", "{out}/out.xyz"]),
    ("export", "--timestamps", "file", ["export", "{w}/gt.txt", "{out}/out.tum", "--timestamps", "{X}"]),
    ("compare", "--gt", "file", ["compare", "{w}/run", "--gt", "{X}"]),
    ("infer", "--input", "file.png", ["infer", "--input", "{X}", "--weights", "{shipped}", "--out", "{out}/d"]),
    ("infer", "--input.dir", "dir.png", ["infer", "--input", "{X}", "--weights", "{shipped}", "--out", "{out}/d"]),
    ("infer", "--input.video", "file.mp4", ["infer", "--input", "{X}", "--weights", "{shipped}", "--out", "{out}/d"]),
    ("infer", "--weights", "file.pth", ["infer", "--input", "{w}/images", "--weights", "{X}", "--out", "{out}/d"]),
    ("weights", "inspect", "file.pth", ["weights", "inspect", "{X}"]),
    ("weights", "export", "file.pth", ["weights", "export", "{X}", "--out", "{out}/w.pth"]),
    ("run", "--input", "dir.png", ["run", "--input", "{X}", "--intrinsics", "{w}/cam.yaml", "--out", "{out}/r"]),
    ("run", "--input.video", "file.mp4", ["run", "--input", "{X}", "--intrinsics", "{w}/cam.yaml", "--out", "{out}/r"]),
    ("run", "--intrinsics", "file.yaml", ["run", "--input", "{w}/images", "--intrinsics", "{X}", "--out", "{out}/r"]),
    ("run", "--weights", "file.pth", ["run", "--input", "{w}/images", "--intrinsics", "{w}/cam.yaml", "--weights", "{X}",
                                      "--out", "{out}/r"]),
    ("run", "--pose-weights", "file.pth", ["run", "--input", "{w}/images", "--intrinsics", "{w}/cam.yaml",
                                           "--pose-weights", "{X}", "--out", "{out}/r"]),
    ("run", "data.timestamps", "file.txt", ["run", "--input", "{w}/images", "--intrinsics", "{w}/cam.yaml", "--set",
                                            "data.timestamps={X}", "--out", "{out}/r"]),
    ("run", "--config", "file.yaml", ["run", "--config", "{X}", "--input", "{w}/images", "--intrinsics", "{w}/cam.yaml",
                                      "--out", "{out}/r"]),
    ("run", "--kitti-root", "dir.txt", ["run", "--sequence", "00", "--kitti-root", "{X}", "--out", "{out}/r"]),
    ("adapt", "source", "dir.png", ["adapt", "{X}", "--intrinsics", "{w}/cam.yaml", "--out", "{out}/a.pth"]),
    ("adapt", "--weights", "file.pth", ["adapt", "{w}/seq", "--weights", "{X}", "--out", "{out}/a.pth"]),
    ("synth", "--trajectory", "file.txt", ["synth", "--trajectory", "{X}", "--out", "{out}/s", "--name", "s",
                                           "--frames", "2", "--size", "64x32"]),
    ("prepare", "--root", "dir.txt", ["prepare", "kitti_odometry", "--root", "{X}", "--out", "{out}/p",
                                      "--sequences", "00"]),
    ("train", "--pretrained-encoder", "file.pth", ["train", "--pretrained-encoder", "{X}", "--set", "output.dir={out}",
                                                   "--set", "train.dataset=7scenes", "--set", "train.root={w}",
                                                   "--set", "train.train_sequences=[seq]", "--set", "train.epochs=1",
                                                   "--set", "train.width=64", "--set", "train.height=32"]),
    ("view", "run_dir", "dir.txt", ["view", "{X}", "--record", "{out}/v.rrd"]),
]

#: (command id, output argument, argv with {X} for the output path).
OUTPUTS = [
    ("eval-odom", "--out", ["eval-odom", "--gt", "{w}/gt.tum", "--est", "{w}/gt.tum", "--out", "{X}"]),
    ("eval-depth", "--out", ["eval-depth", "--pred", "{w}/pred", "--gt", "{w}/gtdepth", "--out", "{X}"]),
    ("export", "dst", ["export", "{w}/gt.txt", "{X}.tum"]),
    ("export", "dst.ply", ["export", "{w}/run/cloud.ply", "{X}.xyz"]),
    ("compare", "--out", ["compare", "{w}/run", "--out", "{X}"]),
    ("infer", "--out", ["infer", "--input", "{w}/images", "--weights", "{shipped}", "--out", "{X}"]),
    ("weights", "--out", ["weights", "export", "{shipped}", "--out", "{X}.pth"]),
    ("run", "--out", ["run", "--input", "{w}/seq", "--set", "run.front_end=ground_truth", "--out", "{X}"]),
    ("run", "--record", ["run", "--input", "{w}/seq", "--set", "run.front_end=ground_truth", "--out", "{out}/r",
                         "--record", "{X}.rrd"]),
    ("view", "--record", ["view", "{w}/run", "--record", "{X}.rrd"]),
    ("synth", "--out", ["synth", "--out", "{X}", "--name", "s", "--frames", "2", "--size", "64x32"]),
    ("adapt", "--out", ["adapt", "{w}/seq", "--out", "{X}.pth", "--steps", "1"]),
]


def _argv(template: list[str], w: Path, x: Path | str, out: Path) -> list[str]:
    from scslam.config import SHIPPED_WEIGHTS

    return [t.replace("{X}", str(x)).replace("{w}", str(w)).replace("{out}", str(out))
            .replace("{shipped}", str(SHIPPED_WEIGHTS)) for t in template]


def _bad_paths(w: Path, kind: str, data: bytes) -> list[Path]:
    """What a file or folder argument is fuzzed with: ``data`` in a file of the right name, an
    empty one, a missing path, and the other of file / folder."""
    is_dir, _, suffix = kind.partition(".")
    suffix = f".{suffix}" if suffix else ""
    missing = _fresh(w, f"missing{suffix}")
    if is_dir == "dir":
        folder = _fresh(w, "folder")
        folder.mkdir()
        (folder / f"000000{suffix}").write_bytes(data)
        (folder / f"frame-000000.color{suffix}").write_bytes(data)
        (folder / "sequences").mkdir()
        (folder / "sequences" / "00").mkdir()
        (folder / "sequences" / "00" / "calib.txt").write_bytes(data)
        (folder / "config.yaml").write_bytes(data)
        empty = _fresh(w, "empty")
        empty.mkdir()
        not_dir = _fresh(w, f"file{suffix}")
        not_dir.write_bytes(data)
        return [folder, empty, missing, not_dir]
    file = _fresh(w, f"fuzzed{suffix}")
    file.write_bytes(data)
    empty = _fresh(w, f"empty{suffix}")
    empty.write_bytes(b"")
    folder = _fresh(w, f"folder{suffix}")
    folder.mkdir()
    return [file, empty, missing, folder]


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES, ids=[f"{c[0]} {c[1]}" for c in CASES])
@FUZZ
@given(data=content)
def test_a_file_argument_holding_anything_is_a_one_line_error(world, case, data, capsys):
    _, _, kind, template = case
    for bad in _bad_paths(world, kind, data):
        out = _fresh(world, "out")
        out.mkdir()
        _expect_no_traceback(_argv(template, world, bad, out), capsys)


@pytest.mark.slow
@pytest.mark.parametrize("case", OUTPUTS, ids=[f"{c[0]} {c[1]}" for c in OUTPUTS])
def test_an_output_that_cannot_be_written_is_a_one_line_error(world, case, capsys):
    _, _, template = case
    for bad in _unwritable(world, "x"):
        out = _fresh(world, "out")
        out.mkdir()
        code = _expect_no_traceback(_argv(template, world, bad, out), capsys)
        assert code != 0


RUN_FILES = ["config.yaml", "trajectory_f2f.txt", "trajectory_opt.txt", "trajectory_f2f.tum", "trajectory_opt.tum",
             "ground_truth.txt", "metrics.json", "keyframes.json", "loops.json", "mesh.ply", "cloud.ply"]


#: the run files fuzzed in the quick subset too; the rest are slow (each costs ~2 s)
QUICK_RUN_FILES = ("config.yaml", "keyframes.json")


@pytest.mark.parametrize("name", [n if n in QUICK_RUN_FILES else pytest.param(n, marks=pytest.mark.slow) for n in RUN_FILES])
@FUZZ
@given(data=content)
def test_a_run_folder_holding_anything_is_a_one_line_error(world, name, data, capsys):
    run = _fresh(world, "run")
    shutil.copytree(world / "run", run)
    (run / name).write_bytes(data)
    out = _fresh(world, "out")
    out.mkdir()
    _expect_no_traceback(["compare", run, world / "run"], capsys)
    _expect_no_traceback(["view", run, "--record", out / "v.rrd", "--no-images"], capsys)
    _expect_no_traceback(["export", run / name, out / ("x.tum" if name.endswith(".txt") else "x.txt")], capsys)
