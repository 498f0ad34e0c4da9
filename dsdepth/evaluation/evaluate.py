"""Evaluation protocols: eigen, eigen_benchmark, cityscapes, synthetic (Monodepth2/ManyDepth rules).

Per image, in this order (Monodepth2's `evaluate_depth.py`):
  1. cityscapes: the gt loses its bottom 25 % (bonnet);
  2. the prediction is resized to the gt size *as a disparity* (bilinear on 1/depth, as Monodepth2
     resizes its disparities) and inverted back;
  3. cityscapes: gt and prediction cut to ManyDepth's window (`metrics.cityscapes_crop`);
  4. valid pixels: eigen: min < gt < max inside the Garg/Eigen crop; eigen_benchmark: gt > 0
     (Monodepth2 applies no crop there); cityscapes and synthetic: min < gt < max;
     AND the optional per-image mask (dynamic-only evaluation);
  5. median scaling: pred *= median(gt) / median(pred) over those pixels (optional);
  6. prediction capped to [min_depth, max_depth]; 7. the 7 metrics; averaged over images.
Images whose selection is empty (e.g. no dynamic pixel) are skipped and counted.

The model loop (`run_evaluation`) takes `predict(batch) -> B x 1 x H x W depth` so any model or
checkpoint can be plugged in by the caller (the CLI).
"""
from __future__ import annotations

from typing import Callable, Dict, Optional, Sequence

import numpy as np
import torch

from dsdepth.evaluation import metrics
from dsdepth.evaluation.metrics import MAX_DEPTH, MIN_DEPTH

PROTOCOLS = ("eigen", "eigen_benchmark", "cityscapes", "synthetic")


def resize_depth_as_disparity(pred: np.ndarray, h: int, w: int) -> np.ndarray:
    """h x w depth from an H' x W' depth map by bilinear resizing of its inverse (cv2, as Monodepth2)."""
    import cv2

    pred = np.asarray(pred, dtype=np.float32)
    if pred.shape == (h, w):
        return pred
    disp = 1.0 / np.maximum(pred, 1e-12)
    return 1.0 / np.maximum(cv2.resize(disp, (w, h), interpolation=cv2.INTER_LINEAR), 1e-12)


def _as_map(x, what: str, i: int) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    x = np.asarray(x, dtype=np.float32).squeeze()
    if x.ndim != 2:
        raise ValueError(f"{what} {i}: expected an H x W map (or 1 x H x W), got shape {np.shape(x)}")
    return x


def select_pixels(gt: np.ndarray, pred: np.ndarray, protocol: str, mask: Optional[np.ndarray] = None,
                  min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH):
    """Steps 1-4 for one image: (gt values, pred values) 1-D at the valid pixels."""
    if protocol not in PROTOCOLS:
        raise ValueError(f"unknown protocol {protocol!r}; choose one of {', '.join(PROTOCOLS)}")
    if mask is not None:
        mask = _as_map(mask, "mask", 0) > 0.5
        if mask.shape != gt.shape:
            raise ValueError(f"mask shape {mask.shape} differs from the ground truth's {gt.shape}")
    if protocol == "cityscapes":
        keep = metrics.cityscapes_keep_height(gt.shape[0])
        gt = gt[:keep]
        mask = None if mask is None else mask[:keep]
    h, w = gt.shape
    pred = resize_depth_as_disparity(pred, h, w)
    if protocol == "cityscapes":
        gt, pred = metrics.cityscapes_crop(gt, True), metrics.cityscapes_crop(pred, True)
        mask = None if mask is None else metrics.cityscapes_crop(mask, True)
    if protocol == "eigen_benchmark":
        valid = gt > 0
    else:
        valid = (gt > min_depth) & (gt < max_depth)
    if protocol == "eigen":
        valid &= metrics.eigen_crop_mask(h, w)
    if mask is not None:
        valid &= mask
    return gt[valid], pred[valid]


def _scaled(g, p, gt, pred, protocol, whole_image: bool, min_depth, max_depth):
    """(p * ratio, ratio): the median ratio of the selected pixels, or with whole_image of every valid pixel."""
    if not whole_image:
        return metrics.median_scale(g, p)
    _, ratio = metrics.median_scale(*select_pixels(gt, pred, protocol, None, min_depth, max_depth))
    return p * ratio, ratio


