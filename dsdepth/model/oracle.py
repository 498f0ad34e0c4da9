"""The oracle cost volume: raw RGB, the true camera motion and the model's own bins and grid.

It answers "could anything have matched here?": where the oracle's lowest-cost depth is right and the
learned volume's is wrong, the failure is the model's; where both are wrong, the data's (no texture,
no parallax, a moving object).

It sits on the model's own grid: grid pixel x is input pixel x W/w -- 4x at the 1/4 grid, where the
strided encoder's features are centred and where the model's volume K (`subsample=True`) puts the ray.
So the oracle's cost at a grid pixel and the model's test the same ray, and both are scored against
the truth read at that pixel (`diagnostic_metrics.to_grid`). Frames are box-filtered around those
pixels (an odd box of about the stride, so the grid does not alias) and K follows them by the
subsampling rule of `resize_intrinsics`. (An area resize would centre grid pixel x at 4x + 1.5,
1.5 input pixels from the model's ray and from the truth it is scored against.)
"""
from __future__ import annotations

from typing import Tuple

import torch
import torch.nn.functional as F

from dsdepth.model.cost_volume import CostVolume, build_cost_volume, nearest_bin
from dsdepth.model.geometry import as_3x3, resize_intrinsics

Tensor = torch.Tensor


def _odd_box(factor: float) -> int:
    """The odd box width (input pixels) around a grid pixel for a stride of `factor` input pixels."""
    k = max(1, int(round(factor)))
    return k if k % 2 else k + 1


def resize_to_grid(image: Tensor, size: Tuple[int, int]) -> Tensor:
    """B x C x H x W -> B x C x h x w: grid pixel (x, y) is the mean of an odd box of input pixels
    centred on input pixel (x W/w, y H/h) (boxes clipped at the border average what they cover).
    The strides W/w and H/h must be integers (the model's grids are)."""
    H, W = image.shape[2:]
    h, w = size
    if (H, W) == (h, w):
        return image
    if H % h or W % w:
        raise ValueError(f"the grid {w}x{h} must divide the frame {W}x{H} by whole strides")
    fy, fx = H // h, W // w
    ky, kx = _odd_box(fy), _odd_box(fx)
    return F.avg_pool2d(image, (ky, kx), stride=(fy, fx), padding=(ky // 2, kx // 2), count_include_pad=False)


@torch.no_grad()
def oracle_cost_volume(color: Tensor, color_source: Tensor, T_cur_to_src: Tensor, K: Tensor, bins: Tensor,
                       size: Tuple[int, int], metric: str = "photometric", alpha: float = 0.4,
                       residual_flow=None) -> CostVolume:
    """Cost volume B x D x h x w between the current and source RGB frames under the true motion.

    color, color_source: B x 3 x H x W in [0, 1]; T_cur_to_src: B x 4 x 4 (true, metres);
    K: B x 3 x 3 at H x W; bins: D (or B x D) depths in metres; size: (h, w) of the volume grid.
    The volume follows `build_cost_volume` (static without residual_flow; with one, B x 2 x h x w pixels
    of the grid, the dynamic volume of Eq. 13), so its missing mask and cost are comparable to the
    model's volumes bin for bin."""
    h, w = size
    H, W = color.shape[2:]
    Kg = resize_intrinsics(as_3x3(K).float(), w / W, h / H, subsample=True)  # the model's grid (module docstring)
    return build_cost_volume(resize_to_grid(color.float(), size), resize_to_grid(color_source.float(), size),
                             T_cur_to_src.float(), Kg, bins, metric=metric, alpha=alpha,
                             residual_flow=None if residual_flow is None else residual_flow.float())


def truth_on_grid(depth: Tensor, valid: Tensor, size: Tuple[int, int]) -> Tuple[Tensor, Tensor]:
    """The true depth and its mask on a volume grid, the way `resize_to_grid` sees the frames.

    depth: B x 1 x H x W metres; valid: B x 1 x H x W bool (e.g. static, visible, depth > 0).
    Returns depth B x h x w, the mean over each grid pixel's box of input pixels, and valid B x h x w,
    true where *all* of those input pixels are valid (no grid pixel straddles sky, a moving object or
    an occlusion, so the mean is a depth of one surface patch)."""
    if depth.dim() != 4 or depth.shape[1] != 1 or valid.shape != depth.shape:
        raise ValueError(f"depth and valid must both be B x 1 x H x W, got {tuple(depth.shape)} and "
                         f"{tuple(valid.shape)}")
    v = valid.float()
    d = resize_to_grid(depth.float() * v, size)[:, 0]
    frac = resize_to_grid(v, size)[:, 0]
    ok = frac > 1 - 1e-4
    return torch.where(ok, d / frac.clamp_min(1e-6), torch.zeros_like(d)), ok


def oracle_scores(volume: CostVolume, bins: Tensor, depth: Tensor, valid: Tensor, observed: str = "true_bin"):
    """How well a volume's lowest-cost depth matches the true depth, on a grid.

    volume: B x D x h x w; bins: D (ascending, metres); depth, valid: B x h x w (`truth_on_grid`).
    observed: "true_bin" keeps pixels whose bin nearest the true depth is observed in the source,
    "all" only pixels observed at every bin (the paper's non-occluded set). Pixels whose true depth lies
    outside [bins[0], bins[-1]] are left out (no bin can be right there).
    Returns a dict of floats: delta (δ < 1.25), absrel, top1 (argmin = the true depth's nearest bin),
    within2 (|argmin - true bin| <= 2), n (pixels scored)."""
    if bins.dim() != 1 or bins.shape[0] != volume.cost.shape[1]:
        raise ValueError(f"bins must be a D = {volume.cost.shape[1]} vector, got {tuple(bins.shape)}")
    if observed not in ("true_bin", "all"):
        raise ValueError(f"observed must be 'true_bin' or 'all', got {observed!r}")
    bins = bins.to(depth)
    true_bin = nearest_bin(depth, bins)  # B x h x w
    seen = ~volume.missing.gather(1, true_bin.unsqueeze(1))[:, 0] if observed == "true_bin" else ~volume.occlusion
    keep = valid & seen & (depth >= bins[0]) & (depth <= bins[-1])
    arg = volume.cost.argmin(1)
    pred, gt = bins[arg][keep], depth[keep]
    n = int(keep.sum())
    if n == 0:
        return dict(delta=float("nan"), absrel=float("nan"), top1=float("nan"), within2=float("nan"), n=0)
    ratio = torch.maximum(pred / gt, gt / pred)
    off = (arg[keep] - true_bin[keep]).abs()
    return dict(delta=float((ratio < 1.25).float().mean()), absrel=float(((pred - gt).abs() / gt).mean()),
                top1=float((off == 0).float().mean()), within2=float((off <= 2).float().mean()), n=n)
