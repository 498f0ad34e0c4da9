"""2-D products: every image a viewer shows, from one sample (`dsviz.products.sample.sample_of`).

    imgs = images(s)      # {Diagnostics field name: H' x W' x 3 uint8}, at the field's own resolution

One rule per kind of map (palette.py): depths in `turbo`, linear in depth over the 1st-99th
percentile of the valid pixels (`depth_ranges`: final and teacher share one range, the truth has its
own, since a self-supervised model's units need not be metres); lowest-cost depths over the depth
bins' range; photometric errors 0 .. 99th percentile of both; flows through
torchvision's `flow_to_image` (the standard Middlebury colour wheel); masks tinted on the frame.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from . import palette

Range = Tuple[float, float]


def resize_nearest(a: np.ndarray, size_hw: Tuple[int, int]) -> np.ndarray:
    """h x w (x C) -> H x W (x C), nearest neighbour, any dtype: `cv2.resize(INTER_NEAREST)`, whose
    output pixel (i, j) reads input (floor(i h / H), floor(j w / W)) (cell (i, j) covers pixels
    i*H/h .. (i+1)*H/h); an H x W x 1 input keeps its channel axis."""
    import cv2

    a = np.asarray(a)
    h, w = a.shape[:2]
    H, W = size_hw
    if (h, w) == (H, W):
        return a
    # each pixel's bytes as channels: cv2 copies whole pixels, so every dtype (int64, bool) comes back exact
    raw = np.ascontiguousarray(a).reshape(h, w, -1).view(np.uint8)
    out = cv2.resize(raw, (int(W), int(H)), interpolation=cv2.INTER_NEAREST)
    return out.reshape(int(H), int(W), -1).view(a.dtype).reshape(int(H), int(W), *a.shape[2:])


def rgb_u8(img: np.ndarray) -> np.ndarray:
    """3 x H x W float in [0, 1] (or H x W x 3 uint8, returned as is) -> H x W x 3 uint8."""
    a = np.asarray(img)
    if a.dtype == np.uint8 and a.ndim == 3 and a.shape[-1] == 3:
        return a
    if a.ndim != 3 or a.shape[0] != 3:
        raise ValueError(f"expected a 3 x H x W image, got shape {a.shape}")
    return (np.clip(a.transpose(1, 2, 0), 0, 1) * 255 + 0.5).astype(np.uint8)


def colormap(v01: np.ndarray, name: str) -> np.ndarray:
    """H x W values in [0, 1] -> H x W x 3 uint8 RGB through an OpenCV colour map (turbo, inferno, ...)."""
    import cv2

    table = {"turbo": cv2.COLORMAP_TURBO, "inferno": cv2.COLORMAP_INFERNO, "magma": cv2.COLORMAP_MAGMA,
             "viridis": cv2.COLORMAP_VIRIDIS}[name]
    u8 = (np.clip(np.nan_to_num(v01), 0, 1) * 255 + 0.5).astype(np.uint8)
    return cv2.applyColorMap(u8, table)[..., ::-1].copy()


def _valid(d: np.ndarray) -> np.ndarray:
    return np.isfinite(d) & (d > 0)


def depth_range(*depths: np.ndarray) -> Range:
    """The one depth colour range: DEPTH_PERCENTILES (1st, 99th) of the valid (> 0) pixels of all
    the given maps together, so maps shown side by side share one scale. (1, 2) if none is valid."""
    v = np.concatenate([np.asarray(d, np.float32)[_valid(np.asarray(d, np.float32))] for d in depths if d is not None])
    if v.size == 0:
        return 1.0, 2.0
    lo, hi = (float(x) for x in np.percentile(v, palette.DEPTH_PERCENTILES))
    lo = max(lo, 1e-3)
    return lo, max(hi, lo * 1.001 + 1e-6)


def bins_range(bins: np.ndarray) -> Range:
    """The lowest-cost depths' colour range: the depth bins' (min, max)."""
    b = np.asarray(bins, np.float32)
    return float(b.min()), float(b.max())


def colorize_depth(depth: np.ndarray, rng: Range) -> np.ndarray:
    """H x W depth -> H x W x 3 uint8, DEPTH_CMAP linear in depth over rng = (near, far); invalid
    (<= 0, NaN) black."""
    d = np.asarray(depth, np.float32)
    lo, hi = rng
    out = colormap((d - lo) / max(hi - lo, 1e-8), palette.DEPTH_CMAP)
    out[~_valid(d)] = 0
    return out


def error_range(*errors: np.ndarray) -> Range:
    """(0, ERROR_PERCENTILE-th percentile) of the finite values of all given maps (1 if that is 0)."""
    v = np.concatenate([np.asarray(e, np.float32).ravel() for e in errors])
    v = v[np.isfinite(v)]
    hi = float(np.percentile(v, palette.ERROR_PERCENTILE)) if v.size else 1.0
    return 0.0, hi if hi > 0 else 1.0


def colorize_scalar(x: np.ndarray, rng: Range, cmap: str = palette.ERROR_CMAP) -> np.ndarray:
    """H x W scalar -> H x W x 3 uint8 over rng = (lo, hi)."""
    a = np.asarray(x, np.float32)
    lo, hi = rng
    return colormap((a - lo) / max(hi - lo, 1e-8), cmap)


def flow_colors(flow: np.ndarray) -> np.ndarray:
    """2 x H x W flow (pixels) -> H x W x 3 uint8 by torchvision's `flow_to_image`: hue = direction,
    saturation = magnitude relative to the largest in the map, white = no motion."""
    import torch
    from torchvision.utils import flow_to_image

    f = np.asarray(flow, np.float32)
    if f.ndim != 3 or f.shape[0] != 2:
        raise ValueError(f"flow must be 2 x H x W, got shape {f.shape}")
    return flow_to_image(torch.from_numpy(np.ascontiguousarray(f))).permute(1, 2, 0).numpy().copy()


def overlay(rgb: np.ndarray, mask: np.ndarray, color, alpha: float = palette.OVERLAY_ALPHA) -> np.ndarray:
    """Tints the pixels of a boolean mask (resized nearest to the image) on an H x W x 3 uint8 image."""
    m = resize_nearest(np.asarray(mask).astype(bool), rgb.shape[:2])
    out = rgb.copy()
    out[m] = ((1 - alpha) * out[m] + alpha * np.asarray(color, np.float32) + 0.5).astype(np.uint8)
    return out


def fusion_choice_colors(choice: np.ndarray) -> np.ndarray:
    """h x w fusion_choice (0/1/2/3) -> h x w x 3 uint8 in FUSION_LEGEND colours."""
    lut = np.zeros((256, 3), np.uint8)
    for k, (_, rgb) in palette.FUSION_LEGEND.items():
        lut[k] = rgb
    return lut[np.asarray(choice).astype(np.uint8)]


def consistency_colors(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The frame with the untrusted pixels (consistency_mask False) tinted UNTRUSTED_COLOR."""
    return overlay(rgb, ~np.asarray(mask).astype(bool), palette.UNTRUSTED_COLOR)


