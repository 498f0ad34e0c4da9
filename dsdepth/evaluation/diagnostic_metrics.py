"""Diagnostics that measure: each volume's accuracy against ground truth, per region, so that a view's
claim (the static volume fails on moving objects, the dynamic one repairs it) is a number, not a look.

`diagnostic_metrics(diag)` turns one `Diagnostics` that carries ground truth (synthetic data) into a
FLAT dict `str -> float`; `format_table` prints it as one table, `to_jsonable` makes it JSON-safe.
`volume_reliance(model, batch)` runs the model three more times (own pose / true pose / no motion)
to say how much the final depth leans on the cost volume.

Keys are `<what>/<metric>/<region>` (a few scalars are `<what>/<metric>`):

| what | metric | on | meaning |
| `pixels` | `image`, `grid` | H x W, h x w | how many pixels the region holds (0: its keys are NaN) |
| `scale` | `ratio`, `median_scaled` | - | the depth scale applied (mean over samples), 1 / 0 |
| `bins` | `min`, `max` | - | the model's depth bins, unscaled (model units) |
| `depth`, `teacher` | `abs_rel`, `a1` | H x W | final / single-frame depth (a1 = share with delta < 1.25) |
| `static`, `dynamic`, `fused`, `oracle`, `oracle_dynamic` | `abs_rel`, `a1` | h x w | of the volume's lowest-cost (argmin) depth |
|  | `top1`, `within2` | h x w | share of pixels whose true bin is the argmin / within +-2 bins of it |
|  | `prob_true` | h x w | mean matching probability at the true bin (how sure the volume is of the truth) |
|  | `in_range` | h x w | share whose true depth lies inside the (scaled) bin range |
|  | `occ_flagged` | h x w | share flagged by the volume's occlusion mask |
|  | `occ_flagged_off_border` | h x w | share flagged and off the grid's 2-px border (`cost_volume.EDGE`: flagged |
|  |  |  | by construction); `occ_flagged` less it is the border's share, the part no motion changes |
|  | `occ_precision`, `occ_recall` | h x w | of that mask against the true occlusion (`all`, `moving` only) |
| `residual_flow` | `epe`, `magnitude`, `target_magnitude` | H x W | px: end-point error against the true |
|  |  |  | residual (gt_flow - rigid flow of gt_depth, gt_pose, K), mean norm of the prediction, of the truth |
| `fusion` | `static_share`, `dynamic_share`, `min_share`, `sum_share` | h x w | how often CV_com kept CV_S / CV_D / |
|  |  |  | their min / their sum (the authors' form where exactly one volume observes the pixel) |

Volumes: `static` = `cost_static` (CV_S), `dynamic` = `cost_dynamic` (CV_D), `fused` = `cost_fused`
(CV_com, the non-learned complementary volume, Eq. 7; `fused_activation` is learned, not a cost, and is
never read here), `oracle` = `dsdepth.model.oracle.oracle_cost_volume` on raw RGB under `gt_pose` with the
model's own bins (converted to metres by the scale below) and grid, `oracle_dynamic` the same volume with the
TRUE residual flow added (the dynamic volume's ceiling, Eq. 13: at the true depth a moving pixel's hypothesis
lands where the true flow takes it; the flow is read on the grid like the depth and scaled to grid pixels).
Lowest-cost depths come from each
cost's argmin (so `top1` and `abs_rel` agree), not from the `lowest_cost_depth_*` fields.

Regions (masks from the ground truth; a pixel may be both moving and occluded):
`all` = valid depth (min_depth < gt < max_depth, the synthetic protocol of `dsdepth.evaluation.evaluate`),
`static_visible` = valid, not moving, not occluded in the source; `moving` = valid and `gt_dynamic_mask`;
`occluded` = valid and `gt_occlusion` (this pixel is not visible in the source frame).

Ground truth on the volume grid (h x w): the volumes' K is K at H x W scaled by (w/W, h/H) (fx, cx and
fy, cy: the DESIGN's integer-pixel convention), so grid pixel (x, y) hypothesises depths along the ray
of full-resolution pixel (x W/w, y H/h) -- (4x, 4y) at the model's 1/4 grid. Depth and every mask are
read at that pixel (nearest, rounded), the same rule for all of them: it is the truth on the ray the
volume tests (the strided encoder's features are centred there too). Pooling a 4 x 4 cell instead
would mix surfaces at depth edges and centre the sample 1.5 px away.

Scaling: the model need not be metric. `scaling="median"` takes ONE ratio per sample,
median(gt) / median(depth) over its valid pixels (the final depth's ratio, numpy's median as
`dsdepth.evaluation.metrics.median_scale`), and applies it to the final and teacher depths, to each model volume's
lowest-cost depth and to the bins used to find the true bin. The oracle is metric by construction (true
motion): it is BUILT on the scaled bins -- the model's hypotheses in metres, so that a non-metric model's
bins (e.g. 0.1 - 0.8 units for 5 - 50 m) are tested where they mean something -- and its lowest-cost
depth is then not scaled again. `scaling="none"` uses ratio 1 (a metric model). Scaled depths are
capped to [min_depth, max_depth] (default: the evaluation's caps, `metrics.MIN_DEPTH`, `MAX_DEPTH`).
The true bin of a pixel is the bin nearest (in depth) to its true depth, after scaling; where the
truth is out of the bin range that is an end bin (`in_range` says how often).

The occlusion masks (`occlusion_static`, `occlusion_dynamic`; the fused volume's is their AND, as the
matching encoder's confidence; the oracle's from its own missing mask) and the true occlusion measure
related but different things: a volume's mask flags pixels that at SOME hypothesis land outside the
source (out of view, on its 2-px border, or on the current map's 2-px border), the truth flags pixels
hidden in the source (occluded by nearer surfaces, or out of view). Low precision/recall is expected;
the numbers show how far apart the two are.

Devices: computed where the tensors are (float64 statistics); on `mps`, which has no float64, on the CPU.

Batches: pixels are pooled over the batch (use `diag.sample(i)` for per-frame numbers); an empty region
gives NaN for its keys, never an exception. Without ground truth a ValueError names the missing field.
"""
from __future__ import annotations

