"""PoseResNet: relative camera pose from a concatenated image pair (SC-Depth's pose network).

A ResNet encoder reads the pair as one ``(B, 6, H, W)`` tensor (Monodepth2's multi-image encoder);
the decoder squeezes the last feature map to 256 channels (1x1 conv + ReLU), applies two 3x3
convs with ReLU and a 1x1 conv to six channels, averages over space and multiplies by 0.01.

``pose_net(img_tgt, img_ref)`` returns ``[tx, ty, tz, rx, ry, rz]`` of ``T_ref_tgt`` (Euler angles
in radians, ``R = Rx @ Ry @ Rz``; see ``frontend.geometry.pose_vec2mat``).

Two sets of decoder parameter names, same computation:

- ``decoder="sc_v1"`` (SC-SfMLearner-Release): one ``ModuleList`` ``decoder.net`` with entries
  ``0`` (squeeze), ``1``, ``2``, ``3`` (the three pose convs);
- ``decoder="sc_depth_pl"`` (sc_depth_pl): ``decoder.conv_squeeze`` and ``decoder.convs_pose.0..2``.
"""

from __future__ import annotations

import torch
from torch import nn

from frontend.networks.disp_resnet import head_dtype
from frontend.networks.resnet import ResnetEncoder

POSE_DECODER_VARIANTS = ("sc_v1", "sc_depth_pl")
#: Scale applied to the raw 6-vector, as in SfMLearner and SC-Depth.
POSE_SCALE = 0.01


class PoseDecoder(nn.Module):
    """Last encoder feature ``(B, C, h, w)`` -> pose vector ``(B, 6)``."""

    def __init__(self, num_ch_enc, variant: str = "sc_v1"):
        super().__init__()
        if variant not in POSE_DECODER_VARIANTS:
            raise ValueError(f"decoder: expected one of {POSE_DECODER_VARIANTS}, got {variant!r}")
        self.variant = variant
        squeeze = nn.Conv2d(int(num_ch_enc[-1]), 256, 1)
        convs = [nn.Conv2d(256, 256, 3, 1, 1), nn.Conv2d(256, 256, 3, 1, 1), nn.Conv2d(256, 6, 1)]
        if variant == "sc_v1":
            self.net = nn.ModuleList([squeeze, *convs])
        else:
            self.conv_squeeze = squeeze
            self.convs_pose = nn.ModuleList(convs)
        self.relu = nn.ReLU()

    def _layers(self) -> list[nn.Module]:
        if self.variant == "sc_v1":
            return list(self.net)
        return [self.conv_squeeze, *self.convs_pose]

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        squeeze, c0, c1, c2 = self._layers()
        # a bf16 encoder may feed a float32 decoder (frontend.networks.fuse.inference_copy)
        y = self.relu(squeeze(feature.to(squeeze.weight.dtype)))
        y = self.relu(c0(y))
        y = self.relu(c1(y))
        y = c2(y)
        return POSE_SCALE * y.to(head_dtype(y)).mean(dim=(2, 3))


class PoseResNet(nn.Module):
    """ResNet pose network.

    Args:
        num_layers: ResNet depth of the encoder (18 in SC-Depth; 50 also builds).
        decoder: ``"sc_v1"`` or ``"sc_depth_pl"`` parameter names.
    """

    arch = "poseresnet"
    #: Kept float32 in low-precision inference copies (:func:`frontend.networks.fuse.inference_copy`):
    #: it runs at 1/32 resolution, so it costs almost nothing, and it produces the pose vector.
    precise_modules = ("decoder",)

    def __init__(self, num_layers: int = 18, decoder: str = "sc_v1"):
        super().__init__()
        self.num_layers = num_layers
        self.encoder = ResnetEncoder(num_layers, num_input_images=2)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc, variant=decoder)

    def arch_config(self) -> dict:
        """What :func:`frontend.networks.build_pose_net` needs to rebuild this network."""
        return {"arch": self.arch, "num_layers": self.num_layers, "decoder": self.decoder.variant}

    def forward(self, img_tgt: torch.Tensor, img_ref: torch.Tensor) -> torch.Tensor:
        """Pose of ``T_ref_tgt``.

        Args:
            img_tgt: ``(B, 3, H, W)`` normalised target images.
            img_ref: ``(B, 3, H, W)`` normalised reference images.

        Returns:
            ``(B, 6)`` vectors ``[tx, ty, tz, rx, ry, rz]``.
        """
        feats = self.encoder(torch.cat([img_tgt, img_ref], dim=1))
        return self.decoder(feats[-1])
