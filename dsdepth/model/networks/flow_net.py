"""Residual-flow network: a DispNet-style encoder-decoder (7 strided stages, skip connections,
flow heads at 4 scales) on a 12-channel input built from the current frame, the source frame, a frame
warped by the teacher's rigid flow, that rigid flow (pixels) and the L2 norm of the rigid photometric
error. It predicts the flow that the camera motion does not explain (moving objects), Eq. 15.

Units: the heads' outputs times `scale` (the authors' FlowNet(12, 0.1)) are in grid_sample's
normalised units (x over (w - 1) / 2, y over (h - 1) / 2), the same at every scale: a flow is added to
normalised sampling grids as it is, at whatever resolution (`geometry.normalised_to_pixels` converts).
"""
from __future__ import annotations

from typing import Dict, Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

from dsdepth.model.geometry import invert_pose, rigid_flow, warp_by_flow_w_normalised
from dsdepth.model.networks.block_match import BlockMatchFeatures, resize_to
from dsdepth.model.networks.decoders import disp_to_depth
from dsdepth.model.photometric import ssim_map

IN_CHANNELS = 12
# flow-net input layouts (docs/FIDELITY.md)
#   authors_eval   their evaluate_depth.py: [source, current, source warped by the rigid flow, rigid flow,
#                  |image_similarity(current, warped)|_2]; rigid flow of the teacher depth taken in the
#                  adaptive-bin range and the pose T_cur_to_src
#   authors_train  their trainer.py: [current, source, current warped by the rigid flow, rigid flow,
#                  |image_similarity(source, warped)|_2]; rigid flow of the teacher depth in
#                  (min_depth, max_depth) and the inverted pose T_src_to_cur
FLOW_INPUTS = ("authors_eval", "authors_train")