def evaluate_depths(gt_list: Sequence, pred_list: Sequence, protocol: str = "eigen",
                    median_scaling: bool = True, masks: Optional[Sequence] = None,
                    min_depth: float = MIN_DEPTH, max_depth: float = MAX_DEPTH,
                    return_per_image: bool = False, scale_from: str = "region") -> Dict:
    """Mean metrics over images under a protocol (see the module docstring).

    gt_list: H x W metric maps (0 = invalid; any indexable sequence, e.g. a lazy loader).
    pred_list: predicted depth maps (h x w or 1 x h x w, any resolution, arrays or tensors).
    masks: None or one H x W bool/0-1 map per image (at the gt size) restricting the pixels.
    scale_from (with masks and median scaling): "region", the median ratio of the masked pixels themselves
    (ManyDepth's and DynamicDepth's object evaluation: the objects' shape, whatever their distance), or
    "image", the ratio of the whole image's valid pixels applied to the masked ones (are the objects at
    the right depth in the scene: the region's own ratio forgives an object placed at the wrong distance).
    Returns the 7 metrics plus n_images, n_skipped and, with median scaling, ratio_median and
    ratio_std (std of ratios / their median, Monodepth2's scale-consistency number);
    `per_image` (list of dicts, None for skipped) if asked.
    """
    if len(gt_list) != len(pred_list):
        raise ValueError(f"{len(gt_list)} ground-truth maps but {len(pred_list)} predictions")
    if masks is not None and len(masks) != len(gt_list):
        raise ValueError(f"{len(masks)} masks for {len(gt_list)} images")
    if scale_from not in ("region", "image"):
        raise ValueError(f"scale_from must be 'region' or 'image', got {scale_from!r}")
    per_image, ratios = [], []
    for i in range(len(gt_list)):
        gt = _as_map(gt_list[i], "ground truth", i)
        pred = _as_map(pred_list[i], "prediction", i)
        g, p = select_pixels(gt, pred, protocol, None if masks is None else masks[i], min_depth, max_depth)
        if g.size == 0:
            per_image.append(None)
            continue
        if median_scaling:
            p, r = _scaled(g, p, gt, pred, protocol, masks is not None and scale_from == "image", min_depth, max_depth)
            ratios.append(r)
        p = metrics.cap_depth(p, min_depth, max_depth)
        per_image.append(metrics.compute_depth_metrics(g, p))
    done = [m for m in per_image if m is not None]
    if not done:
        raise ValueError("no image had valid pixels to evaluate")
    out: Dict = metrics.mean_metrics(done)
    out["n_images"] = len(done)
    out["n_skipped"] = len(per_image) - len(done)
    if ratios:
        med = float(np.median(ratios))
        out["ratio_median"] = med
        out["ratio_std"] = float(np.std(np.asarray(ratios) / med))
    if return_per_image:
        out["per_image"] = per_image
    return out


def run_evaluation(dataset, predict: Callable[[Dict], torch.Tensor], gt_list: Sequence,
                   protocol: str = "eigen", batch_size: int = 1, num_workers: int = 0,
                   masks: Optional[Sequence] = None, **kwargs) -> Dict:
    """Runs `predict(batch) -> B x 1 x H x W depth` over `dataset` (in order) and evaluates.

    Predictions are matched to `gt_list` by the batch's `index` (a loader that skipped an
    unreadable sample returns a neighbour's index, which is then evaluated once, not twice);
    images never predicted are reported in `n_missing`. kwargs go to `evaluate_depths`.
    """
    if len(gt_list) != len(dataset):
        raise ValueError(f"{len(gt_list)} ground-truth maps for a data set of {len(dataset)} samples")
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=num_workers)
    preds: Dict[int, np.ndarray] = {}
    with torch.no_grad():
        for batch in loader:
            depth = predict(batch)
            if depth.dim() != 4 or depth.shape[1] != 1:
                raise ValueError(f"predict must return B x 1 x H x W depth, got {tuple(depth.shape)}")
            for j, idx in enumerate(batch["index"].tolist()):
                preds[int(idx)] = depth[j, 0].detach().cpu().numpy()
    order = sorted(preds)
    out = evaluate_depths([gt_list[i] for i in order], [preds[i] for i in order], protocol,
                          masks=None if masks is None else [masks[i] for i in order], **kwargs)
    out["n_missing"] = len(gt_list) - len(order)
    return out


