"""Streams Diagnostics to Rerun: `RerunObserver` for `dsviz train`, `log_prediction` for `dsviz infer`,
and `log_diagnostics`, the one function both use to log a sample.

Entity paths and layout: `dsviz/rerun_blueprint.py`. Timelines: `step` and `epoch` (training),
`frame` (inference). All Rerun calls of training run on one worker thread: the training thread
only queues references to tensors it has finished with (the worker copies them to the CPU and
colourises), and a viewer that is absent or closes, or a disk that fills, turns logging off with
one warning instead of stopping training.
"""
from __future__ import annotations

import collections
import logging
import os
import shutil
import socket
import sys
import threading
import time
import uuid
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Dict, Optional, Tuple
from urllib.parse import urlparse

import numpy as np

# Rerun's Rust side reports a failed connection many times over; we say it once ourselves.
os.environ.setdefault("RUST_LOG", "warn,re_grpc_client=off,re_sdk=off,re_sdk_comms=off,re_log_encoding=off")

log = logging.getLogger("dsviz.rerun")
APP_ID = "dsviz"
PROBE_COLORS = {"moving": (245, 93, 66), "occluded": (230, 200, 30), "static": (66, 135, 245)}
TRUE_DEPTH_COLOR = (40, 40, 40)
JPEG_QUALITY = 85
MAX_POINTS = 20000
MAX_ARROWS = 300


# ----------------------------------------------------------------------------- sinks
@dataclass
class Sink:
    kind: str                      # save | connect | spawn
    target: Optional[str] = None   # file path (save) or URL (connect)

    def describe(self) -> str:
        return {"save": f"file {self.target}", "connect": f"viewer at {self.target}",
                "spawn": "a native viewer"}[self.kind]


def sink_from_args(args, default_path) -> Optional[Sink]:
    """The sink the flags ask for (first of --rerun-save, --rerun-connect, --rerun-spawn; then
    --log-rerun alone: a file at default_path), None when no Rerun flag is given."""
    if getattr(args, "rerun_save", None):
        return Sink("save", str(args.rerun_save))
    if getattr(args, "rerun_connect", None):
        return Sink("connect", normalise_url(args.rerun_connect))
    if getattr(args, "rerun_spawn", False):
        return Sink("spawn")
    if getattr(args, "log_rerun", False):
        return Sink("save", str(default_path))
    return None


def run_recording(run_dir) -> Tuple[Path, str]:
    """The file a run folder's next training session records into, and the run's recording id.

    One run is one Rerun recording, however often it is resumed: the first session writes
    RUN/recording.rrd, each resumed one its own RUN/recording.partN.rrd (an .rrd file cannot be
    appended to), all under the recording id kept in RUN/rerun_recording_id. Rerun merges files
    that share a recording id, so `rerun RUN/recording*.rrd` shows the whole run on one timeline."""
    run_dir = Path(run_dir)
    id_file = run_dir / "rerun_recording_id"
    if id_file.is_file():
        rid = id_file.read_text().strip()
    else:
        rid = str(uuid.uuid4())
        run_dir.mkdir(parents=True, exist_ok=True)
        tmp = id_file.with_name(id_file.name + ".tmp")
        tmp.write_text(rid + "\n")
        os.replace(tmp, id_file)
    path, n = run_dir / "recording.rrd", 2
    while path.exists():
        path, n = run_dir / f"recording.part{n}.rrd", n + 1
    return path, rid


def normalise_url(url: str) -> str:
    """'host:port' -> 'rerun+http://host:port/proxy'; full URLs unchanged."""
    if "://" not in url:
        url = f"rerun+http://{url}/proxy"
    return url


def rerun_command() -> str:
    """How to call the viewer from a shell: `rerun`, or the one next to this Python if not on PATH."""
    if shutil.which("rerun"):
        return "rerun"
    local = Path(sys.executable).parent / "rerun"
    return str(local) if local.exists() else "rerun"


