"""The README's Python API example runs as written (on a few frames the test provides, as the
README says the user does: ``frames`` of ``(t, image)`` and the intrinsics ``K``)."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
WEIGHTS = REPO / "weights" / "scslam-synth-r18-224x64.pth"
W, H = 224, 64


def python_api_block() -> str:
    """The one ```python block of the README's ``## Python API`` section."""
    text = (REPO / "README.md").read_text()
    section = re.search(r"^## Python API\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    assert section, "README.md has no '## Python API' section"
    blocks = re.findall(r"^```python\n(.*?)^```", section.group(1), re.M | re.S)
    assert len(blocks) == 1, f"expected one python block in '## Python API', found {len(blocks)}"
    return blocks[0]


def street_frames(n: int = 8) -> list[tuple[float, np.ndarray]]:
    """``n`` frames of ``(t, (H, W, 3) uint8)``: a textured scene sliding sideways."""
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, (H, W + 4 * n, 3), dtype=np.uint8)
    return [(0.1 * i, np.ascontiguousarray(texture[:, 4 * i: 4 * i + W])) for i in range(n)]


@pytest.mark.skipif(not WEIGHTS.is_file(), reason=f"{WEIGHTS.name}: shipped weights not in this checkout")
def test_the_python_api_example_runs(tmp_path, monkeypatch, capsys):
    import open3d as o3d

    # run as written, in a fresh folder that has the repository's weights/ beside it
    (tmp_path / "weights").symlink_to(REPO / "weights", target_is_directory=True)
    monkeypatch.chdir(tmp_path)
    code = python_api_block()
    K = np.array([[120.0, 0.0, W / 2], [0.0, 120.0, H / 2], [0.0, 0.0, 1.0]])
    namespace = {"frames": street_frames(), "K": K}
    exec(compile(code, "README.md: ## Python API", "exec"), namespace)
    result = namespace["result"]
    assert result.opt.shape == result.f2f.shape == (8, 4, 4) and len(result.timestamps) == 8
    printed = [line for line in capsys.readouterr().out.splitlines() if " s  at [" in line]
    assert [float(line.split()[0]) for line in printed] == pytest.approx([t for t, _ in street_frames()])
    assert sum(line.endswith("keyframe") for line in printed) == len(result.keyframes)
    assert namespace["live"].shape == (8, 4, 4)
    assert isinstance(namespace["mesh"], o3d.geometry.TriangleMesh)
    written = [p.parent for p in tmp_path.rglob("trajectory_opt.txt")]
    assert len(written) == 1, "the example saves the result once"
    for name in ("trajectory_opt.txt", "trajectory_f2f.tum", "keyframes.json", "loops.json", "mesh.ply", "cloud.ply"):
        assert (written[0] / name).is_file(), name


def test_the_rerun_versions_the_docs_name_are_those_the_installer_takes():
    """Issue 37.12: the README said rerun-sdk 0.41 (whose usage-data switch was checked) while the
    installer took the newest. The viz extra stops at the newest version checked, and the README,
    docs/running.md and the installed SDK agree with it."""
    pyproject = (REPO / "pyproject.toml").read_text()
    spec = re.search(r'^viz = \["rerun-sdk>=0\.(\d+),<0\.(\d+)"\]', pyproject, re.M)
    assert spec, "the viz extra gives no upper bound on rerun-sdk: the installer takes versions nobody checked"
    newest = f"0.{int(spec.group(2)) - 1}"
    for doc in ("README.md", "docs/running.md"):
        text = " ".join((REPO / doc).read_text().split())
        assert re.search(rf"rerun-sdk.{{0,60}}?{re.escape(newest)}", text), f"{doc} does not name rerun-sdk {newest}"
    try:
        import rerun
    except ImportError:
        return
    minor = int(rerun.__version__.split(".")[1])
    assert int(spec.group(1)) <= minor < int(spec.group(2)), f"installed rerun-sdk {rerun.__version__} is outside the extra"