def load_ground_truth(protocol: str, splits_dir, gt_path=None) -> Sequence:
    """The ground-truth maps of a real protocol, in split order.

    eigen / eigen_benchmark: `gt_path` or `<splits_dir>/<protocol>/gt_depths.npz` (Monodepth2's place;
    write it with `dsdepth.data.kitti.export_gt_depths_kitti`). cityscapes: `gt_path` or
    `<splits_dir>/cityscapes/gt_depths/` (ManyDepth's `<i:03d>_depth.npy` files, read lazily).
    """
    from pathlib import Path

    if protocol in ("eigen", "eigen_benchmark"):
        from dsdepth.data.kitti import load_gt_depths

        p = Path(gt_path) if gt_path else Path(splits_dir) / protocol / "gt_depths.npz"
        if not p.is_file():
            raise FileNotFoundError(f"ground truth not found: {p} (write it with export_gt_depths_kitti)")
        return load_gt_depths(p)
    if protocol == "cityscapes":
        from dsdepth.data.cityscapes import CityscapesGtDepths

        return CityscapesGtDepths(Path(gt_path) if gt_path else Path(splits_dir) / "cityscapes" / "gt_depths")
    raise ValueError(f"no stored ground truth for protocol {protocol!r} (synthetic samples carry gt_depth)")


def eval_dataset(protocol: str, data_path, splits_dir, height: Optional[int] = None, width: Optional[int] = None):
    """The test data set of a real protocol: KITTI `<splits_dir>/<eigen|eigen_benchmark>/test_files.txt`
    at 640 x 192 by default, Cityscapes `<splits_dir>/cityscapes/test_files.txt` (raw images) at 416 x 128."""
    from dsdepth.data.splits import split_path

    if protocol in ("eigen", "eigen_benchmark"):
        from dsdepth.data.kitti import KittiRawDataset

        return KittiRawDataset(data_path, split_path(splits_dir, protocol, "test"), height or 192, width or 640)
    if protocol == "cityscapes":
        from dsdepth.data.cityscapes import CityscapesEvalDataset

        return CityscapesEvalDataset(data_path, split_path(splits_dir, "cityscapes", "test"), height or 128, width or 416)
    raise ValueError(f"unknown real protocol {protocol!r}; choose eigen, eigen_benchmark or cityscapes")


def format_table(rows: Dict[str, Dict[str, float]], extra_header: Sequence[str] = ()) -> str:
    """Markdown table in the paper's format: `| Method | AbsRel | SqRel | RMSE | RMSElog | δ<1.25 |
    δ<1.25² | δ<1.25³ |`, one row per name, 3 decimals. extra_header: columns between the name
    and the metrics (their values come from each row's "extra" list, e.g. ["640 x 192"])."""
    head = ["Method", *extra_header, *metrics.PAPER_HEADERS]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, m in rows.items():
        lines.append(metrics.format_metrics_row(m, name, [str(x) for x in m.get("extra", [])]))
    return "\n".join(lines)


def _sample_truth(batch: Dict, j: int, idx: int, protocol: str, gt_list: Optional[Sequence],
                  masks: Optional[Sequence], dynamic_only: bool):
    """(gt H x W, mask H x W or None) of sample j of a batch: `gt_list[idx]` or the batch's gt_depth;
    with `dynamic_only`, `masks[idx]` or the batch's gt_dynamic_mask."""
    if gt_list is not None:
        gt = gt_list[idx]
    elif "gt_depth" in batch:
        gt = batch["gt_depth"][j, 0].cpu().numpy()
    else:
        raise ValueError(f"protocol {protocol!r} needs ground truth: the data set has no gt_depth")
    if not dynamic_only:
        return gt, None
    if masks is not None:
        return gt, masks[idx]
    if "gt_dynamic_mask" in batch:
        return gt, batch["gt_dynamic_mask"][j, 0].cpu().numpy()
    raise ValueError("--dynamic-only needs object masks: synthetic data carries them; "
                     "for real data pass a mask folder")


def _timed_forward(model, batch: Dict, device):
    """The multi-frame forward (source t-1) and its wall time in seconds (CUDA synchronised)."""
    import time

    t0 = time.perf_counter()
    out = model(batch, source_frames=[-1])
    if device != "cpu" and torch.cuda.is_available():
        torch.cuda.synchronize()
    return out, time.perf_counter() - t0


