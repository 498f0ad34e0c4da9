"""What a dsviz recording holds for one sample, and where (the tree: `dsviz.rerun.blueprint`).

`log_sample(rec, s, prefix)` logs one sample (`dsviz.products.sample_of`) at the recording's
current time. Values come from `dsviz.products`: raw depths, masks and volumes are logged as they
are (hover shows metres; Rerun colours depths with the products' colour map and range), flows
and errors as the products' images, curves as native bar charts of the products' chart series.
The oracle volume (`cost_oracle`, where the data had the true pose) is logged beside the model's
three under `{p}/volumes/oracle/`; without it nothing is logged there (and its curve is cleared).
Validation numbers (`log_scalars(rec, "val", metrics)`) land under `val/`, the diagnostic ones
(`diag/<what>/<metric>/<region>`, `dsdepth.evaluation.diagnostic_metrics`) as one tree `val/diag/...`.
"""
from __future__ import annotations

from typing import Dict

import numpy as np

from dsviz import products

JPEG_QUALITY = 85
MAX_POINTS = 20000
MAX_ARROWS = 300
# the matching-curve bars: the volumes side by side around each bin, spread over +-BAR_SPREAD of the
# local bin spacing (three: -0.3, 0, 0.3, width 0.28; with the oracle four, width 0.21); markers are
# thin bars at their depth
BAR_SPREAD = 0.3
BAR_FILL = 0.84
MARK_WIDTH = 0.15


def bar_layout(volumes):
    """({volume: offset}, width) of the bars, as fractions of the local bin spacing."""
    n = len(volumes)
    offsets = np.linspace(-BAR_SPREAD, BAR_SPREAD, n) if n > 1 else np.zeros(1)
    return {v: float(o) for v, o in zip(volumes, offsets)}, BAR_FILL / max(n, 1)


def _legend(*entries):
    import rerun as rr

    return rr.AnnotationContext([rr.AnnotationInfo(id=i, label=l, color=c) for i, l, c in entries])


def log_static(rec, num_samples: int, validation_diagnostics: bool = False) -> None:
    """Logged once per recording: world axes, the readme, the mask legends (palette colours) and,
    with validation_diagnostics, the names and colours of the validation views' series."""
    import rerun as rr

    from dsviz.rerun.blueprint import README

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Y_DOWN, static=True)
    rec.log("readme", rr.TextDocument(README, media_type=rr.MediaType.MARKDOWN), static=True)
    fusion = _legend(*[(k, lab, rgb) for k, (lab, rgb) in products.FUSION_LEGEND.items()])
    occlusion = _legend((0, "observed at every hypothesis", (40, 40, 40)), (1, "occluded (set O)", products.OCCLUSION_COLOR))
    for i in range(num_samples):
        p = f"s{i}"
        rec.log(f"{p}/volumes/fused/fusion_choice", fusion, static=True)
        for v in ("static", "dynamic"):
            rec.log(f"{p}/volumes/{v}/occlusion_{v}", occlusion, static=True)
        cam = f"world/{p}/camera"
        rec.log(f"{cam}/consistency_mask", _legend((0, "teacher supervises", products.UNTRUSTED_COLOR),
                                                   (1, "multi-frame depth trusted", products.TRUSTED_COLOR)), static=True)
        rec.log(f"{cam}/gt_dynamic_mask", _legend((0, "static", (0, 0, 0, 0)), (1, "moving object", products.DYNAMIC_COLOR)),
                static=True)
    if validation_diagnostics:
        for series in products.VALIDATION_VIEWS.values():
            for key, name, rgb in series:
                rec.log(f"{VALIDATION_DIAG}/{key}", rr.SeriesLines(colors=[rgb], names=[name], widths=[2.0]), static=True)


VALIDATION_DIAG = "val/diag"  # where `on_validation`'s diag/<what>/<metric>/<region> numbers land


def log_scalars(rec, prefix: str, values: Dict[str, float]) -> None:
    """Each finite value as a scalar at `prefix/key` (None and NaN -- an empty region -- are skipped:
    the series shows a gap)."""
    import rerun as rr

    for k, v in values.items():
        if v is not None and np.isfinite(float(v)):
            rec.log(f"{prefix}/{k}", rr.Scalars(float(v)))


def grid_arrows(flow: np.ndarray, min_px: float = 0.5):
    """Sparse arrows of a 2 x H x W flow on a regular grid: origins N x 2, vectors N x 2 (pixels)."""
    _, H, W = flow.shape
    step = max(4, int(np.ceil(np.sqrt(H * W / MAX_ARROWS))))
    ys, xs = np.mgrid[step // 2:H:step, step // 2:W:step]
    vec = flow[:, ys, xs].reshape(2, -1).T
    org = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32)
    keep = np.hypot(vec[:, 0], vec[:, 1]) >= min_px
    return org[keep], vec[keep]


