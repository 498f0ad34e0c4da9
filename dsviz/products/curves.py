"""Matching curves (the paper's Fig. 8b for one pixel), from costs only, and the probe pixels.

    c = matching_curves(s, x, y)    # s = sample_of(diag, i); (x, y) at the network resolution H x W
    c["bins"]            D depths of the hypotheses
    c["volumes"]         the volumes the sample has (`volumes_of`): static, dynamic, fused [, oracle]
    c["static"|"dynamic"|"fused"|"oracle"]   D matching probabilities, `dsdepth.model.cost_volume.matching_probability`
                         of cost_static, cost_dynamic, cost_fused (CV_com of Eq. 7, a cost) and, where the
                         data had the true pose, cost_oracle (raw RGB under the true motion)
    c["cost_<v>"]        D costs;  c["lowest_cost_depth_<v>"]  the Diagnostics field at the cell
    c["depth"|"mono_depth"|"gt_depth"]  the final / teacher / true depth at the pixel (gt None if unknown)
    c["occluded_static"|"occluded_dynamic"], c["fusion_choice"] (label), c["pixel"], c["cell"]

`fused_activation` (the learned fused volume) is not a cost: it never goes through a softmax
here; `c["fused_activation"]` is its raw D values at the cell, when the model has it.
"""
from __future__ import annotations

from typing import Dict, List, Tuple

import numpy as np

from . import palette
from .maps import resize_nearest
from .sample import volumes_of

TEMPERATURE = 0.1  # of the softmax over -cost: the paper's curves are peaked, a cost of 0.1 apart is e-fold


def cell_of(s, x: int, y: int) -> Tuple[int, int]:
    """Pixel (x, y) of the H x W image -> cell (j, i) of the h x w volumes."""
    H, W = s["depth"].shape
    D, h, w = s["cost_static"].shape
    if not (0 <= x < W and 0 <= y < H):
        raise ValueError(f"pixel ({x}, {y}) is outside the {W}x{H} image")
    return min(int(x * w / W), w - 1), min(int(y * h / H), h - 1)


def probabilities(cost_column: np.ndarray, temperature: float = TEMPERATURE) -> np.ndarray:
    """D costs of one pixel -> D matching probabilities (dsdepth's matching_probability)."""
    import torch

    from dsdepth.model.cost_volume import matching_probability

    c = torch.from_numpy(np.asarray(cost_column, np.float32).reshape(1, -1, 1, 1))
    return matching_probability(c, temperature=temperature)[0, :, 0, 0].numpy()


def matching_curves(s, x: int, y: int, temperature: float = TEMPERATURE) -> Dict[str, object]:
    """The curves of pixel (x, y) of sample s (see the module docstring)."""
    x, y = int(x), int(y)
    j, i = cell_of(s, x, y)
    out: Dict[str, object] = {"bins": np.asarray(s["depth_bins"], np.float32), "pixel": (x, y), "cell": (j, i),
                              "temperature": float(temperature), "volumes": volumes_of(s)}
    for v in out["volumes"]:
        cost = np.asarray(s[f"cost_{v}"][:, i, j], np.float32)
        out[v] = probabilities(cost, temperature)
        out[f"cost_{v}"] = cost
        out[f"lowest_cost_depth_{v}"] = float(s[f"lowest_cost_depth_{v}"][i, j])
    if "fused_activation" in s:
        out["fused_activation"] = np.asarray(s["fused_activation"][:, i, j], np.float32)
    for k in ("depth", "mono_depth"):
        out[k] = float(s[k][y, x])
    gt = None
    if "gt_depth" in s:
        g = resize_nearest(np.asarray(s["gt_depth"]), s["depth"].shape)
        gt = float(g[y, x]) if g[y, x] > 0 else None
    out["gt_depth"] = gt
    for v in ("static", "dynamic"):
        out[f"occluded_{v}"] = bool(s[f"occlusion_{v}"][i, j])
    out["fusion_choice"] = palette.FUSION_LEGEND[int(s["fusion_choice"][i, j])][0]
    return out


def marks(c: Dict[str, object]) -> List[Tuple[str, str, float, tuple, bool]]:
    """The chart's vertical markers that exist: (field, label, depth, RGB, dashed)."""
    return [(k, label, float(c[k]), rgb, dashed) for k, (label, rgb, dashed) in palette.MARKS.items()
            if c.get(k) is not None and np.isfinite(c[k])]


def probe_pixels(s, seed: int = 0, border: int = 8) -> List[Tuple[str, int, int, str]]:
    """One pixel (kind, x, y, why) per PROBE_KIND, at the network resolution, away from the border:
    - moving: on a true moving object (gt_dynamic_mask), else where the static and dynamic
      lowest-cost depths disagree most;
    - occluded: in the static volume's occluded set O, else the pixel with the most missing
      hypotheses (so the view always has a curve; `why` says which);
    - static: outside both."""
    rng = np.random.default_rng(seed)
    H, W = s["depth"].shape
    inner = np.zeros((H, W), bool)
    inner[border:H - border, border:W - border] = True
    if not inner.any():
        inner[:] = True

    def pick(m):
        ys, xs = np.nonzero(m)
        k = int(rng.integers(len(xs)))
        return int(xs[k]), int(ys[k])

    out = []
    a, b = s["lowest_cost_depth_static"], s["lowest_cost_depth_dynamic"]
    rel = resize_nearest(np.abs(a - b) / np.maximum(np.minimum(a, b), 1e-6), (H, W))
    dyn = None
    if "gt_dynamic_mask" in s:
        dyn = resize_nearest(s["gt_dynamic_mask"] > 0.5, (H, W)) & inner
    if dyn is not None and dyn.any():
        out.append(("moving", *pick(dyn), "on a true moving object"))
    else:
        r = np.where(inner, rel, -1.0)
        y, x = np.unravel_index(int(np.argmax(r)), r.shape)
        out.append(("moving", int(x), int(y), "largest static-vs-dynamic disagreement (no true motion mask)"))
        dyn = rel >= r.max() if r.max() > 0 else np.zeros((H, W), bool)
    occ = resize_nearest(s["occlusion_static"].astype(bool), (H, W)) & inner
    if occ.any():
        out.append(("occluded", *pick(occ), "in the static volume's occluded set O"))
    else:
        n = resize_nearest(s["missing_static"].sum(0), (H, W)).astype(np.float64) if "missing_static" in s \
            else np.zeros((H, W))
        n = np.where(inner, n, -1.0)
        y, x = np.unravel_index(int(np.argmax(n)), n.shape)
        why = ("no pixel of set O inside the border: the most missing hypotheses" if n.max() > 0 else
               "no pixel of set O and no missing hypothesis inside the border: an arbitrary inner pixel")
        out.append(("occluded", int(x), int(y), why))
    static = inner & ~occ & ~dyn
    if static.any():
        out.append(("static", *pick(static), "outside the moving and occluded pixels"))
    else:
        out.append(("static", W // 2, H // 2, "image centre (every pixel moves or is occluded)"))
    return out
