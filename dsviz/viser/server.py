"""The Viser point-cloud browser: owns the server and the scene, composes the panels of
`dsviz/viser/panels.py`, draws the clouds of `dsviz/viser/clouds.py`; every value it shows comes
from `dsviz.products`. The live training observer (`dsviz/viser/live.py`) feeds it; it imports
neither.

    b = Browser(port=8080)                     # binds 127.0.0.1 by default; b.url
    b.add_snapshot(load_snapshot(path))        # one entry per snapshot (a run's step, or a frame)
    b.show(i); b.probe(i, x, y); b.export_ply("out.ply")

Entries are what the slider walks: a training run's logging steps (each with a few samples, all
placed at the current camera, the source camera drawn from the pose) or a sequence's frames (one
sample each, cameras chained by the poses so that the sequence builds up a scene). Clouds are built
once per entry and style; moving the slider then only toggles visibility, which keeps it fluid.
Everything is thread-safe: the live observer adds entries from a worker thread while GUI callbacks
run on viser's threads.
"""
from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass, field
from itertools import count
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from dsviz import products
from dsviz.viser import clouds
from dsviz.viser.panels import ExportPanel, LayersPanel, MetricsPanel, PlaybackPanel, ProbePanel, StylePanel

# fields the browser keeps in memory per sample (the rest of a snapshot is for other viewers)
KEEP_FIELDS = ("depth_bins", "cost_static", "cost_dynamic", "cost_fused", "cost_oracle", "occlusion_static",
               "occlusion_dynamic", "fusion_choice", "lowest_cost_depth_static", "lowest_cost_depth_dynamic",
               "lowest_cost_depth_fused", "lowest_cost_depth_oracle",
               "residual_flow", "mono_depth", "depth", "pose", "gt_pose", "K", "color", "gt_depth", "gt_dynamic_mask")
THUMB_WIDTH = 160


def check_port_free(host: str, port: int) -> None:
    """Viser silently moves to the next free port; a user who asked for one gets it or an error."""
    if port == 0:
        return
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as e:
            raise ValueError(f"port {port} on {host} is busy ({e.strerror}); pass --port N or --port 0 for any free port")


def start_server(host: str = "127.0.0.1", port: int = 8080, label: str = "dsviz"):
    import viser

    check_port_free(host, port)
    server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    if port and server.get_port() != port:
        server.stop()
        raise ValueError(f"port {port} on {host} became busy while starting; pass another --port")
    return server


def compact(d: Dict[str, np.ndarray]) -> Dict[str, np.ndarray]:
    """One sample (`products.sample_of`) trimmed to what the browser draws; cost volumes float16
    (they only feed the curves)."""
    out = {}
    for k in KEEP_FIELDS:
        if k in d and d[k] is not None:
            v = np.asarray(d[k])
            out[k] = v.astype(np.float16) if k.startswith("cost_") else v
    return out


@dataclass
class Entry:
    label: str
    samples: List[Dict[str, np.ndarray]]
    camera_to_world: List[np.ndarray]            # per sample: where its (current) camera sits
    source_to_world: List[Optional[np.ndarray]]  # per sample: its source camera (predicted pose), or None
    true_source_to_world: Optional[List[np.ndarray]] = None  # per sample, where the batch had the true pose
    info: str = ""
    step: int = 0
    metrics: Optional[List[Optional[Dict[str, float]]]] = None  # per sample: diagnostic_metrics, None without truth
    no_metrics: str = products.NO_GROUND_TRUTH                          # why there are none
    uid: int = field(default_factory=count().__next__)