def bin_spacing(bins: np.ndarray) -> np.ndarray:
    """D local spacings of (possibly non-uniform) depth bins."""
    b = np.asarray(bins, np.float64)
    return np.gradient(b) if len(b) > 1 else np.ones_like(b)


def log_curves(rec, root: str, c: Dict[str, object]) -> None:
    """The products' chart series of one pixel as bar charts under `root`: `static`, `dynamic`,
    `fused` and, where the sample has it, `oracle` (abscissa = depth bin + offset x spacing, `bar_layout`;
    values = matching probability) and one thin bar per known depth (`depth`, `mono_depth`, `gt_depth`)
    as high as the chart."""
    import rerun as rr

    bins = np.asarray(c["bins"], np.float64)
    sp = bin_spacing(bins)
    top = products.y_max(c)
    series = products.chart_series(c)
    drawn = {s["key"] for s in series if s["kind"] == "curve" or s["inside"]}
    offset, width = bar_layout([s["key"] for s in series if s["kind"] == "curve"])
    for k in (set(products.MARKS) | set(products.ALL_VOLUMES)) - drawn:  # a depth unknown (or off the bins' axis) or a volume
        rec.log(f"{root}/{k}", rr.Clear(recursive=False))  # absent at this pixel must not linger
    for s in (s for s in series if s["key"] in drawn):
        if s["kind"] == "curve":
            rec.log(f"{root}/{s['key']}", rr.BarChart(np.asarray(s["y"], np.float32), color=s["color"],
                                                      abscissa=(bins + offset[s["key"]] * sp).astype(np.float32),
                                                      widths=(width * sp).astype(np.float32)))
        else:
            rec.log(f"{root}/{s['key']}", rr.BarChart(np.array([top], np.float32), color=s["color"],
                                                      abscissa=np.array([s["x"]], np.float32),
                                                      widths=np.array([MARK_WIDTH * float(sp.mean())], np.float32)))


def _jpeg(img, jpeg_quality: int):
    import rerun as rr

    return rr.Image(img).compress(jpeg_quality=jpeg_quality)


def _log_cameras(rec, s: products.Sample, p: str, imgs, jpeg_quality: int) -> None:
    """The current camera at the origin, the source one placed by the pose (X_src = T X_cur), the true
    source camera where known, and both frames."""
    import rerun as rr

    H, W = s["depth"].shape
    K = s["K"].astype(np.float32)
    cam = f"world/{p}/camera"
    rec.log(cam, rr.Pinhole(image_from_camera=K, resolution=[W, H], image_plane_distance=1.0))
    for name, key, color in (("source_camera", "pose", products.VOLUME_COLORS["dynamic"]),
                             ("true_source_camera", "gt_pose", products.MARKS["gt_depth"][1])):
        if key in s:
            src_in_cur = np.linalg.inv(s[key].astype(np.float64))
            rec.log(f"world/{p}/{name}", rr.Transform3D(translation=src_in_cur[:3, 3], mat3x3=src_in_cur[:3, :3]),
                    rr.Pinhole(image_from_camera=K, resolution=[W, H], image_plane_distance=1.0, color=color))
    rec.log(f"{cam}/color", _jpeg(imgs["color"], jpeg_quality))
    rec.log(f"world/{p}/source_camera/color_source", _jpeg(imgs["color_source"], jpeg_quality))


def _log_maps(rec, s: products.Sample, p: str, imgs, jpeg_quality: int) -> None:
    """Depths (the products' ranges, teacher and final sharing one, in the products' colour map), then
    masks, warps and flows at full resolution, under the camera where they link 2-D and 3-D."""
    import rerun as rr

    cam = f"world/{p}/camera"
    for k, rng in products.depth_ranges(s).items():
        rec.log(f"{cam}/{k}", rr.DepthImage(s[k].astype(np.float16), meter=1.0, colormap=products.DEPTH_CMAP,
                                            depth_range=rng))
    rec.log(f"{cam}/consistency_mask", rr.SegmentationImage(s["consistency_mask"].astype(np.uint8), opacity=0.55))
    if "gt_dynamic_mask" in s:
        rec.log(f"{cam}/gt_dynamic_mask", rr.SegmentationImage((s["gt_dynamic_mask"] > 0.5).astype(np.uint8),
                                                               opacity=0.6))
    for v in ("static", "dynamic"):
        rec.log(f"{p}/warps/warped_{v}", _jpeg(imgs[f"warped_{v}"], jpeg_quality))
        rec.log(f"{p}/warps/photometric_error_{v}", _jpeg(imgs[f"photometric_error_{v}"], jpeg_quality))
    for name in ("residual_flow", "rigid_flow"):
        rec.log(f"{p}/flows/{name}", _jpeg(imgs[name], jpeg_quality))
        org, vec = grid_arrows(s[name])
        rec.log(f"{p}/flows/{name}/arrows", rr.Arrows2D(origins=org, vectors=vec, colors=(20, 20, 20), radii=0.6))


