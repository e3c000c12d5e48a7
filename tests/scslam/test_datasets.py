"""The Sequence interface: indexing, lazy views (subsequence, slices), open_sequence / open_from_config."""

from __future__ import annotations

import inspect
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from scslam.datasets import KINDS, Frame, Sequence, SubSequence, open_from_config, open_sequence, subsequence
from scslam.datasets.base import check_size
from scslam.errors import DatasetError


class Counting(Sequence):
    """An in-memory sequence that records which frames were loaded."""

    def __init__(self, n: int = 10):
        self.name = "counting"
        self.n = n
        self.loaded: list[int] = []

    def __len__(self) -> int:
        return self.n

    def _load(self, i: int) -> Frame:
        self.loaded.append(i)
        pose = np.eye(4)
        pose[0, 3] = i
        return Frame(i, f"{i:03d}", np.full((2, 3, 3), i, np.uint8), i * 0.5, self.K, pose)

    @property
    def K(self) -> np.ndarray:
        return np.eye(3)

    @property
    def image_size(self) -> tuple[int, int]:
        return (3, 2)

    @property
    def timestamps(self) -> np.ndarray:
        return np.arange(self.n) * 0.5

    @property
    def gt_poses(self):
        return np.stack([self._load(i).pose for i in range(self.n)])


def test_indexing():
    seq = Counting(5)
    assert seq[-1].index == 4 and seq[np.int64(2)].index == 2
    with pytest.raises(IndexError):
        seq[5]
    with pytest.raises(IndexError):
        seq[-6]
    with pytest.raises(TypeError):
        seq["1"]
    assert repr(seq) == "Counting('counting', 5 frames, 3x2)"


def test_iteration_is_a_generator_that_loads_on_demand():
    seq = Counting(5)
    it = iter(seq)
    assert inspect.isgenerator(it) and seq.loaded == []
    next(it)
    next(it)
    assert seq.loaded == [0, 1]


def test_subsequence_start_stride_max():
    seq = Counting(10)
    sub = subsequence(seq, start=2, stride=3, max_frames=0)
    assert isinstance(sub, SubSequence) and seq.loaded == []  # building the view reads nothing
    assert len(sub) == 3
    frames = list(sub)
    assert [f.index for f in frames] == [2, 5, 8] and seq.loaded == [2, 5, 8]
    np.testing.assert_allclose(sub.timestamps, [1.0, 2.5, 4.0])
    np.testing.assert_allclose(sub.gt_poses[:, 0, 3], [2, 5, 8])
    assert sub.K.shape == (3, 3) and sub.image_size == (3, 2) and sub.name == "counting"
    assert [f.index for f in subsequence(seq, 1, 2, 2)] == [1, 3]
    assert len(subsequence(seq, 9, 5, 100)) == 1
    assert sub[-1].index == 8
    assert subsequence(seq) is seq
    # views of views
    assert [f.index for f in subsequence(sub, 1, 1, 0)] == [5, 8]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(start=10), r"data\.start: 10 is outside"),
        (dict(start=-1), r"data\.start: -1 is outside"),
        (dict(stride=0), r"data\.stride"),
        (dict(max_frames=-2), r"data\.max_frames"),
    ],
)
def test_subsequence_errors(kwargs, message):
    with pytest.raises(DatasetError, match=message):
        subsequence(Counting(10), **kwargs)


def test_slicing_returns_a_lazy_view():
    seq = Counting(10)
    view = seq[8:2:-2]
    assert seq.loaded == [] and [f.index for f in view] == [8, 6, 4]


def test_check_size():
    assert check_size(None) is None and check_size((0, 0)) is None
    assert check_size((416, 128)) == (416, 128)
    for bad in [(0, 128), (416, -1), (4.5, 3), "416x128", (1, 2, 3)]:
        with pytest.raises(DatasetError, match="size"):
            check_size(bad)


def test_open_sequence_unknown_kind_lists_valid_ones():
    with pytest.raises(
        DatasetError, match="unknown dataset kind 'tum'.*kitti_odometry, kitti_raw, folder, video, 7scenes"
    ):
        open_sequence("tum", root="x")
    assert KINDS == ("kitti_odometry", "kitti_raw", "folder", "video", "7scenes")


def test_open_sequence_requires_root():
    with pytest.raises(DatasetError, match=r"data\.root"):
        open_sequence("folder", root="")


def test_open_from_config(tmp_path):
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(6):
        cv2.imwrite(str(folder / f"{i:04d}.png"), np.full((20, 40, 3), i, np.uint8))
    (tmp_path / "cam.yaml").write_text("fx: 30\nfy: 30\ncx: 19.5\ncy: 9.5\n")
    data = SimpleNamespace(
        kind="folder",
        root=str(folder),
        sequence="09",
        camera=2,
        width=20,
        height=10,
        intrinsics=str(tmp_path / "cam.yaml"),
        start=1,
        stride=2,
        max_frames=2,
    )
    seq = open_from_config(data)
    assert [f.name for f in seq] == ["0001", "0003"]
    assert seq[0].image.shape == (10, 20, 3)
    np.testing.assert_allclose(seq.K, [[15, 0, 9.5], [0, 15, 4.5], [0, 0, 1]])
    data.width, data.height, data.max_frames = 0, 0, 0
    native = open_from_config(data)
    assert native.image_size == (40, 20) and len(native) == 3
    data.height = 64  # width 0: from the input's 2:1 aspect, a multiple of 32
    auto = open_from_config(data)
    assert auto.image_size == (128, 64) and auto[0].image.shape == (64, 128, 3)
    data.height = -1
    with pytest.raises(DatasetError, match=r"data\.width/data\.height"):
        open_from_config(data)


@pytest.mark.parametrize("native, width, height, expected", [
    ((640, 480), 0, 128, (160, 128)),     # a 4:3 Kinect: near 4:3, not squashed to 416x128
    ((540, 360), 0, 128, (192, 128)),     # 3:2 HoloLens
    ((1226, 370), 0, 128, (416, 128)),    # KITTI odometry: today's 416x128
    ((1920, 1080), 0, 128, (224, 128)),   # 16:9
    ((640, 480), 320, 0, (320, 256)),     # the height from the width
    ((100, 1000), 0, 128, (64, 128)),     # at least 64
    ((640, 480), 0, 0, None),             # native
    ((640, 480), 200, 100, (200, 100)),   # as given
])
def test_size_for_aspect(native, width, height, expected):
    from scslam.datasets import size_for_aspect

    assert size_for_aspect(native, width, height) == expected