def entries_from_snapshot(snap, camera_to_world=None) -> Entry:
    """A Snapshot (batch of samples) -> an Entry; the source camera placed by the predicted pose
    and, where the snapshot has it, by the true one; each sample's diagnostic numbers
    (`products.sample_metrics`) where the snapshot carries the ground truth."""
    diag = snap.diagnostics
    samples, c2w, s2w, true = [], [], [], []
    for i in range(diag.batch_size):
        d = compact(products.sample_of(diag, i))
        samples.append(d)
        c2w.append(np.eye(4) if camera_to_world is None else np.asarray(camera_to_world, np.float64))
        s2w.append(c2w[-1] @ np.linalg.inv(np.asarray(d["pose"], np.float64)))  # X_src = T X_cur
        gt_pose = d.get("gt_pose", None if snap.gt_pose is None else snap.gt_pose[i])
        if gt_pose is not None:
            true.append(c2w[-1] @ np.linalg.inv(np.asarray(gt_pose, np.float64)))
    losses = ", ".join(f"{k} {v:.4g}" for k, v in list(snap.losses.items())[:6])
    info = f"**{snap.label}** · epoch {snap.epoch}" + (f"  \n{losses}" if losses else "")
    why = products.missing_ground_truth(diag)
    metrics = [products.sample_metrics(diag, i) for i in range(diag.batch_size)] if why is None else None
    return Entry(snap.label, samples, c2w, s2w, true or None, info, snap.step, metrics, why or products.NO_GROUND_TRUTH)