def _conv(cin, cout, k):
    return nn.Sequential(nn.Conv2d(cin, cout, k, 2, k // 2), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, k, 1, k // 2), nn.ReLU(inplace=True))


def _upconv(cin, cout):
    return nn.Sequential(nn.ConvTranspose2d(cin, cout, 3, 2, 1, output_padding=1), nn.ReLU(inplace=True))


def _iconv(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1), nn.ReLU(inplace=True))


def _crop_like(x, ref):
    return x[:, :, :ref.shape[2], :ref.shape[3]]


def local_correlation(a, b, radius: int):
    """FlowNetC's correlation: B x (2r+1)^2 x h x w, channel (dy + r) (2r + 1) + (dx + r) the channel mean of
    a(p) b(p + (dx, dy)), displacements in cells of a and b (B x C x h x w); zero where p + d leaves b."""
    h, w = a.shape[2:]
    bp = F.pad(b, (radius, radius, radius, radius))
    k = 2 * radius + 1
    return torch.cat([(a * bp[:, :, dy:dy + h, dx:dx + w]).mean(1, keepdim=True)
                      for dy in range(k) for dx in range(k)], 1)


class CorrelationFeatures(nn.Module):
    """Not in the paper or the authors' code (`model.flow_correlation`): a shared 3-stage encoder (1/8 of
    the input) of the two images whose residual motion the net estimates -- input channels 3-5 and 6-8 in
    both layouts (the current frame and the source warped onto it, or the source and the current warped
    onto it) -- and their local correlation, B x (2r+1)^2 x H/8 x W/8 (r cells of 8 pixels each way), each
    channel the cosine similarity of the two images' feature vectors at that displacement.
    FlowNetC's remedy for a FlowNetS that learns large displacements slowly (here it did not help: docs/FIDELITY.md)."""

    def __init__(self, radius: int, width: int = 32):
        super().__init__()
        self.radius = int(radius)
        self.encode = nn.Sequential(
            nn.Conv2d(3, width // 2, 7, 2, 3), nn.LeakyReLU(0.1, inplace=True),
            nn.Conv2d(width // 2, width, 5, 2, 2), nn.LeakyReLU(0.1, inplace=True),
            nn.Conv2d(width, width, 3, 2, 1), nn.LeakyReLU(0.1, inplace=True))

    @property
    def channels(self) -> int:
        return (2 * self.radius + 1) ** 2

    def forward(self, x):
        f = self.encode(torch.cat([x[:, 3:6], x[:, 6:9]], 0))
        # unit feature vectors make each channel a cosine similarity in [-1, 1]: raw products of freshly
        # initialised features were 1e-4 against conv3's 0.2, too small for the net to start reading them
        fa, fb = (F.normalize(f, dim=1) * f.shape[1] ** 0.5).chunk(2, 0)
        return F.leaky_relu(local_correlation(fa, fb, self.radius), 0.1)


class ResidualFlowNet(nn.Module):
    """input B x 12 x H x W -> {s: B x 2 x H/2^s x W/2^s residual flow (normalised units)}, s = 0..3.

    conv: widths of conv1..conv7; up: widths of upconv7..upconv1; scale: output scale (0.1);
    correlation: 0 (the authors' net) or the radius of a `CorrelationFeatures` volume that conv4 also reads;
    block_match: 0 (the authors' net) or the radius in 4-px cells of a `BlockMatchFeatures` match that iconv4..1
    also read, its displacement added to each flow head through a learnt gate (a 1x1 conv of the head's input;
    match_gate: of the head's input, the match's features and its evidence (`BlockMatchFeatures(evidence=True)`:
    what the match gains over no motion), so that the gate can open on the match's own evidence where the decoder's
    few channels carry nothing, as they carry no -x motion in the shipped net)."""

    def __init__(self, conv: Sequence[int] = (32, 64, 128, 256, 512, 512, 512),
                 up: Sequence[int] = (512, 512, 256, 128, 64, 32, 16), scale: float = 0.1,
                 correlation: int = 0, block_match: int = 0, match_gate: bool = False):
        super().__init__()
        self.scale = scale
        c, u = list(conv), list(up)
        ks = (7, 5, 3, 3, 3, 3, 3)
        self.corr = CorrelationFeatures(correlation) if correlation else None
        self.bm = BlockMatchFeatures(block_match, scale, evidence=match_gate) if block_match else None
        if match_gate and self.bm is None:
            raise ValueError("model.flow_match_gate needs the block match (model.flow_block_match > 0)")
        self.match_gate = bool(match_gate)
        bm_ch = BlockMatchFeatures.FEATURES if self.bm is not None else 0
        cins = [IN_CHANNELS] + c[:-1]
        if self.corr is not None:
            cins[3] += self.corr.channels  # conv4 reads conv3 (1/8) and the correlation at 1/8
        for i in range(7):
            setattr(self, f"conv{i + 1}", _conv(cins[i], c[i], ks[i]))
        # upconv7..1 and iconv7..1; skips from conv6..conv1, and the coarser flow from iconv4 down
        ups_in = [c[6]] + u[:-1]
        skips = [c[5], c[4], c[3], c[2], c[1], c[0], 0]
        for k, lvl in enumerate(range(7, 0, -1)):
            setattr(self, f"upconv{lvl}", _upconv(ups_in[k], u[k]))
            extra = (2 if lvl <= 3 else 0) + (bm_ch if lvl <= 4 else 0)
            setattr(self, f"iconv{lvl}", _iconv(u[k] + skips[k] + extra, u[k]))
        for lvl, ch in zip((4, 3, 2, 1), (u[3], u[4], u[5], u[6])):
            head = nn.Conv2d(ch, 2, 1)
            nn.init.normal_(head.weight, std=1e-3)  # start near zero residual flow: the static case
            nn.init.zeros_(head.bias)
            setattr(self, f"flow{lvl}", head)
            if self.bm is not None:
                gate = nn.Conv2d(ch + (bm_ch + 1 if self.match_gate else 0), 1, 1)
                nn.init.zeros_(gate.weight)  # starts closed: the net without the match
                nn.init.zeros_(gate.bias)
                setattr(self, f"gate{lvl}", gate)

    def forward(self, x) -> Dict[int, torch.Tensor]:
        bm_disp, bm_feats = self.bm(x) if self.bm is not None else (None, None)
        feats = [x]
        for i in range(1, 8):
            inp = feats[-1]
            if i == 4 and self.corr is not None:
                cv = self.corr(x)
                inp = torch.cat([inp, _crop_like(cv, inp)], 1)
            feats.append(getattr(self, f"conv{i}")(inp))
        y = feats[7]
        flows = {}
        flow = None
        for lvl in range(7, 0, -1):
            skip = feats[lvl - 1] if lvl > 1 else None
            ref = skip if skip is not None else x
            y = _crop_like(getattr(self, f"upconv{lvl}")(y), ref)
            parts = [y] + ([skip] if lvl > 1 else [])
            if lvl <= 3:  # the coarser flow, upsampled x2 then cropped (not resized to the odd size)
                up = F.interpolate(flow, scale_factor=2, mode="bilinear", align_corners=False)
                parts.append(_crop_like(up, ref))
            match = resize_to(bm_feats, y) if lvl <= 4 and bm_feats is not None else None
            if match is not None:
                parts.append(match[:, :BlockMatchFeatures.FEATURES])
            y = getattr(self, f"iconv{lvl}")(torch.cat(parts, 1))
            if lvl <= 4:
                head = getattr(self, f"flow{lvl}")(y)
                if bm_disp is not None:
                    g_in = torch.cat([y, match], 1) if self.match_gate else y
                    head = head + getattr(self, f"gate{lvl}")(g_in) * resize_to(bm_disp, y)
                flow = self.scale * head
                flows[lvl - 1] = flow
        return flows


def added_parts(src: ResidualFlowNet, dst: ResidualFlowNet) -> list:
    """What `dst` has that `src` lacks, for a log line: "a correlation volume (radius r)", "a block match (radius r
    cells)"; ValueError where src has a part dst lacks (that is not a growth)."""
    parts = []
    for name, what in (("corr", "a correlation volume (radius {})"), ("bm", "a block match (radius {} cells)")):
        mine, theirs = getattr(dst, name), getattr(src, name)
        if theirs is not None and mine is None:
            raise ValueError(f"the flow net to load has {what.format(theirs.radius)}, which this one lacks")
        if mine is not None and theirs is None:
            parts.append(what.format(mine.radius))
    if src.bm is not None and dst.bm is not None:
        if src.match_gate and not dst.match_gate:
            raise ValueError("the flow net to load has gates that read the match, which this one lacks")
        if dst.match_gate and not src.match_gate:
            parts.append("gates that read the match")
    return parts


@torch.no_grad()
def grow_flow_net(src: ResidualFlowNet, dst: ResidualFlowNet) -> None:
    """Copies `src` into `dst`, the same widths with matching parts added (`added_parts`: a correlation volume,
    a block match), so that dst computes exactly src's flow: a layer that reads a new part has its weights on those
    input channels (the last ones) at zero -- conv4 for the correlation, iconv4..1 for the match, the gates for the
    match's features --, new gates start at zero (closed), and the correlation encoder keeps its random
    initialisation (it gets a gradient through conv4's weights once they move)."""
    if not added_parts(src, dst):
        raise ValueError("grow_flow_net: the net to fill has no part the loaded one lacks")
    theirs = src.state_dict()
    for k, v in dst.state_dict().items():
        if k in theirs and theirs[k].shape == v.shape:
            v.copy_(theirs[k])
        elif k in theirs:
            v.zero_()
            v[:, :theirs[k].shape[1]] = theirs[k]
        elif k.startswith("gate"):
            v.zero_()


def _image_similarity(x, y, alpha: float = 0.85):
    """The authors' per-channel rigid error: alpha (1 - SSIM) / 2 + (1 - alpha) |x - y| (B x 3 x H x W)."""
    return alpha * ((1 - ssim_map(x, y)) / 2).clamp(0, 1) + (1 - alpha) * (x - y).abs()


def _l2(x):
    """The authors' L2_norm: ||(|x| + 1e-10)||_2 over channels, B x 1 x H x W."""
    return (x.abs() + 1e-10).norm(dim=1, keepdim=True)


def rigid_error_norm(x, y):
    """The flow-net input's last channel: `_l2` of `_image_similarity(x, y)`, B x 1 x H x W."""
    return _l2(_image_similarity(x, y))


def flow_net_input(layout: str, cur, src, mono_disp, T_cur_to_src, K, depth_range, bins_range,
                   error_fn=rigid_error_norm):
    """The 12 input channels (B x 12 x H x W) and the rigid flow in it (B x 2 x H x W, pixels).

    cur, src: B x 3 x H x W in [0, 1]; mono_disp: the teacher's sigmoid disparity at H x W (B x 1 x H x W);
    T_cur_to_src: B x 4 x 4; K: B x 3 x 3 at H x W; depth_range: (min_depth, max_depth) of disp_to_depth;
    bins_range: the adaptive-bin (min, max). See FLOW_INPUTS for the two layouts. error_fn:
    `rigid_error_norm` or its compiled version (dsdepth.model.compiled)."""
    if layout == "authors_eval":
        _, depth = disp_to_depth(mono_disp, *bins_range)
        flow = rigid_flow(depth, K, T_cur_to_src)
        warped = warp_by_flow_w_normalised(src, flow)
        return torch.cat([src, cur, warped, flow, error_fn(cur, warped)], 1), flow
    if layout == "authors_train":
        _, depth = disp_to_depth(mono_disp, *depth_range)
        flow = rigid_flow(depth, K, invert_pose(T_cur_to_src))
        warped = warp_by_flow_w_normalised(cur, flow)
        return torch.cat([cur, src, warped, flow, error_fn(src, warped)], 1), flow
    raise ValueError(f"flow-net input layout must be one of {FLOW_INPUTS}, got {layout!r}")
