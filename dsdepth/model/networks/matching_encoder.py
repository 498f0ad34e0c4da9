"""The multi-frame encoder: ResNet features at 1/4 resolution (layer 1, 64 channels) build the static
and the dynamic cost volume against the source frame; the fusion module merges them; the fused volume
is concatenated with the current features, reduced by a conv, and continues through layers 2-4.

Fusion modes (the rows of the paper's Tables 2 and 5):
  "static"        CV_S only (the ManyDepth baseline)
  "dynamic"       CV_D only
  "complementary" CV_com of Eq. 7
  "concatenate"   CV_cat = ReLU(conv3x3(cat(CV_S, CV_D)))
  "both"          CV_f = CV_com + CV_cat (Eq. 16; the full DS-Depth)
How CV_com is formed, how entries are scored and what is masked follow `fusion_form` and `CostForm`
(docs/FIDELITY.md: the paper as printed vs the authors' code).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from typing import List, Optional

import torch
import torch.nn as nn

from dsdepth.model.cost_volume import (CHOICE_DYNAMIC, CHOICE_STATIC, CostForm, CostVolume, build_cost_volumes,
                           complementary_volume, without_matching)
from dsdepth.model.networks.resnet import BLOCKS, IMAGENET_MEAN, IMAGENET_STD, load_torchvision_pretrained, make_layer, ResNet

FUSION_MODES = ("static", "dynamic", "complementary", "concatenate", "both")
DECODER_SKIPS = ("prematching", "postmatching")
Tensor = torch.Tensor


@dataclass
class MatchingResult:
    features: List[Tensor]          # 5 maps for the depth decoder
    fused_activation: Tensor        # B x D x h x w, the volume the network consumed (learned where a concat branch is in it)
    cost_com: Tensor                # B x D x h x w, the non-learned cost (CV_com, or the single volume): lowest-cost depth
    confidence: Tensor              # B x h x w bool: pixel observed at every hypothesis of the used volume(s)
    static: Optional[CostVolume]
    dynamic: Optional[CostVolume]
    fusion_choice: Tensor           # B x h x w uint8 (dsdepth.model.cost_volume.CHOICE_*)


class MatchingEncoder(nn.Module):
    """Module names follow the official encoder.pth: layer0 (conv1+bn1), layer1 (maxpool+layer1),
    layer2..4, reduce_conv (64 + D -> 64), reduce (2D -> D, the concatenate branch).

    decoder_skip: the 1/4-resolution map handed to the depth decoder: "prematching" (layer-1 features,
    as the authors and ManyDepth) or "postmatching" (after reduce_conv). cost_volume_grad: False builds
    the volumes under no_grad from detached features (the authors, ManyDepth); True backpropagates
    through them into layers 0-1."""

    def __init__(self, num_layers=18, widths=(64, 128, 256, 512), num_depth_bins=96, fusion="both",
                 form: CostForm = CostForm(), fusion_form="paper", decoder_skip="prematching",
                 cost_volume_grad=False, pretrained=False):
        super().__init__()
        if fusion not in FUSION_MODES:
            raise ValueError(f"fusion must be one of {FUSION_MODES}, got {fusion!r}")
        if decoder_skip not in DECODER_SKIPS:
            raise ValueError(f"decoder_skip must be one of {DECODER_SKIPS}, got {decoder_skip!r}")
        w = list(widths)
        n = BLOCKS[num_layers]
        self.fusion, self.form, self.fusion_form = fusion, form, fusion_form
        self.decoder_skip, self.cost_volume_grad = decoder_skip, cost_volume_grad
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
        self.cost_fn = None  # optional compiled per-chunk cost (dsdepth.model.compiled)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        if pretrained:  # the authors initialise the matching encoder from ImageNet too
            self._load_imagenet(num_layers, widths)

    def _load_imagenet(self, num_layers, widths) -> None:
        net = ResNet(num_layers, widths)
        load_torchvision_pretrained(net, num_layers, 3)
        self.layer0[0].load_state_dict(net.conv1.state_dict())
        self.layer0[1].load_state_dict(net.bn1.state_dict())
        self.layer1[1].load_state_dict(net.layer1.state_dict())
        for k in ("layer2", "layer3", "layer4"):
            getattr(self, k).load_state_dict(getattr(net, k).state_dict())

    @property
    def cost_metric(self) -> str:
        return self.form.metric

    def extract(self, image: Tensor):
        x = (image - IMAGENET_MEAN) / IMAGENET_STD
        f0 = self.layer0(x)
        return f0, self.layer1(f0)

    def forward(self, cur_image: Tensor, src_image: Tensor, T_cur_to_src: Tensor, K4: Tensor, bins: Tensor,
                residual_flow: Optional[Tensor] = None, no_matching: Optional[Tensor] = None) -> MatchingResult:
        """cur_image, src_image: B x 3 x H x W in [0, 1]; T_cur_to_src B x 4 x 4 (used detached; an
        all-zero pose means "no source": that sample gets no cost volume, as in the authors' code);
        K4: intrinsics at H/4 x W/4; bins: D depths; residual_flow: B x 2 x H/4 x W/4 pixels (needed
        for every mode but "static"); no_matching: B bool, samples whose cost volume is removed
        (matching augmentation)."""
        f0, cur = self.extract(cur_image)
        with torch.no_grad():  # the source only provides features to match against (saves memory, as ManyDepth)
            _, src = self.extract(src_image)
        T = T_cur_to_src.detach()
        zero_pose = T.flatten(1).abs().sum(1) == 0
        no_matching = zero_pose if no_matching is None else (no_matching.to(zero_pose.device) | zero_pose)
        flows = []  # None = static volume; both volumes share rays, hypotheses and the current frame's stats
        if self.fusion != "dynamic":
            flows.append(None)
        if self.fusion != "static":
            if residual_flow is None:
                raise ValueError(f"fusion {self.fusion!r} needs the residual flow")
            flows.append(residual_flow.detach())
        grad = self.cost_volume_grad and torch.is_grad_enabled()
        with contextlib.nullcontext() if grad else torch.no_grad():
            volumes = build_cost_volumes(cur if grad else cur.detach(), src, T, K4, bins, flows, self.form,
                                         cost_fn=self.cost_fn)
        volumes = [without_matching(v, no_matching) for v in volumes]
        static = volumes[0] if self.fusion != "dynamic" else None
        dynamic = volumes[-1] if self.fusion != "static" else None

        if self.fusion in ("static", "dynamic"):
            v = static if self.fusion == "static" else dynamic
            com, confidence = v.cost, ~v.occlusion
            choice = torch.full_like(confidence, CHOICE_STATIC if self.fusion == "static" else CHOICE_DYNAMIC,
                                     dtype=torch.uint8)
            fed = com * confidence.unsqueeze(1).to(com.dtype)  # ManyDepth's confidence mask
        else:
            c = complementary_volume(static, dynamic, self.fusion_form)
            com, choice, confidence = c.cost, c.choice, c.confidence
            fed = c.fed
            if self.fusion != "complementary":
                cat = self.reduce(torch.cat([static.cost, dynamic.cost], 1))
                fed = cat if self.fusion == "concatenate" else fed + cat
            if self.fusion_form == "paper":
                # a pixel that some hypothesis cannot observe carries an unreliable volume: zero it so
                # the network falls back to its single-image cues there (ManyDepth's mask, every branch)
                fed = fed * confidence.unsqueeze(1).to(fed.dtype)
        post = self.reduce_conv(torch.cat([cur, fed], 1))
        f2 = self.layer2(post)
        f3 = self.layer3(f2)
        f4 = self.layer4(f3)
        skip = cur if self.decoder_skip == "prematching" else post
        return MatchingResult([f0, skip, f2, f3, f4], fed, com, confidence, static, dynamic, choice)