class Browser:
    """The viewer. unit: 'step' (a run) or 'frame' (a sequence). keep: entries kept in memory
    (None: all); older ones thin out as in the snapshot folder."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, unit: str = "step", max_depth: float = 80.0,
                 accumulate: Optional[bool] = None, out_dir: str = ".", keep: Optional[int] = None,
                 title: str = "dsviz"):
        self.server = start_server(host, port, title)
        self.url = f"http://{host}:{self.server.get_port()}"
        self.unit, self.keep, self.sequence = unit, keep, unit == "frame"
        self.lock = threading.RLock()
        self.entries: List[Entry] = []
        self.index, self.sample = 0, 0
        self.nodes: Dict[int, dict] = {}   # entry uid -> {"frame", "cams", "clouds": {layer: (handle, cloud)}, "style"}
        self.last_probe: Optional[dict] = None
        self._syncing = False
        self._playing = False
        srv = self.server
        srv.gui.configure_theme(control_width="large", show_logo=False, show_share_button=False)
        srv.scene.set_up_direction("-y")          # OpenCV camera frame: y points down
        srv.initial_camera.position = (0.0, -3.0, -7.0)
        srv.initial_camera.look_at = (0.0, 0.0, 10.0)
        self.playback = PlaybackPanel(self, unit)
        self.probe_panel = ProbePanel(self)  # high up: a click's answer must be in sight
        self.layers = LayersPanel(self)
        self.metrics_panel = MetricsPanel(self)
        self.style = StylePanel(self, max_depth, self.sequence if accumulate is None else accumulate)
        self.export = ExportPanel(self, str(out_dir))
        srv.scene.on_click()(self._on_click)

    # ------------------------------------------------------------------ data in
    def add_entry(self, entry: Entry, show: Optional[bool] = None) -> int:
        """Appends an entry (thread-safe); the slider grows; shown when 'follow newest' is on."""
        with self.lock:
            self.entries.append(entry)
            if self.keep and len(self.entries) > self.keep:
                self._thin()
            n = len(self.entries)
            self.playback.set_count(n, max(len(e.samples) for e in self.entries))
            if show if show is not None else (self.playback.follow.value or n == 1):
                self.show(n - 1)
            return n - 1

    def add_snapshot(self, snap, camera_to_world=None, show: Optional[bool] = None) -> int:
        return self.add_entry(entries_from_snapshot(snap, camera_to_world), show)

    def _thin(self) -> None:
        from dsviz.snapshots import to_drop

        steps = [e.step for e in self.entries]
        for s in to_drop(steps, self.keep):
            j = next(k for k, e in enumerate(self.entries) if e.step == s)
            self._remove_nodes(self.entries.pop(j).uid)
            if self.index >= j:
                self.index = max(self.index - 1, 0)

    # ------------------------------------------------------------------ drawing
    def _style_key(self):
        return (self.sample, self.style.color.value, float(self.style.max_depth.value), float(self.style.voxel.value))

    def _remove_nodes(self, uid: int) -> None:
        n = self.nodes.pop(uid, None)
        if n is not None:
            n["frame"].remove()  # children go with it

    def _ensure_frame(self, j: int) -> dict:
        e = self.entries[j]
        n = self.nodes.get(e.uid)
        s = min(self.sample, len(e.samples) - 1)
        if n is not None and n["sample"] == s:
            return n
        if n is not None:
            self._remove_nodes(e.uid)
        scene, d = self.server.scene, e.samples[s]
        q, t = clouds.wxyz_position(e.camera_to_world[s])
        root = f"/entries/e{e.uid}"
        frame = scene.add_frame(root, show_axes=False, wxyz=q, position=t)
        H, W = d["depth"].shape
        fy = float(d["K"][1, 1])
        fov, aspect = 2 * np.arctan(H / (2 * fy)), W / H
        thumb = products.resize_nearest(products.rgb_u8(d["color"]), (int(THUMB_WIDTH * H / W), THUMB_WIDTH))
        cams = [scene.add_camera_frustum(f"{root}/camera", fov=fov, aspect=aspect, scale=0.6, image=thumb,
                                         format="jpeg", jpeg_quality=80, color=(30, 30, 30))]
        src = e.source_to_world[s]
        if src is not None and not self.sequence:
            qs, ts = clouds.wxyz_position(np.linalg.inv(e.camera_to_world[s]) @ src)
            cams.append(scene.add_camera_frustum(f"{root}/source_camera", fov=fov, aspect=aspect, scale=0.6,
                                                 color=clouds.SOURCE_COLOR, wxyz=qs, position=ts))
            if e.true_source_to_world is not None:  # the true pose beside the predicted one
                qs, ts = clouds.wxyz_position(np.linalg.inv(e.camera_to_world[s]) @ e.true_source_to_world[s])
                cams.append(scene.add_camera_frustum(f"{root}/true_source_camera", fov=fov, aspect=aspect,
                                                     scale=0.6, color=products.MARKS["gt_depth"][1], wxyz=qs, position=ts))
        n = {"frame": frame, "cams": cams, "clouds": {}, "style": None, "sample": s, "root": root}
        self.nodes[e.uid] = n
        return n

    def _ensure_clouds(self, j: int) -> dict:
        n = self._ensure_frame(j)
        e = self.entries[j]
        key = self._style_key()
        if n["style"] != key:
            for h, _ in n["clouds"].values():
                h.remove()
            n["clouds"], n["style"] = {}, key
        d = e.samples[n["sample"]]
        wanted = [l for l in self.layers.selected() if clouds.LAYERS[l] in d]
        for layer in list(n["clouds"]):
            if layer not in wanted:
                n["clouds"].pop(layer)[0].remove()
        for layer in wanted:
            if layer in n["clouds"]:
                continue
            cloud = self._build(d, layer)
            h = self.server.scene.add_point_cloud(f"{n['root']}/{clouds.LAYERS[layer]}", cloud["points"], cloud["colors"],
                                                  point_size=float(self.style.point_size.value),
                                                  point_shape="rounded", point_shading="flat")
            n["clouds"][layer] = (h, cloud)
        return n

    def _build(self, d, layer):
        mode = self.style.color.value
        try:
            return clouds.build_cloud(d, layer, mode, float(self.style.max_depth.value), float(self.style.voxel.value))
        except ValueError as e:  # e.g. AbsRel without ground truth: say so, draw RGB
            self._notify("colour mode unavailable", str(e))
            return clouds.build_cloud(d, layer, "RGB", float(self.style.max_depth.value), float(self.style.voxel.value))

    def visible_indices(self) -> List[int]:
        i = self.index
        return list(range(i + 1)) if self.style.accumulate.value else [i]

    def show(self, i: int) -> None:
        """Shows entry i (and, accumulating, the ones before); builds what is missing."""
        with self.lock:
            if not self.entries:
                return
            i = int(np.clip(i, 0, len(self.entries) - 1))
            self.index = i
            # the layers the shown entry has (e.g. the oracle and the truth only on synthetic data)
            self.layers.set_available(set().union(*(clouds.available_layers(d) for d in self.entries[i].samples)))
            if int(self.playback.slider.value) != i and not self._syncing:
                self._syncing = True
                try:
                    self.playback.slider.value = i
                finally:
                    self._syncing = False
            vis = set(self.visible_indices())
            cams_vis = set(range(i + 1)) if self.sequence else {i}
            frustums = bool(self.style.frustums.value)
            for j in sorted(vis | cams_vis):
                n = self._ensure_clouds(j) if j in vis else self._ensure_frame(j)
                for h, _ in n["clouds"].values():
                    h.visible = j in vis
                for c in n["cams"]:
                    c.visible = frustums and j in cams_vis
                n["frame"].visible = True
            uids = {self.entries[j].uid for j in vis | cams_vis}
            for uid, n in self.nodes.items():
                if uid not in uids:
                    n["frame"].visible = False
            e = self.entries[i]
            s = min(self.sample, len(e.samples) - 1)
            self.metrics_panel.show(e.metrics[s] if e.metrics else None, e.no_metrics)
            pts = sum(len(c["points"]) for j in vis for _, c in self.nodes[self.entries[j].uid]["clouds"].values())
            self.playback.info.content = f"{e.info}  \n{pts:,} points drawn"

    def redraw(self) -> None:
        self.show(self.index)

    def restyle(self) -> None:
        """Colour, cap or voxel changed: hidden entries rebuild lazily when shown again."""
        self.redraw()

    def set_sample(self, s: int) -> None:
        with self.lock:
            self.sample = int(s)
            self.redraw()

    def set_point_size(self, size: float) -> None:
        with self.lock:
            for n in self.nodes.values():
                for h, _ in n["clouds"].values():
                    h.point_size = size

    def drawn_points(self) -> int:
        with self.lock:
            vis = self.visible_indices() if self.entries else []
            return sum(len(c["points"]) for j in vis for _, c in self.nodes[self.entries[j].uid]["clouds"].values())

    # ------------------------------------------------------------------ play
    def toggle_play(self) -> None:
        self._playing = not self._playing
        self.playback.play.label = "Pause" if self._playing else "Play"
        if self._playing:
            threading.Thread(target=self._play_loop, daemon=True, name="dsviz-viser-play").start()

    def _play_loop(self) -> None:
        while self._playing and len(self.entries) > 1:
            t0 = time.perf_counter()
            self.show((self.index + 1) % len(self.entries))
            time.sleep(max(0.0, 1.0 / float(self.playback.fps.value) - (time.perf_counter() - t0)))

    # ------------------------------------------------------------------ probing
    def probe(self, j: int, x: int, y: int, sample: Optional[int] = None, at=None) -> dict:
        """Matching curves of pixel (x, y) (network resolution) of entry j: products.matching_curves.
        A marker goes to `at` (world point) or to the pixel's final-depth point."""
        with self.lock:
            e = self.entries[j]
            s = min(self.sample if sample is None else sample, len(e.samples) - 1)
            d = e.samples[s]
            c = products.matching_curves(d, int(x), int(y))
            self.last_probe = c
            self.probe_panel.show(c, e.label)
            if at is None:
                at = clouds.to_world(products.pixel_point(d["depth"], d["K"], x, y)[None], e.camera_to_world[s])[0]
            self.server.scene.add_icosphere("/probe", radius=0.12, color=products.MARKS["gt_depth"][1],
                                            position=tuple(map(float, at)))
            return c

    def pick(self, origin, direction):
        """(entry index, layer, (x, y), world point) of the drawn point nearest to a ray, or None."""
        with self.lock:
            best = None
            for j in self.visible_indices():
                n = self.nodes.get(self.entries[j].uid)
                if n is None:
                    continue
                C2W = self.entries[j].camera_to_world[n["sample"]]
                for layer, (_, cloud) in n["clouds"].items():
                    pw = clouds.to_world(cloud["points"], C2W)
                    k = clouds.pick_point(pw, origin, direction)
                    if k is None:
                        continue
                    v = pw[k] - np.asarray(origin)
                    ang = np.linalg.norm(np.cross(v, direction)) / max(np.linalg.norm(v) * np.linalg.norm(direction), 1e-12)
                    if best is None or ang < best[0]:
                        best = (ang, j, layer, tuple(int(a) for a in cloud["pixels"][k]), pw[k])
            return None if best is None else best[1:]

    def handle_click(self, origin, direction) -> Optional[dict]:
        hit = self.pick(origin, direction)
        if hit is None:
            return None
        j, layer, (x, y), pw = hit
        c = self.probe(j, x, y, at=pw)
        c["layer"], c["entry"] = layer, j
        return c

    def _on_click(self, event) -> None:
        if self.handle_click(event.ray_origin, event.ray_direction) is None:
            self._notify("no point there", "click closer to a point of the cloud", client=event.client)

    # ------------------------------------------------------------------ export
    def visible_cloud(self):
        """World-frame points N x 3 and colors N x 3 uint8 of everything drawn."""
        with self.lock:
            pts, cols = [], []
            for j in self.visible_indices():
                n = self.nodes.get(self.entries[j].uid)
                if n is None:
                    continue
                for _, cloud in n["clouds"].values():
                    pts.append(clouds.to_world(cloud["points"], self.entries[j].camera_to_world[n["sample"]]))
                    cols.append(cloud["colors"])
            if not pts:
                return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
            return np.concatenate(pts), np.concatenate(cols)

    def export_ply(self, path) -> Path:
        pts, cols = self.visible_cloud()
        if len(pts) == 0:
            raise ValueError("nothing is drawn: switch a layer on first")
        return products.write_ply(path, pts, cols, comment="dsviz view: world frame = the first camera's (x right, y down, "
                                                    "z forward), depth units")

    def export_png(self, client, path, height: int = 720, width: int = 1280) -> Path:
        img = client.get_render(height=height, width=width, transport_format="png", timeout=30)
        if img.shape[-1] == 4:  # the canvas is transparent: composite on the page's white
            a = img[..., 3:4].astype(np.float32) / 255.0
            img = (img[..., :3] * a + 255.0 * (1 - a)).astype(np.uint8)
        from dsdepth.io import write_png

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        return write_png(path, img[..., :3])

    def _export_name(self, ext: str) -> Path:
        e = self.entries[self.index] if self.entries else None
        stem = (e.label if e else "empty").replace(" ", "_").replace("/", "_")
        return Path(self.export.folder.value) / f"dsviz_{stem}.{ext}"

    def export_ply_clicked(self, client) -> None:
        self._export(client, lambda: self.export_ply(self._export_name("ply")))

    def export_png_clicked(self, client) -> None:
        self._export(client, lambda: self.export_png(client, self._export_name("png")))

    def _export(self, client, fn) -> None:
        try:
            p = fn()
        except Exception as e:  # a GUI button must never take the server down
            self.export.status.content = f"export failed: {e}"
            return
        self.export.status.content = f"saved `{p}`"
        if client is not None:
            client.send_file_download(p.name, p.read_bytes())

    # ------------------------------------------------------------------ misc
    def set_note(self, text: str) -> None:
        self.playback.note.content = text

    def _notify(self, title, body, client=None) -> None:
        targets = [client] if client is not None else list(self.server.get_clients().values())
        for c in targets:
            c.add_notification(title, body, auto_close_seconds=4.0)

    def stop(self) -> None:
        self._playing = False
        self.server.stop()

