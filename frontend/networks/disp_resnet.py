"""DispResNet: a ResNet encoder and a Monodepth2-style decoder that predicts disparity.

Two decoder variants share one computation up to small differences:

``decoder="sc_v1"`` (SC-SfMLearner-Release, the SC-Depth V1 code)
    Decoder modules in one ``ModuleList`` named ``decoder``: entries ``0..9`` are the pairs
    ``(upconv i, 0)``, ``(upconv i, 1)`` for ``i = 4..0`` and entries ``10..13`` the disparity
    heads of scales ``0..3``. Nearest-neighbour upsampling. ``forward`` returns disparity:
    all four scales in training mode, the finest in eval mode.

``decoder="sc_depth_pl"`` (sc_depth_pl, SC-Depth V1/V2/V3 in PyTorch Lightning)
    The same layers in three lists, ``upconvs0``, ``upconvs1`` (entry ``k`` is level ``4 - k``)
    and ``dispconvs`` (entry ``s`` is scale ``s``). Bilinear upsampling
    (``align_corners=False``). ``forward`` returns the finest *depth* ``1 / disp`` in both modes,
    as that code's ``DepthNet`` does.

Both decoders use 16, 32, 64, 128, 256 channels, reflection-padded 3x3 convolutions with ELU,
skip connections from the encoder and disparity ``10 * sigmoid(x) + 0.01`` (so depth lies in
about ``[0.1, 100]`` network units). :meth:`DispResNet.disparities` and :meth:`DispResNet.depth`
give the same quantities for both variants, whatever ``forward`` returns.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from frontend.errors import FrontendError
from frontend.networks.resnet import ResnetEncoder

DECODER_VARIANTS = ("sc_v1", "sc_depth_pl")
#: Disparity range of the heads: ``DISP_ALPHA * sigmoid(x) + DISP_BETA``.
DISP_ALPHA = 10.0
DISP_BETA = 0.01
DECODER_CHANNELS = (16, 32, 64, 128, 256)
NUM_SCALES = 4


def head_dtype(x: torch.Tensor) -> torch.dtype:
    """Float32 for half-precision activations (autocast), else the activation's own dtype."""
    return torch.promote_types(x.dtype, torch.float32)


class Conv3x3(nn.Module):
    """Reflection pad by one pixel, then a 3x3 convolution (parameters ``conv.weight/bias``)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(int(in_channels), int(out_channels), 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """:class:`Conv3x3` followed by ELU (parameters ``conv.conv.weight/bias``)."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """Decoder from five encoder features to disparity at four scales.

    Args:
        num_ch_enc: channels of the encoder features (``ResnetEncoder.num_ch_enc``).
        variant: ``"sc_v1"`` or ``"sc_depth_pl"`` (module names and upsampling, see the module
            docstring).
    """

    def __init__(self, num_ch_enc, variant: str = "sc_v1"):
        super().__init__()
        if variant not in DECODER_VARIANTS:
            raise ValueError(f"decoder: expected one of {DECODER_VARIANTS}, got {variant!r}")
        self.variant = variant
        self.num_ch_enc = tuple(int(c) for c in num_ch_enc)
        ch = DECODER_CHANNELS
        up0, up1 = [], []  # level 4 first
        for i in range(4, -1, -1):
            up0.append(ConvBlock(self.num_ch_enc[-1] if i == 4 else ch[i + 1], ch[i]))
            up1.append(ConvBlock(ch[i] + (self.num_ch_enc[i - 1] if i > 0 else 0), ch[i]))
        heads = [Conv3x3(ch[s], 1) for s in range(NUM_SCALES)]
        if variant == "sc_v1":
            interleaved = [m for pair in zip(up0, up1) for m in pair]
            self.decoder = nn.ModuleList(interleaved + heads)
            self.upsample_mode = "nearest"
        else:
            self.upconvs0 = nn.ModuleList(up0)
            self.upconvs1 = nn.ModuleList(up1)
            self.dispconvs = nn.ModuleList(heads)
            self.upsample_mode = "bilinear"

    def _block(self, which: int, level: int) -> nn.Module:
        if self.variant == "sc_v1":
            return self.decoder[2 * (4 - level) + which]
        return (self.upconvs0 if which == 0 else self.upconvs1)[4 - level]

    def _head(self, scale: int) -> nn.Module:
        return self.decoder[10 + scale] if self.variant == "sc_v1" else self.dispconvs[scale]

    def _upsample(self, x: torch.Tensor) -> torch.Tensor:
        if self.upsample_mode == "nearest":
            return F.interpolate(x, scale_factor=2, mode="nearest")
        return F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        """Disparities ``[(B, 1, H, W), (B, 1, H/2, W/2), (B, 1, H/4, W/4), (B, 1, H/8, W/8)]``,
        finest first, for encoder features of an ``H x W`` input."""
        x = features[-1]
        out: list[torch.Tensor] = []
        for level in range(4, -1, -1):
            x = self._upsample(self._block(0, level)(x))
            if level > 0:
                x = torch.cat([x, features[level - 1]], dim=1)
            x = self._block(1, level)(x)
            if level < NUM_SCALES:
                y = self._head(level)(x)
                out.append(DISP_ALPHA * torch.sigmoid(y.to(head_dtype(y))) + DISP_BETA)
        return out[::-1]


class DispResNet(nn.Module):
    """ResNet encoder + :class:`DepthDecoder` (SC-Depth's depth network).

    Args:
        num_layers: 18 or 50 (ResNet depth of the encoder).
        decoder: ``"sc_v1"`` or ``"sc_depth_pl"``.

    Input height and width must be multiples of 32 and at least 64 (the coarsest feature map,
    1/32 of the input, is reflection-padded).
    """

    arch = "dispresnet"

    def __init__(self, num_layers: int = 18, decoder: str = "sc_v1"):
        super().__init__()
        self.num_layers = num_layers
        self.encoder = ResnetEncoder(num_layers, num_input_images=1)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, variant=decoder)

    @property
    def variant(self) -> str:
        return self.decoder.variant

    def arch_config(self) -> dict:
        """What :func:`frontend.networks.build_depth_net` needs to rebuild this network."""
        return {"arch": self.arch, "num_layers": self.num_layers, "decoder": self.variant}

    def disparities(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Disparity at four scales, finest first.

        Args:
            x: ``(B, 3, H, W)`` normalised images, ``H`` and ``W`` multiples of 32, at least 64.

        Returns:
            ``[(B, 1, H, W), (B, 1, H/2, W/2), (B, 1, H/4, W/4), (B, 1, H/8, W/8)]``.
        """
        h, w = x.shape[-2:]
        if h % 32 or w % 32 or h < 64 or w < 64:
            raise FrontendError(
                f"DispResNet: input height and width must be multiples of 32 and >= 64, got {w}x{h}"
            )
        return self.decoder(self.encoder(x))

    def depth(self, x: torch.Tensor) -> torch.Tensor:
        """Finest depth ``1 / disparity``: ``(B, 3, H, W)`` -> ``(B, 1, H, W)``."""
        return 1.0 / self.disparities(x)[0]

    def forward(self, x: torch.Tensor):
        """What the original network returns, for code written against it.

        ``sc_v1``: training mode -> list of four disparities (see :meth:`disparities`); eval
        mode -> the finest disparity ``(B, 1, H, W)``. ``sc_depth_pl``: the finest depth
        ``(B, 1, H, W)`` in both modes.
        """
        disps = self.disparities(x)
        if self.variant == "sc_depth_pl":
            return 1.0 / disps[0]
        return disps if self.training else disps[0]
