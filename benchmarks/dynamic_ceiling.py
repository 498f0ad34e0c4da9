"""How far can the dynamic volume go on moving pixels, and what holds it back: the flow or the features?

For a weights folder, on the synthetic test split that `ablation_synthetic.py` scores (6 x 12 frames,
the `tiny` camera), δ<1.25 of each volume's lowest-cost depth (`dsdepth.evaluation.diagnostic_metrics`,
median scaling, pooled over the split) on static visible and on moving pixels:

- the model's static and dynamic volumes (its features, its pose, its residual flow);
- the raw-RGB oracle (true motion) without a residual flow (`oracle`), with the MODEL's residual flow and
  with the TRUE residual flow (`oracle_dynamic`, the dynamic volume's ceiling, Eq. 13);
- the teacher's and the final depth (full resolution), for scale.

RGB + the model's flow is `oracle_dynamic` of the same Diagnostics with its gt_flow replaced by the rigid
flow of the true depth plus the model's residual flow, so that the "true residual" it adds is the model's.
The gap model dynamic -> RGB + model flow is the features' share, RGB + model flow -> RGB + true flow the flow's.

    .venv/bin/python benchmarks/dynamic_ceiling.py --weights demo           # ~2 min on one core
    .venv/bin/python benchmarks/dynamic_ceiling.py --weights runs/full/best --weights runs/static/best
"""
import dataclasses

import torch

REGIONS = ("static_visible", "moving")
ROWS = (("model: static volume", "t", "static/a1"), ("model: dynamic volume", "t", "dynamic/a1"),
        ("RGB, true motion, no residual flow", "t", "oracle/a1"),
        ("RGB, true motion + the model's residual flow", "m", "oracle_dynamic/a1"),
        ("RGB, true motion + the true residual flow", "t", "oracle_dynamic/a1"),
        ("teacher depth (H x W)", "t", "teacher/a1"), ("final depth (H x W)", "t", "depth/a1"))


def with_model_flow_as_truth(d):
    """The same Diagnostics with gt_flow := rigid flow of the true depth and motion + the model's residual
    flow, so that `diagnostic_metrics`' true residual (gt_flow - that rigid flow) is the model's."""
    from dsdepth.model.geometry import as_3x3, rigid_flow

    from dsdepth.evaluation.diagnostic_metrics import region_masks

    valid = region_masks(d.gt_depth, d.gt_dynamic_mask, d.gt_occlusion)["all"].unsqueeze(1)
    gt = d.gt_depth.float()
    rigid = rigid_flow(torch.where(valid, gt, torch.ones_like(gt)), as_3x3(d.K).float(), d.gt_pose.float())
    return dataclasses.replace(d, gt_flow=rigid + d.residual_flow.float())


@torch.no_grad()
def ceiling(model, batches) -> dict:
    """{"t": pooled diagnostic_metrics, "m": the same with the model's flow as the truth} over `batches`
    (sample dicts with ground truth)."""
    from dsdepth.evaluation.diagnostic_metrics import aggregate, diagnostic_metrics

    model.eval()
    t, m = [], []
    for batch in batches:
        d = model(batch, diagnostics=True, source_frames=[-1]).diagnostics
        t.append(diagnostic_metrics(d))
        m.append(diagnostic_metrics(with_model_flow_as_truth(d)))
    return {"t": aggregate(t), "m": aggregate(m)}


def table(res) -> str:
    rows = ["| δ<1.25 of | static visible | moving |", "|---|---|---|"]
    for label, which, key in ROWS:
        rows.append(f"| {label} | " + " | ".join(f"{res[which][f'{key}/{r}']:.3f}" for r in REGIONS) + " |")
    return "\n".join(rows)


def main(argv=None):
    from weights_split import each_folder, parser

    from dsdepth.config import get_preset

    a = parser(__doc__, sequences=6, frames=12).parse_args(argv)
    # the preset's scenes, seen at the weights' own frame size (a `pipeline_synthetic.py --size` run)
    for w, model, loader in each_folder(a, batch_size=4, data=get_preset("tiny").data):
        print(f"\n{w}: synthetic {a.split} split, {a.test_sequences} x {a.test_frames} frames at {model.cfg.width}x"
              f"{model.cfg.height}, median scaling\n")
        print(table(ceiling(model, loader)))


if __name__ == "__main__":
    main()
