"""The run folder's partial trajectory: rewritten whole, formatted only where new."""

import numpy as np

from scslam.app.outputs import PARTIAL_FILES
from scslam.app.run_folder import PartialTrajectory
from scslam.trajectory import read_kitti_poses, read_tum, write_kitti_poses, write_tum


def _poses(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        q = rng.normal(size=4)
        x, y, z, w = q / np.linalg.norm(q)
        T = np.eye(4)
        T[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
        T[:3, 3] = rng.normal(scale=10.0, size=3)
        out.append(T)
    return out


def test_partial_trajectory_written_in_steps_equals_one_whole_write(tmp_path):
    stamps = 0.1 * np.arange(40) + 3.0
    f2f, positions = _poses(30), [0, 1, 2, 4, 5, 7] + list(range(8, 32))  # frames 3 and 6 skipped
    partial = PartialTrajectory(tmp_path / "steps", stamps, every=7)
    (tmp_path / "steps").mkdir()
    written = []
    for n in range(1, 31):
        if partial.due(n):
            partial.write(f2f[:n], positions[:n + 2])  # positions may run ahead of the poses
            written.append(partial.rows)
    partial.write(f2f, positions)
    assert written == [7, 14, 21, 28] and partial.rows == 30
    (tmp_path / "whole").mkdir()
    write_kitti_poses(tmp_path / "whole" / PARTIAL_FILES[0], np.stack(f2f))
    write_tum(tmp_path / "whole" / PARTIAL_FILES[1], stamps[positions], np.stack(f2f))
    for name in PARTIAL_FILES:
        assert (tmp_path / "steps" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes()
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "steps" / PARTIAL_FILES[0]), np.stack(f2f), atol=1e-8)
    t, P = read_tum(tmp_path / "steps" / PARTIAL_FILES[1])
    np.testing.assert_allclose(t, stamps[positions], atol=1e-6)
    np.testing.assert_allclose(P, np.stack(f2f), atol=1e-6)


def test_partial_trajectory_of_fewer_frames_than_before_is_formatted_again(tmp_path):
    stamps = np.arange(10.0)
    first, second = _poses(6, seed=1), _poses(3, seed=2)
    partial = PartialTrajectory(tmp_path, stamps, every=1)
    partial.write(first, list(range(6)))
    partial.write(second, list(range(3)))  # not a continuation of the first: written from scratch
    assert partial.rows == 3
    np.testing.assert_allclose(read_kitti_poses(tmp_path / PARTIAL_FILES[0]), np.stack(second), atol=1e-8)
    partial.remove()
    assert not any((tmp_path / name).exists() for name in PARTIAL_FILES) and partial.rows == 0
