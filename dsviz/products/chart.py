"""The matching-curve chart, as data (`chart_series`) and as a plotly figure (`curve_figure`).

Every viewer draws the same series with the same colours, axis and markers: Viser
(`gui.add_plotly`) and Gradio (`gr.Plot`) show `curve_figure`; Rerun logs the same series as
native bar charts whose abscissa is the depth (`dsviz.rerun.entities`). The axes are the viewers'
own, so tick labels keep their decimals (0.1 .. 0.8 m reads 0.1, 0.2, ...).
"""
from __future__ import annotations

from typing import Dict, List

import numpy as np

from . import palette
from .curves import marks


def chart_series(c: Dict[str, object]) -> List[Dict[str, object]]:
    """`matching_curves` output -> the chart's series, in drawing order:
    {"key": "static"|"dynamic"|"fused"[|"oracle" where the sample has it], "kind": "curve", "label", "color", "x": bins, "y": probabilities}
    then {"key": "depth"|"mono_depth"|"gt_depth", "kind": "mark", "label", "color", "dashed", "x": depth,
    "inside": on the bins' axis} (markers only where known; one outside the bins' range -- e.g. the
    truth in metres beside a model in network units -- is named in the legend, not drawn)."""
    bins = np.asarray(c["bins"], np.float32)
    lo, hi = x_range(c)
    out = [{"key": v, "kind": "curve", "label": palette.VOLUME_LABELS[v], "color": palette.VOLUME_COLORS[v],
            "x": bins, "y": np.asarray(c[v], np.float32)} for v in volumes(c)]
    for key, label, depth, rgb, dashed in marks(c):
        inside = lo <= depth <= hi
        out.append({"key": key, "kind": "mark", "label": f"{label} {depth:.3g}" + ("" if inside else " (off the bins)"),
                    "color": rgb, "dashed": dashed, "x": float(depth), "inside": inside})
    return out


def x_range(c: Dict[str, object]):
    """The chart's depth axis: the bins' range and a margin of half a bin."""
    b = np.asarray(c["bins"], np.float64)
    pad = 0.5 * (b.max() - b.min()) / max(len(b) - 1, 1)
    return float(b.min() - pad), float(b.max() + pad)


def y_max(c: Dict[str, object]) -> float:
    """Top of the chart: a little above the highest probability."""
    return max(float(max(np.max(c[v]) for v in volumes(c))) * 1.08, 1e-3)


def volumes(c: Dict[str, object]):
    """The curves of a `matching_curves` dict, in drawing order."""
    return tuple(c.get("volumes", palette.VOLUMES))


def title(c: Dict[str, object], prefix: str = "") -> str:
    x, y = c["pixel"]
    occ = ", ".join(v for v in ("static", "dynamic") if c.get(f"occluded_{v}")) or "neither"
    return f"{prefix}pixel ({x}, {y}) · fusion kept: {c['fusion_choice']} · occluded in: {occ}"


def _rgb(c) -> str:
    return "rgb({},{},{})".format(*c)


def curve_figure(c: Dict[str, object], prefix: str = "", height: int = 320):
    """The chart as a plotly Figure: one line per volume over the depth bins, one vertical line per
    known depth (teacher dashed, final, true)."""
    import plotly.graph_objects as go

    top = y_max(c)
    fig = go.Figure()
    for s in chart_series(c):
        if s["kind"] == "curve":
            fig.add_trace(go.Scatter(x=s["x"].tolist(), y=s["y"].tolist(), name=s["label"], mode="lines+markers",
                                     # static widest: where the volumes agree it rims the others
                                     line=dict(color=_rgb(s["color"]), width=5 if s["key"] == "static" else 2,
                                               dash="dot" if s["key"] == palette.ORACLE else "solid"),  # not the model's
                                     marker=dict(size=4),
                                     hovertemplate="%{x:.3g}: p %{y:.3f}<extra>" + s["key"] + "</extra>"))
        else:
            fig.add_trace(go.Scatter(x=[s["x"], s["x"]], y=[0.0, top], name=s["label"], mode="lines",
                                     line=dict(color=_rgb(s["color"]), width=2, dash="dash" if s["dashed"] else "solid"),
                                     hovertemplate=s["label"] + "<extra></extra>"))
    fig.update_layout(template="none", height=height, margin=dict(l=56, r=12, t=64, b=48),
                      title=dict(text=title(c, prefix), font=dict(size=13), x=0.01, y=0.98),
                      legend=dict(orientation="h", x=0, y=1.0, yanchor="bottom", font=dict(size=11)),
                      xaxis=dict(title=dict(text=palette.DEPTH_AXIS), range=list(x_range(c)), showgrid=True, zeroline=False),
                      yaxis=dict(title=dict(text=palette.PROBABILITY_AXIS), range=[0, top], showgrid=True),
                      paper_bgcolor="white", plot_bgcolor="white")
    return fig


def figure_series(fig) -> Dict[str, Dict[str, list]]:
    """A figure (plotly Figure, or its JSON as a dict) -> {trace name: {"x": [...], "y": [...]}}, to read
    back what a viewer was given."""
    data = fig["data"] if isinstance(fig, dict) else fig.to_plotly_json()["data"]
    return {t["name"]: {"x": list(t["x"]), "y": list(t["y"])} for t in data}