def abs_rel_error(depth: np.ndarray, gt_depth: np.ndarray) -> np.ndarray:
    """H x W |d - gt| / gt where gt > 0 (gt resized nearest to depth), else NaN."""
    d = np.asarray(depth, np.float32)
    g = resize_nearest(np.asarray(gt_depth, np.float32), d.shape)
    out = np.full(d.shape, np.nan, np.float32)
    v = g > 0
    out[v] = np.abs(d[v] - g[v]) / g[v]
    return out


def abs_rel_colors(err: np.ndarray) -> np.ndarray:
    """AbsRel map -> colours 0 .. ABS_REL_MAX (inferno); NaN (no ground truth) NO_DATA_COLOR."""
    out = colorize_scalar(np.nan_to_num(err, nan=0.0), (0.0, palette.ABS_REL_MAX))
    out[~np.isfinite(err)] = palette.NO_DATA_COLOR
    return out


def depth_ranges(s) -> Dict[str, Range]:
    """The colour range of each full-resolution depth of a sample: `depth` and `mono_depth` share
    `depth_range` of both (their colours compare), `gt_depth` (where known) has its own (metres,
    while the predictions may be in network units)."""
    shared = depth_range(s["depth"], s["mono_depth"])
    out = {"depth": shared, "mono_depth": shared}
    if "gt_depth" in s:
        out["gt_depth"] = depth_range(s["gt_depth"])
    return out


def images(s, keys: Optional[Sequence[str]] = None) -> Dict[str, np.ndarray]:
    """Every 2-D product of a sample, keyed by the Diagnostics field it shows (only those in `keys`
    if given): H x W x 3 uint8 at the field's own resolution (h x w for the volumes' maps; the
    occlusion tints at H x W, on the current frame)."""
    want = set(keys) if keys is not None else None

    def on(k):
        return (want is None or k in want) and k in s

    frame = rgb_u8(s["color"])
    out: Dict[str, np.ndarray] = {}
    for k in ("color", "color_source", "warped_static", "warped_dynamic"):
        if on(k):
            out[k] = rgb_u8(s[k])
    for k, rng in depth_ranges(s).items():
        if on(k):
            out[k] = colorize_depth(s[k], rng)
    brng = bins_range(s["depth_bins"])
    for v in palette.ALL_VOLUMES:  # the oracle's only where the sample has it (`on` checks)
        k = f"lowest_cost_depth_{v}"
        if on(k):
            out[k] = colorize_depth(s[k], brng)
    for k in ("residual_flow", "rigid_flow", "gt_flow"):
        if on(k):
            out[k] = flow_colors(s[k])
    for v in ("static", "dynamic"):
        if on(f"occlusion_{v}"):
            out[f"occlusion_{v}"] = overlay(frame, s[f"occlusion_{v}"], palette.OCCLUSION_COLOR)
    if on("fusion_choice"):
        out["fusion_choice"] = fusion_choice_colors(s["fusion_choice"])
    if on("consistency_mask"):
        out["consistency_mask"] = consistency_colors(frame, s["consistency_mask"])
    if on("gt_dynamic_mask"):
        out["gt_dynamic_mask"] = overlay(frame, s["gt_dynamic_mask"] > 0.5, palette.DYNAMIC_COLOR)
    errs = [s[f"photometric_error_{v}"] for v in ("static", "dynamic") if f"photometric_error_{v}" in s]
    if errs:
        erng = error_range(*errs)
        for v in ("static", "dynamic"):
            if on(f"photometric_error_{v}"):
                out[f"photometric_error_{v}"] = colorize_scalar(s[f"photometric_error_{v}"], erng)
    return out
