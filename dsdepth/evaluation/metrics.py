"""Depth metrics and the pieces of the standard evaluation protocols.

The seven metrics are the ones of Eigen et al. as computed by Monodepth2/ManyDepth
(`compute_errors`): AbsRel, SqRel, RMSE, RMSElog, and the threshold accuracies
delta < 1.25, 1.25^2, 1.25^3. Everything here works on *valid pixels already selected*;
crops, caps, median scaling and region masks are separate helpers so a protocol is a short
composition of them (see `dsdepth.evaluation.evaluate`).

Inputs may be numpy arrays or torch tensors (any device); results are python floats.
Arithmetic is done in float64 so small-set tests are exact to ~1e-12.
"""
from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple

import numpy as np

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
PAPER_HEADERS = ("AbsRel", "SqRel", "RMSE", "RMSElog", "δ<1.25", "δ<1.25²", "δ<1.25³")

# The depth caps of every protocol (Monodepth2/ManyDepth): gt valid in (MIN_DEPTH, MAX_DEPTH), the
# prediction clamped to [MIN_DEPTH, MAX_DEPTH] metres.
MIN_DEPTH, MAX_DEPTH = 1e-3, 80.0

# Garg/Eigen crop as fractions of the ground-truth size (rows top, bottom; cols left, right).
EIGEN_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)

# ManyDepth's Cityscapes protocol (manydepth/evaluate_depth.py, eval_split == "cityscapes"):
#   1. the ground truth (1024 x 2048) is cut to its top 75 %: gt[:int(round(0.75 * h))] — the
#      bottom quarter shows the ego car's bonnet (the input images were cut the same way by
#      CityscapesEvalDataset.get_color, h * 3 // 4);
#   2. the prediction is resized to that 768 x 2048 map, then *both* are cropped to
#      [256:, 192:1856] ("centre crop to the middle 50 %": top third and side margins removed);
#   3. valid = 1e-3 < gt < 80, median scaling, prediction capped to [1e-3, 80].
# The window numbers are pixels for 2048-wide maps; we keep them as fractions of the cut map
# (256/768 = 1/3, 192/2048, 1856/2048) so they give exactly those pixels at the standard size.
CITYSCAPES_KEEP_TOP = 0.75
CITYSCAPES_WINDOW = (256 / 768, 1.0, 192 / 2048, 1856 / 2048)


def _np64(x) -> np.ndarray:
    """numpy float64 copy of an array or tensor (tensors are detached and moved to the CPU)."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def compute_depth_metrics(gt, pred) -> Dict[str, float]:
    """The 7 depth metrics over the valid pixels given.

    gt, pred: same-shape arrays/tensors of positive depths (any shape, usually 1-D after masking).
    Returns dict abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3 (python floats):
      abs_rel = mean(|g - p| / g)       sq_rel = mean((g - p)^2 / g)
      rmse = sqrt(mean((g - p)^2))      rmse_log = sqrt(mean((log g - log p)^2))
      a_k = fraction with max(g/p, p/g) < 1.25^k
    """
    g, p = _np64(gt).ravel(), _np64(pred).ravel()
    if g.shape != p.shape:
        raise ValueError(f"gt and pred must have the same number of pixels, got {g.size} and {p.size}")
    if g.size == 0:
        raise ValueError("no valid pixels to evaluate (empty gt/pred)")
    if not (np.all(g > 0) and np.all(p > 0)):
        raise ValueError("depths must be > 0 at the pixels evaluated (mask invalid gt and cap pred first)")
    thresh = np.maximum(g / p, p / g)
    diff = g - p
    return {
        "abs_rel": float(np.mean(np.abs(diff) / g)),
        "sq_rel": float(np.mean(diff ** 2 / g)),
        "rmse": float(np.sqrt(np.mean(diff ** 2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25 ** 2)),
        "a3": float(np.mean(thresh < 1.25 ** 3)),
    }


def mean_metrics(per_image: Sequence[Dict[str, float]]) -> Dict[str, float]:
    """Average of per-image metric dicts (Monodepth2 averages metrics over images, not pixels)."""
    if len(per_image) == 0:
        raise ValueError("no images to average")
    return {k: float(np.mean([m[k] for m in per_image])) for k in METRIC_NAMES}


def eigen_crop_bounds(h: int, w: int) -> Tuple[int, int, int, int]:
    """(top, bottom, left, right) of the Garg/Eigen crop for an h x w ground truth, truncated to
    int like Monodepth2 (`.astype(np.int32)`): 375 x 1242 -> (153, 371, 44, 1197)."""
    t, b, l, r = EIGEN_CROP
    return int(t * h), int(b * h), int(l * w), int(r * w)


def eigen_crop_mask(h: int, w: int) -> np.ndarray:
    """h x w bool mask, True inside the Garg/Eigen crop (rows [top, bottom), cols [left, right))."""
    t, b, l, r = eigen_crop_bounds(h, w)
    m = np.zeros((h, w), dtype=bool)
    m[t:b, l:r] = True
    return m


def cityscapes_keep_height(h: int) -> int:
    """Rows kept above the ego car's bonnet: int(round(0.75 * h)) (1024 -> 768)."""
    return int(round(CITYSCAPES_KEEP_TOP * h))