def _check_listening(url: str, timeout: float = 1.0) -> None:
    """Raises ConnectionError when nothing accepts TCP connections at the URL's host:port (Rerun
    itself would block for seconds and then drop everything)."""
    u = urlparse(url.replace("rerun+", "", 1))
    host, port = u.hostname or "127.0.0.1", u.port or 9876
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as e:
        raise ConnectionError(f"nothing listens at {url} ({e.strerror or e})") from None


def open_recording(sink: Sink, blueprint=None, recording_id: Optional[str] = None):
    """A new rr.RecordingStream (application id 'dsviz', not the global one) attached to the sink.
    Raises OSError/ConnectionError/RuntimeError with a one-line reason when the sink is unusable."""
    import rerun as rr

    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    if sink.kind == "save":
        path = Path(sink.target)
        if path.is_dir():
            raise IsADirectoryError(f"--rerun-save {path} is a folder; give a file name ending in .rrd")
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(path, default_blueprint=blueprint)
    elif sink.kind == "connect":
        _check_listening(sink.target)
        rec.connect_grpc(sink.target, default_blueprint=blueprint)
    elif sink.kind == "spawn":
        viewer_dir = Path(sys.executable).parent  # rr.spawn looks for `rerun` on PATH only
        if shutil.which("rerun") is None and (viewer_dir / "rerun").exists():
            os.environ["PATH"] = f"{viewer_dir}{os.pathsep}{os.environ.get('PATH', '')}"
        rec.spawn(default_blueprint=blueprint)
    else:
        raise ValueError(f"unknown Rerun sink {sink.kind!r}")
    return rec


# ----------------------------------------------------------------------------- what is logged
def log_static(rec, num_samples: int) -> None:
    """Logged once per recording: world axes, the readme, mask legends, series styles."""
    import rerun as rr
    from dsviz.products import FUSION_LEGEND
    from dsviz.rerun_blueprint import README

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, static=True)
    rec.log("readme", rr.TextDocument(README, media_type=rr.MediaType.MARKDOWN), static=True)

    def legend(*entries):
        return rr.AnnotationContext([rr.AnnotationInfo(id=i, label=l, color=c) for i, l, c in entries])

    fusion = legend(*[(k, lab, rgb) for k, (lab, rgb) in FUSION_LEGEND.items()])
    occlusion = legend((0, "observed", (0, 0, 0, 0)), (1, "occluded (set O)", (230, 25, 75)))
    for i in range(num_samples):
        p = f"s{i}"
        rec.log(f"{p}/volumes/fused/fusion_choice", fusion, static=True)
        for v in ("static", "dynamic"):
            rec.log(f"{p}/volumes/{v}/occlusion_{v}", occlusion, static=True)
        cam = f"world/{p}/camera"
        rec.log(f"{cam}/consistency_mask", legend((0, "teacher supervises", (230, 25, 75)),
                                                  (1, "multi-frame depth trusted", (60, 180, 75))), static=True)
        rec.log(f"{cam}/gt_dynamic_mask", legend((0, "static", (0, 0, 0, 0)), (1, "moving object", (245, 130, 48))),
                static=True)


def log_scalars(rec, prefix: str, values: Dict[str, float]) -> None:
    import rerun as rr

    for k, v in values.items():
        if v is not None:
            rec.log(f"{prefix}/{k}", rr.Scalars(float(v)))


def _grid_arrows(flow: np.ndarray, min_px: float = 0.5):
    """Sparse arrows of a 2 x H x W flow on a regular grid: origins N x 2, vectors N x 2 (pixels)."""
    _, H, W = flow.shape
    step = max(4, int(np.ceil(np.sqrt(H * W / MAX_ARROWS))))
    ys, xs = np.mgrid[step // 2:H:step, step // 2:W:step]
    vec = flow[:, ys, xs].reshape(2, -1).T
    org = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32)
    keep = np.hypot(vec[:, 0], vec[:, 1]) >= min_px
    return org[keep], vec[keep]


