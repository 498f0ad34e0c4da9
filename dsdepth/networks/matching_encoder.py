"""The multi-frame encoder: ResNet features at 1/4 resolution (layer 1, 64 channels) build the static
and the dynamic cost volume against the source frame; the fusion module merges them; the fused volume
is concatenated with the current features, reduced by a conv, and continues through layers 2-4.

Fusion modes (the rows of the paper's Tables 2 and 5):
  "static"        CV_S only (the ManyDepth baseline)
  "dynamic"       CV_D only
  "complementary" CV_com of Eq. 7
  "concatenate"   CV_cat = conv(cat(CV_S, CV_D))
  "both"          CV_f = CV_com + CV_cat (Eq. 16; the full DS-Depth)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence

import torch
import torch.nn as nn

from ..cost_volume import CostVolume, build_cost_volumes, fuse_cost_volumes
from .resnet import IMAGENET_MEAN, IMAGENET_STD, BLOCKS, make_layer

FUSION_MODES = ("static", "dynamic", "complementary", "concatenate", "both")
Tensor = torch.Tensor


@dataclass
class MatchingResult:
    features: List[Tensor]          # 5 maps for the depth decoder
    cost_fused: Tensor              # B x D x h x w, the volume the network consumed (after confidence masking)
    cost_com: Tensor                # B x D x h x w, the non-learned volume (CV_com, or the single volume)
    confidence: Tensor              # B x h x w bool: pixel observed at every hypothesis of the used volume(s)
    static: Optional[CostVolume]
    dynamic: Optional[CostVolume]
    fusion_choice: Tensor           # B x h x w uint8 (0 static, 1 dynamic, 2 min)


class MatchingEncoder(nn.Module):
    """Module names follow the official encoder.pth: layer0 (conv1+bn1), layer1 (maxpool+layer1),
    layer2..4, reduce_conv (64 + D -> 64), reduce (2D -> D, the concatenate branch)."""

    def __init__(self, num_layers=18, widths=(64, 128, 256, 512), num_depth_bins=96, fusion="both",
                 cost_metric="photometric", cost_alpha=0.4):
        super().__init__()
        if fusion not in FUSION_MODES:
            raise ValueError(f"fusion must be one of {FUSION_MODES}, got {fusion!r}")
        w = list(widths)
        n = BLOCKS[num_layers]
        self.fusion, self.cost_metric, self.cost_alpha = fusion, cost_metric, cost_alpha
        self.num_depth_bins = num_depth_bins
        self.num_ch_enc = [w[0]] + w
        self.layer0 = nn.Sequential(nn.Conv2d(3, w[0], 7, 2, 3, bias=False), nn.BatchNorm2d(w[0]), nn.ReLU(inplace=True))
        self.layer1 = nn.Sequential(nn.MaxPool2d(3, 2, 1), make_layer(w[0], w[0], n[0], 1))
        self.layer2 = make_layer(w[0], w[1], n[1], 2)
        self.layer3 = make_layer(w[1], w[2], n[2], 2)
        self.layer4 = make_layer(w[2], w[3], n[3], 2)
        self.reduce_conv = nn.Sequential(nn.Conv2d(w[0] + num_depth_bins, w[0], 3, 1, 1), nn.ReLU(inplace=True))
        if fusion in ("concatenate", "both"):
            self.reduce = nn.Sequential(nn.Conv2d(2 * num_depth_bins, num_depth_bins, 3, 1, 1), nn.ReLU(inplace=True))
        self.cost_fn = None  # optional compiled per-chunk cost (dsdepth.fast)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    def extract(self, image: Tensor):
        x = (image - IMAGENET_MEAN) / IMAGENET_STD
        f0 = self.layer0(x)
        return f0, self.layer1(f0)

    def forward(self, cur_image: Tensor, src_image: Tensor, T_cur_to_src: Tensor, K4: Tensor, bins: Tensor,
                residual_flow: Optional[Tensor] = None, no_matching: Optional[Tensor] = None) -> MatchingResult:
        """cur_image, src_image: B x 3 x H x W in [0, 1]; T_cur_to_src B x 4 x 4 (used detached);
        K4: intrinsics at H/4 x W/4; bins: D depths; residual_flow: B x 2 x H/4 x W/4 pixels (needed for
        every mode but "static"); no_matching: B bool, samples whose cost volume is zeroed (matching
        augmentation: pose zeroed -> no cost volume)."""
        f0, cur = self.extract(cur_image)
        with torch.no_grad():  # the source only provides features to match against (saves memory, as ManyDepth)
            _, src = self.extract(src_image)
        T = T_cur_to_src.detach()
        flows = []  # None = static volume; both volumes share rays, hypotheses and the current frame's stats
        if self.fusion != "dynamic":
            flows.append(None)
        if self.fusion != "static":
            if residual_flow is None:
                raise ValueError(f"fusion {self.fusion!r} needs the residual flow")
            flows.append(residual_flow.detach())
        volumes = build_cost_volumes(cur, src, T, K4, bins, flows, self.cost_metric, self.cost_alpha,
                                     cost_fn=self.cost_fn)
        static = volumes[0] if self.fusion != "dynamic" else None
        dynamic = volumes[-1] if self.fusion != "static" else None

        if self.fusion == "static":
            cost, choice, occluded = static.cost, _choice(static.cost, 0), static.occlusion
            com = cost
        elif self.fusion == "dynamic":
            cost, choice, occluded = dynamic.cost, _choice(dynamic.cost, 1), dynamic.occlusion
            com = cost
        else:
            occluded = static.occlusion & dynamic.occlusion
            com, choice = fuse_cost_volumes(static, dynamic, "complementary")
            if self.fusion == "complementary":
                cost = com
            else:
                cat = self.reduce(torch.cat([static.cost, dynamic.cost], 1))
                cost = cat if self.fusion == "concatenate" else com + cat
        # ManyDepth's confidence mask: a pixel that some hypothesis cannot observe carries an
        # unreliable volume; zero it so the network falls back to its single-image cues there.
        confidence = ~occluded
        keep = confidence.unsqueeze(1)
        if no_matching is not None:
            keep = keep & ~no_matching.view(-1, 1, 1, 1)
            com = com * (~no_matching).view(-1, 1, 1, 1).to(com.dtype)
            confidence = confidence & ~no_matching.view(-1, 1, 1)
        cost = cost * keep.to(cost.dtype)
        post = self.reduce_conv(torch.cat([cur, cost], 1))
        f2 = self.layer2(post)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        return MatchingResult([f0, post, f2, f3, f4], cost, com, confidence, static, dynamic, choice)


def _choice(cost: Tensor, value: int) -> Tensor:
    b, _, h, w = cost.shape
    return torch.full((b, h, w), value, dtype=torch.uint8, device=cost.device)