import math
from typing import Dict, Iterable, Optional, Tuple

import torch

from dsdepth.evaluation.metrics import MAX_DEPTH, MIN_DEPTH, median_scale
from dsdepth.model.cost_volume import EDGE, lowest_cost_index, matching_probability
from dsdepth.model.geometry import as_3x3, residual_of_rigid
from dsdepth.model.oracle import oracle_cost_volume
from dsdepth.model.outputs import Diagnostics

Tensor = torch.Tensor

REGIONS = ("all", "static_visible", "moving", "occluded")
VOLUMES = ("static", "dynamic", "fused", "oracle", "oracle_dynamic")
GT_FIELDS = ("gt_depth", "gt_dynamic_mask", "gt_flow", "gt_occlusion", "gt_pose")
SCALINGS = ("median", "none")
NEAR_BINS = 2  # `within2`: the true bin within +-2 bins of the argmin
OCC_REGIONS = ("all", "moving")  # where precision/recall of an occlusion mask are reported
NAN = float("nan")


# --------------------------------------------------------------------------- small helpers
def require_ground_truth(diag: Diagnostics, names: Iterable[str] = GT_FIELDS) -> None:
    """Raises ValueError naming the first missing ground-truth field (callers print "no ground truth")."""
    for name in names:
        if getattr(diag, name, None) is None:
            raise ValueError(f"no ground truth: Diagnostics.{name} is missing (diagnostic metrics need "
                             f"{', '.join(names)})")


def region_masks(gt_depth: Tensor, gt_dynamic_mask: Tensor, gt_occlusion: Tensor,
                 min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH) -> Dict[str, Tensor]:
    """B x 1 x H x W ground truth -> {region: B x H x W bool} for REGIONS (see the module docstring)."""
    valid = (gt_depth[:, 0] > min_depth) & (gt_depth[:, 0] < max_depth)
    moving = gt_dynamic_mask[:, 0] > 0.5
    occluded = gt_occlusion[:, 0] > 0.5
    return {"all": valid, "static_visible": valid & ~moving & ~occluded,
            "moving": valid & moving, "occluded": valid & occluded}


def to_grid(x: Tensor, size: Tuple[int, int]) -> Tensor:
    """B x C x H x W -> B x C x h x w: the value at the full-resolution pixel on the same ray as grid
    pixel (x, y), i.e. (round(x W / w), round(y H / h)) (see the module docstring)."""
    H, W = x.shape[-2:]
    h, w = size
    ys = torch.round(torch.arange(h, device=x.device, dtype=torch.float64) * (H / h)).long().clamp(max=H - 1)
    xs = torch.round(torch.arange(w, device=x.device, dtype=torch.float64) * (W / w)).long().clamp(max=W - 1)
    return x[..., ys[:, None], xs[None, :]]


