"""PoseExpNet: SfMLearner's pose network without its explainability-mask branch.

Seven stride-2 conv + ReLU stages (``conv1`` .. ``conv7``: 16, 32, 64, 128, 256, 256, 256 channels,
kernels 7, 5, then 3) on the target image concatenated with its reference image(s), a 1x1 conv
``pose_pred`` to ``6 * nb_ref_imgs`` channels, a spatial mean and a factor 0.01. Parameter names
are those of SfMLearner's ``PoseExpNet`` and of the ``PoseNet`` of SC-Depth's NeurIPS release, so
their pose weights load (a mask branch in the file is not needed and is ignored by the loader).

``pose_net(img_tgt, img_ref)`` returns ``[tx, ty, tz, rx, ry, rz]`` of ``T_ref_tgt``.
"""

from __future__ import annotations

import torch
from torch import nn

from frontend.networks.disp_resnet import head_dtype
from frontend.networks.pose_resnet import POSE_SCALE

CONV_PLANES = (16, 32, 64, 128, 256, 256, 256)


class PoseExpNet(nn.Module):
    """Pose of a target image relative to ``nb_ref_imgs`` reference images.

    Args:
        nb_ref_imgs: reference images stacked after the target (1 for SC-Depth; SfMLearner's
            checkpoints use 2).
    """

    arch = "posenet"

    def __init__(self, nb_ref_imgs: int = 1):
        super().__init__()
        if nb_ref_imgs < 1:
            raise ValueError(f"nb_ref_imgs: expected >= 1, got {nb_ref_imgs}")
        self.nb_ref_imgs = nb_ref_imgs
        cin = 3 * (1 + nb_ref_imgs)
        for n, cout in enumerate(CONV_PLANES, start=1):
            k = 7 if n == 1 else 5 if n == 2 else 3
            stage = nn.Sequential(
                nn.Conv2d(cin, cout, k, stride=2, padding=(k - 1) // 2), nn.ReLU(inplace=True)
            )
            setattr(self, f"conv{n}", stage)
            cin = cout
        self.pose_pred = nn.Conv2d(CONV_PLANES[-1], 6 * nb_ref_imgs, 1)

    def arch_config(self) -> dict:
        """What :func:`frontend.networks.build_pose_net` needs to rebuild this network."""
        return {
            "arch": self.arch,
            "num_layers": None,
            "decoder": None,
            "nb_ref_imgs": self.nb_ref_imgs,
        }

    def forward(self, img_tgt: torch.Tensor, *img_refs: torch.Tensor) -> torch.Tensor:
        """Pose of ``T_ref_tgt`` for each reference.

        Args:
            img_tgt: ``(B, 3, H, W)`` normalised target images.
            img_refs: ``nb_ref_imgs`` tensors ``(B, 3, H, W)`` (or one list of them).

        Returns:
            ``(B, 6)`` when ``nb_ref_imgs == 1``, else ``(B, nb_ref_imgs, 6)``.
        """
        if len(img_refs) == 1 and isinstance(img_refs[0], (list, tuple)):
            img_refs = tuple(img_refs[0])
        if len(img_refs) != self.nb_ref_imgs:
            raise ValueError(
                f"PoseExpNet: expected {self.nb_ref_imgs} reference image(s), got {len(img_refs)}"
            )
        y = torch.cat([img_tgt, *img_refs], dim=1)
        for n in range(1, 8):
            y = getattr(self, f"conv{n}")(y)
        y = self.pose_pred(y)
        pose = POSE_SCALE * y.to(head_dtype(y)).mean(dim=(2, 3))
        return pose if self.nb_ref_imgs == 1 else pose.view(-1, self.nb_ref_imgs, 6)
