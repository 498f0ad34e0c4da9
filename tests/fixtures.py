"""Diagnostics for the viewer and snapshot tests.

`distinct_diagnostics`: no model, milliseconds, and every field different from every other, so a
viewer that shows one field in another's place fails a test:
- the three cost volumes and, with ground truth, the oracle volume (`cost_oracle`) have different
  argmins at every cell: bin (i + j + OFFSET[v] + b) % D, and different sharpness, so each pixel's
  matching curve is known in closed form (`known_curve`);
- `lowest_cost_depth_<v>` = bins[that argmin]; `fused_activation` (not a cost) differs from cost_fused;
- occlusions: the static volume misses its far bins in a left stripe, the dynamic one its near bins
  in the lower-right quadrant; `fusion_choice` follows Eq. 7 from them (0, 1 and 2 all occur);
- depth ramps 5..10 along x, the teacher is 1.3 x depth + 0.5 + a ramp along y, the truth 1.05 x
  depth with an invalid patch; residual and rigid flow point different ways; the four colour
  images are smooth and different; the pose moves the source back, the true pose a little more.
Sample b shifts the argmins by b and the occlusion stripe by b columns.

`tiny_model_outputs`: a random-weight tiny model on synthetic data (real shapes, ground truth).
`SHOWN`, `expected_cells`, `markdown_cells`: the diagnostic numbers a viewer's table must show, formatted
from a `dsdepth.evaluation.diagnostic_metrics` dict, and a shown Markdown table read back.
"""
import numpy as np
import torch

from dsdepth.model.outputs import Diagnostics

OFFSET = {"static": 0, "dynamic": 2, "fused": 5, "oracle": 7}
SHARPNESS = {"static": 1.0, "dynamic": 0.5, "fused": 0.25, "oracle": 2.0}
MODEL_VOLUMES = ("static", "dynamic", "fused")


def best_bin(v, i, j, b=0, D=8):
    """The fixture's argmin bin of volume v at cell (i, j) of sample b."""
    return (i + j + OFFSET[v] + b) % D


def known_curve(v, i, j, b=0, D=8, temperature=0.1):
    """The matching probability at cell (i, j), in closed form: softmax of -cost / T."""
    k = np.arange(D)
    e = np.exp(-SHARPNESS[v] * np.abs(k - best_bin(v, i, j, b, D)) / D / temperature)
    return e / e.sum()