def cityscapes_window(h: int, w: int) -> Tuple[int, int, int, int]:
    """(top, bottom, left, right) of ManyDepth's evaluation window on a map whose bonnet is
    already cut (h = 768, w = 2048 -> (256, 768, 192, 1856))."""
    t, b, l, r = CITYSCAPES_WINDOW
    return int(round(t * h)), int(round(b * h)), int(round(l * w)), int(round(r * w))


def cityscapes_crop(depth, bonnet_removed: bool = False):
    """ManyDepth's Cityscapes crop of an H x W map (array or tensor; leading dims allowed).

    bonnet_removed=False: the map is full height (gt 1024 x 2048): cut the bottom 25 % first.
    bonnet_removed=True: it is already cut (e.g. a prediction resized to the cut gt).
    Returns the window [h/3:, 0.09375 w : 0.90625 w] of the cut map (512 x 1664 at full size).
    """
    if not bonnet_removed:
        depth = depth[..., : cityscapes_keep_height(depth.shape[-2]), :]
    t, b, l, r = cityscapes_window(depth.shape[-2], depth.shape[-1])
    return depth[..., t:b, l:r]


def cap_depth(pred, min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH):
    """Clamps predicted depths to [min_depth, max_depth] (same type as given; a copy)."""
    if hasattr(pred, "clamp"):
        return pred.clamp(min_depth, max_depth)
    return np.clip(pred, min_depth, max_depth)


def _median(x) -> float:
    if hasattr(x, "detach"):
        x = x.detach().cpu().double().numpy()
    return float(np.median(np.asarray(x, dtype=np.float64)))


def median_scale(gt, pred):
    """(pred * ratio, ratio) with ratio = median(gt) / median(pred) (numpy's median: the mean of
    the two middle values for even counts — torch.median would take the lower one)."""
    mp = _median(pred)
    if not mp > 0:
        raise ValueError("median of the predicted depths is not positive: cannot median-scale")
    ratio = _median(gt) / mp
    return pred * ratio, ratio


def region_masks(valid, dynamic=None, occluded=None) -> Dict[str, np.ndarray]:
    """Pixel selections for region-wise evaluation (all arrays of one shape, bool).

    valid: where the ground truth is usable (after crop); dynamic: moving-object pixels
    (e.g. gt_dynamic_mask or a segmentation mask); occluded: pixels of t unseen in t-1.
    Returns {"all", and where given: "dynamic", "static", "occluded", "visible"}, each AND-ed
    with valid. Shapes must match exactly (no broadcasting, to catch transposed masks).
    """
    v = _np64(valid) > 0
    out = {"all": v}
    for name, m, neg in (("dynamic", dynamic, "static"), ("occluded", occluded, "visible")):
        if m is None:
            continue
        m = _np64(m) > 0.5
        if m.shape != v.shape:
            raise ValueError(f"{name} mask has shape {m.shape}, valid mask has {v.shape}")
        out[name] = v & m
        out[neg] = v & ~m
    return out