from dsviz.rerun_blueprint import PLOT_H, PLOT_W  # noqa: E402  (curve panels' plot units)


def log_curve_plot(rec, root: str, c: Dict, kind: str) -> None:
    """The matching probability of each volume over the depth bins at one pixel, drawn as line
    strips in a 2-D view (x: depth in metres, y: probability), with the true depth as a vertical
    line -- the paper's Fig. 8b. A bar-chart or time-series view cannot overlay three curves on a
    metric depth axis that follows the step cursor; 2-D strips can, and hover shows the volume."""
    import rerun as rr
    from dsviz.products import VOLUME_COLORS

    bins = np.asarray(c["bins"], np.float64)
    dmax = float(bins.max()) * 1.02
    pmax = max(float(np.max(c[v])) for v in ("static", "dynamic", "fused")) * 1.1 or 1.0

    def xy(d, p):  # plot coordinates; y grows downwards in 2-D views
        return np.stack([np.asarray(d) / dmax * PLOT_W, -np.asarray(p) / pmax * PLOT_H], -1).astype(np.float32)

    for v in ("static", "dynamic", "fused"):
        rec.log(f"{root}/{v}", rr.LineStrips2D([xy(bins, c[v])], colors=[VOLUME_COLORS[v]], labels=[v],
                                              radii=rr.Radius.ui_points(1.5), show_labels=False))
    ticks = [t for t in np.linspace(0, dmax, 6)[1:]]
    axes = [xy([0, dmax], [0, 0]), xy([0, 0], [0, pmax])] + [xy([t, t], [0, -0.03 * pmax]) for t in ticks]
    rec.log(f"{root}/axes", rr.LineStrips2D(axes, colors=[(150, 150, 150)], radii=rr.Radius.ui_points(0.75)))
    at = np.concatenate([xy(ticks, np.full(len(ticks), -0.09 * pmax)), xy([-0.06 * dmax], [pmax * 0.92])])
    rec.log(f"{root}/axes/labels", rr.Points2D(at, radii=0.01, colors=[(90, 90, 90)], show_labels=True,
                                              labels=[f"{t:.0f} m" for t in ticks] + [f"{pmax / 1.1:.3f}"]))
    gt = c.get("gt_depth")
    if gt is not None:
        rec.log(f"{root}/true_depth", rr.LineStrips2D([xy([gt, gt], [0, pmax])], colors=[TRUE_DEPTH_COLOR],
                                                      labels=[f"true depth {gt:.1f} m"], show_labels=True,
                                                      radii=rr.Radius.ui_points(1.0)))
    info = (f"{kind} pixel {c['pixel']}: lowest cost at " + ", ".join(
        f"{v} {c[f'lowest_cost_depth_{v}']:.1f} m" for v in ("static", "dynamic", "fused")))
    rec.log(f"{root}/title", rr.Points2D(xy([dmax / 2], [pmax * 1.2]), radii=0.01, labels=[info], show_labels=True,
                                         colors=[(60, 60, 60)]))


