"""Diagnostics -> things a person can look at (numpy, viewer-agnostic): colourised depth and error
maps, flow colour wheel, mask overlays, fusion-choice segmentation, point clouds, matching curves,
probe pixels. Rerun, Viser and Gradio all draw from here, so they show the same thing the same way.

All functions take one sample (no batch dim) as numpy arrays or torch tensors.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import numpy as np

# fusion_choice values (Eq. 7) -> (label, RGB); the same legend in every viewer
FUSION_LEGEND = {0: ("static", (66, 135, 245)), 1: ("dynamic", (245, 93, 66)), 2: ("min", (140, 140, 140))}
VOLUMES = ("static", "dynamic", "fused")
VOLUME_COLORS = {"static": (66, 135, 245), "dynamic": (245, 93, 66), "fused": (60, 180, 75)}


def to_np(x) -> np.ndarray:
    if x is None:
        return None
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def squeeze_hw(x) -> np.ndarray:
    """Drops leading singleton dims down to H x W (or C x H x W if C > 1)."""
    a = to_np(x)
    while a.ndim > 2 and a.shape[0] == 1:
        a = a[0]
    return a


def chw_to_hwc_uint8(img) -> np.ndarray:
    """3 x H x W float [0, 1] -> H x W x 3 uint8."""
    a = squeeze_hw(img)
    if a.ndim == 3 and a.shape[0] == 3:
        a = a.transpose(1, 2, 0)
    return (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)


def _apply_cmap(v01: np.ndarray, cmap: str) -> np.ndarray:
    import cv2

    table = {"magma": cv2.COLORMAP_MAGMA, "turbo": cv2.COLORMAP_TURBO, "viridis": cv2.COLORMAP_VIRIDIS,
             "inferno": cv2.COLORMAP_INFERNO}[cmap]
    u8 = (np.clip(np.nan_to_num(v01), 0, 1) * 255).astype(np.uint8)
    return cv2.applyColorMap(u8, table)[..., ::-1].copy()


def colorize_depth(depth, vmin: Optional[float] = None, vmax: Optional[float] = None, cmap: str = "magma") -> np.ndarray:
    """H x W depth -> H x W x 3 uint8, coloured by inverse depth (near = bright) between the 5th and
    95th percentile of the valid pixels unless vmin/vmax (depths) are given. Invalid (<= 0) is black."""
    d = squeeze_hw(depth).astype(np.float32)
    valid = np.isfinite(d) & (d > 0)
    inv = np.zeros_like(d)
    inv[valid] = 1.0 / d[valid]
    if vmin is None or vmax is None:
        if valid.any():
            lo, hi = np.percentile(inv[valid], [5, 95])
        else:
            lo, hi = 0.0, 1.0
    else:
        lo, hi = 1.0 / vmax, 1.0 / vmin
    v = (inv - lo) / max(hi - lo, 1e-8)
    out = _apply_cmap(v, cmap)
    out[~valid] = 0
    return out


def colorize_scalar(x, vmin: float = None, vmax: float = None, cmap: str = "inferno") -> np.ndarray:
    """H x W scalar (errors, magnitudes) -> H x W x 3 uint8 between vmin and vmax (default 0, 99th pct)."""
    a = squeeze_hw(x).astype(np.float32)
    lo = 0.0 if vmin is None else vmin
    hi = (np.percentile(a[np.isfinite(a)], 99) if np.isfinite(a).any() else 1.0) if vmax is None else vmax
    return _apply_cmap((a - lo) / max(hi - lo, 1e-8), cmap)


def flow_to_color(flow, max_magnitude: Optional[float] = None) -> np.ndarray:
    """Flow (2 x H x W or H x W x 2, pixels) -> H x W x 3 uint8 colour wheel: hue = direction,
    saturation = magnitude / max_magnitude (default: the 99th percentile), white = no motion."""
    import cv2

    f = squeeze_hw(flow).astype(np.float32)
    if f.shape[0] == 2 and f.ndim == 3:
        f = f.transpose(1, 2, 0)
    mag = np.hypot(f[..., 0], f[..., 1])
    ang = (np.degrees(np.arctan2(-f[..., 1], -f[..., 0])) + 180.0) / 2.0  # 0..180 for OpenCV's hue
    m = max_magnitude if max_magnitude else max(float(np.percentile(mag, 99)), 1e-6)
    hsv = np.zeros(f.shape[:2] + (3,), np.uint8)
    hsv[..., 0] = ang.astype(np.uint8)
    hsv[..., 1] = (np.clip(mag / m, 0, 1) * 255).astype(np.uint8)
    hsv[..., 2] = 255
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)


def overlay_mask(rgb: np.ndarray, mask, color=(255, 0, 0), alpha: float = 0.55) -> np.ndarray:
    """Tints the pixels of a boolean mask (resized nearest to the image) on an H x W x 3 uint8 image."""
    m = resize_nearest(squeeze_hw(mask).astype(bool), rgb.shape[:2])
    out = rgb.copy()
    out[m] = ((1 - alpha) * out[m] + alpha * np.array(color)).astype(np.uint8)
    return out


def fusion_choice_to_color(choice) -> np.ndarray:
    """h x w fusion_choice (0/1/2) -> h x w x 3 uint8 with FUSION_LEGEND colours."""
    c = squeeze_hw(choice).astype(np.int64)
    lut = np.zeros((256, 3), np.uint8)
    for k, (_, rgb) in FUSION_LEGEND.items():
        lut[k] = rgb
    return lut[c]


def resize_nearest(a: np.ndarray, size_hw: Tuple[int, int]) -> np.ndarray:
    h, w = a.shape[:2]
    H, W = size_hw
    if (h, w) == (H, W):
        return a
    ys = np.minimum((np.arange(H) * h / H).astype(int), h - 1)
    xs = np.minimum((np.arange(W) * w / W).astype(int), w - 1)
    return a[ys][:, xs]


def backproject_np(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """H x W depth, 3x3 K -> H x W x 3 camera-frame points (x right, y down, z forward), integer pixel centres."""
    h, w = depth.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return np.stack([(xs - cx) / fx * depth, (ys - cy) / fy * depth, depth], -1)


def point_cloud(depth, K, colors=None, stride: int = 1, max_depth: Optional[float] = None,
                mask=None) -> Dict[str, np.ndarray]:
    """Back-projects a depth map. depth H x W, K 3x3 at that resolution; colors H x W x 3 uint8 (or
    None: coloured by depth). Returns points N x 3 float32 (camera frame, metres), colors N x 3 uint8,
    pixels N x 2 int (x, y) so a clicked point maps back to its pixel."""
    d = squeeze_hw(depth).astype(np.float32)
    K = to_np(K).reshape(-1, 3)[:3].astype(np.float32)
    pts = backproject_np(d, K)
    keep = np.isfinite(d) & (d > 0)
    if max_depth is not None:
        keep &= d <= max_depth
    if mask is not None:
        keep &= resize_nearest(squeeze_hw(mask).astype(bool), d.shape)
    sel = np.zeros_like(keep)
    sel[::stride, ::stride] = True
    keep &= sel
    ys, xs = np.nonzero(keep)
    if colors is None:
        colors = colorize_depth(d)
    colors = resize_nearest(np.asarray(colors), d.shape)
    return {"points": pts[ys, xs].astype(np.float32), "colors": colors[ys, xs].astype(np.uint8),
            "pixels": np.stack([xs, ys], 1).astype(np.int32)}


def abs_rel_error(depth, gt_depth) -> np.ndarray:
    """H x W |d - gt| / gt where gt > 0, else NaN."""
    d, g = squeeze_hw(depth).astype(np.float32), squeeze_hw(gt_depth).astype(np.float32)
    g = resize_nearest(g, d.shape)
    out = np.full(d.shape, np.nan, np.float32)
    v = g > 0
    out[v] = np.abs(d[v] - g[v]) / g[v]
    return out


def matching_curves(diag, x: int, y: int, temperature: float = 0.1, sample: int = 0) -> Dict[str, object]:
    """Matching probability along the depth bins at pixel (x, y) of the network-resolution image
    (H x W; the volumes are at H/4 x W/4): softmax(-cost / temperature) for each volume, plus the
    teacher, final and (if known) true depth at that pixel -- the paper's Fig. 8b for one pixel."""
    cs = to_np(diag.cost_static)[sample]
    D, h, w = cs.shape
    H, W = squeeze_hw(diag.depth[sample:sample + 1]).shape
    if not (0 <= x < W and 0 <= y < H):
        raise ValueError(f"pixel ({x}, {y}) is outside the {W}x{H} image")
    i, j = min(int(y * h / H), h - 1), min(int(x * w / W), w - 1)
    out = {"bins": to_np(diag.depth_bins).astype(np.float32), "pixel": (int(x), int(y)), "cell": (j, i)}
    for name in VOLUMES:
        c = to_np(getattr(diag, f"cost_{name}"))[sample, :, i, j].astype(np.float64)
        p = np.exp(-(c - c.min()) / temperature)
        out[name] = (p / p.sum()).astype(np.float32)
        out[f"cost_{name}"] = c.astype(np.float32)
        out[f"lowest_cost_depth_{name}"] = float(to_np(getattr(diag, f"lowest_cost_depth_{name}"))[sample, i, j])
    out["depth"] = float(squeeze_hw(diag.depth[sample:sample + 1])[y, x])
    out["mono_depth"] = float(squeeze_hw(diag.mono_depth[sample:sample + 1])[y, x])
    gt = None
    if getattr(diag, "gt_depth", None) is not None:
        g = squeeze_hw(diag.gt_depth[sample:sample + 1])
        g = resize_nearest(g, (H, W))
        gt = float(g[y, x]) if g[y, x] > 0 else None
    out["gt_depth"] = gt
    out["occluded_static"] = bool(to_np(diag.occlusion_static)[sample, i, j])
    out["occluded_dynamic"] = bool(to_np(diag.occlusion_dynamic)[sample, i, j])
    out["fusion_choice"] = FUSION_LEGEND[int(to_np(diag.fusion_choice)[sample, i, j])][0]
    return out