def _mean(x: Tensor, mask: Tensor) -> float:
    """Mean of x over mask (same shape), NaN where the mask is empty."""
    return float(x[mask].double().mean()) if bool(mask.any()) else NAN


def _depth_errors(gt: Tensor, pred: Tensor) -> Tuple[Tensor, Tensor]:
    """Per-pixel |g - p| / g and (max(g/p, p/g) < 1.25) as float64 (pred already capped, > 0)."""
    g, p = gt.double(), pred.double()
    return (g - p).abs() / g.clamp_min(1e-12), (torch.maximum(g / p, p / g) < 1.25).double()


def median_ratios(gt_depth: Tensor, depth: Tensor, valid: Tensor) -> Tensor:
    """B ratios median(gt) / median(depth) over each sample's valid pixels (B x 1 x H x W, B x H x W);
    1 for a sample without valid pixels (it then contributes to no region). A float64 CPU tensor."""
    out = []
    for b in range(depth.shape[0]):
        m = valid[b]
        out.append(median_scale(gt_depth[b, 0][m], depth[b, 0][m])[1] if bool(m.any()) else 1.0)
    return torch.tensor(out, dtype=torch.float64)


def _put(out: Dict[str, float], what: str, metric: str, values: Tensor, regions: Dict[str, Tensor]) -> None:
    for r in REGIONS:
        out[f"{what}/{metric}/{r}"] = _mean(values, regions[r])


def _precision_recall(flagged: Tensor, truth: Tensor, region: Tensor) -> Tuple[float, float]:
    tp = float((flagged & truth & region).sum())
    n_flag, n_true = float((flagged & region).sum()), float((truth & region).sum())
    return (tp / n_flag if n_flag else NAN), (tp / n_true if n_true else NAN)


# --------------------------------------------------------------------------- the metrics
def volume_metrics(cost: Tensor, bins: Tensor, gt_grid: Tensor, regions: Dict[str, Tensor],
                   temperature: Optional[float] = None, min_depth: float = MIN_DEPTH,
                   max_depth: float = MAX_DEPTH, zero_is_unobserved: bool = True) -> Dict[str, float]:
    """The accuracy of one cost volume, keys `<metric>/<region>`.

    cost: B x D x h x w (lower = better); bins: B x D depths, already scaled to gt units;
    gt_grid: B x h x w true depth on the grid; regions: {region: B x h x w bool}. zero_is_unobserved:
    the model's rule that an exact-zero cost never wins (`lowest_cost_index`); off for the oracle, whose
    noise-free RGB can match exactly."""
    b, d, h, w = cost.shape
    bins = bins.to(cost.device, torch.float64)
    idx = lowest_cost_index(cost) if zero_is_unobserved else cost.argmin(1)  # B x h x w
    lowest = bins.gather(1, idx.flatten(1)).view(b, h, w).clamp(min_depth, max_depth)
    g = gt_grid.double()
    true_bin = (bins[:, :, None, None] - g[:, None]).abs().argmin(1)  # B x h x w
    prob = matching_probability(cost.float(), *(() if temperature is None else (temperature,)))
    prob_true = prob.gather(1, true_bin.unsqueeze(1))[:, 0]
    lo, hi = bins.amin(1).view(b, 1, 1), bins.amax(1).view(b, 1, 1)
    abs_rel, a1 = _depth_errors(g, lowest)
    out: Dict[str, float] = {}
    for r, m in regions.items():
        out[f"abs_rel/{r}"] = _mean(abs_rel, m)
        out[f"a1/{r}"] = _mean(a1, m)
        out[f"top1/{r}"] = _mean((idx == true_bin).double(), m)
        out[f"within2/{r}"] = _mean(((idx - true_bin).abs() <= NEAR_BINS).double(), m)
        out[f"prob_true/{r}"] = _mean(prob_true, m)
        out[f"in_range/{r}"] = _mean(((g >= lo) & (g <= hi)).double(), m)
    return out


