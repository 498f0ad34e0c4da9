"""Validation during training: the loss on held-out samples and, where the batch carries ground
truth (`gt_depth`, synthetic data), the depth metrics of the multi-frame net.

The pose net learns the translation only up to scale, so a self-supervised model's depth has an
arbitrary scale: the median-scaled AbsRel/δ<1.25 of Monodepth2's protocol (`abs_rel_ms`, `a1_ms`,
`teacher_abs_rel_ms`) are the headline numbers. The plain metrics (`abs_rel`, ...) and the median
gt/pred ratio (`scale_ratio`) sit next to them: they show whether the scale drifts.
"""
from __future__ import annotations

from typing import Dict

import torch

from dsdepth.evaluation.evaluate import evaluate_depths


DIAG_PREFIX = "diag/"


@torch.no_grad()
def validate(model, loss_fn, loader, device, max_batches: int, to_device, diagnostics: bool = True) -> Dict[str, float]:
    """model: the plain (not DDP-wrapped) DSDepth; loader: an ordered DataLoader of the val set.
    Returns {'loss', and with ground truth 'abs_rel', 'sq_rel', 'rmse', 'rmse_log', 'a1', 'a2',
    'a3', 'abs_rel_ms', 'a1_ms', 'scale_ratio', 'teacher_abs_rel', 'teacher_abs_rel_ms'} (floats).
    diagnostics: where the batches carry the full ground truth (synthetic), also every number of
    `dsdepth.evaluation.diagnostic_metrics` (median-scaled) and the reliance on the volumes, pooled over the
    batches, under `diag/<what>/<metric>/<region>`."""
    was_training = model.training
    model.eval()
    losses, gts, preds, mono, per_batch = [], [], [], [], []
    try:
        # the training RNG stream must not depend on whether (or how often) we validated
        with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
            for i, batch in enumerate(loader):
                if max_batches and i >= max_batches:
                    break
                batch = to_device(batch)
                with_gt = diagnostics and "gt_depth" in batch and "gt_pose/-1" in batch
                out = model(batch, diagnostics=with_gt)
                losses.append(float(loss_fn(batch, out)["total"]))
                if with_gt:
                    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics, volume_reliance

                    per_batch.append({**diagnostic_metrics(out.diagnostics), **volume_reliance(model, batch)})
                if "gt_depth" in batch:
                    gts += list(batch["gt_depth"][:, 0].cpu())
                    preds += list(out.depth[:, 0].float().cpu())
                    mono += list(out.mono_depth[:, 0].float().cpu())
    finally:
        model.train(was_training)
    if not losses:
        return {}
    metrics = {"loss": sum(losses) / len(losses)}
    if gts:
        try:
            plain = evaluate_depths(gts, preds, "synthetic", median_scaling=False)
            ms = evaluate_depths(gts, preds, "synthetic", median_scaling=True)
            teacher = evaluate_depths(gts, mono, "synthetic", median_scaling=False)
            teacher_ms = evaluate_depths(gts, mono, "synthetic", median_scaling=True)
        except ValueError:  # no valid ground-truth pixel in these samples
            return metrics
        metrics.update({k: plain[k] for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")})
        metrics.update(abs_rel_ms=ms["abs_rel"], a1_ms=ms["a1"], scale_ratio=ms.get("ratio_median", 1.0),
                       teacher_abs_rel=teacher["abs_rel"], teacher_abs_rel_ms=teacher_ms["abs_rel"])
    if per_batch:
        from dsdepth.evaluation.diagnostic_metrics import aggregate

        metrics.update({DIAG_PREFIX + k: v for k, v in aggregate(per_batch).items()})
    return metrics
