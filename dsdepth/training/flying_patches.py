"""Flying patches: FlyingChairs-style moving objects pasted into a synthetic batch for `dsviz pretrain flow`.

Why: the renderer's movers are few and their residual flows have a street's directions (oncoming cars
move along the rigid flow, crossing cars sideways). The shipped flow net learnt the oncoming cars (26-39%
of the true residual on the 216 test images, at every total displacement up to 80 px) and gives no flow
at all (median gain 0.00) on crossing cars, the lead car and pedestrians, even where their total
displacement is under 16 px: it had learnt a prior on the direction, not to match. FlowNet-style nets
learn to match from FlyingChairs, whose objects move in random directions. Each patch here is a flat
object at one depth that moves by a random residual d (uniform in a disc of radius `max_residual` px) on
top of the rigid flow of its centre, so that its direction says nothing about its motion.

The truth stays exact: a patch is a texture crop (from the batch's own current frames) pasted into the
current frame at a box and into source frame -1 at the box moved by the integer total flow D (no
resampling); over the patch gt_flow = D, gt_depth = its depth, gt_dynamic_mask = 1; the current pixels
whose correspondence the pasted source patch now hides, and the patch pixels that leave the source image,
become gt_occlusion. The residual target, gt_flow minus the rigid flow of gt_depth under gt_pose/-1, is
then D minus the patch's rigid flow. Frame +1 is left as it was: the flow stage reads frames 0 and -1 only.
"""
from __future__ import annotations

import math
from typing import Dict

import torch

from dsdepth.model.geometry import rigid_flow

Tensor = torch.Tensor
PATCH_IMAGE_KEYS = ("color/", "color_aug/")


def _ellipse(h: int, w: int, device) -> Tensor:
    """h x w bool: the ellipse inscribed in an h x w box."""
    y = (torch.arange(h, device=device, dtype=torch.float32) + 0.5) / h * 2 - 1
    x = (torch.arange(w, device=device, dtype=torch.float32) + 0.5) / w * 2 - 1
    return y[:, None] ** 2 + x[None, :] ** 2 <= 1.0


def _randint(lo: int, hi: int, g: torch.Generator) -> int:
    """An integer in [lo, hi] (inclusive)."""
    return int(torch.randint(lo, hi + 1, (1,), generator=g))


@torch.no_grad()
def paste_flying_patches(batch: Dict[str, Tensor], patches: int, max_residual: float, generator: torch.Generator,
                         max_depth: float = 80.0) -> Dict[str, Tensor]:
    """A copy of `batch` (synthetic training keys: color[_aug]/0 and /-1 B x 3 x H x W, gt_depth,
    gt_dynamic_mask, gt_occlusion B x 1 x H x W, gt_flow B x 2 x H x W px towards frame -1, K/0, gt_pose/-1)
    with `patches` flying patches per sample, each an ellipse of a random size (1/12-1/4 of the width,
    1/8-1/3 of the height) whose residual flow is uniform in a disc of `max_residual` pixels. A patch over
    sky (no depth) sits at `max_depth` metres. The generator draws every choice (reproducible runs)."""
    out = {k: v.clone() if torch.is_tensor(v) else v for k, v in batch.items()}
    if patches <= 0:
        return out
    B, _, H, W = out["gt_depth"].shape
    dev = out["gt_depth"].device
    ys, xs = torch.meshgrid(torch.arange(H, device=dev), torch.arange(W, device=dev), indexing="ij")
    for b in range(B):
        K, T = out["K/0"][b:b + 1], out["gt_pose/-1"][b:b + 1]
        for _ in range(patches):
            ph, pw = _randint(max(H // 8, 2), max(H // 3, 2), generator), _randint(max(W // 12, 2), max(W // 4, 2), generator)
            y0, x0 = _randint(0, H - ph, generator), _randint(0, W - pw, generator)
            j = _randint(0, B - 1, generator)  # the texture: a crop of some current frame of the batch
            ty, tx = _randint(0, H - ph, generator), _randint(0, W - pw, generator)
            shape = _ellipse(ph, pw, dev)
            z = float(out["gt_depth"][b, 0, y0 + ph // 2, x0 + pw // 2])
            z = max_depth if z <= 0 else z
            depth = torch.full((1, 1, ph, pw), z, device=dev)
            Kb = K.clone()
            Kb[:, 0, 2] -= x0  # the box's own pixel frame, for the patch's rigid flow
            Kb[:, 1, 2] -= y0
            rig = rigid_flow(depth, Kb, T)[0]  # 2 x ph x pw px
            r = max_residual * float(torch.rand((), generator=generator)) ** 0.5
            a = 2 * math.pi * float(torch.rand((), generator=generator))
            D = rig[:, ph // 2, pw // 2] + torch.tensor([r * math.cos(a), r * math.sin(a)], device=dev)
            dx, dy = int(round(float(D[0]))), int(round(float(D[1])))
            # the current pixels whose source location the pasted patch will cover: hidden in frame -1
            sy0, sx0 = y0 + dy, x0 + dx
            src_mask = torch.zeros(H, W, dtype=torch.bool, device=dev)
            cy0, cy1, cx0, cx1 = max(sy0, 0), min(sy0 + ph, H), max(sx0, 0), min(sx0 + pw, W)
            if cy1 > cy0 and cx1 > cx0:
                src_mask[cy0:cy1, cx0:cx1] = shape[cy0 - sy0:cy1 - sy0, cx0 - sx0:cx1 - sx0]
            fx = (xs + out["gt_flow"][b, 0]).round().long()
            fy = (ys + out["gt_flow"][b, 1]).round().long()
            inside = (fx >= 0) & (fx < W) & (fy >= 0) & (fy < H)
            hidden = torch.zeros_like(inside)
            hidden[inside] = src_mask[fy[inside], fx[inside]]
            out["gt_occlusion"][b, 0][hidden] = 1.0
            # paste: the current frame at the box, the source at the box moved by D (clipped to the image)
            box = (slice(y0, y0 + ph), slice(x0, x0 + pw))
            for k in PATCH_IMAGE_KEYS:
                if k + "0" not in out:
                    continue
                tex = batch[k + "0"][j, :, ty:ty + ph, tx:tx + pw]
                out[k + "0"][b][:, box[0], box[1]][:, shape] = tex[:, shape]
                if k + "-1" in out and cy1 > cy0 and cx1 > cx0:
                    t = tex[:, cy0 - sy0:cy1 - sy0, cx0 - sx0:cx1 - sx0]
                    s = shape[cy0 - sy0:cy1 - sy0, cx0 - sx0:cx1 - sx0]
                    out[k + "-1"][b][:, cy0:cy1, cx0:cx1][:, s] = t[:, s]
            flow = out["gt_flow"][b][:, box[0], box[1]]
            flow[:, shape] = D.new_tensor([dx, dy]).view(2, 1)
            out["gt_depth"][b, 0][box][shape] = z
            out["gt_dynamic_mask"][b, 0][box][shape] = 1.0
            leaves = ((xs[box] + dx < 0) | (xs[box] + dx >= W) | (ys[box] + dy < 0) | (ys[box] + dy >= H)) & shape
            occ = out["gt_occlusion"][b, 0][box]
            occ[shape] = 0.0
            occ[leaves] = 1.0
    return out