def _checked_bins(diag: Diagnostics) -> Tensor:
    """The B x D float64 depth bins, after checking every field's shape against cost_static's and depth's."""
    b, d, h, w = diag.cost_static.shape
    H, W = diag.depth.shape[-2:]
    expected = {"cost_dynamic": (b, d, h, w), "cost_fused": (b, d, h, w), "occlusion_static": (b, h, w),
                "occlusion_dynamic": (b, h, w), "fusion_choice": (b, h, w), "gt_depth": (b, 1, H, W),
                "gt_dynamic_mask": (b, 1, H, W), "gt_occlusion": (b, 1, H, W), "gt_flow": (b, 2, H, W),
                "residual_flow": (b, 2, H, W)}
    for name, shape in expected.items():
        got = tuple(getattr(diag, name).shape)
        if got != shape:
            raise ValueError(f"{name} must be {' x '.join(map(str, shape))} (cost_static is B x D x h x w = "
                             f"{b} x {d} x {h} x {w}, depth B x 1 x {H} x {W}), got {got}")
    bins = diag.depth_bins.reshape(1, -1).expand(b, -1) if diag.depth_bins.dim() == 1 else diag.depth_bins
    if bins.shape != (b, d):
        raise ValueError(f"depth_bins must hold {d} bins (the volumes' D), got {tuple(diag.depth_bins.shape)}")
    return bins.double()


def _counts_and_scale(out: Dict[str, float], full, grid, ratio: Tensor, scaling: str, bins: Tensor) -> None:
    """Pixels per region (image and grid), the mean scale ratio of samples with valid pixels, the bin range."""
    has_valid = full["all"].flatten(1).any(1)
    for r in REGIONS:
        out[f"pixels/image/{r}"] = float(full[r].sum())
        out[f"pixels/grid/{r}"] = float(grid[r].sum())
    out["scale/ratio"] = float(ratio[has_valid].mean()) if bool(has_valid.any()) else NAN
    out["scale/median_scaled"] = 1.0 if scaling == "median" else 0.0
    out["bins/min"] = float(bins.min())
    out["bins/max"] = float(bins.max())


def _depth_maps(out: Dict[str, float], diag: Diagnostics, gt: Tensor, ratio: Tensor, full,
                min_depth: float, max_depth: float) -> None:
    """AbsRel and a1 of the final and the teacher depth (scaled by the ratio, capped), per region."""
    r4 = ratio.view(-1, 1, 1, 1)
    for what, depth in (("depth", diag.depth), ("teacher", diag.mono_depth)):
        abs_rel, a1 = _depth_errors(gt[:, 0], (depth.double() * r4).clamp(min_depth, max_depth)[:, 0])
        _put(out, what, "abs_rel", abs_rel, full)
        _put(out, what, "a1", a1, full)


def flow_to_grid(flow: Tensor, size: Tuple[int, int]) -> Tensor:
    """B x 2 x H x W pixels -> B x 2 x h x w pixels of the h x w grid: the flow read on the grid like the
    depth (`to_grid`) and scaled by (w / W, h / H), as a residual flow the volumes add."""
    H, W = flow.shape[-2:]
    return to_grid(flow, size) * flow.new_tensor([size[1] / W, size[0] / H]).view(1, 2, 1, 1)


def _scored_volumes(diag: Diagnostics, bins: Tensor, ratio: Tensor, size: Tuple[int, int], oracle: bool,
                    true_residual: Tensor):
    """{volume: cost}, {volume: occlusion}, {volume: bins in gt units}; the oracle (if asked) is built on
    the model's hypotheses in metres (bins x ratio) under the true, metric motion; true_residual:
    B x 2 x H x W pixels (`true_residual_flow`), added for `oracle_dynamic`."""
    b = bins.shape[0]
    occlusions = {"static": diag.occlusion_static, "dynamic": diag.occlusion_dynamic,
                  "fused": diag.occlusion_static & diag.occlusion_dynamic}
    costs = {"static": diag.cost_static, "dynamic": diag.cost_dynamic, "fused": diag.cost_fused}
    scaled_bins = {name: bins * ratio.view(b, 1) for name in costs}
    if oracle:
        metric_bins = (bins * ratio.view(b, 1)).float()
        flow = flow_to_grid(true_residual, size)
        for name, res in (("oracle", None), ("oracle_dynamic", flow)):
            ov = oracle_cost_volume(diag.color, diag.color_source, diag.gt_pose, as_3x3(diag.K), metric_bins, size,
                                    residual_flow=res)
            costs[name], occlusions[name], scaled_bins[name] = ov.cost, ov.occlusion, metric_bins.double()
    return costs, occlusions, scaled_bins


