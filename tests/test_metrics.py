"""Metrics and evaluation protocol helpers against hand-computed values."""
import math

import numpy as np
import pytest
import torch

from dsdepth.evaluation import metrics as M
from dsdepth.evaluation.evaluate import evaluate_depths, format_table, resize_depth_as_disparity, run_evaluation


def test_metrics_hand_computed():
    # gt = [1, 2, 4], pred = [2, 2, 2]
    # abs_rel  = (|1-2|/1 + 0 + |4-2|/4) / 3 = (1 + 0.5) / 3 = 0.5
    # sq_rel   = (1/1 + 0 + 4/4) / 3 = 2/3
    # rmse     = sqrt((1 + 0 + 4) / 3) = sqrt(5/3) = 1.29099
    # rmse_log = sqrt((ln2^2 + 0 + ln2^2) / 3) = ln2 * sqrt(2/3) = 0.56594
    # ratios max(g/p, p/g) = [2, 1, 2]: only the middle one is below 1.25^3 = 1.953 -> a1=a2=a3=1/3
    m = M.compute_depth_metrics(np.array([1.0, 2.0, 4.0]), np.array([2.0, 2.0, 2.0]))
    assert m["abs_rel"] == pytest.approx(0.5, abs=1e-12)
    assert m["sq_rel"] == pytest.approx(2 / 3, abs=1e-12)
    assert m["rmse"] == pytest.approx(math.sqrt(5 / 3), abs=1e-12)
    assert m["rmse_log"] == pytest.approx(math.log(2) * math.sqrt(2 / 3), abs=1e-12)
    assert (m["a1"], m["a2"], m["a3"]) == pytest.approx((1 / 3, 1 / 3, 1 / 3))
    assert all(isinstance(v, float) for v in m.values())


def test_threshold_accuracies_hand_computed():
    # gt = 1 everywhere, pred = [1.2, 1.5, 1.9, 3]: ratios = pred.
    # a1: < 1.25 -> {1.2} = 1/4; a2: < 1.5625 -> {1.2, 1.5} = 2/4; a3: < 1.953125 -> 3/4
    m = M.compute_depth_metrics(torch.ones(4), torch.tensor([1.2, 1.5, 1.9, 3.0]))
    assert (m["a1"], m["a2"], m["a3"]) == pytest.approx((0.25, 0.5, 0.75))


def test_metrics_reject_bad_input():
    with pytest.raises(ValueError, match="same number"):
        M.compute_depth_metrics(np.ones(3), np.ones(4))
    with pytest.raises(ValueError, match="> 0"):
        M.compute_depth_metrics(np.array([1.0, 0.0]), np.ones(2))
    with pytest.raises(ValueError, match="no valid"):
        M.compute_depth_metrics(np.ones(0), np.ones(0))


def test_median_scale_is_numpy_median():
    # median gt [1,2,3,4] = 2.5; median pred [2,4,6,100] = (4+6)/2 = 5 -> ratio 0.5
    # (torch.median would pick 4 and give 0.625)
    scaled, ratio = M.median_scale(torch.tensor([1.0, 2, 3, 4]), torch.tensor([2.0, 4, 6, 100]))
    assert ratio == pytest.approx(0.5)
    assert torch.allclose(scaled, torch.tensor([1.0, 2, 3, 50]))


def test_cap_depth():
    assert np.allclose(M.cap_depth(np.array([0.0, 5e-4, 5.0, 100.0])), [1e-3, 1e-3, 5.0, 80.0])
    assert torch.allclose(M.cap_depth(torch.tensor([0.0, 90.0]), 0.1, 10.0), torch.tensor([0.1, 10.0]))


def test_eigen_crop_standard_size():
    # 0.40810811*375 = 153.04 -> 153; 0.99189189*375 = 371.96 -> 371;
    # 0.03594771*1242 = 44.65 -> 44; 0.96405229*1242 = 1197.35 -> 1197
    assert M.eigen_crop_bounds(375, 1242) == (153, 371, 44, 1197)
    m = M.eigen_crop_mask(375, 1242)
    assert m.sum() == (371 - 153) * (1197 - 44)
    assert m[153, 44] and m[370, 1196] and not m[152, 44] and not m[153, 1197]


