"""Which loss term trains the multi-frame depth net? For a weights folder, on training batches (train
mode, the run's own matching augmentation and pose rule, as `Trainer.train_step` builds them):

- `inconsistent share`: the share of pixels that leave the multi-frame reprojection loss for the
  consistency loss (ManyDepth's mask: the volume's lowest-cost depth and the teacher's disagree by more
  than 2x, plus the matching-augmentation pixels), `1 - DSDepthLoss.multi_frame_mask`;
- `consistent share` on moving and on static pixels (the truth's dynamic mask; batch items that matching
  augmentation left alone): where the multi-frame net is trained by the photometric loss, not its teacher;
- per loss term of the multi-frame net: its value and the norm of its gradient on the multi-frame depth
  decoder (`model.depth`), and that norm over the photometric term's.

A consistency term whose gradient outweighs the photometric term's means the multi-frame net is mostly
distilled from the teacher, so it has little reason to read its cost volumes.

    .venv/bin/python benchmarks/loss_balance.py --weights demo --batches 6      # ~1 min on 2 cores
    .venv/bin/python benchmarks/loss_balance.py --weights runs/full/best --set loss.consistency_weight=0.005
"""
import argparse

import torch

TERMS = ("photometric", "consistency", "smoothness", "pyramid_distillation")


def balance(model, cfg, batches) -> dict:
    """{"inconsistent": [share per batch], term: {"value": [...], "grad": [...]}} over `batches`."""
    from dsdepth.training.losses import DSDepthLoss

    loss_fn = DSDepthLoss(cfg.loss, cfg.model.fusion, cfg.model.min_depth, cfg.model.max_depth)
    params = [p for p in model.depth.parameters() if p.requires_grad]
    gen = torch.Generator().manual_seed(cfg.train.seed)
    res = {"inconsistent": [], "consistent_moving": [0.0, 0.0], "consistent_static": [0.0, 0.0],
           **{t: {"value": [], "grad": []} for t in TERMS}}
    for batch in batches:
        out = model(batch, matching_augmentation=cfg.train.matching_augmentation,
                    true_pose_warps=cfg.train.warp_pose == "ground_truth", generator=gen)
        L = loss_fn(batch, out)
        res["inconsistent"].append(1.0 - loss_fn.multi_frame_mask(batch["color/0"], out).mean().item())
        if "gt_dynamic_mask" in batch:
            kept = (out.augmentation_mask == 0) & (batch["gt_depth"] > 0)
            for k, region in (("moving", batch["gt_dynamic_mask"] > 0.5), ("static", batch["gt_dynamic_mask"] < 0.5)):
                m = kept & region
                res[f"consistent_{k}"][0] += float((out.consistency_mask * m).sum())
                res[f"consistent_{k}"][1] += float(m.sum())
        for t in TERMS:
            if t not in L or not L[t].requires_grad:
                continue
            g = torch.autograd.grad(L[t], params, retain_graph=True, allow_unused=True)
            res[t]["value"].append(L[t].item())
            res[t]["grad"].append(sum(float(x.norm() ** 2) for x in g if x is not None) ** 0.5)
    return res


def table(res) -> str:
    mean = lambda v: sum(v) / len(v)  # noqa: E731
    phot = mean(res["photometric"]["grad"])
    share = lambda k: f"{res[k][0] / res[k][1]:.3f}" if res[k][1] else "n/a"  # noqa: E731
    rows = [f"inconsistent share (pixels under the consistency loss): {mean(res['inconsistent']):.3f}",
            f"consistent share, items without matching augmentation: moving pixels {share('consistent_moving')}, "
            f"static pixels {share('consistent_static')}", "",
            "| term | value | gradient norm on the depth decoder | / photometric's |", "|---|---|---|---|"]
    for t in TERMS:
        if res[t]["grad"]:
            g = mean(res[t]["grad"])
            rows.append(f"| {t} | {mean(res[t]['value']):.4f} | {g:.3g} | {g / phot:.2f} |")
    return "\n".join(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--weights", default="demo", help="a weights folder, or demo")
    ap.add_argument("--batches", type=int, default=6)
    ap.add_argument("--sequences", type=int, default=16, help="synthetic training sequences to draw from")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override the loss config")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    from dsdepth.checkpoint import load_weights_folder, resolve_weights
    from dsdepth.config import apply_overrides
    from dsdepth.training.train_data import build_datasets

    model, cfg = load_weights_folder(resolve_weights(a.weights, newest_without_last=True))
    cfg = apply_overrides(cfg, a.set)
    model.train()
    model.freeze_matching_features(cfg.train.freeze_matching_features)
    model.freeze_flow_net(cfg.train.freeze_flow_net)
    cfg.data.synthetic_sequences = a.sequences
    train, _ = build_datasets(cfg)
    loader = torch.utils.data.DataLoader(train, batch_size=cfg.train.batch_size, shuffle=True,
                                         generator=torch.Generator().manual_seed(0))
    batches = (b for i, b in zip(range(a.batches), loader))
    print(f"{a.weights}, {a.batches} training batches of {cfg.train.batch_size}"
          + (f", {' '.join(a.set)}" if a.set else ""))
    print(table(balance(model, cfg, batches)))


if __name__ == "__main__":
    main()