def _batch_diagnostics(model, batch: Dict, median_scaling: bool) -> Dict[str, float]:
    """`diagnostic_metrics` and `volume_reliance` of one batch carrying ground truth."""
    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics, volume_reliance

    d = model(batch, diagnostics=True, source_frames=[-1]).diagnostics
    scaling = "median" if median_scaling else "none"
    return {**diagnostic_metrics(d, scaling=scaling), **volume_reliance(model, batch, scaling=scaling)}


def _predict_all(model, loader, protocol: str, gt_list, masks, dynamic_only: bool, device, max_batches,
                 progress, diagnostics: bool, median_scaling: bool) -> Dict[str, list]:
    """Runs the model over the loader: per image the multi-frame and teacher depths, the truth and the
    mask; per batch the time, the consistency error and (with `diagnostics`) the diagnostic numbers."""
    got = {k: [] for k in ("preds", "mono", "gts", "masks", "times", "cons", "per_batch")}
    for bi, batch in enumerate(loader):
        if max_batches is not None and bi >= max_batches:
            break
        batch = {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}
        out, seconds = _timed_forward(model, batch, device)
        got["times"].append(seconds)
        if diagnostics and "gt_depth" in batch and "gt_pose/-1" in batch:
            got["per_batch"].append(_batch_diagnostics(model, batch, median_scaling))
        lc = torch.nn.functional.interpolate(out.lowest_cost_depth, size=out.mono_depth.shape[2:], mode="nearest")
        got["cons"].append(metrics.consistency_error(out.mono_depth.cpu(), lc.cpu()))
        for j, idx in enumerate(batch["index"].tolist()):
            got["preds"].append(out.depth[j, 0].cpu().numpy())
            got["mono"].append(out.mono_depth[j, 0].cpu().numpy())
            gt, mask = _sample_truth(batch, j, int(idx), protocol, gt_list, masks, dynamic_only)
            got["gts"].append(gt)
            if mask is not None:
                got["masks"].append(mask)
        if progress:
            progress(bi + 1, len(loader))
    return got


def pixel_abs_rel_histogram(gts: Sequence, preds: Sequence, protocol: str, masks: Optional[Sequence],
                            median_scaling: bool, scale_from: str = "region") -> Optional[Dict[str, list]]:
    """Fig. 6: the histogram of per-pixel AbsRel over every evaluated pixel of all images (each
    median-scaled on its own as `evaluate_depths` does, capped); None when no image has a valid pixel."""
    errs_g, errs_p = [], []
    for i in range(len(gts)):
        gt, pred = _as_map(gts[i], "ground truth", i), _as_map(preds[i], "prediction", i)
        g, p = select_pixels(gt, pred, protocol, None if masks is None else masks[i])
        if g.size == 0:
            continue
        if median_scaling:
            p, _ = _scaled(g, p, gt, pred, protocol, masks is not None and scale_from == "image", MIN_DEPTH, MAX_DEPTH)
        errs_g.append(g)
        errs_p.append(metrics.cap_depth(p, MIN_DEPTH, MAX_DEPTH))
    if not errs_g:
        return None
    counts, edges = metrics.abs_rel_histogram(np.concatenate(errs_g), np.concatenate(errs_p))
    return {"counts": counts.tolist(), "edges": edges.tolist()}


def depth_edge_scores(gts: Sequence, preds: Sequence, mono: Optional[Sequence], protocol: str,
                      median_scaling: bool, radius: int = 1, jump: float = 1.25) -> Dict:
    """The whole-image metrics split at the outlines of the true depth (dense ground truth only):
    {"radius", "jump", "pixel_share" (mean over images of the outline pixels' share of the valid ones),
    "multi" and, with `mono`, "teacher": {"edges", "elsewhere"}: `evaluate_depths` on the pixels of
    `metrics.depth_edge_mask` and on the other valid ones, each scaled by its whole image's median ratio
    (so the two split the whole-image numbers rather than rescaling each part)}."""
    edges = [metrics.depth_edge_mask(_as_map(g, "ground truth", i), radius, jump) for i, g in enumerate(gts)]
    shares = []
    for i, (g, e) in enumerate(zip(gts, edges)):
        valid = select_pixels(_as_map(g, "ground truth", i), _as_map(g, "ground truth", i), protocol)[0].size
        shares.append(e.sum() / max(valid, 1))
    out: Dict = {"radius": radius, "jump": jump, "pixel_share": float(np.mean(shares)) if shares else float("nan")}
    kw = dict(protocol=protocol, median_scaling=median_scaling, scale_from="image")
    for name, pred in (("multi", preds), ("teacher", mono)):
        if pred is not None:  # a part no image has (no outline anywhere) reads None
            out[name] = {part: evaluate_depths(gts, pred, masks=m, **kw) if any(x.any() for x in m) else None
                         for part, m in (("edges", edges), ("elsewhere", [~e for e in edges]))}
    return out


