"""Monodepth2's depth decoder (4 scales, sigmoid disparity) and pose decoder (axis-angle + translation).
Module names follow Monodepth2's (`decoder.N`, `net.N`) so the official weights load strictly."""
from __future__ import annotations

from typing import Dict, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F


class Conv3x3(nn.Module):
    """Reflection-padded 3 x 3 convolution."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(cin, cout, 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = Conv3x3(cin, cout)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


class DepthDecoder(nn.Module):
    """features (5 maps, channels num_ch_enc) -> {s: B x 1 x H/2^s x W/2^s sigmoid disparity}, s = 0..3.
    `decoder` holds upconv(4,0), upconv(4,1), ..., upconv(0,1), then dispconv 0..3 (Monodepth2's order)."""

    def __init__(self, num_ch_enc: Sequence[int], num_ch_dec: Sequence[int] = (16, 32, 64, 128, 256), scales=range(4),
                 image_channels: int = 0):
        super().__init__()
        self.scales = list(scales)
        enc, dec = list(num_ch_enc), list(num_ch_dec)
        self.num_ch_enc, self.num_ch_dec = tuple(enc), tuple(dec)
        # > 0: upconv(0, 1) also reads the image at full resolution (Monodepth2's decoder has no skip there, so
        # its full-resolution layers see only features of half the resolution, upsampled)
        self.image_channels = int(image_channels)
        layers = []
        for i in range(4, -1, -1):
            cin = enc[-1] if i == 4 else dec[i + 1]
            layers.append(ConvBlock(cin, dec[i]))
            cin = dec[i] + (enc[i - 1] if i > 0 else self.image_channels)
            layers.append(ConvBlock(cin, dec[i]))
        for s in range(4):
            layers.append(Conv3x3(dec[s], 1))
        self.decoder = nn.ModuleList(layers)

    def init_depth(self, depth: float, min_depth: float = 0.1, max_depth: float = 100.0) -> None:
        """Sets the disparity heads' biases so that a zero input starts at `depth` (metres): the sigmoid's
        logit of the disparity `disp_to_depth` maps to it. A metric model whose pose is supervised in
        metres would otherwise start at ~0.2 m, where no warp is right and auto-masking drops every pixel."""
        min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
        p = (1.0 / depth - min_disp) / (max_disp - min_disp)
        if not 0 < p < 1:
            raise ValueError(f"init_depth must lie inside ({min_depth}, {max_depth}), got {depth}")
        with torch.no_grad():
            for s in range(4):
                self.decoder[10 + s].conv.bias.fill_(float(torch.logit(torch.tensor(p))))

    def forward(self, features, image: torch.Tensor = None) -> Dict[int, torch.Tensor]:
        """image: B x image_channels x H x W (normalised as the encoder's input), needed when image_channels > 0."""
        if self.image_channels and image is None:
            raise ValueError("this depth decoder reads the image at full resolution: pass image=")
        out = {}
        x = features[-1]
        for k, i in enumerate(range(4, -1, -1)):
            x = self.decoder[2 * k](x)
            x = [F.interpolate(x, scale_factor=2, mode="nearest")]
            if i > 0:
                x.append(features[i - 1])
            elif self.image_channels:
                x.append(image)
            x = self.decoder[2 * k + 1](torch.cat(x, 1))
            if i in self.scales:
                out[i] = torch.sigmoid(self.decoder[10 + i](x))
        return out


@torch.no_grad()
def widen_depth_decoder(src: DepthDecoder, dst: DepthDecoder) -> None:
    """Copies `src` into the wider `dst` (the same encoder widths, every decoder width >= src's) so that dst
    computes exactly src's disparities: each layer's old output channels keep their weights, reading the old
    input channels at their new places and nothing from the new ones (those weights zero); the new output
    channels keep dst's random initialisation, so they compute something and their (zero) read-out weights
    get a gradient. A net2net-style widening: training continues from the narrow net's function. dst may also
    read the image at full resolution where src does not (its weights there start at zero)."""
    enc, od, nd = list(src.num_ch_enc), list(src.num_ch_dec), list(dst.num_ch_dec)
    if list(dst.num_ch_enc) != enc:
        raise ValueError(f"widen_depth_decoder: encoder widths differ ({tuple(enc)} vs {dst.num_ch_enc})")
    if src.image_channels not in (0, dst.image_channels):
        raise ValueError(f"widen_depth_decoder: image channels {src.image_channels} -> {dst.image_channels}")
    if len(nd) != len(od) or any(n < o for n, o in zip(nd, od)):
        raise ValueError(f"widen_depth_decoder: {tuple(nd)} is not at least {tuple(od)} in every stage")

    def copy(a: Conv3x3, b: Conv3x3, cols, rows):
        w = b.conv.weight
        w[:rows] = 0.0
        w[:rows, cols] = a.conv.weight
        b.conv.bias[:rows] = a.conv.bias

    for k, i in enumerate(range(4, -1, -1)):
        cols0 = torch.arange(enc[-1] if i == 4 else od[i + 1])
        copy(src.decoder[2 * k].conv, dst.decoder[2 * k].conv, cols0, od[i])
        # the skip's channels follow the upsampled ones; an image skip the source lacks reads zero weights
        cols1 = torch.cat([torch.arange(od[i]), nd[i] + torch.arange(enc[i - 1] if i > 0 else src.image_channels)])
        copy(src.decoder[2 * k + 1].conv, dst.decoder[2 * k + 1].conv, cols1, od[i])
    for s in range(4):
        copy(src.decoder[10 + s], dst.decoder[10 + s], torch.arange(od[s]), 1)


class PoseDecoder(nn.Module):
    """Encoder features of two stacked frames -> axis-angle, translation (B x 2 x 1 x 3 each, scaled by
    0.01 as Monodepth2 does so the initial motion is near zero). ManyDepth/DS-Depth use index 0.
    translation_scale replaces the 0.01 for the translation: a metric model whose camera moves ~1 m a
    frame would otherwise need outputs of ~100, which Adam reaches only after ~10^5 steps."""

    def __init__(self, num_ch_enc: Sequence[int], width: int = 256, num_frames_to_predict_for: int = 2,
                 translation_scale: float = 0.01):
        super().__init__()
        self.n = num_frames_to_predict_for
        self.translation_scale = translation_scale
        self.net = nn.ModuleList([
            nn.Conv2d(num_ch_enc[-1], width, 1),
            nn.Conv2d(width, width, 3, 1, 1),
            nn.Conv2d(width, width, 3, 1, 1),
            nn.Conv2d(width, 6 * self.n, 1),
        ])
        self.relu = nn.ReLU()

    def forward(self, features):
        x = self.relu(self.net[0](features[-1]))
        x = self.relu(self.net[1](x))
        x = self.relu(self.net[2](x))
        x = self.net[3](x).mean(3).mean(2).view(-1, self.n, 1, 6)
        return 0.01 * x[..., :3], self.translation_scale * x[..., 3:]


def disp_to_depth(disp: torch.Tensor, min_depth: float = 0.1, max_depth: float = 100.0):
    """Sigmoid disparity -> (scaled disparity, depth), Monodepth2's mapping to [min_depth, max_depth]."""
    min_disp, max_disp = 1.0 / max_depth, 1.0 / min_depth
    scaled = min_disp + (max_disp - min_disp) * disp
    return scaled, 1.0 / scaled