def _volumes(out: Dict[str, float], diag: Diagnostics, bins: Tensor, ratio: Tensor, gt_grid: Tensor, grid,
             oracle: bool, temperature: Optional[float], min_depth: float, max_depth: float,
             true_residual: Tensor) -> None:
    """`volume_metrics` of each volume and its occlusion mask's share, precision and recall."""
    h, w = gt_grid.shape[-2:]
    true_occ = to_grid(diag.gt_occlusion, (h, w))[:, 0] > 0.5
    off_border = torch.zeros(h, w, dtype=torch.bool, device=true_occ.device)
    off_border[EDGE:h - EDGE, EDGE:w - EDGE] = True
    costs, occlusions, scaled_bins = _scored_volumes(diag, bins, ratio, (h, w), oracle, true_residual)
    for name, cost in costs.items():
        for k, v in volume_metrics(cost, scaled_bins[name], gt_grid, grid, temperature, min_depth, max_depth,
                                   zero_is_unobserved=not name.startswith("oracle")).items():
            out[f"{name}/{k}"] = v
        flagged = occlusions[name].bool()
        _put(out, name, "occ_flagged", flagged.double(), grid)
        _put(out, name, "occ_flagged_off_border", (flagged & off_border).double(), grid)
        for r in OCC_REGIONS:
            precision, recall = _precision_recall(flagged, true_occ, grid[r])
            out[f"{name}/occ_precision/{r}"], out[f"{name}/occ_recall/{r}"] = precision, recall


def true_residual_flow(diag: Diagnostics, valid: Tensor) -> Tensor:
    """B x 2 x H x W pixels: the true flow minus the rigid flow of the true depth and motion (what is
    left once the static scene's motion is removed; 0 on static pixels). valid: B x H x W, where gt_depth
    is a depth; elsewhere (sky) the value is meaningless and must not be scored."""
    return residual_of_rigid(diag.gt_flow.float(), diag.gt_depth.float(), valid.unsqueeze(1),
                             as_3x3(diag.K).float(), diag.gt_pose.float())


def _residual_flow(out: Dict[str, float], diag: Diagnostics, target: Tensor, full) -> None:
    """EPE of the residual flow against the true residual (target, `true_residual_flow`); both magnitudes."""
    res = diag.residual_flow.float()
    _put(out, "residual_flow", "epe", (res - target).norm(dim=1), full)
    _put(out, "residual_flow", "magnitude", res.norm(dim=1), full)
    _put(out, "residual_flow", "target_magnitude", target.norm(dim=1), full)


def _fusion_shares(out: Dict[str, float], diag: Diagnostics, grid) -> None:
    choice = diag.fusion_choice
    for value, name in ((0, "static_share"), (1, "dynamic_share"), (2, "min_share"), (3, "sum_share")):
        _put(out, "fusion", name, (choice == value).double(), grid)


@torch.no_grad()
def diagnostic_metrics(diag: Diagnostics, scaling: str = "median", temperature: Optional[float] = None,
                       oracle: bool = True, min_depth: float = MIN_DEPTH,
                       max_depth: float = MAX_DEPTH) -> Dict[str, float]:
    """Per-region numbers of one `Diagnostics` with ground truth (keys and rules: module docstring).

    diag: model diagnostics with gt_depth, gt_dynamic_mask, gt_flow, gt_occlusion, gt_pose (B x 4 x 4,
    true T_cur_to_src); scaling: "median" | "none"; temperature: of `matching_probability` (None = its
    default, 0.1); oracle: also build and score the oracle volume (cheap: RGB at h x w).
    Returns a flat dict str -> float (NaN on empty regions)."""
    if scaling not in SCALINGS:
        raise ValueError(f"scaling must be one of {SCALINGS}, got {scaling!r}")
    require_ground_truth(diag)
    if diag.depth.device.type == "mps":
        diag = diag.to("cpu")
    bins = _checked_bins(diag)
    b, _, h, w = diag.cost_static.shape
    gt = diag.gt_depth.float()
    full = region_masks(gt, diag.gt_dynamic_mask, diag.gt_occlusion, min_depth, max_depth)
    gt_grid = to_grid(gt, (h, w))
    grid = region_masks(gt_grid, to_grid(diag.gt_dynamic_mask, (h, w)), to_grid(diag.gt_occlusion, (h, w)),
                        min_depth, max_depth)
    ratio = (median_ratios(gt, diag.depth, full["all"]) if scaling == "median" else
             torch.ones(b, dtype=torch.float64)).to(gt.device)
    out: Dict[str, float] = {}
    _counts_and_scale(out, full, grid, ratio, scaling, bins)
    _depth_maps(out, diag, gt, ratio, full, min_depth, max_depth)
    true_residual = true_residual_flow(diag, full["all"])
    _volumes(out, diag, bins, ratio, gt_grid[:, 0], grid, oracle, temperature, min_depth, max_depth, true_residual)
    _residual_flow(out, diag, true_residual, full)
    _fusion_shares(out, diag, grid)
    return out


