"""The diagnostic numbers a viewer shows (each volume against the truth, so a view is checked by a
number): `dsdepth.evaluation.diagnostic_metrics` of ONE sample, computed here once, and the small
table of its main numbers that Viser and Gradio show alike (Rerun plots the validation's pooled
numbers over training: `VALIDATION_VIEWS`).

    why = missing_ground_truth(diag)   # None where the sample has every field the numbers need, else one line
    m = sample_metrics(diag, i)        # diagnostic_metrics(diag.sample(i)) (flat {key: float}), None without truth
    t = metrics_table(m)               # {"columns", "rows" (label + formatted cells), "keys" (the key of each cell)}
    metrics_markdown(m)                # that table as Markdown, with the scale and the pixel counts above it

Keys are diagnostic_metrics' `<what>/<metric>/<region>`; the numbers are its defaults (median scaling, the
matching probability's temperature 0.1, the oracle built from the frames under the true pose). A cell
of an empty region (e.g. no moving pixel) reads `n/a`, as in `dsviz eval`'s table.
"""
from __future__ import annotations

import math
from typing import Dict, List, Optional, Tuple

from . import palette

REGIONS = ("all", "static_visible", "moving", "occluded")  # dsdepth.evaluation.diagnostic_metrics.REGIONS
REGION_LABELS = {"all": "all", "static_visible": "static visible", "moving": "moving", "occluded": "occluded"}
GT_FIELDS = ("gt_depth", "gt_dynamic_mask", "gt_flow", "gt_occlusion", "gt_pose")  # diagnostic_metrics.GT_FIELDS
DIGITS = 3
LEGEND = ("a volume's top-1: share of pixels whose true depth bin is its argmin; AbsRel: of its lowest-cost "
          "depth; p(true bin): its matching probability at the true bin; EPE: against the true residual "
          "(true flow - rigid flow of the true depth and pose)")

# (what, metric, row label): the main numbers, one row each, one column per region
MAIN_ROWS: Tuple[Tuple[str, str, str], ...] = (
    ("depth", "abs_rel", "final depth: AbsRel"),
    ("teacher", "abs_rel", "teacher depth: AbsRel"),
    *[(v, m, f"{palette.VOLUME_LABELS[v]}: {label}") for v in palette.ALL_VOLUMES
      for m, label in (("top1", "top-1"), ("abs_rel", "AbsRel"), ("prob_true", "p(true bin)"))],
    ("residual_flow", "epe", "residual flow: EPE (px)"),
    ("residual_flow", "magnitude", "residual flow: magnitude (px)"),
    ("fusion", "static_share", "fusion kept static"),
    ("fusion", "dynamic_share", "fusion kept dynamic"),
    ("fusion", "min_share", "fusion took the min of both"),
)

# Rerun's validation views over training: title -> [(key under `diag/`, series name, RGB)]
VALIDATION_VIEWS: Dict[str, List[Tuple[str, str, tuple]]] = {
    "top-1 on static visible pixels (validation)": [(f"{v}/top1/static_visible", palette.VOLUME_LABELS[v], palette.VOLUME_COLORS[v])
                                                    for v in palette.ALL_VOLUMES],
    "top-1 on moving pixels (validation)": [(f"{v}/top1/moving", palette.VOLUME_LABELS[v], palette.VOLUME_COLORS[v])
                                            for v in palette.ALL_VOLUMES],
    "residual-flow end-point error, px (validation)": [
        ("residual_flow/epe/moving", "moving pixels", palette.VOLUME_COLORS["dynamic"]),
        ("residual_flow/epe/static_visible", "static visible pixels", palette.VOLUME_COLORS["static"])],
}


def missing_ground_truth(diag) -> Optional[str]:
    """None where `diag` (a Diagnostics) carries every ground-truth field the numbers need, else one
    line naming what is missing."""
    missing = [k for k in GT_FIELDS if getattr(diag, k, None) is None]
    if not missing:
        return None
    if len(missing) == len(GT_FIELDS):
        return f"{palette.NO_GROUND_TRUTH} (no true depth, motion, flow or occlusion)"
    return f"{palette.NO_GROUND_TRUTH} ({', '.join(missing)} missing)"


def sample_metrics(diag, i: int = 0) -> Optional[Dict[str, float]]:
    """`dsdepth.evaluation.diagnostic_metrics` of sample i of a Diagnostics batch (any device; pixels of that sample
    only), or None where the ground truth is incomplete (`missing_ground_truth` says why)."""
    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics

    if missing_ground_truth(diag) is not None:
        return None
    n = diag.batch_size
    if not 0 <= i < n:
        raise ValueError(f"sample {i} is outside the batch of {n}")
    return diagnostic_metrics(diag.sample(i))


def fmt(v) -> str:
    """One cell: `n/a` for an empty region (NaN / None), else DIGITS decimals."""
    if v is None or not math.isfinite(float(v)):
        return "n/a"
    return f"{float(v):.{DIGITS}f}"


def metrics_table(m: Dict[str, float], regions=REGIONS) -> Dict[str, list]:
    """The main rows of a metrics dict (rows whose quantity is absent, e.g. an oracle not computed, are
    left out): columns = quantity + the region labels; rows = [label, cell, ...]; keys = each cell's key."""
    cols = ["quantity"] + [REGION_LABELS[r] for r in regions]
    rows, keys = [], []
    for what, metric, label in MAIN_ROWS:
        ks = [f"{what}/{metric}/{r}" for r in regions]
        if not any(k in m for k in ks):
            continue
        rows.append([label] + [fmt(m.get(k)) for k in ks])
        keys.append(ks)
    return {"columns": cols, "rows": rows, "keys": keys}


def metrics_caption(m: Dict[str, float]) -> str:
    """One line above the table: the depth scale used and how many grid pixels each region holds."""
    scaled = m.get("scale/median_scaled", 0.0) == 1.0
    scale = f"median-scaled (x{m['scale/ratio']:.3g})" if scaled and "scale/ratio" in m else "no scaling (metric)"
    px = ", ".join(f"{REGION_LABELS[r]} {int(m.get(f'pixels/grid/{r}', 0))}" for r in REGIONS)
    return f"depths {scale}; volume-grid pixels: {px}"


def metrics_markdown(m: Optional[Dict[str, float]], no_truth: str = palette.NO_GROUND_TRUTH, regions=REGIONS,
                     legend: bool = True) -> str:
    """The table as Markdown (caption line, table, legend line), or the one line `no_truth` where there
    are no numbers (None)."""
    if m is None:
        return f"_{no_truth}_"
    t = metrics_table(m, regions)
    lines = [metrics_caption(m), "", "| " + " | ".join(t["columns"]) + " |",
             "|" + "---|" + "---:|" * (len(t["columns"]) - 1)]
    lines += ["| " + " | ".join(r) + " |" for r in t["rows"]]
    if legend:
        lines += ["", f"<small>{LEGEND}</small>"]
    return "\n".join(lines)