def probe_pixels(diag, sample: int = 0, per_kind: int = 1, seed: int = 0) -> List[Tuple[str, int, int]]:
    """A few pixels (kind, x, y) at network resolution worth a matching curve: on a moving object,
    in the static volume's occlusion, and on static background (ground truth decides where it
    exists; without it: the largest static-vs-dynamic disagreement stands in for 'moving')."""
    rng = np.random.default_rng(seed)
    H, W = squeeze_hw(diag.depth[sample:sample + 1]).shape
    border = 8
    inner = np.zeros((H, W), bool)
    inner[border:H - border, border:W - border] = True
    occ = resize_nearest(to_np(diag.occlusion_static)[sample].astype(bool), (H, W)) & inner
    dyn = None
    if getattr(diag, "gt_dynamic_mask", None) is not None:
        dyn = resize_nearest(squeeze_hw(diag.gt_dynamic_mask[sample:sample + 1]) > 0.5, (H, W)) & inner
    else:
        a = to_np(diag.lowest_cost_depth_static)[sample]
        b = to_np(diag.lowest_cost_depth_dynamic)[sample]
        rel = np.abs(a - b) / np.maximum(np.minimum(a, b), 1e-6)
        dyn = resize_nearest(rel > np.percentile(rel, 97), (H, W)) & inner & (rel.max() > 0.2)
    static = inner & ~occ & ~dyn
    out = []
    for kind, m in (("moving", dyn), ("occluded", occ), ("static", static)):
        ys, xs = np.nonzero(m)
        if len(xs) == 0:
            continue
        for k in rng.choice(len(xs), size=min(per_kind, len(xs)), replace=False):
            out.append((kind, int(xs[k]), int(ys[k])))
    return out