# --------------------------------------------------------------------------- reliance on the volumes
@torch.no_grad()
def volume_reliance(model, batch: Dict[str, Tensor], gt_pose: Optional[Tensor] = None, scaling: str = "median",
                    min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH) -> Dict[str, float]:
    """How much the final depth leans on the cost volume: three forward passes (no grad, eval mode,
    the model's train/eval mode restored afterwards) of `model(batch, diagnostics=False)`:

    - `own_pose`: the pose net's pose (a `pose/-1` in the batch is dropped);
    - `true_pose`: `pose/-1` = gt_pose (B x 4 x 4 true T_cur_to_src; default `batch["gt_pose/-1"]`). With
      median scaling its translation is divided by the own run's ratio, so the true motion reaches the
      volume in the model's units (a metric translation would shift a non-metric model's bins);
    - `zero_motion`: `pose/-1` = all zeros, the matching-augmentation case: every hypothesis lands
      behind the source camera, so the volume is missing everywhere and zeroed (no cost volume).
      `zero_motion/volume_observed` (share of the zero run's confident pixels) should be 0.

    Keys: `<run>/abs_rel/<region>` (each run median-scaled by its own ratio, capped as the evaluation),
    `true_pose/change/<region>`, `zero_motion/change/<region>` = mean |d_run - d_own| / d_own on raw
    depths, `true_pose/translation_scale` (factor applied to the true translation), `scale/ratio`,
    `scale/median_scaled`, `zero_motion/volume_observed`. Regions as `diagnostic_metrics` at H x W; the
    batch must carry gt_depth, gt_dynamic_mask, gt_occlusion."""
    if scaling not in SCALINGS:
        raise ValueError(f"scaling must be one of {SCALINGS}, got {scaling!r}")
    for key in ("gt_depth", "gt_dynamic_mask", "gt_occlusion"):
        if key not in batch:
            raise ValueError(f"no ground truth: the batch has no {key!r} (volume reliance needs gt_depth, "
                             "gt_dynamic_mask, gt_occlusion and a true pose)")
    gt_pose = batch.get("gt_pose/-1") if gt_pose is None else gt_pose
    if gt_pose is None:
        raise ValueError("no ground truth: no true pose (pass gt_pose or put 'gt_pose/-1' in the batch)")
    gt = batch["gt_depth"].float()
    regions = region_masks(gt, batch["gt_dynamic_mask"], batch["gt_occlusion"], min_depth, max_depth)
    base = {k: v for k, v in batch.items() if k != "pose/-1"}
    was_training = model.training
    model.eval()
    try:
        own = model(base, diagnostics=False)
        b = own.depth.shape[0]
        ratio = median_ratios(gt, own.depth, regions["all"]) if scaling == "median" else \
            torch.ones(b, dtype=torch.float64)
        true_T = gt_pose.to(own.depth.device, own.depth.dtype).clone()
        true_T[:, :3, 3] = true_T[:, :3, 3] / ratio.to(true_T.device, true_T.dtype).view(b, 1)
        true = model({**base, "pose/-1": true_T}, diagnostics=False)
        zero = model({**base, "pose/-1": torch.zeros_like(true_T)}, diagnostics=False)
    finally:
        model.train(was_training)
    # the scoring is on H x W depth maps only: the CPU does it on any device's outputs (mps has no float64)
    gt, regions = gt.cpu(), {k: v.cpu() for k, v in regions.items()}
    depths = {"own_pose": own.depth.cpu(), "true_pose": true.depth.cpu(), "zero_motion": zero.depth.cpu()}
    has_valid = regions["all"].flatten(1).any(1)
    out: Dict[str, float] = {"scale/ratio": float(ratio[has_valid].mean()) if bool(has_valid.any()) else NAN,
                             "scale/median_scaled": 1.0 if scaling == "median" else 0.0,
                             "true_pose/translation_scale": float((1.0 / ratio).mean())}
    d_own = depths["own_pose"].double()[:, 0]
    for name, depth in depths.items():
        r = median_ratios(gt, depth, regions["all"]) if scaling == "median" else ratio
        abs_rel, _ = _depth_errors(gt[:, 0], (depth.double() * r.view(-1, 1, 1, 1)).clamp(min_depth, max_depth)[:, 0])
        _put(out, name, "abs_rel", abs_rel, regions)
        if name != "own_pose":
            _put(out, name, "change", (depth.double()[:, 0] - d_own).abs() / d_own.clamp_min(1e-12), regions)
    out["zero_motion/volume_observed"] = float(zero.confidence.float().mean()) if zero.confidence is not None else NAN
    return out