def test_cityscapes_crop_standard_size():
    # 1024 x 2048 gt -> top round(0.75*1024) = 768 rows -> [256:768, 192:1856] = 512 x 1664
    assert M.cityscapes_keep_height(1024) == 768
    assert M.cityscapes_window(768, 2048) == (256, 768, 192, 1856)
    gt = np.zeros((1024, 2048), np.float32)
    gt[256, 192] = 7.0  # first pixel of the window
    gt[800, 1000] = 9.0  # bonnet: cut
    c = M.cityscapes_crop(gt)
    assert c.shape == (512, 1664) and c[0, 0] == 7.0 and c.max() == 7.0


def test_region_masks_and_consistency_and_histogram():
    valid = np.array([[1, 1], [1, 0]], bool)
    dyn = np.array([[1, 0], [1, 1]], bool)
    r = M.region_masks(valid, dynamic=dyn)
    assert r["dynamic"].tolist() == [[True, False], [True, False]]
    assert r["static"].tolist() == [[False, True], [False, False]]
    with pytest.raises(ValueError, match="shape"):
        M.region_masks(valid, dynamic=dyn.T[:1])
    # teacher [1,2,4], lowest-cost [2,2,2]: (1/1 + 0 + 2/4) / 3 = 0.5
    assert M.consistency_error(np.array([1.0, 2, 4]), np.array([2.0, 2, 2])) == pytest.approx(0.5)
    # errors [0.02, 0.3, 0.5, 2.0] in edges [0, .25, .5, 1]: 0.5 goes to [0.5, 1], 2.0 is clipped into the last bin
    counts, edges = M.abs_rel_histogram(np.ones(4), np.array([1.02, 1.3, 0.5, 3.0]), bins=[0, 0.25, 0.5, 1.0])
    assert counts.tolist() == [1, 1, 2]


def test_format_row_and_table():
    m = M.compute_depth_metrics(np.array([1.0, 2.0, 4.0]), np.array([2.0, 2.0, 2.0]))
    assert M.format_metrics_row(m, "x") == "| x | 0.500 | 0.667 | 1.291 | 0.566 | 0.333 | 0.333 | 0.333 |"
    t = format_table({"ours": m}).splitlines()
    assert t[0].startswith("| Method | AbsRel | SqRel | RMSE | RMSElog |") and len(t) == 3


def test_evaluate_median_scaling_and_disparity_resize():
    # gt 10 m everywhere (4 x 8), prediction 5 m at half size: resized exactly, ratio 2, perfect.
    gt = [np.full((4, 8), 10.0, np.float32)] * 2
    pred = [np.full((2, 4), 5.0, np.float32), torch.full((1, 2, 4), 2.5)]
    out = evaluate_depths(gt, pred, "synthetic")
    assert out["abs_rel"] == pytest.approx(0.0, abs=1e-6) and out["a1"] == 1.0
    # ratios 2 and 4: median 3, std([2/3, 4/3]) = 1/3
    assert out["ratio_median"] == pytest.approx(3.0) and out["ratio_std"] == pytest.approx(1 / 3)
    # without scaling: abs_rel = mean(0.5, 0.75) = 0.625
    assert evaluate_depths(gt, pred, "synthetic", median_scaling=False)["abs_rel"] == pytest.approx(0.625)
    # resizing goes through the disparity: a 1 m / 3 m pair becomes 1 / mean(1, 1/3) = 1.5 m in between
    r = resize_depth_as_disparity(np.array([[1.0, 3.0]], np.float32), 1, 3)
    assert r[0, 1] == pytest.approx(1.5, rel=1e-5)