def distinct_diagnostics(B=2, H=32, W=64, D=8, gt=True, fused_activation=True, oracle=None):
    """oracle: whether cost_oracle / lowest_cost_depth_oracle are set (default: with the ground truth,
    as the model sets them wherever the batch has the true pose)."""
    oracle = gt if oracle is None else oracle
    h, w = H // 4, W // 4
    bins = np.linspace(2.0, 16.0, D).astype(np.float32)
    ii, jj = np.mgrid[0:h, 0:w]
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    k = np.arange(D)[:, None, None]
    cost, low = {}, {}
    for v in OFFSET:  # the oracle's too (set below only where asked for)
        best = np.stack([best_bin(v, ii, jj, b, D) for b in range(B)])
        cost[v] = (SHARPNESS[v] * np.abs(k[None] - best[:, None]) / D).astype(np.float32)
        low[v] = bins[best]
    missing_s = np.stack([(k >= D - 2) & (jj < w // 4 + b)[None] for b in range(B)])
    missing_d = np.stack([(k < 2) & ((ii >= h // 2) & (jj >= w // 2))[None] for b in range(B)])
    occ_s, occ_d = missing_s.any(1), missing_d.any(1)
    choice = np.full((B, h, w), 2, np.uint8)
    choice[occ_s & ~occ_d] = 1
    choice[occ_d & ~occ_s] = 0
    depth = np.stack([5.0 + 5.0 * xx / W + 0.5 * b for b in range(B)])[:, None].astype(np.float32)
    mono = (1.3 * depth + 0.5 + 2.0 * yy / H).astype(np.float32)
    gt_depth = (1.05 * depth).astype(np.float32)
    gt_depth[:, :, :4, :8] = 0.0  # no ground truth there
    u, v_ = xx / W, yy / H

    def img(*chans):
        return np.stack([np.stack(chans)] * B).astype(np.float32)

    residual = np.stack([np.stack([3.0 + u, -1.0 - v_]) * (1 + b) for b in range(B)]).astype(np.float32)
    rigid = np.stack([np.stack([-2.0 + 0 * u, 1.5 + u]) for _ in range(B)]).astype(np.float32)
    K = np.array([[0.58 * W, 0, W / 2], [0, 1.92 * H, H / 2], [0, 0, 1]], np.float32)
    pose, gt_pose = np.eye(4, dtype=np.float32), np.eye(4, dtype=np.float32)
    pose[:3, 3] = (0.1, 0.0, -0.5)
    gt_pose[:3, 3] = (0.12, 0.0, -0.55)
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))
    kw = dict(depth_bins=t(bins), cost_static=t(cost["static"]), cost_dynamic=t(cost["dynamic"]),
              cost_fused=t(cost["fused"]), missing_static=t(missing_s), missing_dynamic=t(missing_d),
              occlusion_static=t(occ_s), occlusion_dynamic=t(occ_d), fusion_choice=t(choice),
              lowest_cost_depth_static=t(low["static"]), lowest_cost_depth_dynamic=t(low["dynamic"]),
              lowest_cost_depth_fused=t(low["fused"]), residual_flow=t(residual), rigid_flow=t(rigid),
              consistency_mask=t(np.stack([((xx // 8 + yy // 8) % 2 == 0)] * B)),
              mono_depth=t(mono), depth=t(depth),
              warped_static=t(img(0.5 + 0 * u, u, 1 - v_)), warped_dynamic=t(img(v_, 1 - u, 0.3 + 0 * u)),
              photometric_error_static=t(np.stack([0.1 + 0.4 * u] * B)[:, None]),
              photometric_error_dynamic=t(np.stack([0.05 + 0.2 * v_] * B)[:, None]),
              pose=t(np.stack([pose] * B)), K=t(np.stack([K] * B)),
              color=t(img(u, v_, 0.5 + 0 * u)), color_source=t(img(1 - u, 0.2 + 0 * u, v_)))
    if fused_activation:
        kw["fused_activation"] = t(0.3 - 4.0 * cost["fused"] + 0.01 * k[None])
    if gt:
        kw.update(gt_depth=t(gt_depth),
                  gt_dynamic_mask=t(np.stack([((yy >= 8) & (yy < 20) & (xx >= 20) & (xx < 40))] * B)[:, None]
                                    .astype(np.float32)),
                  gt_flow=t(np.stack([np.stack([1.0 + 0 * u, 0.5 + 0 * u])] * B)),
                  gt_occlusion=t(np.stack([xx < 6] * B)[:, None].astype(np.float32)),
                  gt_pose=t(np.stack([gt_pose] * B)))
    if oracle:
        kw.update(cost_oracle=t(cost["oracle"]), lowest_cost_depth_oracle=t(low["oracle"]))
    return Diagnostics(**kw)


def fake_snapshot(step=0, **kw):
    from dsviz.snapshots import Snapshot

    return Snapshot(diagnostics=distinct_diagnostics(**kw), step=step, label=f"step {step}",
                    losses={"loss": 1.0 / (step + 1)})


def tiny_model_outputs(batch_size=2, seed=0, size=(128, 64)):
    """(batch, outputs) of a random-weight `tiny` DSDepth (at size W x H) on a synthetic batch with
    ground truth."""
    from dataclasses import replace

    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.model.model import DSDepth

    ds = SyntheticDataset(num_sequences=1, frames_per_sequence=batch_size + 2, seed=seed, size=size)
    batch = torch.utils.data.default_collate([ds[i] for i in range(batch_size)])
    torch.manual_seed(seed)
    model = DSDepth(replace(get_preset("tiny").model, width=size[0], height=size[1])).eval()
    with torch.no_grad():
        out = model(batch, diagnostics=True)
    return batch, out


# the main diagnostic numbers a viewer shows and their row labels, named here independently of
# products.MAIN_ROWS (a table that shows one number under another's label fails)
_VOLUME_NAMES = {"static": "static (CV_S)", "dynamic": "dynamic (CV_D)", "fused": "complementary (CV_com, Eq. 7)",
                 "oracle": "oracle (RGB, true motion)"}
SHOWN_LABELS = {("depth", "abs_rel"): "final depth: AbsRel", ("teacher", "abs_rel"): "teacher depth: AbsRel",
                ("residual_flow", "epe"): "residual flow: EPE (px)",
                ("residual_flow", "magnitude"): "residual flow: magnitude (px)",
                ("fusion", "static_share"): "fusion kept static", ("fusion", "dynamic_share"): "fusion kept dynamic",
                ("fusion", "min_share"): "fusion took the min of both",
                **{(v, m): f"{name}: {label}" for v, name in _VOLUME_NAMES.items()
                   for m, label in (("top1", "top-1"), ("abs_rel", "AbsRel"), ("prob_true", "p(true bin)"))}}
SHOWN = list(SHOWN_LABELS)
REGIONS = ("all", "static_visible", "moving", "occluded")


def cell(v):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.3f}"


def expected_cells(m, regions=REGIONS):
    """(what, metric) -> the regions' cells, formatted from a diagnostic_metrics dict."""
    return {(w, k): [cell(m[f"{w}/{k}/{r}"]) for r in regions] for w, k in SHOWN}


def markdown_cells(md):
    """A Markdown table (products.metrics_markdown) -> {row label: [cells]} (header row left out)."""
    rows = [l.strip().strip("|").split("|") for l in md.splitlines() if l.strip().startswith("|") and "---" not in l]
    return {r[0].strip(): [x.strip() for x in r[1:]] for r in rows[1:]}


def shown_numbers(md):
    """A shown table -> {(what, metric): [cells]} through the labels named above (rows it lacks are absent)."""
    cells = markdown_cells(md)
    return {key: cells[label] for key, label in SHOWN_LABELS.items() if label in cells}
