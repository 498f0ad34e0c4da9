"""The Gradio page: two frames in, depth and every DS-Depth diagnostic out.

    app = DemoApp("demo")                 # loads + warms the model, owns a temporary folder
    demo = app.build()                    # gr.Blocks; app.launch(...) or demo.launch(...)
    app.close()                           # closes the server, deletes every file it wrote

`DemoApp.analyse` is the page's work without Gradio (frames + fields -> a dict of images, the
curve figure and files); `DemoApp.run` wraps it for the page (gr.Error for bad input, gr.Warning
for conversions, a progress bar). Every image, the curve chart, the clouds and the .ply come from
`dsviz.products`, so the page shows what Rerun and Viser show; the page only lays them out.
Sizes: final/teacher depth, the click view and the cloud are at the (possibly downscaled) input
resolution; every other map is at the network resolution (cost-volume maps upsampled nearest).
The shipped examples carry their ground truth (`io.load_ground_truth`): for them the prediction's
Diagnostics hold it, the oracle volume (raw RGB under the true motion) gets its map and curve, and a
table shows `dsdepth.evaluation.diagnostic_metrics` of the pair; for an upload those slots say there is no truth.
"""
from __future__ import annotations

import logging
import os
import time
import traceback
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from dsdepth.io import save_prediction, write_png
from dsdepth.model.geometry import resize_intrinsics
from dsviz import products as P
from dsviz.gradio import io

log = logging.getLogger("dsviz.demo")

# (key, label) of the image outputs in page/API order; OUTPUT_KEYS is what tests iterate over
IMAGE_KEYS = ["depth", "mono_depth", "lowest_cost_depth_static", "lowest_cost_depth_dynamic", "lowest_cost_depth_fused",
              "lowest_cost_depth_oracle", "residual_flow", "consistency_mask", "occlusion_static", "occlusion_dynamic", "fusion_choice",
              "warped_static", "warped_dynamic", "photometric_error_static", "photometric_error_dynamic"]
IMAGE_OUTPUTS = [(k, P.LABELS[k]) for k in IMAGE_KEYS]
FULL_RES = {"depth", "mono_depth"}
# slots that need the ground truth: empty (their label says why) for an upload
NEEDS_TRUTH = ("lowest_cost_depth_oracle",)
# the .rrd slot is cleared by each run and filled by the "rrd" endpoint (written on demand)
OUTPUT_KEYS = ["status"] + [k for k, _ in IMAGE_OUTPUTS] + ["cloud_glb", "probe", "curve", "metrics", "npz", "ply", "rrd"]
METRICS_TITLE = ("**diagnostic numbers** of this pair against its ground truth (`dsdepth.evaluation.diagnostic_metrics`: "
                 "the same numbers as `dsviz eval` and the training's validation)")


def fusion_legend_html() -> str:
    sw = "".join(f'<span style="display:inline-block;margin-right:14px"><span style="display:inline-block;'
                 f'width:12px;height:12px;background:rgb{rgb};vertical-align:middle;margin-right:4px"></span>'
                 f'{k} = {name}</span>' for k, (name, rgb) in P.FUSION_LEGEND.items())
    return f"<div><b>fusion choice</b>: {sw}</div>"