def test_evaluate_eigen_crop_cap_and_masks():
    h, w = 375, 1242
    gt = np.full((h, w), 20.0, np.float32)
    gt[200, 600] = 90.0  # beyond 80 m: not valid for eigen, valid for eigen_benchmark
    pred = np.full((h, w), 20.0, np.float32)
    pred[:100] = 200.0  # outside the crop: ignored by eigen
    out = evaluate_depths([gt], [pred], "eigen", median_scaling=False)
    assert out["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    out = evaluate_depths([gt], [pred], "eigen_benchmark", median_scaling=False)
    assert out["abs_rel"] > 0.1  # no crop there, and 200 m is capped to 80: |20-80|/20 on the top rows
    n = h * w
    expected = (100 * w * 3.0 + (90 - 20) / 90) / n  # 100 rows at abs_rel 3, the 90 m pixel at 70/90
    assert out["abs_rel"] == pytest.approx(expected, rel=1e-5)
    dyn = np.zeros((h, w), bool)
    dyn[300, 300] = True
    out = evaluate_depths([gt, gt], [pred, pred], "eigen", median_scaling=False, masks=[dyn, np.zeros_like(dyn)])
    assert out["n_images"] == 1 and out["n_skipped"] == 1
    with pytest.raises(ValueError, match="unknown protocol"):
        evaluate_depths([gt], [pred], "nyu")


def test_object_pixels_scaled_on_their_own_or_by_the_whole_image():
    """An object predicted at twice its depth (the rest right, at 1/3 of the scale): scaled on its own
    pixels its shape is perfect; scaled by the whole image it sits at twice its distance."""
    gt = np.full((40, 60), 10.0, np.float32)
    gt[10:20, 10:30] = 5.0
    pred = gt / 3.0
    pred[10:20, 10:30] = 10.0 / 3.0  # the object: 2x its true depth, after the scene's scale of 3
    obj = np.zeros_like(gt, bool)
    obj[10:20, 10:30] = True
    region = evaluate_depths([gt], [pred], "synthetic", masks=[obj])
    image = evaluate_depths([gt], [pred], "synthetic", masks=[obj], scale_from="image")
    assert region["abs_rel"] == pytest.approx(0.0, abs=1e-6) and region["ratio_median"] == pytest.approx(1.5)
    assert image["abs_rel"] == pytest.approx(1.0, rel=1e-5) and image["ratio_median"] == pytest.approx(3.0)
    whole = evaluate_depths([gt], [pred], "synthetic", scale_from="image")  # no mask: the same as region
    assert whole["abs_rel"] == evaluate_depths([gt], [pred], "synthetic")["abs_rel"]
    from dsdepth.evaluation.evaluate import pixel_abs_rel_histogram
    h = pixel_abs_rel_histogram([gt], [pred], "synthetic", [obj], True, "image")
    assert sum(h["counts"][:-1]) == 0 and h["counts"][-1] == obj.sum()  # every object pixel at AbsRel 1
    with pytest.raises(ValueError, match="scale_from"):
        evaluate_depths([gt], [pred], "synthetic", masks=[obj], scale_from="object")


def test_evaluate_cityscapes_window():
    gt = np.full((1024, 2048), 10.0, np.float32)
    pred = np.full((768, 2048), 10.0, np.float32)
    pred[:256] = 50.0  # top third of the cut map: outside ManyDepth's window
    out = evaluate_depths([gt], [pred], "cityscapes", median_scaling=False)
    assert out["abs_rel"] == pytest.approx(0.0, abs=1e-6)


def test_run_evaluation_matches_by_index():
    class DS(torch.utils.data.Dataset):
        def __len__(self):
            return 3

        def __getitem__(self, i):
            return {"color/0": torch.zeros(3, 4, 8), "index": i}

    gt = [np.full((4, 8), float(i + 1), np.float32) for i in range(3)]
    out = run_evaluation(DS(), lambda b: (b["index"].float() + 1).view(-1, 1, 1, 1).expand(-1, 1, 4, 8),
                         gt, "synthetic", batch_size=2, median_scaling=False)
    assert out["abs_rel"] == pytest.approx(0.0, abs=1e-6) and out["n_missing"] == 0


def test_evaluate_model_scores_the_moving_pixels_of_its_one_pass_as_separate_calls_would():
    """`dynamic_scales` reuses the whole-image pass's predictions: its numbers are those of a separate
    `dynamic_only` call at each scale (the ablation's three scorings in one pass over the data)."""
    from dsdepth.checkpoint import load_weights_folder
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.evaluation.evaluate import evaluate_model
    from dsdepth.predictor import resolve_weights

    model, cfg = load_weights_folder(resolve_weights("demo"))
    ds = SyntheticDataset(split="test", num_sequences=1, frames_per_sequence=4, size=(cfg.model.width, cfg.model.height),
                          seed=cfg.data.seed, sensor=cfg.data.synthetic_sensor)
    one = evaluate_model(model, ds, "synthetic", dynamic_scales=("region", "image"))
    whole = evaluate_model(model, ds, "synthetic")
    assert one["multi"] == whole["multi"] and one["teacher"] == whole["teacher"]
    for scale in ("region", "image"):
        alone = evaluate_model(model, ds, "synthetic", dynamic_only=True, scale_from=scale)
        assert one["dynamic"][scale]["multi"] == alone["multi"]
        assert one["dynamic"][scale]["teacher"] == alone["teacher"]
    assert one["dynamic"]["region"]["multi"]["abs_rel"] != one["dynamic"]["image"]["multi"]["abs_rel"]
    assert one["dynamic"]["region"]["multi"]["abs_rel"] != one["multi"]["abs_rel"]


def test_depth_edge_mask_rings_an_outline_and_counts_the_sky_as_far():
    """A 5 m box on a 20 m wall: the outline pixels within 1 px on both sides of its border, nothing else;
    a jump under the threshold is no outline; an object against the sky (depth 0) has one."""
    gt = np.full((12, 16), 20.0)
    gt[4:8, 5:10] = 5.0
    e = M.depth_edge_mask(gt, radius=1)
    ring = np.zeros_like(e)
    ring[3:9, 4:11] = True
    ring[5:7, 6:9] = False  # the box's inside, more than 1 px from its border
    assert (e == ring).all()
    assert M.depth_edge_mask(gt, radius=2).sum() > e.sum()
    assert not M.depth_edge_mask(np.where(gt == 5.0, 18.0, 20.0)).any()  # 11%: no outline
    sky = np.full((12, 16), 20.0)
    sky[:3] = 0.0
    e = M.depth_edge_mask(sky)
    assert e[3].all() and not e[4:].any() and not e[:3].any()  # the sky itself is never scored


def test_evaluate_model_splits_the_error_at_the_depth_outlines():
    """`edges` scores exactly the outline pixels and the others, each under its whole image's median
    ratio: recomputed here by hand from the same predictions, and a swap of the two parts fails."""
    from dsdepth.checkpoint import load_weights_folder
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.evaluation.evaluate import evaluate_model
    from dsdepth.predictor import resolve_weights

    model, cfg = load_weights_folder(resolve_weights("demo"))
    ds = SyntheticDataset(split="test", num_sequences=1, frames_per_sequence=3, size=(cfg.model.width, cfg.model.height),
                          seed=cfg.data.seed, sensor=cfg.data.synthetic_sensor)
    res = evaluate_model(model, ds, "synthetic")
    e = res["edges"]
    gts = [ds[i]["gt_depth"][0].numpy() for i in range(len(ds))]
    masks = [M.depth_edge_mask(g) for g in gts]
    with torch.no_grad():
        preds = [model({k: (v[None] if torch.is_tensor(v) else v) for k, v in ds[i].items()}).depth[0, 0].numpy()
                 for i in range(len(ds))]

    def abs_rel(p, g, m):  # the whole image's median ratio, capped as the protocol caps
        v = (g > 1e-3) & (g < 80)
        assert m.any() and (v & ~m).any()
        p = np.clip(p * np.median(g[v]) / np.median(p[v]), 1e-3, 80)
        return (np.abs(p[m] - g[m]) / g[m]).mean()

    at = np.mean([abs_rel(p, g, m) for p, g, m in zip(preds, gts, masks)])
    away = np.mean([abs_rel(p, g, ~m & (g > 1e-3) & (g < 80)) for p, g, m in zip(preds, gts, masks)])
    assert e["multi"]["edges"]["abs_rel"] == pytest.approx(at, rel=1e-4)
    assert e["multi"]["elsewhere"]["abs_rel"] < e["multi"]["edges"]["abs_rel"]
    assert e["pixel_share"] == pytest.approx(np.mean([m.sum() / ((g > 1e-3) & (g < 80)).sum() for g, m in zip(gts, masks)]))
    assert e["multi"]["elsewhere"]["abs_rel"] == pytest.approx(away, rel=1e-4)
    assert "teacher" in e and e["teacher"]["edges"]["abs_rel"] != e["multi"]["edges"]["abs_rel"]
    assert "edges" not in evaluate_model(model, ds, "synthetic", dynamic_only=True)


def test_outline_errors_put_a_bled_rim_on_the_rim_side_and_nowhere_else():
    """benchmarks/outline_errors.py: a 10 m box on a 40 m wall. The truth scores 0 everywhere; the truth with
    the wall bled 1 px into the box (far_bleed) is wrong exactly on the box's rim, by +3 (40 / 10 - 1), on each
    side, and right on the wall; the error's share then sits within 1 px of the outline."""
    from tests.benchmark_scripts import load_benchmark

    oe = load_benchmark("outline_errors")
    gt = np.full((20, 30), 40.0, np.float32)
    gt[5:15, 8:20] = 10.0
    exact = oe.outline_table([gt], [gt.copy()])
    assert exact["abs_rel"] == 0 and exact["within 1 px"]["abs_rel"] == 0
    bled = oe.far_bleed(gt)
    # median scaling keeps the wall (most pixels) at 40 m, so the rim's error is unscaled
    res = oe.outline_table([gt], [bled])
    for side in ("above", "below", "left", "right"):
        assert np.isclose(res[f"rim, farther {side}"]["abs_rel"], 3.0), side
        assert np.isclose(res[f"rim, farther {side}"]["signed"], 3.0), side
        assert res[f"background, nearer {side}"]["abs_rel"] == 0, side
    rim = (gt == 10) & (oe.far_bleed(gt) == 40)
    assert res["within 1 px"]["error_share"] == 1.0 and res["beyond 1 px"]["abs_rel"] == 0
    assert rim.sum() == 40  # the box's 10 x 12 ring; with the wall's 12 x 14 ring around it, 88 outline pixels
    assert np.isclose(res["within 1 px"]["pixel_share"] * gt.size, 88)


def test_error_by_depth_puts_an_error_in_its_own_band():
    """benchmarks/error_by_depth.py: a prediction right everywhere but 10% too far on the 40-80 m pixels (a
    minority, so the median ratio stays 1) reads AbsRel 0.1 and all the error in that band, 0 in the others."""
    import sys

    from tests.benchmark_scripts import BENCHMARKS, load_benchmark

    bench = str(BENCHMARKS)
    sys.path.insert(0, bench)  # the script imports outline_errors as its neighbour
    try:
        ebd = load_benchmark("error_by_depth")
        gt = np.full((10, 10), 8.0, np.float32)
        gt[:2] = 50.0
        gt[2:4] = 15.0
        pred = gt.copy()
        pred[:2] *= 1.1
        rows = {r["band"]: r for r in ebd.band_table([gt], [pred])}
    finally:
        sys.path.remove(bench)
    far = rows[(40.0, 80.0)]
    assert np.isclose(far["pixel_share"], 0.2) and np.isclose(far["abs_rel"], 0.1) and np.isclose(far["abs_rel_share"], 1.0)
    assert np.isclose(far["rmse"], 5.0) and np.isclose(far["sq_share"], 1.0)
    assert rows[(5.0, 10.0)]["abs_rel"] == 0 and rows[(10.0, 20.0)]["rmse"] == 0 and rows[(0.0, 5.0)]["pixel_share"] == 0