def _log_volumes(rec, s: products.Sample, p: str, cost_volumes: bool) -> None:
    """The cost volumes (the oracle too, where the data had the true pose): lowest-cost depth on the
    bins' range, occluded set O, fusion choice, and (cost_volumes) the tensors."""
    import rerun as rr

    brng = products.bins_range(s["depth_bins"])
    for v in products.volumes_of(s):
        root = f"{p}/volumes/{v}"
        rec.log(f"{root}/lowest_cost_depth_{v}", rr.DepthImage(s[f"lowest_cost_depth_{v}"].astype(np.float32), meter=1.0,
                                                               colormap=products.DEPTH_CMAP, depth_range=brng))
        if v in ("static", "dynamic"):
            rec.log(f"{root}/occlusion_{v}", rr.SegmentationImage(s[f"occlusion_{v}"].astype(np.uint8)))
        if cost_volumes:
            rec.log(f"{root}/cost_{v}", rr.Tensor(s[f"cost_{v}"].astype(np.float16),
                                                  dim_names=["depth_bin", "height", "width"]))
    rec.log(f"{p}/volumes/fused/fusion_choice", rr.SegmentationImage(s["fusion_choice"].astype(np.uint8)))
    if cost_volumes and "fused_activation" in s:  # learned activations, not a cost: shown raw, never as curves
        rec.log(f"{p}/volumes/fused/fused_activation", rr.Tensor(s["fused_activation"].astype(np.float16),
                                                                 dim_names=["depth_bin", "height", "width"]))


def _log_probes(rec, s: products.Sample, p: str) -> None:
    """Matching curves at the probe pixels (one per kind, always: products.probe_pixels falls back)."""
    import rerun as rr

    cam = f"world/{p}/camera"
    probes = products.probe_pixels(s)
    rec.log(f"{cam}/probes", rr.Points2D([(x, y) for _, x, y, _ in probes], labels=[k for k, *_ in probes],
                                         colors=[products.PROBE_COLORS[k] for k, _, _, _ in probes], radii=3.0))
    rec.log(f"{cam}/probes/why", rr.TextDocument("\n".join(f"- **{k}** ({x}, {y}): {why}" for k, x, y, why in probes),
                                                 media_type=rr.MediaType.MARKDOWN))
    for kind, x, y, _ in probes:
        log_curves(rec, f"{p}/curves/{kind}", products.matching_curves(s, x, y))


def _log_point_clouds(rec, s: products.Sample, p: str, imgs) -> None:
    """The final depth back-projected, coloured by RGB and by AbsRel error (where ground truth exists)."""
    import rerun as rr

    depth = s["depth"]
    H, W = depth.shape
    K = s["K"].astype(np.float32)
    stride = max(1, int(np.ceil(np.sqrt(H * W / MAX_POINTS))))
    pc = products.point_cloud(depth, K, imgs["color"], stride=stride)
    rec.log(f"world/{p}/points/rgb", rr.Points3D(pc["points"], colors=pc["colors"]))
    if "gt_depth" in s:
        err = products.abs_rel_error(depth, s["gt_depth"])
        pe = products.point_cloud(depth, K, products.abs_rel_colors(err), stride=stride, mask=s["gt_depth"] > 0)
        rec.log(f"world/{p}/points/abs_rel", rr.Points3D(pe["points"], colors=pe["colors"]))


def log_sample(rec, s: products.Sample, prefix: str = "s0", cost_volumes: bool = True,
               jpeg_quality: int = JPEG_QUALITY) -> None:
    """Logs one sample under entity prefix `prefix`. cost_volumes: also the full D x h x w volumes
    (and fused_activation) as tensors, the largest part of a step (float16)."""
    p = f"{prefix}"
    imgs = products.images(s)
    _log_cameras(rec, s, p, imgs, jpeg_quality)
    _log_maps(rec, s, p, imgs, jpeg_quality)
    _log_volumes(rec, s, p, cost_volumes)
    _log_probes(rec, s, p)
    _log_point_clouds(rec, s, p, imgs)