def log_diagnostics(rec, diag, sample: int = 0, prefix: str = "s0", cost_volumes: bool = True,
                    jpeg_quality: int = JPEG_QUALITY) -> None:
    """Logs sample `sample` of a Diagnostics batch (any device) under entity prefix `prefix` at the
    recording's current time. Paths: see `dsviz.rerun_blueprint`. cost_volumes: also the full
    D x h x w volumes as tensors (the largest part of a step, float16)."""
    import rerun as rr
    from dsviz import products as P

    i, p = sample, prefix

    def get(name):
        v = getattr(diag, name, None)
        return None if v is None else P.to_np(v[i])

    bins = P.to_np(diag.depth_bins).astype(np.float32)
    depth, mono = P.squeeze_hw(get("depth")).astype(np.float32), P.squeeze_hw(get("mono_depth")).astype(np.float32)
    H, W = depth.shape
    K = get("K").reshape(3, 3).astype(np.float32)
    rgb, rgb_src = P.chw_to_hwc_uint8(get("color")), P.chw_to_hwc_uint8(get("color_source"))
    gt = get("gt_depth")
    gt = None if gt is None else P.squeeze_hw(gt).astype(np.float32)

    def jpeg(img):
        return rr.Image(img).compress(jpeg_quality=jpeg_quality)

    def seg(mask):
        return P.squeeze_hw(mask).astype(np.uint8)

    # cameras: the current one at the origin, the source one placed by the pose (X_src = T X_cur)
    cam = f"world/{p}/camera"
    rec.log(cam, rr.Pinhole(image_from_camera=K, resolution=[W, H], image_plane_distance=1.0))
    T = get("pose").reshape(4, 4).astype(np.float64)
    src_in_cur = np.linalg.inv(T)
    rec.log(f"world/{p}/source_camera",
            rr.Transform3D(translation=src_in_cur[:3, 3], mat3x3=src_in_cur[:3, :3]),
            rr.Pinhole(image_from_camera=K, resolution=[W, H], image_plane_distance=1.0, color=(245, 93, 66)))
    rec.log(f"{cam}/color", jpeg(rgb))
    rec.log(f"world/{p}/source_camera/color_source", jpeg(rgb_src))

    # depths: one range for teacher / final / true so their colours compare
    lo, hi = (float(v) for v in np.percentile(np.concatenate([depth.ravel(), mono.ravel()]), [1, 99]))
    rng = (max(lo, 1e-3), max(hi, lo + 1e-3))
    rec.log(f"{cam}/depth", rr.DepthImage(depth.astype(np.float16), meter=1.0, depth_range=rng))
    rec.log(f"{cam}/mono_depth", rr.DepthImage(mono.astype(np.float16), meter=1.0, depth_range=rng))
    if gt is not None:
        rec.log(f"{cam}/gt_depth", rr.DepthImage(gt.astype(np.float16), meter=1.0, depth_range=rng))

    # masks, warps, flows: full resolution, so they live under the camera (2-D <-> 3-D linking)
    rec.log(f"{cam}/consistency_mask", rr.SegmentationImage(seg(get("consistency_mask")), opacity=0.55))
    if getattr(diag, "gt_dynamic_mask", None) is not None:
        rec.log(f"{cam}/gt_dynamic_mask", rr.SegmentationImage(seg(get("gt_dynamic_mask") > 0.5), opacity=0.6))
    for v in ("static", "dynamic"):
        rec.log(f"{p}/warps/warped_{v}", jpeg(P.chw_to_hwc_uint8(get(f"warped_{v}"))))
    es, ed = get("photometric_error_static"), get("photometric_error_dynamic")
    vmax = float(np.percentile(np.concatenate([es.ravel(), ed.ravel()]), 99)) or 1.0
    for v, e in (("static", es), ("dynamic", ed)):
        rec.log(f"{p}/warps/photometric_error_{v}", jpeg(P.colorize_scalar(e, 0.0, vmax)))
    for name in ("residual_flow", "rigid_flow"):
        f = get(name).astype(np.float32)
        rec.log(f"{p}/flows/{name}", jpeg(P.flow_to_color(f)))
        org, vec = _grid_arrows(f)
        rec.log(f"{p}/flows/{name}/arrows", rr.Arrows2D(origins=org, vectors=vec, colors=(20, 20, 20), radii=0.6))

    # the three volumes: lowest-cost depth on the bins' range, occluded set O, fusion choice, tensors
    brange = (float(bins.min()), float(bins.max()))
    for v in ("static", "dynamic", "fused"):
        root = f"{p}/volumes/{v}"
        rec.log(f"{root}/lowest_cost_depth_{v}",
                rr.DepthImage(get(f"lowest_cost_depth_{v}").astype(np.float32), meter=1.0, depth_range=brange))
        if v != "fused":
            rec.log(f"{root}/occlusion_{v}", rr.SegmentationImage(seg(get(f"occlusion_{v}")), opacity=0.6))
        if cost_volumes:
            rec.log(f"{root}/cost_{v}", rr.Tensor(get(f"cost_{v}").astype(np.float16),
                                                  dim_names=["depth_bin", "height", "width"]))
    rec.log(f"{p}/volumes/fused/fusion_choice", rr.SegmentationImage(seg(get("fusion_choice"))))

    # matching curves at probe pixels (cleared first: a kind absent this step must not linger)
    rec.log(f"{p}/curves", rr.Clear(recursive=True))
    probes = P.probe_pixels(diag, sample=i)
    if probes:
        rec.log(f"{cam}/probes", rr.Points2D([(x, y) for _, x, y in probes], labels=[k for k, _, _ in probes],
                                             colors=[PROBE_COLORS[k] for k, _, _ in probes], radii=3.0))
    else:
        rec.log(f"{cam}/probes", rr.Clear(recursive=False))
    for kind, x, y in probes:
        log_curve_plot(rec, f"{p}/curves/{kind}", P.matching_curves(diag, x, y, sample=i), kind)

    # point clouds of the final depth, by RGB and by AbsRel error (where ground truth exists)
    stride = max(1, int(np.ceil(np.sqrt(H * W / MAX_POINTS))))
    pc = P.point_cloud(depth, K, colors=rgb, stride=stride)
    rec.log(f"world/{p}/points/rgb", rr.Points3D(pc["points"], colors=pc["colors"]))
    if gt is not None:
        err = P.abs_rel_error(depth, gt)
        pe = P.point_cloud(depth, K, colors=P.colorize_scalar(np.nan_to_num(err), 0.0, 0.5, cmap="turbo"),
                           stride=stride, mask=gt > 0)
        rec.log(f"world/{p}/points/abs_rel", rr.Points3D(pe["points"], colors=pe["colors"]))


