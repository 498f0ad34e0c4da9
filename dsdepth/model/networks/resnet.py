"""ResNet-18/34 backbones with torchvision's module names (so torchvision weights load as they are),
a configurable width (the `tiny` preset) and any number of input channels (pose net: 6).
Encoders return Monodepth2's 5 feature maps at 1/2, 1/4, 1/8, 1/16, 1/32 resolution."""
from __future__ import annotations

import os
from typing import List, Sequence

import torch
import torch.nn as nn

IMAGENET_MEAN, IMAGENET_STD = 0.45, 0.225  # Monodepth2's input normalisation
BLOCKS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        return self.relu(self.bn2(self.conv2(out)) + idt)


def make_layer(cin: int, cout: int, n: int, stride: int) -> nn.Sequential:
    return nn.Sequential(BasicBlock(cin, cout, stride), *[BasicBlock(cout, cout) for _ in range(n - 1)])


class ResNet(nn.Module):
    """torchvision-compatible ResNet (conv1, bn1, layer1..4, fc). widths: channels of layer1..4."""

    def __init__(self, num_layers: int = 18, widths: Sequence[int] = (64, 128, 256, 512), in_channels: int = 3):
        super().__init__()
        if num_layers not in BLOCKS:
            raise ValueError(f"num_layers must be one of {sorted(BLOCKS)}, got {num_layers}")
        w = list(widths)
        self.conv1 = nn.Conv2d(in_channels, w[0], 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(w[0])
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        n = BLOCKS[num_layers]
        self.layer1 = make_layer(w[0], w[0], n[0], 1)
        self.layer2 = make_layer(w[0], w[1], n[1], 2)
        self.layer3 = make_layer(w[1], w[2], n[2], 2)
        self.layer4 = make_layer(w[2], w[3], n[3], 2)
        self.fc = nn.Linear(w[3], 1000)  # unused; kept so official and torchvision files load strictly
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)


def load_torchvision_pretrained(net: ResNet, num_layers: int, in_channels: int) -> None:
    """Loads ImageNet weights from torchvision's local cache only (never downloads).
    For k-image inputs the first conv is repeated and divided by k (Monodepth2's pose encoder)."""
    from torch.hub import get_dir

    names = {18: "resnet18-f37072fd.pth", 34: "resnet34-b627a593.pth"}
    path = os.path.join(get_dir(), "checkpoints", names[num_layers])
    if not os.path.isfile(path):
        raise FileNotFoundError(
            f"--pretrained needs torchvision's ImageNet ResNet-{num_layers} weights at {path}; they are not "
            f"in the cache and nothing is downloaded here. Copy the file there, or train without --pretrained.")
    sd = torch.load(path, map_location="cpu", weights_only=True)
    if in_channels != 3:
        k = in_channels // 3
        sd["conv1.weight"] = torch.cat([sd["conv1.weight"]] * k, 1) / k
    net.load_state_dict(sd)


class ResnetEncoder(nn.Module):
    """Monodepth2's encoder: `encoder` is the ResNet; forward returns 5 features.
    Used by the single-frame teacher (3 channels) and the pose net (6 channels: two frames)."""

    def __init__(self, num_layers=18, widths=(64, 128, 256, 512), num_input_images=1, pretrained=False):
        super().__init__()
        self.encoder = ResNet(num_layers, widths, 3 * num_input_images)
        if pretrained:
            load_torchvision_pretrained(self.encoder, num_layers, 3 * num_input_images)
        self.num_ch_enc = [widths[0]] + list(widths)

    def forward(self, x) -> List[torch.Tensor]:
        e = self.encoder
        x = (x - IMAGENET_MEAN) / IMAGENET_STD
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        return [f0, f1, f2, f3, e.layer4(f3)]
