"""Residual-flow network: a DispNet-style encoder-decoder (7 strided stages, skip connections,
flow heads at 4 scales) on a 12-channel input: current frame, source frame, source warped by the
teacher's rigid flow, that rigid flow, and the L2 norm of the rigid photometric error.
It predicts the flow that the camera motion does not explain (moving objects), Eq. 15."""
from __future__ import annotations

from typing import Dict, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

IN_CHANNELS = 12


def _conv(cin, cout, k):
    return nn.Sequential(nn.Conv2d(cin, cout, k, 2, k // 2), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, k, 1, k // 2), nn.ReLU(inplace=True))


def _upconv(cin, cout):
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 3, 2, 1, output_padding=1), nn.ReLU(inplace=True))


def _iconv(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1), nn.ReLU(inplace=True))


def _crop_like(x, ref):
    return x[:, :, :ref.shape[2], :ref.shape[3]]


class ResidualFlowNet(nn.Module):
    """input B x 12 x H x W -> {s: B x 2 x H/2^s x W/2^s residual flow in pixels at scale s}, s = 0..3.

    Flows inside the network are in units of half the image width at their scale (resolution-free);
    rigid flow in the input is normalised the same way. conv: widths of conv1..conv7; up: widths of
    upconv7..upconv1."""

    def __init__(self, conv: Sequence[int] = (32, 64, 128, 256, 512, 512, 512),
                 up: Sequence[int] = (512, 512, 256, 128, 64, 32, 16)):
        super().__init__()
        c, u = list(conv), list(up)
        ks = (7, 5, 3, 3, 3, 3, 3)
        cins = [IN_CHANNELS] + c[:-1]
        for i in range(7):
            setattr(self, f"conv{i + 1}", _conv(cins[i], c[i], ks[i]))
        # upconv7..1 and iconv7..1; skips from conv6..conv1, and the coarser flow from iconv4 down
        ups_in = [c[6]] + u[:-1]
        skips = [c[5], c[4], c[3], c[2], c[1], c[0], 0]
        for k, lvl in enumerate(range(7, 0, -1)):
            setattr(self, f"upconv{lvl}", _upconv(ups_in[k], u[k]))
            extra = 2 if lvl <= 3 else 0
            setattr(self, f"iconv{lvl}", _iconv(u[k] + skips[k] + extra, u[k]))
        for lvl, ch in zip((4, 3, 2, 1), (u[3], u[4], u[5], u[6])):
            head = nn.Conv2d(ch, 2, 1)
            nn.init.normal_(head.weight, std=1e-3)  # start near zero residual flow: the static case
            nn.init.zeros_(head.bias)
            setattr(self, f"flow{lvl}", head)

    def forward(self, x) -> Dict[int, torch.Tensor]:
        feats = [x]
        for i in range(1, 8):
            feats.append(getattr(self, f"conv{i}")(feats[-1]))
        y = feats[7]
        flows = {}
        flow = None
        for lvl in range(7, 0, -1):
            skip = feats[lvl - 1] if lvl > 1 else None
            y = getattr(self, f"upconv{lvl}")(y)
            ref = skip if skip is not None else x
            y = _crop_like(y, ref)
            parts = [y] + ([skip] if lvl > 1 else [])
            if lvl <= 3:
                parts.append(F.interpolate(flow, size=ref.shape[2:], mode="bilinear", align_corners=False))
            y = getattr(self, f"iconv{lvl}")(torch.cat(parts, 1))
            if lvl <= 4:
                flow = getattr(self, f"flow{lvl}")(y)
                flows[lvl - 1] = flow
        # normalised (half-width) units -> pixels at each scale
        return {s: f * (f.shape[3] / 2.0) for s, f in flows.items()}


def flow_net_input(cur, src, warped, rigid_flow, photometric_error) -> torch.Tensor:
    """Stacks the 12 input channels. cur, src, warped: B x 3 x H x W in [0,1]; rigid_flow B x 2 x H x W
    pixels (normalised to half-width units here); photometric_error B x 1 x H x W (L2 norm over RGB)."""
    w = cur.shape[3]
    return torch.cat([cur, src, warped, rigid_flow / (w / 2.0), photometric_error], 1)
