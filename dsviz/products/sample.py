"""Per-sample slicing, done one way: `Diagnostics` (a batch, torch) -> one sample as numpy arrays.

    s = sample_of(diag, i)        # {field name: numpy array}, None fields left out

Shapes of a sample (h, w = H/4, W/4):
    depth_bins D · cost_*, missing_*, fused_activation D x h x w · occlusion_*, fusion_choice,
    lowest_cost_depth_* h x w (cost_oracle / lowest_cost_depth_oracle only with the true pose) · residual_flow, rigid_flow, gt_flow 2 x H x W · depth, mono_depth,
    gt_depth, photometric_error_*, gt_dynamic_mask, gt_occlusion, consistency_mask H x W ·
    color, color_source, warped_* 3 x H x W in [0, 1] · pose, gt_pose 4 x 4 · K 3 x 3.
Floats are float32 (AMP's float16/bfloat16 are widened), masks bool, fusion_choice uint8.
"""
from __future__ import annotations

from dataclasses import fields
from typing import Dict, List, Tuple

import numpy as np

Sample = Dict[str, np.ndarray]
# B x 1 x H x W fields whose channel is dropped
SINGLE_CHANNEL = ("depth", "mono_depth", "gt_depth", "photometric_error_static", "photometric_error_dynamic",
                  "gt_dynamic_mask", "gt_occlusion")
SHARED = ("depth_bins",)  # not batched


def volumes_of(s) -> Tuple[str, ...]:
    """The cost volumes a sample (or a `matching_curves` dict) has, in drawing order: the model's three
    (palette.VOLUMES), then the oracle where `cost_oracle` exists (data with the true pose)."""
    from .palette import ORACLE, VOLUMES

    return VOLUMES + ((ORACLE,) if f"cost_{ORACLE}" in s else ())


def to_numpy(x) -> np.ndarray:
    """A tensor (any device, any float dtype) or array -> numpy; floats as float32."""
    if hasattr(x, "detach"):
        x = x.detach()
        if x.is_floating_point():
            x = x.float()
        x = x.cpu().numpy()
    a = np.asarray(x)
    return a.astype(np.float32) if a.dtype.kind == "f" and a.dtype != np.float32 else a


def sample_of(diag, i: int = 0) -> Sample:
    """Sample i of a `Diagnostics` batch (any device) -> field -> numpy array of the shapes above."""
    n = diag.batch_size
    if not 0 <= i < n:
        raise ValueError(f"sample {i} is outside the batch of {n}")
    out: Sample = {}
    for f in fields(diag):
        v = getattr(diag, f.name)
        if v is None:
            continue
        a = to_numpy(v if f.name in SHARED else v[i])
        if f.name in SINGLE_CHANNEL and a.ndim == 3 and a.shape[0] == 1:
            a = a[0]
        if f.name == "K":
            a = a.reshape(-1, a.shape[-1])[:3, :3]
        out[f.name] = a
    return out


def samples_of(diag, n: int = None):
    """The first n samples (all by default) as a list of `sample_of` dicts."""
    n = diag.batch_size if n is None else min(int(n), diag.batch_size)
    return [sample_of(diag, i) for i in range(n)]


def matched_samples(outputs, batch_size: int) -> List[int]:
    """Indices of the samples whose cost volumes were matched against the shown source frame: not the
    ones matching augmentation changed (`Outputs.augmentation_mask`, B x 1 x 1 x 1: a static camera,
    where the volume was matched against the current frame itself, or no volume at all). Every viewer
    shows `color_source` and the pose beside each volume, so an augmented sample would pair a volume
    with the wrong frame. Without the mask (inference) every sample."""
    m = getattr(outputs, "augmentation_mask", None)
    if m is None:
        return list(range(batch_size))
    m = to_numpy(m).reshape(-1)
    return [i for i in range(batch_size) if i >= len(m) or m[i] < 0.5]


def head(diag, n: int):
    """The first n samples of a `Diagnostics` batch as a Diagnostics on the CPU (copies, so the
    trainer may reuse its tensors; dtypes kept). What the snapshot writer and the live Viser
    observer take from the training thread."""
    kw = {}
    for f in fields(diag):
        v = getattr(diag, f.name)
        kw[f.name] = None if v is None else (v.detach() if f.name in SHARED else v[:n].detach()).cpu().clone()
    return type(diag)(**kw)
