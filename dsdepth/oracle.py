"""The oracle cost volume: raw RGB, the true camera motion and the model's own bins and grid.

It answers "could anything have matched here?": where the oracle's lowest-cost depth is right and the
learned volume's is wrong, the failure is the model's; where both are wrong, the data's (no texture,
no parallax, a moving object). Frames are area-resized to the volume grid, K scaled with them.
"""
from __future__ import annotations

from typing import Tuple

import torch
import torch.nn.functional as F

from .cost_volume import CostVolume, build_cost_volume
from .geometry import as_3x3, scale_K

Tensor = torch.Tensor


def resize_to_grid(image: Tensor, size: Tuple[int, int]) -> Tensor:
    """B x C x H x W -> B x C x h x w by area averaging (the grid's pixels see whole input pixels)."""
    if tuple(image.shape[2:]) == tuple(size):
        return image
    return F.interpolate(image, size=size, mode="area")


@torch.no_grad()
def oracle_cost_volume(color: Tensor, color_source: Tensor, T_cur_to_src: Tensor, K: Tensor, bins: Tensor,
                       size: Tuple[int, int], metric: str = "photometric", alpha: float = 0.4) -> CostVolume:
    """Cost volume B x D x h x w between the current and source RGB frames under the true motion.

    color, color_source: B x 3 x H x W in [0, 1]; T_cur_to_src: B x 4 x 4 (true, metres);
    K: B x 3 x 3 at H x W; bins: D (or B x D) depths in metres; size: (h, w) of the volume grid.
    The volume follows `build_cost_volume` (static: no residual flow), so its missing mask and
    cost are comparable to the model's static volume bin for bin."""
    h, w = size
    H, W = color.shape[2:]
    Kg = scale_K(as_3x3(K).float(), w / W, h / H)
    return build_cost_volume(resize_to_grid(color.float(), size), resize_to_grid(color_source.float(), size),
                             T_cur_to_src.float(), Kg, bins, metric=metric, alpha=alpha)
