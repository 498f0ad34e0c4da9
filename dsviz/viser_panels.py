"""GUI panels of the Viser browser, one class per panel (nerfstudio's habit): each builds its widgets
in the server's GUI and forwards changes to the viewer (`dsviz/viser_browser.py`), which owns the
state and the scene. Panels hold no data of their own beyond their handles."""
from __future__ import annotations

from typing import TYPE_CHECKING, Dict, Optional

import numpy as np

from dsviz import products as P
from dsviz.viser_clouds import COLOR_MODES, LAYERS

if TYPE_CHECKING:  # pragma: no cover
    from dsviz.viser_browser import Browser

DEFAULT_LAYERS = ("final depth",)


class PlaybackPanel:
    """Step/frame slider, sample slider, play, and a line about the shown snapshot."""

    def __init__(self, viewer: "Browser", unit: str):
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

    def __init__(self, viewer: "Browser"):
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

    def __init__(self, viewer: "Browser", max_depth: float, accumulate: bool):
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
            self.frustums = gui.add_checkbox("camera frustums", True, hint="black: current camera; grey: source "
                                             "by the predicted pose; magenta: by the true pose")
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
        text = {
            "fusion choice": " · ".join(f"<span style='color:rgb{c}'>■</span> {n}" for n, c in P.FUSION_LEGEND.values()),
            "AbsRel error": f"black 0 → white ≥ {0.3:g}; grey: no ground truth",
            "residual flow": "|residual flow| in px, black 0 → white at the 99th percentile",
            "occlusion static": "red: not observed at every hypothesis (static volume)",
            "occlusion dynamic": "red: not observed at every hypothesis (dynamic volume)",
            "dynamic mask": "yellow: moving objects (ground truth)",
            "depth": "inverse depth, bright = near",
        }.get(m, "")
        self.legend.content = text


class ProbePanel:
    """Click a point: the matching-probability curves of its pixel for the three volumes, with the
    teacher, final and true depth marked, and the numbers."""

    def __init__(self, viewer: "Browser"):
        gui = viewer.server.gui
        with gui.add_folder("Matching curve (click a point)"):
            self.text = gui.add_markdown("_click a point of the cloud_")
            self.image = gui.add_image(np.full((8, 8, 3), 255, np.uint8), format="png", visible=False)

    def show(self, c: Dict[str, object], label: str) -> None:
        self.image.image = curve_image(c)
        self.image.visible = True
        gt = c["gt_depth"]
        rows = [f"**{label}**, pixel ({c['pixel'][0]}, {c['pixel'][1]}) · fused kept **{c['fusion_choice']}**",
                "", "| | depth (m) |", "|---|---|",
                f"| final | {c['depth']:.2f} |", f"| teacher | {c['mono_depth']:.2f} |",
                f"| true | {'—' if gt is None else f'{gt:.2f}'} |"]
        for v in ("static", "dynamic", "fused"):
            occ = " (occluded)" if c.get(f"occluded_{v}") else ""
            rows.append(f"| argmin {v}{occ} | {c[f'lowest_cost_depth_{v}']:.2f}, p={float(np.max(c[v])):.2f} |")
        self.text.content = "\n".join(rows)


class ExportPanel:
    """Export the visible cloud as PLY and the current view as PNG (to a folder, and as a download)."""

    def __init__(self, viewer: "Browser", out_dir: str):
        gui = viewer.server.gui
        with gui.add_folder("Export", expand_by_default=False):
            self.folder = gui.add_text("folder", out_dir)
            self.ply = gui.add_button("Export visible cloud (PLY)", icon="download")
            self.png = gui.add_button("Save view (PNG)", icon="camera")
            self.status = gui.add_markdown("")
        self.ply.on_click(lambda ev: viewer.export_ply_clicked(ev.client))
        self.png.on_click(lambda ev: viewer.export_png_clicked(ev.client))


# ------------------------------------------------------------------------------------------ chart
def curve_image(c: Dict[str, object], width: int = 420, height: int = 230) -> np.ndarray:
    """The three matching-probability curves over the depth bins as an RGB chart, with vertical
    markers at the teacher (dashed grey), final (black) and true (magenta, like the click marker) depth."""
    import cv2

    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 38, 10, 22, 28
    bins = np.asarray(c["bins"], np.float64)
    lo, hi = float(bins.min()), float(bins.max())
    ymax = max(float(max(np.max(c[v]) for v in P.VOLUMES)) * 1.1, 1e-3)

    def X(d):
        return int(round(left + (np.clip(d, lo, hi) - lo) / max(hi - lo, 1e-9) * (width - left - right)))

    def Y(p):
        return int(round(height - bottom - p / ymax * (height - top - bottom)))

    cv2.rectangle(img, (left, top), (width - right, height - bottom), (200, 200, 200), 1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for t in np.linspace(lo, hi, 5):
        cv2.putText(img, f"{t:.0f}", (X(t) - 8, height - bottom + 14), font, 0.35, (80, 80, 80), 1, cv2.LINE_AA)
    cv2.putText(img, "depth (m)", (width // 2 - 25, height - 3), font, 0.35, (80, 80, 80), 1, cv2.LINE_AA)
    cv2.putText(img, f"{ymax:.2f}", (2, top + 4), font, 0.35, (80, 80, 80), 1, cv2.LINE_AA)
    cv2.putText(img, "0", (24, height - bottom), font, 0.35, (80, 80, 80), 1, cv2.LINE_AA)
    marks = [("teacher", c["mono_depth"], (130, 130, 130)), ("final", c["depth"], (0, 0, 0)),
             ("true", c["gt_depth"], (220, 0, 220))]
    for name, d, col in marks:
        if d is None or not np.isfinite(d):
            continue
        x = X(d)
        for y0 in range(top, height - bottom, 6 if name == "teacher" else 1000):
            cv2.line(img, (x, y0), (x, min(y0 + (3 if name == "teacher" else 1000), height - bottom)), col, 2)
    for v, width in zip(P.VOLUMES, (4, 2, 2)):  # static widest: where the volumes agree it rims the others
        pts = np.stack([[X(b) for b in bins], [Y(p) for p in np.asarray(c[v], np.float64)]], 1).astype(np.int32)
        cv2.polylines(img, [pts], False, P.VOLUME_COLORS[v], width, cv2.LINE_AA)
    x0 = left + 4
    for text, col in [(v, P.VOLUME_COLORS[v]) for v in P.VOLUMES] + [(n, col) for n, d, col in marks if d is not None]:
        cv2.putText(img, text, (x0, 14), font, 0.38, col, 1, cv2.LINE_AA)
        x0 += 9 + int(cv2.getTextSize(text, font, 0.38, 1)[0][0])
    return img