# --------------------------------------------------------------------------- printing
def _split(key: str) -> Tuple[str, Optional[str]]:
    head, _, tail = key.rpartition("/")
    return (head, tail) if head and tail in REGIONS else (key, None)


def format_table(metrics: Dict[str, float], digits: int = 3) -> str:
    """The flat dict as one plain-text table: rows = `<what>/<metric>`, columns = regions; keys without a
    region are listed above it as `key: value`. NaN (empty region) prints as `n/a`, absent cells blank."""
    scalars, rows = [], {}
    for k, v in metrics.items():
        row, region = _split(k)
        if region is None:
            scalars.append((k, v))
        else:
            rows.setdefault(row, {})[region] = v
    cols = [r for r in REGIONS if any(r in cells for cells in rows.values())]

    def cell(row: str, v) -> str:
        if v is None:
            return ""
        v = float(v)
        if math.isnan(v):
            return "n/a"
        return f"{v:.0f}" if row.startswith("pixels/") else f"{v:.{digits}f}"

    lines = [f"{k}: {cell(k, v)}" for k, v in scalars]
    if rows:
        table = [["quantity"] + cols] + [[row] + [cell(row, cells.get(c)) for c in cols] for row, cells in rows.items()]
        widths = [max(len(r[i]) for r in table) for i in range(len(table[0]))]
        fmt = [r[0].ljust(widths[0]) + "  " + "  ".join(x.rjust(wd) for x, wd in zip(r[1:], widths[1:]))
               for r in table]
        lines += [fmt[0], "-" * len(fmt[0])] + fmt[1:]
    return "\n".join(lines)


def to_jsonable(metrics: Dict[str, float]) -> Dict[str, Optional[float]]:
    """str -> float, with NaN / inf as None (strict JSON has no NaN): `json.dumps(..., allow_nan=False)` works."""
    out = {}
    for k, v in metrics.items():
        v = float(v)
        out[str(k)] = v if math.isfinite(v) else None
    return out


IMAGE_LEVEL = ("depth", "teacher", "residual_flow")  # quantities measured at H x W (the rest on the grid)


def aggregate(per_batch) -> Dict[str, float]:
    """Pools `diagnostic_metrics` (and `volume_reliance`) dicts of several batches: each
    `<what>/<metric>/<region>` is averaged with the batch's pixel count of that region as its weight
    (image pixels for depth, teacher and residual flow, grid pixels otherwise; NaN where a batch's region
    was empty), pixel counts are summed, scalars averaged."""
    per_batch = [m for m in per_batch if m]
    if not per_batch:
        return {}
    keys = list(dict.fromkeys(k for m in per_batch for k in m))
    out: Dict[str, float] = {}
    for k in keys:
        what, region = _split(k)
        vals = [(m[k], m) for m in per_batch if k in m]
        if k.startswith("pixels/"):
            out[k] = float(sum(v for v, _ in vals))
            continue
        num = den = 0.0
        for v, m in vals:
            if region is None:
                wgt = 1.0
            else:
                level = "image" if what.split("/")[0] in IMAGE_LEVEL or k.split("/")[0] in (
                    "own_pose", "true_pose", "zero_motion") else "grid"
                wgt = float(m.get(f"pixels/{level}/{region}", 1.0))
            if v is None or not math.isfinite(float(v)) or wgt <= 0:
                continue
            num, den = num + wgt * float(v), den + wgt
        out[k] = num / den if den > 0 else float("nan")
    return out
