"""Depth bins, the static and dynamic cost volumes (Eq. 11-13, 18), fusion (Eq. 7), matching probability.

Shapes: features B x C x h x w (any tensors: network features or RGB), bins D, volumes B x D x h x w.
A hypothesis (pixel u, depth d) samples the source at proj(K, T, backproject(u, d)) (static volume)
or at that location + residual_flow(u) (dynamic volume, Eq. 13). Flows are pixels at h x w.
Lower cost = better match.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Tuple

import torch
import torch.nn.functional as F

from .geometry import as_3x3, pixel_grid, pixels_to_grid

Tensor = torch.Tensor
EDGE = 2  # px: hypotheses landing this close to the source border, and this border of the current map, are missing
SSIM_C1, SSIM_C2 = 0.01 ** 2, 0.03 ** 2
METRICS = ("photometric", "l1", "ssim")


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
        """B x h x w depth of the argmin bin."""
        return _bins_per_batch(bins, self.cost.shape[0]).gather(1, self.cost.argmin(1).flatten(1)).view(
            self.cost.shape[0], *self.cost.shape[2:])


def depth_bins(min_depth, max_depth, n: int, spacing: str = "linear", device=None) -> Tensor:
    """(n,) hypothesised depths from min_depth to max_depth, ascending.
    spacing "linear" in depth (ManyDepth's default) or "inverse" (linear in 1/depth)."""
    min_depth = float(min_depth)
    max_depth = float(max_depth)
    if not (0 < min_depth < max_depth):
        raise ValueError(f"depth bins need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
    if spacing == "linear":
        return torch.linspace(min_depth, max_depth, n, device=device)
    if spacing == "inverse":
        return 1.0 / torch.linspace(1.0 / min_depth, 1.0 / max_depth, n, device=device)
    raise ValueError(f"spacing must be 'linear' or 'inverse', got {spacing!r}")


def _bins_per_batch(bins: Tensor, b: int) -> Tensor:
    return bins.reshape(1, -1).expand(b, -1) if bins.dim() == 1 else bins


def hypothesis_pixels(bins: Tensor, K: Tensor, T: Tensor, h: int, w: int) -> Tuple[Tensor, Tensor]:
    """Where each (bin, pixel) hypothesis lands in the source.

    bins: D or B x D; K: B x 3 x 3 at h x w; T: B x 4 x 4 (T_cur_to_src).
    Returns pix B x D x h x w x 2 (pixels) and in_front B x D x h x w bool (z > 0 in the source)."""
    K = as_3x3(K)
    b = K.shape[0]
    grid = pixel_grid(h, w, K.device, K.dtype)
    uv1 = torch.cat([grid, torch.ones_like(grid[:1])], 0).reshape(1, 3, h * w)
    rays = torch.inverse(K) @ uv1  # B x 3 x hw, z = 1
    a = K @ (T[:, :3, :3].to(K.dtype) @ rays)  # B x 3 x hw: image of the unit-depth point's direction
    c = K @ T[:, :3, 3:].to(K.dtype)  # B x 3 x 1
    d = _bins_per_batch(bins.to(K.dtype), b)[:, :, None, None]  # B x D x 1 x 1
    p = d * a[:, None] + c[:, None]  # B x D x 3 x hw
    z = p[:, :, 2]
    in_front = z > 1e-3
    xy = p[:, :, :2] / z.clamp_min(1e-3).unsqueeze(2)
    return xy.permute(0, 1, 3, 2).reshape(b, -1, h, w, 2), in_front.reshape(b, -1, h, w)


def _missing_mask(pix: Tensor, in_front: Tensor, h: int, w: int) -> Tensor:
    x, y = pix[..., 0], pix[..., 1]
    observed = (x >= EDGE) & (x <= w - 1 - EDGE) & (y >= EDGE) & (y <= h - 1 - EDGE) & in_front
    border = torch.ones(h, w, dtype=torch.bool, device=pix.device)
    border[EDGE:h - EDGE, EDGE:w - EDGE] = False
    return ~observed | border


def _pool3(x: Tensor) -> Tensor:
    """3 x 3 box mean over the last two dims, zero padded, as two separable passes of shifted sums
    (about 2.7x faster than avg_pool2d on CPU). Zero instead of SSIM's usual reflection padding:
    only the 1-px border differs, and the 2-px border is always missing, so observed entries are
    identical and no padded copy per bin is needed."""
    p = F.pad(x, (1, 1, 1, 1))
    r = p[..., :, :-2] + p[..., :, 1:-1] + p[..., :, 2:]
    return (r[..., :-2, :] + r[..., 1:-1, :] + r[..., 2:, :]) * (1.0 / 9.0)


def _chunk_cost(warped: Tensor, cur: Tensor, mu_y: Tensor, sig_y: Tensor, metric: str, alpha: float) -> Tensor:
    """warped: B x C x Dc x h x w, cur: B x C x 1 x h x w; returns B x Dc x h x w."""
    if metric == "l1":
        return (warped - cur).abs().mean(1)
    b, c, dc, h, w = warped.shape
    x = warped.reshape(b * c, dc, h, w)
    y = cur.reshape(b * c, 1, h, w)
    mu_x = _pool3(x)
    sig_x = _pool3(x * x) - mu_x * mu_x
    sig_xy = _pool3(x * y) - mu_x * mu_y
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sig_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sig_x + sig_y + SSIM_C2)
    dssim = (1 - num / den).clamp(0, 2).reshape(b, c, dc, h, w)
    if metric == "ssim":
        return dssim.mean(1)
    return alpha * dssim.mean(1) + (1 - alpha) * (warped - cur).abs().mean(1)


def build_cost_volume(cur_feats: Tensor, src_feats: Tensor, T_cur_to_src: Tensor, K: Tensor, bins: Tensor,
                      residual_flow: Optional[Tensor] = None, metric: str = "photometric", alpha: float = 0.4,
                      chunk: int = 16, cost_fn=None) -> CostVolume:
    """Static (residual_flow=None) or dynamic cost volume between the current and a source frame.

    cur_feats, src_feats: B x C x h x w; T_cur_to_src: B x 4 x 4; K: B x 3 x 3 at h x w;
    bins: D or B x D depths; residual_flow: B x 2 x h x w pixels added to the rigid sampling location.
    metric: "photometric" = alpha * (1 - SSIM) + (1 - alpha) * L1 over channels (Eq. 18, alpha = 0.4),
    "l1", or "ssim" (1 - SSIM); SSIM uses 3 x 3 windows per channel, averaged over channels.
    The current frame's SSIM statistics are computed once for all bins; bins are processed in chunks
    of `chunk` so that peak memory stays ~chunk/D of the full warped volume. `cost_fn` may replace the
    per-chunk cost (a torch.compile'd `_chunk_cost`, see `dsdepth.fast`).
    Missing entries are set to the per-pixel max of the observed costs (0 where none is observed).
    """
    if metric not in METRICS:
        raise ValueError(f"metric must be one of {METRICS}, got {metric!r}")
    if cur_feats.shape != src_feats.shape or cur_feats.dim() != 4:
        raise ValueError(f"cur_feats and src_feats must both be B x C x h x w, got {tuple(cur_feats.shape)} "
                         f"and {tuple(src_feats.shape)}")
    b, c, h, w = cur_feats.shape
    pix, in_front = hypothesis_pixels(bins, K, T_cur_to_src, h, w)
    if residual_flow is not None:
        if residual_flow.shape != (b, 2, h, w):
            raise ValueError(f"residual_flow must be {b} x 2 x {h} x {w}, got {tuple(residual_flow.shape)}")
        pix = pix + residual_flow.permute(0, 2, 3, 1).unsqueeze(1)
    missing = _missing_mask(pix, in_front, h, w)
    n_bins = pix.shape[1]
    grid = pixels_to_grid(pix, h, w)
    cur = cur_feats.unsqueeze(2)
    mu_y = sig_y = None
    if metric != "l1":
        y = cur_feats.reshape(b * c, 1, h, w)
        mu_y = _pool3(y)
        sig_y = _pool3(y * y) - mu_y * mu_y
    fn = cost_fn or _chunk_cost
    costs = []
    for d0 in range(0, n_bins, chunk):
        g = grid[:, d0:d0 + chunk]
        dc = g.shape[1]
        warped = F.grid_sample(src_feats, g.reshape(b, dc * h, w, 2), mode="bilinear",
                               padding_mode="zeros", align_corners=True).view(b, c, dc, h, w)
        costs.append(fn(warped, cur, mu_y, sig_y, metric, alpha))
    cost = torch.cat(costs, 1) if len(costs) > 1 else costs[0]
    return CostVolume(fill_missing_with_max(cost, missing), missing)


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