class DemoApp:
    def __init__(self, weights: str = "demo", device: str = "cpu", threads: Optional[int] = None,
                 with_rerun: bool = True, warm_up: int = 2):
        import torch
        from dsdepth.predictor import Predictor

        if threads:
            torch.set_num_threads(threads)
        self.workspace = io.Workspace()
        self.weights = str(weights)
        self.predictor = Predictor.from_pretrained(weights, device=device)
        self.examples = io.list_examples()
        self.gt_index = io.GroundTruthIndex(self.examples)
        if with_rerun:  # rerun-sdk is a hard dependency: a broken install fails here, in one ImportError
            from dsviz.rerun.observer import log_prediction
        self.log_rerun = log_prediction if with_rerun else None
        self.demo = None
        self._warm_up(warm_up)

    # ------------------------------------------------------------ work
    def _warm_up(self, n: int):
        """`n` full requests before the first user's: they pay for oneDNN kernel selection and the
        lazy imports (trimesh, cv2), so the first real request is as fast as the rest."""
        if self.examples:
            e = self.examples[0]
            args = (e["prev"], e["cur"])
        else:
            W, H = self.predictor.network_size
            a = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
            args = (a, a)
        for _ in range(n):
            self.analyse(*args)

    def analyse(self, prev, cur, fx=None, fy=None, cx=None, cy=None, tx=None, ty=None, tz=None,
                progress=None) -> Dict[str, object]:
        """Uploads (gradio FileData dicts, paths or H x W x C arrays) and the optional fields ->
        {"images": {key: H x W x 3 uint8}, "files": {...}, "status": markdown, "warnings": [...],
        "metrics": the diagnostic numbers (dict, None without ground truth), "metrics_md": their table or the
        line saying why there is none, "no_truth": that line, "state": what a click needs}. Raises
        ValueError with a one-line message for bad input."""
        t0 = time.perf_counter()
        step = progress or (lambda *a, **k: None)
        step(0.02, desc="reading the frames")
        if prev is None and cur is None:
            raise ValueError("both frames are missing: upload, paste or pick an example")
        prev_rgb, warn_p = io.read_image(prev, io.PREV)
        cur_rgb, warn_c = io.read_image(cur, io.CUR)
        warnings = warn_p + warn_c
        orig_hw = cur_rgb.shape[:2]
        K = io.parse_intrinsics(fx, fy, cx, cy, cur_rgb.shape[1], cur_rgb.shape[0])
        # an example recognised by its pixels brings its truth, its K and (known motion) its whole pose
        gt = self.gt_index.lookup(prev_rgb, cur_rgb)
        K, K_src, pose, pose_src = io.choose_camera(K, io.parse_translation(tx, ty, tz),
                                                    self.gt_index.example(prev_rgb, cur_rgb))
        prev_rgb, cur_rgb, scale, notes = io.fit_frames(prev_rgb, cur_rgb)
        h, w = cur_rgb.shape[:2]
        if scale != 1.0:
            if K is not None:  # an area downscale: the pixel-centre rule
                K = resize_intrinsics(K, w / orig_hw[1], h / orig_hw[0])
            gt = None  # the truth is of the frames as given (examples are never scaled)
        step(0.15, desc="running DS-Depth")
        t1 = time.perf_counter()
        # the truth goes in at the network resolution, like every other Diagnostics field (the predictor's rule)
        pred = self.predictor.predict(prev_rgb, cur_rgb, K=K, pose=pose, ground_truth=gt)
        t_model = time.perf_counter() - t1
        W, H = pred.network_size
        notes += pred.notes
        warnings += pred.warnings  # e.g. identical or blank frames: no parallax
        why = P.NO_GROUND_TRUTH_UPLOAD if gt is None else P.missing_ground_truth(pred.diagnostics)
        metrics = P.sample_metrics(pred.diagnostics, 0) if why is None else None
        step(0.55, desc="rendering the diagnostics")
        s = P.sample_of(pred.diagnostics, 0)
        images = self._images(s, pred)
        probe = self._default_probe(s, (w, h))
        req = self.workspace.request_dir()
        state = {"sample": s, "size": (w, h), "orig_size": (orig_hw[1], orig_hw[0]),
                 "network_size": (W, H), "cur": cur_rgb, "pred": pred, "dir": str(req)}
        step(0.7, desc="building the point cloud")
        K_in = self.predictor.default_K(w, h) if K is None else K
        files = self._files(req, pred, s, cur_rgb, K_in)
        figure, probe_img = self.curve(state, *probe)
        images["probe"] = probe_img
        times = (t_model, time.perf_counter() - t0)
        lines = [self._status_line(s, (w, h), (W, H), K_in, K_src, pose_src, gt, times)]
        lines += [f"- note: {n}" for n in notes] + [f"- warning: {m}" for m in warnings]
        step(1.0, desc="done")
        return {"images": images, "curve": figure, "files": files, "status": "\n".join(lines), "warnings": warnings,
                "notes": notes, "state": state, "probe_xy": probe, "metrics": metrics, "no_truth": why,
                "metrics_md": METRICS_TITLE + "\n\n" + P.metrics_markdown(metrics, why)}

    def _status_line(self, s, size, network_size, K, K_src, pose_src, gt, times) -> str:
        """The status line: sizes, weights, where the motion and the intrinsics (values in pixels of the
        frames as run) came from, the depth colour range, the truth, the timings."""
        (w, h), (W, H) = size, network_size
        lo, hi = P.depth_ranges(s)["depth"]
        return (f"**{w}x{h}** frames -> network {W}x{H}; weights `{self.weights}`; camera motion: {pose_src}; "
                f"intrinsics fx={K[0, 0]:.1f} fy={K[1, 1]:.1f} cx={K[0, 2]:.1f} cy={K[1, 2]:.1f} px from {K_src}; "
                f"depth colours {lo:.3g}-{hi:.3g} (the {P.DEPTH_PERCENTILES[0]:g}-{P.DEPTH_PERCENTILES[1]:g}th "
                f"percentile of final and teacher)"
                + (f"; ground truth known (example: {', '.join(sorted(gt))})" if gt is not None else "")
                + f"; model {times[0]:.2f} s, total {times[1]:.2f} s.")

    @staticmethod
    def _images(s, pred) -> Dict[str, np.ndarray]:
        """The products' images of the page: final and teacher depth at the input resolution (the
        products' colour range of the network-resolution depths), the rest at the network
        resolution (cost-volume maps upsampled nearest)."""
        H, W = s["depth"].shape
        imgs = P.images(s, keys=IMAGE_KEYS)
        out = {k: P.resize_nearest(v, (H, W)) for k, v in imgs.items()}
        rng = P.depth_ranges(s)
        out["depth"] = P.colorize_depth(pred.depth, rng["depth"])
        out["mono_depth"] = P.colorize_depth(pred.mono_depth, rng["mono_depth"])
        return out

    def _files(self, req: Path, pred, s, cur_rgb, K_in) -> Dict[str, Optional[str]]:
        # uncompressed: zlib on the float maps costs ~1.5 s, most of the page's budget, for a local download
        files = {"npz": str(save_prediction(req / "diagnostics.npz", pred, compress=False))}
        dn = s["depth"]
        cap = self._depth_cap(dn)
        valid = np.isfinite(dn) & (dn > 0) & (dn <= cap)
        files["cloud_glb"] = str(io.write_glb_surface(req / "cloud.glb", P.backproject(dn, s["K"]),
                                                      P.rgb_u8(s["color"]), valid))
        pc = P.point_cloud(pred.depth, K_in, cur_rgb, max_depth=cap)
        files["ply"] = str(P.write_ply(req / "cloud.ply", pc["points"], pc["colors"],
                                       comment="dsviz demo: camera frame x right, y down, z forward, metres"))
        return files

    def recording(self, state) -> str:
        """Writes the request's .rrd on demand (logging costs ~0.5 s, more than the 2 s budget allows
        on every request for a file only Rerun users want). Raises ValueError when unavailable."""
        if self.log_rerun is None:
            raise ValueError("Rerun recordings are off for this page (DemoApp(with_rerun=False))")
        if not state:
            raise ValueError("run the model first, then ask for the recording")
        rrd = Path(state["dir"]) / "request.rrd"
        if not rrd.is_file():
            from dsviz.rerun.sinks import Sink

            out = self.log_rerun(state["pred"], Sink("save", str(rrd)))
            if out is None or not Path(out).is_file():
                raise ValueError("writing the Rerun recording failed (see the server log)")
        return str(rrd)

    @staticmethod
    def _depth_cap(dn: np.ndarray) -> float:
        """Far limit of the cloud: the 97th percentile, so the sky does not swamp the scene."""
        v = dn[np.isfinite(dn) & (dn > 0)]
        return float(np.percentile(v, 97)) if v.size else 1.0

    @staticmethod
    def _default_probe(s, size):
        """The first click is made for the user: the products' "moving" probe pixel (on a true
        moving object where known, else where static and dynamic disagree most); in input pixels."""
        w, h = size
        H, W = s["depth"].shape
        _, x, y, _ = P.probe_pixels(s)[0]
        return int(x * w / W), int(y * h / H)

    def curve(self, state, x, y):
        """Matching curves at pixel (x, y) of the shown current frame -> (products.curve_figure,
        frame with a marker)."""
        import cv2

        if not state:
            raise ValueError("run the model first, then click a pixel of the current frame")
        w, h = state["size"]
        try:
            x, y = int(round(float(x))), int(round(float(y)))
        except (TypeError, ValueError):
            raise ValueError(f"pixel must be two numbers, got ({x!r}, {y!r})")
        if not (0 <= x < w and 0 <= y < h):
            raise ValueError(f"pixel ({x}, {y}) lies outside the {w}x{h} frame")
        W, H = state["network_size"]
        xn, yn = min(int(x * W / w), W - 1), min(int(y * H / h), H - 1)
        c = P.matching_curves(state["sample"], xn, yn)
        img = state["cur"].copy()
        cv2.drawMarker(img, (x, y), (255, 255, 255), cv2.MARKER_CROSS, 22, 4)
        cv2.drawMarker(img, (x, y), P.MARKS["gt_depth"][1], cv2.MARKER_CROSS, 20, 2)
        return P.curve_figure(c, prefix=f"frame pixel ({x}, {y}) = network "), img

    # ------------------------------------------------------------ page
    def run(self, prev, cur, fx, fy, cx, cy, tx, ty, tz, progress=None):
        import gradio as gr

        try:
            r = self.analyse(prev, cur, fx, fy, cx, cy, tx, ty, tz, progress=progress)
        except ValueError as e:
            raise gr.Error(str(e), print_exception=False)
        except Exception as e:  # a bug, not the user's input: log it, keep serving, say so in one line
            log.error("demo request failed:\n%s", traceback.format_exc())
            raise gr.Error(f"internal error ({type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); "
                           f"the server keeps running", print_exception=False)
        for m in r["warnings"] + [n for n in r["notes"] if "downscaled" in n]:
            gr.Warning(m)
        f, req = r["files"], Path(r["state"]["dir"])
        # PNGs written by us at zlib level 1: gradio's own encoder (level 6) took ~0.4 s per request here
        im = {k: str(write_png(req / f"{k}.png", v, compression=1)) for k, v in r["images"].items()}
        slots = [im[k] if k not in NEEDS_TRUTH else  # an image, or an empty slot whose label says why
                 gr.Image(value=im.get(k), label=P.LABELS[k] if k in im else f"{P.LABELS[k]}: {r['no_truth']}")
                 for k, _ in IMAGE_OUTPUTS]
        vals = [r["status"]] + slots + [f["cloud_glb"], im["probe"], r["curve"], r["metrics_md"],
                                        f["npz"], f["ply"], gr.File(value=None, visible=False)]
        x, y = r["probe_xy"]
        return vals + [x, y, r["state"]]

    def probe(self, state, x, y):
        import gradio as gr

        try:
            return self.curve(state, x, y)
        except ValueError as e:
            raise gr.Error(str(e), print_exception=False)

    def rrd(self, state):
        import gradio as gr

        try:
            return gr.File(value=self.recording(state), visible=True)
        except ValueError as e:
            raise gr.Error(str(e), print_exception=False)

    def build(self):
        """The page as gr.Blocks: inputs, the example rows, the outputs (`_outputs`), the events (`_wire`)."""
        # gradio's cache goes into our folder, so closing the app deletes every file it wrote
        self._prev_temp_dir = os.environ.get("GRADIO_TEMP_DIR")
        os.environ["GRADIO_TEMP_DIR"] = str(self.workspace.gradio_cache)
        os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
        import gradio as gr

        with gr.Blocks(title="DS-Depth demo", delete_cache=(600, 1800), analytics_enabled=False) as demo:
            inputs = self._inputs()
            go = gr.Button("Run", variant="primary", elem_id="run")
            rows, labels = self.example_rows()
            if rows:
                gr.Examples(rows, inputs=inputs, example_labels=labels, label="synthetic examples (moving cars)")
            out = self._outputs()
            self._wire(go, inputs, out)
        self.demo = demo
        return demo

    def _inputs(self) -> list:
        """The two frames, the camera fields: [prev, cur, fx, fy, cx, cy, tx, ty, tz] (the order `run` takes)."""
        import gradio as gr

        W, H = self.predictor.network_size
        fxd, fyd, cxd, cyd = self.predictor.model.cfg.default_intrinsics
        gr.Markdown(
            "## DS-Depth: static + dynamic cost volumes\n"
            "Give two consecutive frames of a moving camera (or pick an example below) and press **Run**. "
            "The static cost volume assumes a rigid world and fails on moving cars; the dynamic one adds a "
            "residual flow; the fusion keeps the better of the two. **Click a pixel** of the current frame "
            f"(or of the view next to the curve) to see its matching-probability curves. Model input: {W}x{H}.")
        with gr.Row():
            prev = gr.Image(label="previous frame (t-1)", sources=["upload", "clipboard"], type="filepath",
                            image_mode=None, height=200, elem_id="prev")
            cur = gr.Image(label="current frame (t): click a pixel after a run", sources=["upload", "clipboard"],
                           type="filepath", image_mode=None, height=200, elem_id="cur")
        with gr.Accordion("camera (optional)", open=False):
            gr.Markdown(f"Intrinsics in pixels of the uploaded frames (the principal point may lie outside "
                        f"them: a window of a larger sensor); blank = an example's own K.txt, else the model's "
                        f"default fx = {fxd:.3g}·W, fy = {fyd:.3g}·H, cx = {cxd:.3g}·W, cy = {cyd:.3g}·H. "
                        "Known motion replaces the pose net: the current camera's position in the previous "
                        "camera's frame (x right, y down, z forward, metres; no rotation), e.g. a stereo baseline.")
            with gr.Row():
                nums = [gr.Number(label=n, value=None) for n in ("fx", "fy", "cx", "cy")]
            with gr.Row():
                mot = [gr.Number(label=n, value=None) for n in ("tx (m)", "ty (m)", "tz (m)")]
        return [prev, cur] + nums + mot

    def example_rows(self):
        """(rows of gr.Examples: prev, cur, fx, fy, cx, cy, tx, ty, tz; their labels). Each row carries its
        K.txt; the last example runs on its known motion (its pose.txt, `io.choose_camera`)."""
        rows = []
        for e in self.examples:
            K = e["K"] if e["K"] is not None else np.full((3, 3), np.nan)
            rows.append([e["prev"], e["cur"], float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                         None, None, None])
        if self.examples and self.examples[-1]["pose"] is not None:
            rows[-1][6:9] = [round(float(v), 4) for v in self.examples[-1]["pose"][:3, 3]]
        labels = [e["name"] + (" (known motion)" if i == len(rows) - 1 and rows[i][6] is not None else "")
                  for i, e in enumerate(self.examples)]
        return rows, labels

    def _outputs(self) -> dict:
        """Lays out every output; {name: component} with the names of OUTPUT_KEYS plus the click fields
        (px, py, show), the .rrd button and the request state."""
        import gradio as gr

        c = {"status": gr.Markdown("", elem_id="status")}
        lab = dict(IMAGE_OUTPUTS)

        def image(key):
            c[key] = gr.Image(label=lab[key], type="numpy", format="png", interactive=False, elem_id=key)

        def row(*keys):
            with gr.Row():
                for k in keys:
                    image(k)

        row("depth", "mono_depth")
        row(*(f"lowest_cost_depth_{v}" for v in P.ALL_VOLUMES))
        with gr.Row():
            with gr.Column():
                c["probe"] = gr.Image(label="current frame: click a pixel", type="numpy", format="png",
                                      interactive=False, elem_id="probe")
                with gr.Row():
                    c["px"] = gr.Number(label="x (px)", precision=0, elem_id="probe_x")
                    c["py"] = gr.Number(label="y (px)", precision=0, elem_id="probe_y")
                    c["show"] = gr.Button("curve at (x, y)")
            c["curve"] = gr.Plot(label="matching probability at the pixel", elem_id="curve", show_label=False)
        with gr.Accordion("diagnostic numbers (the examples' ground truth)", open=True):
            c["metrics"] = gr.Markdown(METRICS_TITLE, elem_id="diag_metrics")
        row("occlusion_static", "occlusion_dynamic", "fusion_choice")
        gr.HTML(fusion_legend_html())
        row("residual_flow", "consistency_mask")
        row("warped_static", "warped_dynamic", "photometric_error_static", "photometric_error_dynamic")
        with gr.Row():
            c["cloud_glb"] = gr.Model3D(label="3-D: final depth back-projected (drag to orbit)", height=360,
                                        clear_color=(0.95, 0.95, 0.95, 1.0), camera_position=(90, 80, None),
                                        elem_id="cloud")
            with gr.Column():
                c["npz"] = gr.File(label="diagnostics (.npz)", height=90)
                c["ply"] = gr.File(label="point cloud (.ply)", height=90)
                c["rrd_btn"] = gr.Button("write a Rerun recording (.rrd) of this request",
                                         visible=self.log_rerun is not None)
                c["rrd"] = gr.File(label="Rerun recording (.rrd)", visible=False, height=90)  # shown once written
        # a request's state (~5 MB: Diagnostics incl. cost volumes) lives 30 min, for the clicks
        c["state"] = gr.State(None, time_to_live=1800)
        return c

    def _wire(self, go, inputs: list, c: dict):
        """The events: Run (outputs in OUTPUT_KEYS order, then the probe pixel and the state), the curve
        at a typed or clicked pixel, the .rrd on demand."""
        import gradio as gr

        outputs = [c[k] for k in OUTPUT_KEYS] + [c["px"], c["py"], c["state"]]

        def run(prev, cur, fx, fy, cx, cy, tx, ty, tz, progress=gr.Progress()):
            return self.run(prev, cur, fx, fy, cx, cy, tx, ty, tz, progress=progress)

        # preprocess=False: the frames arrive as raw uploads, so a corrupt file gets our message
        go.click(run, inputs, outputs, api_name="run", preprocess=False, concurrency_limit=1)
        c["show"].click(self.probe, [c["state"], c["px"], c["py"]], [c["curve"], c["probe"]], api_name="curve")
        c["rrd_btn"].click(self.rrd, [c["state"]], [c["rrd"]], api_name="rrd")

        def on_probe_select(state, evt: gr.SelectData):
            x, y = evt.index[:2]
            return list(self.probe(state, x, y)) + [x, y]

        def on_cur_select(state, evt: gr.SelectData):
            if not state:
                raise gr.Error("run the model first, then click a pixel of the current frame", print_exception=False)
            (w, h), (ow, oh) = state["size"], state["orig_size"]
            x, y = int(evt.index[0] * w / ow), int(evt.index[1] * h / oh)
            return list(self.probe(state, x, y)) + [x, y]

        for fn in (on_probe_select, on_cur_select):  # real classes: this module's annotations are strings
            fn.__annotations__ = {"state": dict, "evt": gr.SelectData}
        clicked = [c["curve"], c["probe"], c["px"], c["py"]]
        c["probe"].select(on_probe_select, [c["state"]], clicked, api_visibility="private")
        inputs[1].select(on_cur_select, [c["state"]], clicked, api_visibility="private")

    def launch(self, host: str = "127.0.0.1", port: int = 7860, share: bool = False, **kw):
        demo = self.demo or self.build()
        return demo.queue(default_concurrency_limit=1).launch(
            server_name=host, server_port=port, share=share, max_file_size=io.MAX_UPLOAD, show_error=True,
            allowed_paths=[str(io.EXAMPLES_DIR)], ssr_mode=False, state_session_capacity=100, footer_links=["api"], **kw)

    def close(self):
        if self.demo is not None:
            try:
                self.demo.close()
            except Exception:
                pass
        self.workspace.close()
        if self.demo is not None and os.environ.get("GRADIO_TEMP_DIR") == str(self.workspace.gradio_cache):
            if self._prev_temp_dir is None:
                os.environ.pop("GRADIO_TEMP_DIR", None)
            else:
                os.environ["GRADIO_TEMP_DIR"] = self._prev_temp_dir
