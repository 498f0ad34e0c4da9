"""GUI panels of the Viser browser, one class per panel (nerfstudio's habit): each builds its widgets
in the server's GUI and forwards changes to the viewer (`dsviz/viser/server.py`, which owns the
state and the scene and is the only module that imports this one). Panels know the viewer only as the
`PanelHost` below (what they call), so this module imports nothing of the server. Panels hold no data
of their own beyond their handles; the curve chart is `dsviz.products.curve_figure`."""
from __future__ import annotations

from typing import Any, Dict, Protocol

import numpy as np

from dsviz import products
from dsviz.viser.clouds import COLOR_MODES, LAYERS, SOURCE_COLOR



class PanelHost(Protocol):
    """What the panels use of their viewer (`dsviz.viser.server.Browser` is one)."""

    server: Any  # the viser server: panels build their widgets in `server.gui`
    index: int  # the entry shown
    _syncing: bool  # True while the viewer itself moves the slider (no feedback loop)

    def show(self, i: int) -> None: ...
    def set_sample(self, s: int) -> None: ...
    def toggle_play(self) -> None: ...
    def redraw(self) -> None: ...
    def restyle(self) -> None: ...
    def set_point_size(self, size: float) -> None: ...
    def export_ply_clicked(self, client) -> None: ...
    def export_png_clicked(self, client) -> None: ...

DEFAULT_LAYERS = ("final depth",)


class PlaybackPanel:
    """Step/frame slider, sample slider, play, and a line about the shown snapshot."""

    def __init__(self, viewer: PanelHost, unit: str):
        gui = viewer.server.gui
        with gui.add_folder("Playback"):
            self.slider = gui.add_slider(unit, min=0, max=1, step=1, initial_value=0, disabled=True,
                                         hint=f"which {unit} is shown")
            self.sample = gui.add_slider("sample", min=0, max=1, step=1, initial_value=0, visible=False)
            self.play = gui.add_button("Play", icon="player-play", hint="step through the slider")
            self.fps = gui.add_slider("play fps", min=1, max=30, step=1, initial_value=8)
            self.follow = gui.add_checkbox("follow newest", True, hint="jump to each step as it arrives")
            self.info = gui.add_markdown("_waiting for the first snapshot_")
            self.note = gui.add_markdown("")
        self.slider.on_update(lambda _: None if viewer._syncing else viewer.show(int(self.slider.value)))
        self.sample.on_update(lambda _: viewer.set_sample(int(self.sample.value)))
        self.play.on_click(lambda _: viewer.toggle_play())

    def set_count(self, n: int, samples: int) -> None:
        # viser needs max > min; with one entry the slider stays, disabled
        self.slider.max = max(n - 1, 1)
        self.slider.disabled = n < 2
        self.sample.max = max(samples - 1, 1)
        self.sample.visible = samples > 1


class LayersPanel:
    """One checkbox per depth layer; layers the data lacks (e.g. ground truth) are disabled."""

    def __init__(self, viewer: PanelHost):
        gui = viewer.server.gui
        self.boxes = {}
        with gui.add_folder("Layers"):
            for label in LAYERS:
                cb = gui.add_checkbox(label, label in DEFAULT_LAYERS,
                                      hint="1/4 resolution (the cost volumes')" if "lowest" in label else None)
                cb.on_update(lambda _: viewer.redraw())
                self.boxes[label] = cb

    def selected(self):
        return [k for k, cb in self.boxes.items() if cb.value and not cb.disabled]

    def set_available(self, labels) -> None:
        for k, cb in self.boxes.items():
            cb.disabled = k not in labels