def first_samples(diag, n: int):
    """The first n samples of a Diagnostics batch (views, no copy)."""
    kw = {f.name: getattr(diag, f.name) for f in fields(diag)}
    for k, v in kw.items():
        if v is not None and k != "depth_bins":
            kw[k] = v[:n]
    return replace(diag, **kw)


def cpu_float32(diag):
    """Diagnostics on the CPU with float32 floats (AMP may give float16/bfloat16, numpy has no bfloat16)."""
    kw = {}
    for f in fields(diag):
        v = getattr(diag, f.name)
        if v is not None:
            v = v.detach().to("cpu")
            v = v.float() if v.is_floating_point() else v
        kw[f.name] = v
    return replace(diag, **kw)


# ----------------------------------------------------------------------------- training observer
class RerunObserver:
    """Trainer observer (see `dsdepth.train`): `wants_diagnostics(step)`, `on_step(...)`,
    `on_validation(...)`, `close()`. Logs scalars every step and the diagnostics of the first
    `num_samples` samples every `every` steps, all on one worker thread.

    The queue is bounded: at most `max_pending` diagnostics batches wait (a full queue drops the
    oldest one), scalars up to 4096 entries. Any error in the worker (sink gone, disk full, bad
    data) logs one warning and turns logging off; training never sees it.
    """

    def __init__(self, sink: Sink, every: int = 50, num_samples: int = 2, has_gt: bool = True,
                 max_pending: int = 2, min_free_bytes: int = 64 << 20, announce: bool = True,
                 recording_id: Optional[str] = None):
        self.recording_id = recording_id
        self.sink, self.every, self.num_samples = sink, max(1, int(every)), max(1, int(num_samples))
        self.has_gt, self.max_pending, self.min_free_bytes = has_gt, max(1, max_pending), min_free_bytes
        self.enabled, self.warned, self.dropped, self.logged_steps = True, False, 0, 0
        self._jobs = collections.deque()
        self._heavy = 0
        self._cv = threading.Condition()
        self._closing = False
        self._rec = None
        self._volume_every = None
        if announce and sink.kind == "save":
            target = Path(sink.target)
            opens = str(target)
            if recording_id is not None and target.name != "recording.rrd":  # a resumed run's part
                opens = f"{target.parent}/recording*.rrd"
            print(f"Rerun: recording to {sink.target}; open it with: {rerun_command()} {opens}", flush=True)
        self._thread = threading.Thread(target=self._run, name="dsviz-rerun", daemon=True)
        self._thread.start()

    @classmethod
    def from_args(cls, args, run_dir, every: Optional[int] = None, **kw) -> Optional["RerunObserver"]:
        """None when no Rerun flag is set; --log-rerun alone saves to RUN_DIR/recording.rrd (a resumed
        run to RUN_DIR/recording.partN.rrd, the same recording: see `run_recording`)."""
        explicit = any(getattr(args, k, None) for k in ("rerun_save", "rerun_connect", "rerun_spawn"))
        if not explicit and getattr(args, "log_rerun", False):
            path, rid = run_recording(run_dir)
            sink = Sink("save", str(path))
            kw.setdefault("recording_id", rid)
        else:
            sink = sink_from_args(args, None)
        if sink is None:
            return None
        every = every if every is not None else getattr(args, "log_every", None) or 50
        kw.setdefault("num_samples", getattr(args, "rerun_samples", None) or 2)
        kw.setdefault("has_gt", getattr(args, "data", "synthetic") in (None, "synthetic"))
        return cls(sink, every=every, **kw)

    # -- the trainer's side (cheap: no copies, no Rerun calls)
    def wants_diagnostics(self, step: int) -> bool:
        """Every `every` steps, and the first step (so a short run shows something at once)."""
        return self.enabled and (step % self.every == 0 or step == 1)

    def on_step(self, step: int, batch, outputs, losses: Dict[str, float], info: Dict) -> None:
        if not self.enabled or info.get("rank", 0) != 0:
            return
        scalars = {f"loss/{k}": v for k, v in losses.items()}
        scalars.update(lr=info.get("lr"), it_per_s=info.get("it_per_s"),
                       **{f"depth_bins/{k}": info.get(k) for k in ("min_depth_bin", "max_depth_bin")})
        self._put(("scalars", step, info.get("epoch", 0), "train", scalars), heavy=False)
        diag = getattr(outputs, "diagnostics", None)
        if diag is not None and (step % self.every == 0 or step == 1):
            n = min(self.num_samples, diag.batch_size)
            self._put(("diagnostics", step, info.get("epoch", 0), first_samples(diag, n), n), heavy=True)

    def on_validation(self, step: int, epoch: int, metrics: Dict[str, float]) -> None:
        if self.enabled:
            self._put(("scalars", step, epoch, "val", dict(metrics)), heavy=False)

    def close(self, timeout: float = 60.0) -> None:
        """Logs what is queued (up to `timeout` s), flushes and closes the sink."""
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        self._thread.join(timeout)
        if self._thread.is_alive():
            self._warn(f"gave up waiting {timeout:.0f} s for the last Rerun logs")
        elif self.sink.kind == "save" and self.enabled and Path(self.sink.target).exists():
            mb = Path(self.sink.target).stat().st_size / 1e6
            print(f"Rerun: {self.logged_steps} logged steps, {mb:.1f} MB in {self.sink.target}", flush=True)

    # -- the worker's side
    def _put(self, job, heavy: bool) -> None:
        with self._cv:
            if heavy:
                if self._heavy >= self.max_pending:  # drop the oldest diagnostics batch
                    for j, old in enumerate(self._jobs):
                        if old[0] == "diagnostics":
                            del self._jobs[j]
                            break
                    self._heavy -= 1
                    self.dropped += 1
                self._heavy += 1
            elif len(self._jobs) >= 4096:
                self._jobs.popleft()
                self.dropped += 1
            self._jobs.append(job)
            self._cv.notify()

    def _warn(self, reason: str) -> None:
        if not self.warned:
            self.warned = True
            log.warning(f"warning: Rerun logging is off from now on ({self.sink.describe()}): {reason}; training goes on")

    def _disable(self, reason: str) -> None:
        self._warn(reason)
        self.enabled = False
        with self._cv:
            self._jobs.clear()
            self._heavy = 0

    def _run(self) -> None:
        try:
            from dsviz.rerun_blueprint import default_blueprint

            self._rec = open_recording(self.sink, default_blueprint(self.num_samples, self.has_gt),
                                       recording_id=self.recording_id)
            log_static(self._rec, self.num_samples)
        except Exception as e:  # noqa: BLE001 -- any failure of the sink turns logging off, never training
            self._disable(str(e).splitlines()[0] if str(e) else type(e).__name__)
        while True:
            with self._cv:
                while not self._jobs and not self._closing:
                    self._cv.wait()
                if not self._jobs:
                    break
                job = self._jobs.popleft()
                if job[0] == "diagnostics":
                    self._heavy -= 1
            if not self.enabled:
                continue
            try:
                self._do(job)
            except Exception as e:  # noqa: BLE001
                self._disable(f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
        if self._rec is not None:
            try:
                if self.enabled:
                    self._rec.flush(timeout_sec=30.0)
                self._rec.disconnect()
            except Exception as e:  # noqa: BLE001
                self._disable(str(e).splitlines()[0])

    def _do(self, job) -> None:
        kind, step, epoch = job[:3]
        rec = self._rec
        rec.set_time("step", sequence=int(step))
        rec.set_time("epoch", sequence=int(epoch))
        if kind == "scalars":
            log_scalars(rec, job[3], job[4])
            return
        diag, n = job[3], job[4]
        if self.sink.kind == "save":
            free = shutil.disk_usage(Path(self.sink.target).resolve().parent).free
            if free < self.min_free_bytes:
                raise OSError(f"only {free / 1e6:.0f} MB left on the disk of {self.sink.target}")
        if self._volume_every is None:  # full tensors every log while small, else every 10th log
            D, h, w = diag.cost_static.shape[1:]
            self._volume_every = 1 if D * h * w <= (1 << 17) else 10
        volumes = self.logged_steps % self._volume_every == 0
        diag = cpu_float32(diag)
        for i in range(n):
            log_diagnostics(rec, diag, sample=i, prefix=f"s{i}", cost_volumes=volumes)
        self.logged_steps += 1
        if self.sink.kind != "save":
            rec.flush(timeout_sec=10.0)  # raises once the viewer has been unreachable for a while


# ----------------------------------------------------------------------------- inference
def log_prediction(pred, args, rec=None, frame: int = 0) -> Optional[Path]:
    """Logs a `Prediction` (dsviz infer) on the `frame` timeline. Without `rec` it opens the sink the
    flags ask for (--log-rerun alone: prediction.rrd next to --out), logs, and closes it. A sink
    that fails prints one warning and returns None. Returns the .rrd path when saving."""
    out = Path(getattr(args, "out", None) or "prediction.npz")
    sink = sink_from_args(args, out.parent / "prediction.rrd") or Sink("save", str(out.parent / "prediction.rrd"))
    own = rec is None
    try:
        if own:
            from dsviz.rerun_blueprint import default_blueprint

            rec = open_recording(sink, default_blueprint(1, pred.diagnostics.gt_depth is not None, training=False))
            log_static(rec, 1)
        rec.set_time("frame", sequence=int(frame))
        log_diagnostics(rec, pred.diagnostics, sample=0, prefix="s0")
        if own:
            rec.flush(timeout_sec=30.0)
            rec.disconnect()
    except Exception as e:  # noqa: BLE001 -- the depth is already written; Rerun is a bonus
        log.warning(f"warning: Rerun logging failed ({sink.describe()}): {str(e).splitlines()[0] if str(e) else e}")
        return None
    if sink.kind == "save" and own:
        print(f"Rerun: wrote {sink.target}; open it with: {rerun_command()} {sink.target}", flush=True)
        return Path(sink.target)
    return None