def depth_edge_mask(gt, radius: int = 1, jump: float = 1.25, far: float = MAX_DEPTH,
                    min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH) -> np.ndarray:
    """H x W bool: the valid pixels within `radius` px (a (2r+1)^2 window) of a jump in the true depth, where
    the window's largest depth over its smallest exceeds `jump`. For dense ground truth (synthetic frames):
    invalid pixels (the sky, depth 0) read as `far` metres, so an object's outline against the sky counts.

    gt: H x W metres (0 = invalid). Self-supervised depth blurs these outlines, and at low resolution they
    are a large share of the pixels: this splits the error into "at an outline" and "elsewhere"."""
    g = _np64(gt)
    if g.ndim != 2:
        raise ValueError(f"depth_edge_mask needs an H x W map, got shape {g.shape}")
    valid = (g > min_depth) & (g < max_depth)
    filled = np.where(valid, g, far)
    pad = np.pad(filled, radius, mode="edge")
    h, w = g.shape
    lo, hi = filled.copy(), filled.copy()
    for dy in range(2 * radius + 1):
        for dx in range(2 * radius + 1):
            win = pad[dy:dy + h, dx:dx + w]
            np.minimum(lo, win, out=lo)
            np.maximum(hi, win, out=hi)
    return valid & (hi > jump * lo)


def abs_rel_histogram(gt, pred, bins=None) -> Tuple[np.ndarray, np.ndarray]:
    """Per-pixel AbsRel error |g - p| / g counted in bins (the paper's Fig. 6).

    bins: edges (default 0, 0.05, ..., 1.0). Errors beyond the last edge are counted in the last
    bin, so counts.sum() == number of pixels. Returns (counts int64 (n,), edges (n+1,)).
    """
    g, p = _np64(gt).ravel(), _np64(pred).ravel()
    if g.shape != p.shape:
        raise ValueError(f"gt and pred must have the same number of pixels, got {g.size} and {p.size}")
    edges = np.linspace(0.0, 1.0, 21) if bins is None else np.asarray(bins, dtype=np.float64)
    err = np.minimum(np.abs(g - p) / g, edges[-1])
    counts, edges = np.histogram(err, bins=edges)
    return counts.astype(np.int64), edges


def consistency_error(teacher_depth, lowest_cost_depth, mask: Optional[object] = None) -> float:
    """Mean relative difference |d_cv - d_teacher| / d_teacher (the paper's Fig. 8a: how far the
    cost volume's lowest-cost depth is from the single-frame teacher). Shapes must match;
    mask (same shape) selects the pixels, default all."""
    t, c = _np64(teacher_depth), _np64(lowest_cost_depth)
    if t.shape != c.shape:
        raise ValueError(f"teacher depth {t.shape} and lowest-cost depth {c.shape} differ in shape")
    if mask is not None:
        m = _np64(mask) > 0.5
        if m.shape != t.shape:
            raise ValueError(f"mask has shape {m.shape}, depths have {t.shape}")
        t, c = t[m], c[m]
    if t.size == 0:
        raise ValueError("no pixels selected for the consistency error")
    return float(np.mean(np.abs(c - t) / t))


def format_metrics_row(metrics: Dict[str, float], name: Optional[str] = None, extra: Sequence[str] = ()) -> str:
    """One Markdown table row in the paper's order (AbsRel SqRel RMSE RMSElog d1 d2 d3), 3 decimals:
    `| name | extra... | 0.098 | 0.770 | 4.459 | 0.176 | 0.900 | 0.965 | 0.983 |`."""
    cells = ([name] if name is not None else []) + list(extra)
    cells += [f"{metrics[k]:.3f}" for k in METRIC_NAMES]
    return "| " + " | ".join(cells) + " |"