def evaluate_model(model, dataset, protocol: str, gt_list: Optional[Sequence] = None, masks: Optional[Sequence] = None,
                   dynamic_only: bool = False, median_scaling: bool = True, scale_from: str = "region",
                   teacher: bool = True, dynamic_scales: Sequence[str] = (),
                   batch_size: int = 1, device="cpu", max_batches: Optional[int] = None,
                   progress: Optional[Callable[[int, int], None]] = None, diagnostics: bool = False) -> Dict:
    """The paper's evaluation of a DSDepth model on one data set.

    Ground truth: `gt_list` (real protocols) or each batch's `gt_depth` (synthetic); dynamic-only:
    `masks` (one per image, real data) or each batch's `gt_dynamic_mask` (synthetic); `scale_from` as in
    `evaluate_depths`.
    Returns {"multi": metrics, "teacher": metrics, "abs_rel_histogram": (counts, edges) over all
    evaluated pixels of the multi-frame depth (Fig. 6), "consistency_error": mean |d_cv - d_teacher|/d_teacher
    (Fig. 8a), "parameters": count, "seconds_per_batch": median inference time (Table 6)}; on synthetic data
    (dense truth, whole images) also "edges": `depth_edge_scores`, the metrics at the depth outlines and elsewhere.
    diagnostics: where batches carry ground truth (synthetic), also "diagnostics": the per-volume,
    per-region numbers of `dsdepth.evaluation.diagnostic_metrics` and the reliance on the volumes, pooled over the
    data set (one more forward with diagnostics and three for the reliance per batch, not timed).
    dynamic_scales: also "dynamic": {scale_from: {"multi", "teacher"}} for each one named, the moving pixels
    scored from the same predictions (one pass over the data where separate calls would make one each).
    """
    model = model.to(device).eval()
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    with torch.no_grad():
        got = _predict_all(model, loader, protocol, gt_list, masks, dynamic_only or bool(dynamic_scales), device,
                           max_batches, progress, diagnostics, median_scaling)
    gts, masks_used = got["gts"], (got["masks"] if dynamic_only else None)
    kw = dict(protocol=protocol, median_scaling=median_scaling, masks=masks_used, scale_from=scale_from)
    res = {"multi": evaluate_depths(gts, got["preds"], **kw)}
    if teacher:
        res["teacher"] = evaluate_depths(gts, got["mono"], **kw)
    for scale in dynamic_scales:
        kw_dyn = dict(kw, masks=got["masks"], scale_from=scale)
        res.setdefault("dynamic", {})[scale] = {"multi": evaluate_depths(gts, got["preds"], **kw_dyn)}
        if teacher:
            res["dynamic"][scale]["teacher"] = evaluate_depths(gts, got["mono"], **kw_dyn)
    if protocol == "synthetic" and not dynamic_only:
        res["edges"] = depth_edge_scores(gts, got["preds"], got["mono"] if teacher else None, protocol, median_scaling)
    histogram = pixel_abs_rel_histogram(gts, got["preds"], protocol, masks_used, median_scaling, scale_from)
    if histogram is not None:
        res["abs_rel_histogram"] = histogram
    times, cons = got["times"], got["cons"]
    res["consistency_error"] = float(np.mean(cons)) if cons else float("nan")
    res["parameters"] = int(sum(p.numel() for p in model.parameters()))
    res["seconds_per_batch"] = float(np.median(times[1:] if len(times) > 1 else times))
    res["batch_size"] = batch_size
    if diagnostics:
        from dsdepth.evaluation.diagnostic_metrics import aggregate

        res["diagnostics"] = aggregate(got["per_batch"])
    return res