class StylePanel:
    """Colour mode, point size, depth cap, voxel size, accumulation, frustums."""

    def __init__(self, viewer: PanelHost, max_depth: float, accumulate: bool):
        gui = viewer.server.gui
        with gui.add_folder("Style"):
            self.color = gui.add_dropdown("colour by", COLOR_MODES, initial_value="RGB")
            self.point_size = gui.add_slider("point size", min=0.005, max=0.5, step=0.005, initial_value=0.04)
            self.max_depth = gui.add_slider("depth cap (m)", min=1.0, max=float(max(100.0, max_depth)), step=0.5,
                                            initial_value=float(max_depth))
            self.voxel = gui.add_slider("voxel (m, 0 = off)", min=0.0, max=1.0, step=0.01, initial_value=0.0,
                                        hint="open3d voxel down-sampling, so large clouds stay fluid")
            self.accumulate = gui.add_checkbox("accumulate frames", accumulate,
                                               hint="keep the clouds of earlier frames: the sequence builds a scene")
            self.frustums = gui.add_checkbox("camera frustums", True, hint=f"black: current camera; rgb{SOURCE_COLOR}: "
                                             f"source by the predicted pose; rgb{products.MARKS['gt_depth'][1]}: by the true pose")
            self.legend = gui.add_markdown("")
        for h in (self.color, self.max_depth, self.voxel):
            h.on_update(lambda _: viewer.restyle())
        self.point_size.on_update(lambda _: viewer.set_point_size(float(self.point_size.value)))
        self.accumulate.on_update(lambda _: viewer.show(viewer.index))
        self.frustums.on_update(lambda _: viewer.show(viewer.index))
        self.color.on_update(lambda _: self._legend(), )
        self._legend()

    def _legend(self) -> None:
        m = self.color.value
        def sw(c):
            return f"<span style='color:rgb{tuple(c)}'>■</span>"

        lo, hi = products.DEPTH_PERCENTILES
        text = {
            "fusion choice": " · ".join(f"{sw(c)} {n}" for n, c in products.FUSION_LEGEND.values()),
            "AbsRel error": f"{products.ERROR_CMAP}: 0 → {products.ABS_REL_MAX:g}; {sw(products.NO_DATA_COLOR)} no ground truth",
            "residual flow": "colour wheel (torchvision flow_to_image): hue = direction, saturation = magnitude",
            "occlusion static": f"{sw(products.OCCLUSION_COLOR)} occluded set O of the static volume",
            "occlusion dynamic": f"{sw(products.OCCLUSION_COLOR)} occluded set O of the dynamic volume",
            "dynamic mask": f"{sw(products.DYNAMIC_COLOR)} moving objects (ground truth)",
            "depth": f"{products.DEPTH_CMAP}, near → far over the {lo:g}-{hi:g}th percentile (lowest-cost layers: the bins)",
        }.get(m, "")
        self.legend.content = text


class ProbePanel:
    """Click a point: the matching-probability curves of its pixel for the three cost volumes and,
    where the data had the true pose, the oracle volume (`products.curve_figure`, the chart Gradio
    shows too) and the numbers."""

    def __init__(self, viewer: PanelHost):
        import plotly.graph_objects as go

        gui = viewer.server.gui
        with gui.add_folder("Matching curve (click a point)"):
            self.text = gui.add_markdown("_click a point of the cloud_")
            self.plot = gui.add_plotly(go.Figure(), aspect=1.4, visible=False)

    def show(self, c: Dict[str, object], label: str) -> None:
        self.plot.figure = products.curve_figure(c, prefix=f"{label}: ", height=300)
        self.plot.visible = True
        gt = c["gt_depth"]
        rows = [f"**{label}**, pixel ({c['pixel'][0]}, {c['pixel'][1]}) · fusion kept **{c['fusion_choice']}**",
                "", "| | depth |", "|---|---|",
                f"| final | {c['depth']:.2f} |", f"| teacher | {c['mono_depth']:.2f} |",
                f"| true | {'—' if gt is None else f'{gt:.2f}'} |"]
        for v in c["volumes"]:
            occ = " (occluded)" if c.get(f"occluded_{v}") else ""
            rows.append(f"| lowest cost, {products.VOLUME_LABELS[v]}{occ} | {c[f'lowest_cost_depth_{v}']:.2f}, "
                        f"p={float(np.max(c[v])):.2f} |")
        self.text.content = "\n".join(rows)


class MetricsPanel:
    """The shown frame's diagnostic numbers (`products.metrics_markdown` of `dsdepth.evaluation.diagnostic_metrics`
    for that sample), or one line saying why there are none (no ground truth)."""

    REGIONS = ("all", "static_visible", "moving")

    def __init__(self, viewer: PanelHost):
        gui = viewer.server.gui
        with gui.add_folder("Diagnostic numbers (this frame)"):
            self.text = gui.add_markdown("_waiting for the first snapshot_")

    def show(self, metrics, why: str) -> None:
        self.text.content = products.metrics_markdown(metrics, why, regions=self.REGIONS)


class ExportPanel:
    """Export the visible cloud as PLY and the current view as PNG (to a folder, and as a download)."""

    def __init__(self, viewer: PanelHost, out_dir: str):
        gui = viewer.server.gui
        with gui.add_folder("Export", expand_by_default=False):
            self.folder = gui.add_text("folder", out_dir)
            self.ply = gui.add_button("Export visible cloud (PLY)", icon="download")
            self.png = gui.add_button("Save view (PNG)", icon="camera")
            self.status = gui.add_markdown("")
        self.ply.on_click(lambda ev: viewer.export_ply_clicked(ev.client))
        self.png.on_click(lambda ev: viewer.export_png_clicked(ev.client))
