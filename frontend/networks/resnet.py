"""ResNet encoders for the depth and pose networks.

Parameter names follow torchvision's ``ResNet`` (``conv1``, ``bn1``, ``layer1`` .. ``layer4``,
``downsample.0`` / ``downsample.1`` inside :class:`BasicBlock` / :class:`Bottleneck`) so that
ImageNet weights saved by torchvision and the SC-Depth checkpoints built on them load by name.
The classification head (``fc``) is left out: the encoders only produce feature maps.

:class:`ResnetEncoder` wraps one ``ResNet`` as its ``encoder`` attribute, which is why the
SC-Depth checkpoints name the first convolution ``encoder.encoder.conv1.weight``. It takes one
image (3 channels) or several images concatenated along the channel axis (3 * N channels, as in
Monodepth2's multi-image encoder used by PoseResNet) and returns features at five scales.
Nothing is ever downloaded; pretrained weights come from a local file through
:func:`frontend.networks.factory.load_pretrained_encoder`.
"""

from __future__ import annotations

import torch
from torch import nn

#: Blocks per stage and block type of each supported depth.
RESNET_SPECS: dict[int, tuple[str, tuple[int, int, int, int]]] = {
    18: ("basic", (2, 2, 2, 2)),
    34: ("basic", (3, 4, 6, 3)),
    50: ("bottleneck", (3, 4, 6, 3)),
    101: ("bottleneck", (3, 4, 23, 3)),
    152: ("bottleneck", (3, 8, 36, 3)),
}


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and an identity (or projected) shortcut."""

    expansion = 1

    def __init__(
        self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None
    ):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + shortcut)


class Bottleneck(nn.Module):
    """1x1 reduce, 3x3 (carrying the stride, as torchvision), 1x1 expand by 4, plus shortcut."""

    expansion = 4

    def __init__(
        self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None
    ):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * self.expansion, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * self.expansion)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shortcut = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        y = self.bn3(self.conv3(y))
        return self.relu(y + shortcut)


class ResNet(nn.Module):
    """The convolutional trunk of torchvision's ResNet (no pooling head, no ``fc``).

    Args:
        num_layers: 18, 34, 50, 101 or 152.
        in_channels: channels of the input, 3 per stacked image.
    """

    def __init__(self, num_layers: int = 18, in_channels: int = 3):
        super().__init__()
        if num_layers not in RESNET_SPECS:
            raise ValueError(
                f"num_layers: expected one of {sorted(RESNET_SPECS)}, got {num_layers}"
            )
        kind, blocks = RESNET_SPECS[num_layers]
        block = BasicBlock if kind == "basic" else Bottleneck
        self.num_layers = num_layers
        self.in_channels = in_channels
        self.conv1 = nn.Conv2d(in_channels, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self._inplanes = 64
        self.layer1 = self._stage(block, 64, blocks[0], stride=1)
        self.layer2 = self._stage(block, 128, blocks[1], stride=2)
        self.layer3 = self._stage(block, 256, blocks[2], stride=2)
        self.layer4 = self._stage(block, 512, blocks[3], stride=2)
        for m in self.modules():
            if any(p.is_meta for p in m.parameters(recurse=False)):
                continue  # built to load a file's weights into (checkpoints.loading.rebuild): nothing to initialise
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _stage(self, block: type, planes: int, count: int, stride: int) -> nn.Sequential:
        downsample = None
        out = planes * block.expansion
        if stride != 1 or self._inplanes != out:
            downsample = nn.Sequential(
                nn.Conv2d(self._inplanes, out, 1, stride=stride, bias=False), nn.BatchNorm2d(out)
            )
        layers = [block(self._inplanes, planes, stride, downsample)]
        self._inplanes = out
        layers += [block(out, planes) for _ in range(1, count)]
        return nn.Sequential(*layers)


class ResnetEncoder(nn.Module):
    """ResNet feature pyramid for one image or a stack of images.

    Args:
        num_layers: ResNet depth (18 or 50 in SC-Depth; 34, 101 and 152 also build).
        num_input_images: images concatenated along channels (1 for depth, 2 for pose).

    Attributes:
        num_ch_enc: channels of the five feature maps, ``(64, 64, 128, 256, 512)`` for
            ResNet-18/34 and ``(64, 256, 512, 1024, 2048)`` for ResNet-50 and deeper.
    """

    def __init__(self, num_layers: int = 18, num_input_images: int = 1):
        super().__init__()
        if num_input_images < 1:
            raise ValueError(f"num_input_images: expected >= 1, got {num_input_images}")
        self.num_layers = num_layers
        self.num_input_images = num_input_images
        self.encoder = ResNet(num_layers, in_channels=3 * num_input_images)
        mult = 1 if RESNET_SPECS[num_layers][0] == "basic" else 4
        self.num_ch_enc: tuple[int, ...] = (64, 64 * mult, 128 * mult, 256 * mult, 512 * mult)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Feature maps at strides 2, 4, 8, 16 and 32.

        Args:
            x: ``(B, 3 * num_input_images, H, W)`` normalised images.

        Returns:
            Five tensors ``(B, num_ch_enc[i], H / 2^(i+1), W / 2^(i+1))`` (sizes rounded up).
        """
        e = self.encoder
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        f4 = e.layer4(f3)
        return [f0, f1, f2, f3, f4]
