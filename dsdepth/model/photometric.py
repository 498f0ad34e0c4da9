"""SSIM and the photometric (SSIM + L1) error: one home for the constants and the 3 x 3 box filter.

The cost volume (`cost_volume`), the flow-net input (`networks.flow_net`), the diagnostics
(`model`) and the training losses (`dsdepth.training.losses`) all compare images with these, so they
live on the model side and the networks never import training code.
Images B x C x H x W; SSIM per pixel and channel in [-1, 1]; errors B x 1 x H x W.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

Tensor = torch.Tensor
SSIM_C1, SSIM_C2 = 0.01 ** 2, 0.03 ** 2  # (K1 L)^2, (K2 L)^2 with L = 1 (Wang et al. 2004; Monodepth2)


def box3_mean(t: Tensor, hdim: int) -> Tensor:
    """Valid 3 x 3 box mean over dims (hdim, hdim + 1), as two separable passes: sizes shrink by 2."""
    h, w = t.shape[hdim], t.shape[hdim + 1]
    r = t.narrow(hdim + 1, 0, w - 2) + t.narrow(hdim + 1, 1, w - 2) + t.narrow(hdim + 1, 2, w - 2)
    return (r.narrow(hdim, 0, h - 2) + r.narrow(hdim, 1, h - 2) + r.narrow(hdim, 2, h - 2)) * (1.0 / 9.0)


class _Box3(torch.autograd.Function):
    """Valid 3 x 3 box mean (B x C x H x W -> B x C x H-2 x W-2), the cost volume's separable sums; the
    backward of a valid box filter is the full box filter of the gradient (the kernel is symmetric).
    Hand-written rather than `avg_pool2d(3, 1)` because it is faster on the CPU, forward and backward:
    `benchmarks/bench_handwritten.py` (table in benchmarks/README.md)."""

    @staticmethod
    def forward(ctx, t):
        return box3_mean(t, 2)

    @staticmethod
    def backward(ctx, g):
        return box3_mean(F.pad(g, (2, 2, 2, 2)), 2)


def ssim_from_moments(mu_x: Tensor, mu_y: Tensor, sig_x: Tensor, sig_y: Tensor, sig_xy: Tensor) -> Tensor:
    """SSIM from window means, variances and covariance (any equal shapes)."""
    num = (2 * mu_x * mu_y + SSIM_C1) * (2 * sig_xy + SSIM_C2)
    den = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (sig_x + sig_y + SSIM_C2)
    return num / den


def ssim_map(x: Tensor, y: Tensor) -> Tensor:
    """Per-pixel, per-channel SSIM (3 x 3 windows, reflection padding), B x C x H x W in [-1, 1]."""
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    box = _Box3.apply
    mu_x, mu_y = box(x), box(y)
    sig_x = box(x * x) - mu_x ** 2
    sig_y = box(y * y) - mu_y ** 2
    sig_xy = box(x * y) - mu_x * mu_y
    return ssim_from_moments(mu_x, mu_y, sig_x, sig_y, sig_xy)


def reprojection_error(pred: Tensor, target: Tensor, alpha: float = 0.85) -> Tensor:
    """Eq. 8: alpha/2 (1 - SSIM) + (1 - alpha) |I - I_hat|, averaged over channels -> B x 1 x H x W."""
    l1 = (pred - target).abs().mean(1, keepdim=True)
    dssim = ((1 - ssim_map(pred, target)) / 2).clamp(0, 1).mean(1, keepdim=True)
    return alpha * dssim + (1 - alpha) * l1
