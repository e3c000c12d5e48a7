"""DispNet (SfMLearner's ``DispNetS``) and the residual DispResNet of CC / SC-Depth NeurIPS.

Both are the encoder-decoder of SfMLearner as SC-SfMLearner-Release ships it: seven stride-2
encoder stages (``conv1`` .. ``conv7``; 32, 64, 128, 256, 512, 512, 512 channels), seven
transposed-convolution upsamplers (``upconv7`` .. ``upconv1``), seven fusion stages
(``iconv7`` .. ``iconv1``) fed by the skip connection and, from ``iconv3`` on, by the coarser
disparity upsampled bilinearly, and six disparity heads (``predict_disp6`` .. ``predict_disp1``)
giving ``10 * sigmoid(x) + 0.01``.

- :class:`DispNet`: plain stages. ``conv<n>`` is conv(stride 2)-ReLU-conv-ReLU (kernels 7, 5, then
  3), ``iconv<n>`` one conv-ReLU.
- :class:`DispResNetCC`: the same skeleton with residual stages (CC's DispResNet, the depth network
  of the SC-Depth NeurIPS 2019 release): ``conv1`` as in DispNet, ``conv2`` .. ``conv7`` and every
  ``iconv<n>`` a stack of residual blocks without batch norm whose projection shortcut
  (``downsample``: 1x1 conv + batch norm) appears when stride or width changes.

Any input size works: upsampled maps are cropped to the skip connection's size. ``forward``
returns six disparities (finest first) in training mode and the finest in eval mode, as the
release's classes do; :meth:`disparities` and :meth:`depth` do not depend on the mode.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from frontend.networks.disp_resnet import DISP_ALPHA, DISP_BETA, head_dtype

ENCODER_PLANES = (32, 64, 128, 256, 512, 512, 512)
DECODER_PLANES = (512, 512, 256, 128, 64, 32, 16)  # upconv7 .. upconv1
CC_ENCODER_BLOCKS = (2, 2, 3, 3, 3, 3)  # conv2 .. conv7
CC_DECODER_BLOCKS = (2, 2, 2, 2, 1, 1, 1)  # iconv7 .. iconv1


def _down_stage(cin: int, cout: int, k: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, k, stride=2, padding=(k - 1) // 2),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, k, padding=(k - 1) // 2),
        nn.ReLU(inplace=True),
    )


def _conv_relu(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU(inplace=True))


def _upconv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 3, stride=2, padding=1, output_padding=1),
        nn.ReLU(inplace=True),
    )


def _disp_head(cin: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, 1, 3, padding=1), nn.Sigmoid())


class PlainResBlock(nn.Module):
    """Residual block without batch norm: conv3x3-ReLU-conv3x3 + shortcut, then ReLU."""

    def __init__(self, inplanes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=1, bias=False)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.downsample = None
        if stride != 1 or inplanes != planes:
            self.downsample = nn.Sequential(
                nn.Conv2d(inplanes, planes, 1, stride=stride, bias=False), nn.BatchNorm2d(planes)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        y = self.conv2(self.relu(self.conv1(x)))
        return self.relu(y + shortcut)


def _res_stage(cin: int, cout: int, blocks: int, stride: int) -> nn.Sequential:
    return nn.Sequential(
        PlainResBlock(cin, cout, stride), *[PlainResBlock(cout, cout) for _ in range(blocks - 1)]
    )


def _crop(x: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    return x[:, :, : ref.shape[2], : ref.shape[3]]


class _SfMLearnerDispNet(nn.Module):
    """Shared skeleton; ``residual`` picks DispNet's plain or CC's residual stages."""

    arch = ""
    residual = False

    def __init__(self):
        super().__init__()
        enc, dec = ENCODER_PLANES, DECODER_PLANES
        self.conv1 = _down_stage(3, enc[0], 7)
        for n in range(2, 8):
            cin, cout = enc[n - 2], enc[n - 1]
            if self.residual:
                stage = _res_stage(cin, cout, CC_ENCODER_BLOCKS[n - 2], stride=2)
            else:
                stage = _down_stage(cin, cout, 5 if n == 2 else 3)
            setattr(self, f"conv{n}", stage)
        for k, n in enumerate(range(7, 0, -1)):
            cin = enc[-1] if n == 7 else dec[k - 1]
            setattr(self, f"upconv{n}", _upconv(cin, dec[k]))
        for k, n in enumerate(range(7, 0, -1)):
            skip = enc[n - 2] if n > 1 else 0
            cin = dec[k] + skip + (1 if n <= 3 else 0)
            if self.residual:
                stage = _res_stage(cin, dec[k], CC_DECODER_BLOCKS[k], stride=1)
            else:
                stage = _conv_relu(cin, dec[k])
            setattr(self, f"iconv{n}", stage)
        for k, n in enumerate(range(6, 0, -1)):
            setattr(self, f"predict_disp{n}", _disp_head(dec[k + 1]))

    def arch_config(self) -> dict:
        """What :func:`frontend.networks.build_depth_net` needs to rebuild this network."""
        return {"arch": self.arch, "num_layers": None, "decoder": None}

    def disparities(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Disparity at six scales, finest first.

        Args:
            x: ``(B, 3, H, W)`` normalised images.

        Returns:
            ``[(B, 1, H, W), (B, 1, H/2, W/2), ..., (B, 1, H/32, W/32)]`` (sizes rounded up).
        """
        skips = [x]
        for n in range(1, 8):
            skips.append(getattr(self, f"conv{n}")(skips[-1]))
        y = skips[7]
        disps: dict[int, torch.Tensor] = {}
        for n in range(7, 0, -1):
            ref = skips[n - 1]
            parts = [_crop(getattr(self, f"upconv{n}")(y), ref)]
            if n > 1:
                parts.append(ref)
            if n <= 3:
                up = F.interpolate(
                    disps[n + 1], scale_factor=2, mode="bilinear", align_corners=False
                )
                parts.append(_crop(up, ref).to(parts[0].dtype))
            y = getattr(self, f"iconv{n}")(torch.cat(parts, dim=1))
            if n <= 6:
                head = getattr(self, f"predict_disp{n}")
                logits = head[0](y)
                disps[n] = DISP_ALPHA * torch.sigmoid(logits.to(head_dtype(logits))) + DISP_BETA
        return [disps[n] for n in range(1, 7)]

    def depth(self, x: torch.Tensor) -> torch.Tensor:
        """Finest depth ``1 / disparity``: ``(B, 3, H, W)`` -> ``(B, 1, H, W)``."""
        return 1.0 / self.disparities(x)[0]

    def forward(self, x: torch.Tensor):
        """Training mode: the six disparities of :meth:`disparities`; eval: the finest
        ``(B, 1, H, W)``."""
        disps = self.disparities(x)
        return disps if self.training else disps[0]


class DispNet(_SfMLearnerDispNet):
    """SfMLearner's DispNetS with SC-Depth's disparity range (see the module docstring)."""

    arch = "dispnet"
    residual = False


class DispResNetCC(_SfMLearnerDispNet):
    """CC's residual DispResNet, the depth network of SC-Depth's NeurIPS 2019 release."""

    arch = "dispresnet_cc"
    residual = True
