"""played_back (a sequence forwards then backwards) and Frame.full_image (the input's own frame
beside the resized one), on the shared 7-Scenes frames."""

from __future__ import annotations

import numpy as np
import pytest

from scslam.datasets import open_sequence, played_back
from scslam.errors import DatasetError


@pytest.fixture(scope="module")
def kitchen(shared_data):
    return open_sequence("7scenes", root=shared_data / "7scenes_redkitchen", size=(160, 128), max_frames=5)


def test_played_back_mirrors_the_sequence(kitchen):
    seq = played_back(kitchen)
    assert len(seq) == 9
    assert [seq[p].index for p in range(9)] == [0, 1, 2, 3, 4, 3, 2, 1, 0]
    assert np.all(np.diff(seq.timestamps) > 0)
    assert [f.timestamp for f in seq] == list(seq.timestamps)
    np.testing.assert_array_equal(seq.gt_poses[6], kitchen.gt_poses[2])
    np.testing.assert_array_equal(seq[6].image, kitchen[2].image)
    assert seq.image_size == kitchen.image_size
    with pytest.raises(DatasetError, match="at least 2"):
        played_back(kitchen[:1])


def test_full_image_beside_the_resized_one(kitchen, shared_data):
    frame = kitchen[0]
    assert frame.image.shape == (128, 160, 3)
    assert frame.full_image.shape == (480, 640, 3) and frame.full_image.dtype == np.uint8
    native = open_sequence("7scenes", root=shared_data / "7scenes_redkitchen", max_frames=1)[0]
    assert native.full_image is None  # read at its own size: the image is the full one
    np.testing.assert_array_equal(frame.full_image, native.image)
