"""frontend.losses on a rendered street (scslam.synth) with exact depth, poses and a moving car.

The self-discovered mask ``M = 1 - D_diff`` should single out the moving car. Measured on this
pair: ``D_diff`` ranks moving pixels above static ones with ROC AUC ~0.98, mean ``M`` is ~0.69 on
the car against ~0.98 on static pixels, and ~64% of the pixels with the highest ``D_diff``
(as many as the car covers) are car pixels. ``M`` rarely drops below 0.5 on the car (a depth
ratio of 3 is needed), so the threshold ``M < 0.5`` alone finds only a small part of it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from frontend.losses import LossConfig, pairwise_loss

pytest.importorskip("open3d")

PAIR = (18, 21)  # an oncoming car passes on the left, 0.3 s apart


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tests/conftest.py


@pytest.fixture(scope="module")
def street():
    from scslam.synth import SyntheticSequence

    seq = SyntheticSequence("straight", frames=80, size=(208, 64), moving_objects=3, seed=1)
    i, j = PAIR
    fi, fj = seq.render(i), seq.render(j)
    poses = seq.poses
    T = torch.as_tensor(np.linalg.inv(poses[j]) @ poses[i])[None]

    def img(a):
        return (torch.as_tensor(a).permute(2, 0, 1)[None].double() / 255 - 0.45) / 0.225

    def depth(d):
        d = d.astype(np.float64).copy()
        d[d <= 0] = 1000.0  # sky: far away
        return torch.as_tensor(d)[None, None]

    return dict(tgt=img(fi.image), ref=img(fj.image), d_tgt=depth(fi.depth), d_ref=depth(fj.depth),
                T=T, K=torch.as_tensor(seq.K)[None], moving=fi.moving, surface=fi.depth > 0)


def run(s, T=None):
    cfg = LossConfig(min_valid=0, with_auto_mask=False, grid_convention="exact")
    return pairwise_loss(s["tgt"], s["ref"], s["d_tgt"], s["d_ref"], s["T"] if T is None else T, s["K"], cfg)


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """Probability that a random positive scores above a random negative (rank formula)."""
    ranks = np.argsort(np.argsort(np.concatenate([score[label], score[~label]]))) + 1.0
    n_pos, n_neg = label.sum(), (~label).sum()
    return float((ranks[:n_pos].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def test_photometric_and_geometry_small_on_static_pixels(street):
    out = run(street)
    valid = (out.valid_mask[0, 0].numpy() > 0) & street["surface"]
    static = valid & ~street["moving"]
    assert static.sum() > 3000
    photo = out.photo_map[0].mean(0).numpy()
    T_bad = street["T"].clone()
    T_bad[:, :3, 3] *= 1.5
    bad = run(street, T_bad)
    photo_bad = bad.photo_map[0].mean(0).numpy()
    assert photo[static].mean() < 0.15  # normalised units: ~0.02 of the [0, 1] range
    assert photo[static].mean() < 0.4 * photo_bad[static].mean()
    diff = out.depth_diff[0, 0].numpy()
    assert diff[static].mean() < 0.03
    assert diff[static].mean() < 0.2 * bad.depth_diff[0, 0].numpy()[static].mean()


def test_self_discovered_mask_singles_out_the_moving_car(street):
    out = run(street)
    valid = (out.valid_mask[0, 0].numpy() > 0) & street["surface"]
    moving = street["moving"][valid]
    assert moving.sum() > 150, "the chosen pair no longer shows the moving car (synth changed?)"
    D = out.depth_diff[0, 0].numpy()[valid]
    M = out.weight_mask[0, 0].numpy()[valid]
    assert roc_auc(D, moving) > 0.9
    assert M[moving].mean() < M[~moving].mean() - 0.2
    top = np.argsort(-D)[: moving.sum()]
    assert moving[top].mean() > 0.5
