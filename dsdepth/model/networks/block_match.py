"""Block matching for the residual-flow net (`model.flow_block_match`; not in the paper or the authors' code).

Why: the authors' flow net (a FlowNetS) learnt, from the renderer's truth, the movers whose residual runs along
the rigid flow (oncoming cars, 26-39% of the true residual at 512x192) and gives the sideways ones no flow at all
(crossing cars: median gain 0.00 at every total displacement, `benchmarks/flow_by_magnitude.py --by-total`): it
scales its rigid-flow input channels instead of matching. A FlowNetS learns to match from FlyingChairs over
hundreds of thousands of steps; this budget has thousands. Plain block matching of the two images whose residual
motion the net estimates (input channels 3-5 and 6-8: the current frame and the source warped onto it by the rigid
flow), radius 8 cells of 4 px, puts the crossing cars' residual at 58.8% EPE of its length (median 4.3 px; the 72
test frames at 512x192, the shipped teacher and pose net) where the net reads 97.0%. The net gets the match and learns where to
trust it (`ResidualFlowNet`: its decoder reads these features, and a learnt gate adds the displacement to each
flow head).
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

CELL = 4      # px of the net's input per block-matching cell (the match runs at a quarter of its resolution)
WINDOW = 5    # cells: the SAD is averaged over a WINDOW x WINDOW block


def block_match(a: torch.Tensor, b: torch.Tensor, radius: int, window: int = WINDOW):
    """(displacement B x 2 x h x w in cells (x, y), cost B x 1 x h x w) of each cell p of a (B x C x h x w):
    the d in [-radius, radius]^2 whose window-averaged mean absolute difference of a(p) and b(p + d) is least
    (b edge-replicated beyond its border; ties go to the first d in row-major order from (-r, -r))."""
    B, C, h, w = a.shape
    k = 2 * radius + 1
    bp = F.pad(b, (radius, radius, radius, radius), mode="replicate")
    best = a.new_full((B, 1, h, w), float("inf"))
    disp = a.new_zeros(B, 2, h, w)
    for dy in range(k):
        shifted = torch.stack([bp[:, :, dy:dy + h, dx:dx + w] for dx in range(k)], 1)  # B x k x C x h x w
        cost = (a.unsqueeze(1) - shifted).abs().mean(2)  # B x k x h x w
        cost = F.avg_pool2d(cost, window, 1, window // 2, count_include_pad=False)
        c, i = cost.min(1, keepdim=True)
        better = c < best
        best = torch.where(better, c, best)
        disp[:, 0:1] = torch.where(better, (i - radius).to(a.dtype), disp[:, 0:1])
        disp[:, 1:2] = torch.where(better, torch.full_like(c, dy - radius), disp[:, 1:2])
    return disp, best


class BlockMatchFeatures(nn.Module):
    """input B x 12 x H x W (the flow net's) -> (displacement B x 2 x H/CELL x W/CELL in the flow heads' units, i.e.
    normalised grid units over the net's output scale; features B x 5 x H/CELL x W/CELL: the displacement split by
    sign, relu(x), relu(-x), relu(y), relu(-y), for the decoder's ReLU layers, and the match's cost x 10; with
    `evidence`, a 6th: what the match gains over no motion, (cost at displacement 0 - its cost) x 10, >= 0, which
    tells a mover the rigid warp missed (large) from a static pixel the warp aligned (0 where the argmin is 0)).
    No gradient: an argmin over images."""

    FEATURES = 5

    def __init__(self, radius: int, scale: float, evidence: bool = False):
        super().__init__()
        self.radius, self.scale, self.evidence = int(radius), float(scale), bool(evidence)

    def forward(self, x):
        with torch.no_grad():
            a, b = F.avg_pool2d(x[:, 3:6], CELL), F.avg_pool2d(x[:, 6:9], CELL)
            d, cost = block_match(a, b, self.radius)
            H, W = x.shape[2:]
            unit = d.new_tensor([CELL * 2.0 / max(W - 1, 1), CELL * 2.0 / max(H - 1, 1)]).view(1, 2, 1, 1)
            disp = d * unit / self.scale
            feats = torch.cat([disp.clamp_min(0), (-disp).clamp_min(0), 10.0 * cost], 1)[:, [0, 2, 1, 3, 4]]
            if self.evidence:
                still = F.avg_pool2d((a - b).abs().mean(1, keepdim=True), WINDOW, 1, WINDOW // 2,
                                     count_include_pad=False)
                feats = torch.cat([feats, 10.0 * (still - cost).clamp_min(0)], 1)
            return disp, feats


def resize_to(t: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
    """t (B x C x h x w) area-resized to ref's h x w (nearest where ref is larger)."""
    if t.shape[2:] == ref.shape[2:]:
        return t
    if t.shape[2] >= ref.shape[2]:
        return F.adaptive_avg_pool2d(t, ref.shape[2:])
    return F.interpolate(t, size=ref.shape[2:], mode="nearest")
