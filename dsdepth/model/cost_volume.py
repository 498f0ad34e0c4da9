"""Depth bins, the static and dynamic cost volumes (Eq. 11-13, 18), fusion (Eq. 7), matching probability.

Shapes: features B x C x h x w (any tensors: network features or RGB), bins D, volumes B x D x h x w.
A hypothesis (pixel u, depth d) samples the source at proj(K, T, backproject(u, d)) (static volume)
or at that location + residual_flow(u) (dynamic volume, Eq. 13). Flows are pixels at h x w.
Lower cost = better match.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F
from torch.utils.checkpoint import checkpoint

from dsdepth.model.geometry import as_3x3, pixel_rays, pixels_to_grid
from dsdepth.model.photometric import box3_mean, ssim_from_moments

Tensor = torch.Tensor
EDGE = 2  # px: hypotheses landing this close to the source border, and this border of the current map, are missing
# Training recomputes bin chunks in backward (activation checkpointing) only when the warped feature
# volume B x C x D x h x w exceeds this many elements (the paper's KITTI batch: ~570M). Below it, keeping
# the chunk intermediates costs a few hundred MB at most and saves a second forward pass per step.
RECOMPUTE_ABOVE = 2 ** 25
# The compiled chunk cost is memory-bound: its loops pass over the warped chunk B x Dc x h x w x C a few
# times, so chunks of about this many elements (8 MB) stay in cache (~20% faster than 16 bins at 640x192).
FAST_CHUNK_ELEMENTS = 2 ** 21
METRICS = ("photometric", "l1", "ssim")
FUSION_FORMS = ("paper", "authors")
# fusion_choice values: 0 static kept, 1 dynamic kept, 2 min of both (Eq. 7); 3 sum of both: the authors'
# complementary volume where exactly one of the two volumes observes the pixel at every hypothesis
CHOICE_STATIC, CHOICE_DYNAMIC, CHOICE_MIN, CHOICE_SUM = 0, 1, 2, 3


@dataclass
class CostVolume:
    """cost: B x D x h x w (missing entries already set to the per-pixel max of observed costs);
    missing: B x D x h x w bool, the hypothesis landed outside the source or on its 2-px border
    (or behind the source camera), or the pixel is on the 2-px border of the current map."""

    cost: Tensor
    missing: Tensor

    @property
    def occlusion(self) -> Tensor:
        """B x h x w bool: the pixel is not observed at every hypothesis (the paper's occluded set O)."""
        return self.missing.any(1)

    def lowest_cost_depth(self, bins: Tensor) -> Tensor:
        """B x h x w depth of the argmin bin (`lowest_cost_depth`)."""
        return lowest_cost_depth(self.cost, bins)


def depth_bins(min_depth, max_depth, n: int, spacing: str = "linear", device=None) -> Tensor:
    """(n,) hypothesised depths from min_depth to max_depth, ascending.
    spacing "linear" in depth (ManyDepth's default), "inverse" (linear in 1/depth: uniform in pixel shift) or "log"
    (a constant ratio between neighbours: the same relative step, which is what AbsRel and delta<1.25 measure)."""
    min_depth = float(min_depth)
    max_depth = float(max_depth)
    if not (0 < min_depth < max_depth):
        raise ValueError(f"depth bins need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
    if spacing == "linear":
        return torch.linspace(min_depth, max_depth, n, device=device)
    if spacing == "inverse":
        return 1.0 / torch.linspace(1.0 / min_depth, 1.0 / max_depth, n, device=device)
    if spacing == "log":
        return torch.logspace(math.log10(min_depth), math.log10(max_depth), n, device=device)
    raise ValueError(f"spacing must be 'linear', 'inverse' or 'log', got {spacing!r}")


def _bins_per_batch(bins: Tensor, b: int) -> Tensor:
    return bins.reshape(1, -1).expand(b, -1) if bins.dim() == 1 else bins


def hypothesis_pixels(bins: Tensor, K: Tensor, T: Tensor, h: int, w: int) -> Tuple[Tensor, Tensor]:
    """Where each (bin, pixel) hypothesis lands in the source.

    bins: D or B x D; K: B x 3 x 3 at h x w; T: B x 4 x 4 (T_cur_to_src).
    Returns pix B x D x h x w x 2 (pixels) and in_front B x D x h x w bool (z > 0 in the source)."""
    K = as_3x3(K)
    b = K.shape[0]
    rays = pixel_rays(torch.inverse(K), h, w)  # B x 3 x hw, z = 1
    a = K @ (T[:, :3, :3].to(K.dtype) @ rays)  # B x 3 x hw: image of the unit-depth point's direction
    c = K @ T[:, :3, 3:].to(K.dtype)  # B x 3 x 1
    d = _bins_per_batch(bins.to(K.dtype), b)[:, :, None, None]  # B x D x 1 x 1
    p = d * a[:, None] + c[:, None]  # B x D x 3 x hw
    z = p[:, :, 2]
    in_front = z > 1e-3
    xy = p[:, :, :2] / z.clamp_min(1e-3).unsqueeze(2)
    return xy.permute(0, 1, 3, 2).reshape(b, -1, h, w, 2), in_front.reshape(b, -1, h, w)


@dataclass(frozen=True)
class CostForm:
    """How a cost entry is computed (docs/FIDELITY.md). metric/alpha: Eq. 18's mix of a 3 x 3 SSIM term
    and an L1 term, averaged over channels.

    ssim_scale  1.0: Eq. 18's alpha (1 - SSIM); 0.5: the authors' alpha (1 - SSIM) / 2 (their layers.SSIM).
    shared_l1   False: each volume scores its own warp (Eq. 11, 12); True (authors): the L1 term of both
                volumes is the channel mean of the element-wise min of |F^S - F| and |F^D - F|.
    edge_mask   "own": each volume is masked by where its own hypotheses land, x in [2, w - 3];
                "authors": both volumes use the static hypotheses' mask, x in [2, w - 2], y in [2, h - 2]."""

    metric: str = "photometric"
    alpha: float = 0.4
    ssim_scale: float = 1.0
    shared_l1: bool = False
    edge_mask: str = "own"

    def __post_init__(self):
        if self.metric not in METRICS:
            raise ValueError(f"metric must be one of {METRICS}, got {self.metric!r}")
        if self.edge_mask not in ("own", "authors"):
            raise ValueError(f"edge_mask must be 'own' or 'authors', got {self.edge_mask!r}")


def _missing_mask(pix: Tensor, in_front: Tensor, h: int, w: int, upper: int = EDGE) -> Tensor:
    """upper: margin to the right/bottom border (EDGE for "own", 1 for the authors' x <= w - 2)."""
    x, y = pix[..., 0], pix[..., 1]
    observed = (x >= EDGE) & (x <= w - 1 - upper) & (y >= EDGE) & (y <= h - 1 - upper) & in_front
    border = torch.ones(h, w, dtype=torch.bool, device=pix.device)
    border[EDGE:h - EDGE, EDGE:w - EDGE] = False
    return ~observed | border


# --------------------------------------------------------------------------- per-chunk costs
# Both layouts compute the same numbers: the eager path keeps grid_sample's B x C x D x h x w output,
# the compiled path (dsdepth.model.compiled) gathers into B x D x h x w x C, where the bilinear taps and the
# channel mean are contiguous and inductor fuses sampling, SSIM and L1 into two loops.
# SSIM windows are only evaluated where all 9 taps lie inside the map ("valid" 3 x 3 sums): the 1-px
# rim that reflection (or zero) padding would change lies inside the 2-px border that is missing by
# definition, so observed entries are exactly those of a padded SSIM, without a padded copy per bin.

def _current_stats(cur: Tensor, metric: str, hdim: int):
    """The current frame's SSIM statistics (mean, variance over valid windows), once for all bins and volumes."""
    if metric == "l1":
        return None, None
    mu_y = box3_mean(cur, hdim)
    return mu_y, box3_mean(cur * cur, hdim) - mu_y * mu_y


def _dssim(x: Tensor, cur: Tensor, mu_y: Tensor, sig_y: Tensor, hdim: int, cdim: int) -> Tensor:
    """(1 - SSIM) clamped to [0, 2], averaged over channels; 0 on the 1-px rim."""
    mu_x = box3_mean(x, hdim)
    sig_x = box3_mean(x * x, hdim) - mu_x * mu_x
    sig_xy = box3_mean(x * cur, hdim) - mu_x * mu_y
    return F.pad((1 - ssim_from_moments(mu_x, mu_y, sig_x, sig_y, sig_xy)).clamp(0, 2).mean(cdim), (1, 1, 1, 1))


def _cost_terms(warps, cur: Tensor, mu_y: Tensor, sig_y: Tensor, metric: str, alpha: float, ssim_scale: float,
                shared_l1: bool, hdim: int, cdim: int):
    """warps: the warped source of each volume (h x w at dims hdim, hdim + 1, channels at cdim), cur the
    current features broadcast over bins; returns one cost per warp, channels averaged."""
    l1 = None
    if metric != "ssim":
        if shared_l1 and len(warps) == 2:  # the authors' term: element-wise min, then the channel mean
            m = torch.minimum((warps[0] - cur).abs(), (warps[1] - cur).abs()).mean(cdim)
            l1 = [m, m]
        else:
            l1 = [(x - cur).abs().mean(cdim) for x in warps]
    if metric == "l1":
        return l1
    d = [ssim_scale * _dssim(x, cur, mu_y, sig_y, hdim, cdim) for x in warps]
    if metric == "ssim":
        return d
    return [alpha * di + (1 - alpha) * li for di, li in zip(d, l1)]


def _sampled_chunk_costs(src: Tensor, cur: Tensor, mu_y, sig_y, grids, metric: str, alpha: float,
                         ssim_scale: float = 1.0, shared_l1: bool = False):
    """Eager: grid_sample Dc bins at once per volume (src B x C x h x w, grids B x Dc x h x w x 2), then
    `_cost_terms` in the B x C x Dc x h x w layout; returns a list of B x Dc x h x w."""
    b, c, h, w = src.shape
    warps = []
    for grid in grids:
        dc = grid.shape[1]
        warps.append(F.grid_sample(src, grid.reshape(b, dc * h, w, 2), mode="bilinear", padding_mode="zeros",
                                   align_corners=True).view(b, c, dc, h, w))
    return _cost_terms(warps, cur, mu_y, sig_y, metric, alpha, ssim_scale, shared_l1, hdim=3, cdim=1)


def bilinear_gather(src_hwc: Tensor, grid: Tensor) -> Tensor:
    """grid_sample(bilinear, zeros padding, align_corners=True) written as four row gathers, for inductor.
    src_hwc: B x h x w x C; grid: B x Dc x h' x w' x 2 in [-1, 1]; returns B x Dc x h' x w' x C."""
    b, h, w, c = src_hwc.shape
    ix = (grid[..., 0] + 1) * (0.5 * (w - 1))  # grid_sample's own un-normalisation
    iy = (grid[..., 1] + 1) * (0.5 * (h - 1))
    x0, y0 = torch.floor(ix), torch.floor(iy)
    fx, fy = ix - x0, iy - y0
    x0, y0 = x0.long(), y0.long()
    flat = src_hwc.reshape(b * h * w, c)
    base = (torch.arange(b, device=grid.device) * (h * w)).view(b, 1, 1, 1)
    out = 0
    for dy, wy in ((0, 1 - fy), (1, fy)):
        for dx, wx in ((0, 1 - fx), (1, fx)):
            xi, yi = x0 + dx, y0 + dy
            inside = (xi >= 0) & (xi <= w - 1) & (yi >= 0) & (yi <= h - 1)
            idx = base + yi.clamp(0, h - 1) * w + xi.clamp(0, w - 1)
            out = out + (wx * wy * inside).unsqueeze(-1) * flat[idx]
    return out


def chunk_costs_hwc(src_hwc: Tensor, cur: Tensor, mu_y: Tensor, sig_y: Tensor, grids, metric: str,
                    alpha: float, ssim_scale: float = 1.0, shared_l1: bool = False):
    """Channels-last chunk costs, the function `dsdepth.model.compiled` compiles: samples and scores Dc bins of
    one or two volumes (static, dynamic). src_hwc: B x h x w x C; cur: B x 1 x h x w x C; mu_y/sig_y:
    B x 1 x h-2 x w-2 x C (None for l1); grids: tuple of B x Dc x h x w x 2 (normalised); returns a
    tuple of B x Dc x h x w."""
    warps = [bilinear_gather(src_hwc, g) for g in grids]
    return tuple(_cost_terms(warps, cur, mu_y, sig_y, metric, alpha, ssim_scale, shared_l1, hdim=2, cdim=4))


def build_cost_volume(cur_feats: Tensor, src_feats: Tensor, T_cur_to_src: Tensor, K: Tensor, bins: Tensor,
                      residual_flow: Optional[Tensor] = None, metric: str = "photometric", alpha: float = 0.4,
                      chunk: Optional[int] = None, cost_fn=None) -> CostVolume:
    """Static (residual_flow=None) or dynamic cost volume between the current and a source frame.

    cur_feats, src_feats: B x C x h x w; T_cur_to_src: B x 4 x 4; K: B x 3 x 3 at h x w;
    bins: D or B x D depths; residual_flow: B x 2 x h x w pixels added to the rigid sampling location.
    metric: "photometric" = alpha * (1 - SSIM) + (1 - alpha) * L1 over channels (Eq. 18, alpha = 0.4),
    "l1", or "ssim" (1 - SSIM); SSIM uses 3 x 3 windows per channel, averaged over channels.
    Bins are processed in chunks of `chunk` so that peak memory stays ~chunk/D of the full warped
    volume (default: 16, or about FAST_CHUNK_ELEMENTS warped entries on the compiled path; the numbers do
    not depend on it). `cost_fn`: a compiled `chunk_costs_hwc` (see `dsdepth.model.compiled`), used when no
    gradient is needed.
    Missing entries are set to the per-pixel max of the observed costs (0 where none is observed).
    """
    return build_cost_volumes(cur_feats, src_feats, T_cur_to_src, K, bins, [residual_flow],
                              CostForm(metric, alpha), chunk, cost_fn)[0]


def build_cost_volumes(cur_feats: Tensor, src_feats: Tensor, T_cur_to_src: Tensor, K: Tensor, bins: Tensor,
                       residual_flows: Sequence[Optional[Tensor]], form: CostForm = CostForm(),
                       chunk: Optional[int] = None, cost_fn=None) -> List[CostVolume]:
    """One volume per entry of residual_flows (None = static) between the same frame pair, as
    `build_cost_volume`, sharing the hypothesis pixels and the current frame's layout and SSIM statistics.
    `form` (CostForm) says how entries are scored and masked; its shared L1 term and the authors' edge
    mask need residual_flows = [None, flow] (static first)."""
    if cur_feats.shape != src_feats.shape or cur_feats.dim() != 4:
        raise ValueError(f"cur_feats and src_feats must both be B x C x h x w, got {tuple(cur_feats.shape)} "
                         f"and {tuple(src_feats.shape)}")
    b, c, h, w = cur_feats.shape
    if h < 2 * EDGE + 1 or w < 2 * EDGE + 1:
        raise ValueError(f"feature maps must be at least {2 * EDGE + 1} x {2 * EDGE + 1}, got {h} x {w}")
    for flow in residual_flows:
        if flow is not None and flow.shape != (b, 2, h, w):
            raise ValueError(f"residual_flow must be {b} x 2 x {h} x {w}, got {tuple(flow.shape)}")
    pair = len(residual_flows) == 2 and residual_flows[0] is None and residual_flows[1] is not None
    if (form.shared_l1 or form.edge_mask == "authors") and len(residual_flows) == 2 and not pair:
        raise ValueError("the shared L1 term and the authors' edge mask need residual_flows = [None, flow]")
    rigid, in_front = hypothesis_pixels(bins, K, T_cur_to_src, h, w)
    needs_grad = torch.is_grad_enabled() and (cur_feats.requires_grad or src_feats.requires_grad)
    fast = cost_fn is not None and not needs_grad  # compiled kernels are built for inference only
    if fast:  # channels-last: B x 1 x h x w x C
        cur = cur_feats.permute(0, 2, 3, 1).unsqueeze(1).contiguous()
        src = src_feats.permute(0, 2, 3, 1).contiguous()
        mu_y, sig_y = _current_stats(cur, form.metric, hdim=2)
    else:  # grid_sample reads a channels-last source ~1.4x faster; its output stays B x C x (Dc h) x w
        cur = cur_feats.unsqueeze(2)
        src = src_feats.contiguous(memory_format=torch.channels_last)
        mu_y, sig_y = _current_stats(cur, form.metric, hdim=3)
    recompute = needs_grad and len(residual_flows) * b * c * rigid.shape[1] * h * w > RECOMPUTE_ABOVE
    if chunk is None:
        chunk = min(16, max(1, FAST_CHUNK_ELEMENTS // (b * c * h * w))) if fast else 16
    pixes = [rigid if flow is None else rigid + flow.permute(0, 2, 3, 1).unsqueeze(1) for flow in residual_flows]
    if form.edge_mask == "authors":
        shared = _missing_mask(rigid, in_front, h, w, upper=1)
        missings = [shared for _ in pixes]
    else:
        missings = [_missing_mask(p, in_front, h, w) for p in pixes]
    grids = [pixels_to_grid(p, h, w) for p in pixes]
    # volumes are scored together (bins in chunks): the shared L1 term needs both warps of a chunk
    groups = [list(range(len(grids)))] if form.shared_l1 else [[i] for i in range(len(grids))]
    costs = [[] for _ in grids]
    for group in groups:
        for d0 in range(0, rigid.shape[1], chunk):
            gs = tuple(grids[i][:, d0:d0 + chunk] for i in group)
            args = (form.metric, form.alpha, form.ssim_scale, form.shared_l1)
            if fast:
                out = cost_fn(src, cur, mu_y, sig_y, tuple(g.contiguous() for g in gs), *args)
            elif recompute:  # keep only the inputs; recompute the chunk in backward (~10x less memory)
                out = checkpoint(_sampled_chunk_costs, src, cur, mu_y, sig_y, gs, *args, use_reentrant=False)
            else:
                out = _sampled_chunk_costs(src, cur, mu_y, sig_y, gs, *args)
            for i, o in zip(group, out):
                costs[i].append(o)
    volumes = []
    for cs, missing in zip(costs, missings):
        cost = torch.cat(cs, 1) if len(cs) > 1 else cs[0]
        volumes.append(CostVolume(fill_missing_with_max(cost, missing), missing))
    return volumes


def without_matching(volume: CostVolume, no_matching: Tensor) -> CostVolume:
    """Samples with no cost volume (no_matching: B bool; a zeroed pose, as the authors' and ManyDepth's
    "lookup_pose.sum() == 0 -> skip"): every entry 0 and missing."""
    keep = (~no_matching).view(-1, 1, 1, 1)
    return CostVolume(volume.cost * keep.to(volume.cost.dtype), volume.missing | ~keep)


def fill_missing_with_max(cost: Tensor, missing: Tensor) -> Tensor:
    """Sets missing entries of B x D x h x w costs to the per-pixel max over observed bins (0 if none)."""
    observed_max = cost.masked_fill(missing, float("-inf")).amax(1, keepdim=True)
    observed_max = torch.where(torch.isinf(observed_max), torch.zeros_like(observed_max), observed_max)
    return torch.where(missing, observed_max, cost)


def fuse_cost_volumes(static: CostVolume, dynamic: CostVolume, mode: str = "complementary") -> Tuple[Tensor, Tensor]:
    """The complementary branch of the fusion module (Eq. 7), per pixel.

    Returns fused B x D x h x w and choice B x h x w uint8: 0 = static kept (dynamic occluded, static
    visible), 1 = dynamic kept (static occluded, dynamic visible), 2 = min of both (both visible;
    also where both are occluded -- each then holds its max-filled entries, so the min keeps whatever
    either observed). mode "min" takes min(CV_S, CV_D) everywhere (choice 2); "static"/"dynamic"
    return that volume (choice 0/1)."""
    s, d = static.cost, dynamic.cost
    b, _, h, w = s.shape
    if mode == "static":
        return s, torch.zeros(b, h, w, dtype=torch.uint8, device=s.device)
    if mode == "dynamic":
        return d, torch.ones(b, h, w, dtype=torch.uint8, device=s.device)
    mn = torch.minimum(s, d)
    if mode == "min":
        return mn, torch.full((b, h, w), 2, dtype=torch.uint8, device=s.device)
    if mode != "complementary":
        raise ValueError(f"fusion mode must be complementary|min|static|dynamic, got {mode!r}")
    occ_s, occ_d = static.occlusion, dynamic.occlusion
    choice = torch.full((b, h, w), 2, dtype=torch.uint8, device=s.device)
    choice[occ_s & ~occ_d] = 1
    choice[occ_d & ~occ_s] = 0
    c = choice.unsqueeze(1)
    fused = torch.where(c == 1, d, torch.where(c == 0, s, mn))
    return fused, choice


def matching_probability(cost: Tensor, temperature: float = 0.1) -> Tensor:
    """B x D x h x w softmax of -cost / temperature over the depth bins: how strongly each hypothesis
    matches (the paper's Fig. 8b curves)."""
    return torch.softmax(-cost / temperature, dim=1)


@dataclass
class Complementary:
    """The non-learned complementary branch of the fusion module.
    cost: CV_com, the volume whose argmin is the lowest-cost depth (a cost: shown, and used by the
    consistency mask); fed: what the branch passes on to the network; choice: B x h x w uint8
    (CHOICE_*); confidence: B x h x w bool, a pixel observed at every hypothesis by either volume."""

    cost: Tensor
    fed: Tensor
    choice: Tensor
    confidence: Tensor


def complementary_volume(static: CostVolume, dynamic: CostVolume, form: str = "paper") -> Complementary:
    """CV_com in one of two forms (docs/FIDELITY.md).

    "paper" (Eq. 7): per pixel, the dynamic volume where the static one is occluded and the dynamic one
    visible, the static one in the opposite case, their min otherwise; fed as it is (the caller masks
    it with the confidence, as ManyDepth does).
    "authors" (their ResnetEncoderMatching.forward): with V_S, V_D = "observed at every hypothesis",
    fed = min(CV_S, CV_D) where both, CV_S + CV_D where exactly one, 0 where neither; the lowest-cost
    volume is min(CV_S, CV_D) + (CV_S + CV_D) where exactly one (choice 3), min elsewhere."""
    if form not in FUSION_FORMS:
        raise ValueError(f"fusion form must be one of {FUSION_FORMS}, got {form!r}")
    occ_s, occ_d = static.occlusion, dynamic.occlusion
    if form == "paper":
        cost, choice = fuse_cost_volumes(static, dynamic, "complementary")
        return Complementary(cost, cost, choice, ~(occ_s & occ_d))
    s, d = static.cost, dynamic.cost
    both = (~occ_s & ~occ_d).unsqueeze(1).to(s.dtype)
    one = (occ_s ^ occ_d).unsqueeze(1).to(s.dtype)
    mn, sm = torch.minimum(s, d), s + d
    choice = torch.where(occ_s ^ occ_d, CHOICE_SUM, CHOICE_MIN).to(torch.uint8)
    return Complementary(mn + one * sm, both * mn + one * sm, choice, ~(occ_s & occ_d))


def lowest_cost_index(cost: Tensor) -> Tensor:
    """B x h x w argmin bin of B x D x h x w costs. As ManyDepth and the authors, an entry of exactly 0
    (no observation at all) never wins: it is read as 100 (costs here lie in [0, ~2])."""
    return cost.masked_fill(cost == 0, 100.0).argmin(1)


def nearest_bin(depth: Tensor, bins: Tensor) -> Tensor:
    """B x h x w index of the bin (bins: D, metres) nearest each true depth (depth: B x h x w): the bin a
    volume's lowest cost should be at."""
    return (depth.unsqueeze(1) - bins.view(1, -1, 1, 1)).abs().argmin(1)


def lowest_cost_depth(cost: Tensor, bins: Tensor) -> Tensor:
    """B x h x w depth of `lowest_cost_index` (bins: D or B x D)."""
    b = cost.shape[0]
    idx = lowest_cost_index(cost)
    return _bins_per_batch(bins, b).gather(1, idx.flatten(1)).view(b, *cost.shape[2:])
