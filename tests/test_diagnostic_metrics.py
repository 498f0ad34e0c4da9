"""Diagnostic metrics on hand-made Diagnostics whose answers are known, plus one real tiny-model pass."""
import dataclasses
import json
import math

import pytest
import torch
import torch.nn.functional as F

from dsdepth.evaluation.diagnostic_metrics import (REGIONS, diagnostic_metrics, format_table, to_grid, to_jsonable,
                                        volume_reliance)
from dsdepth.model.geometry import rigid_flow
from dsdepth.model.outputs import Diagnostics

# hand-made scene: B=1, D=8 bins 2, 4, ..., 16 m, grid 6 x 8, image 24 x 32 (factor 4)
B, D, h, w, H, W = 1, 8, 6, 8, 24, 32
OFFSET = 0.4  # true depth = its bin + 0.4 m (nearest bin unchanged: the step is 2 m)
MOVING_COLS = (0, 1)  # grid columns of the moving object (full-res columns 0..7)
OCCLUDED = ((1, 4), (1, 5), (2, 4), (2, 5))  # grid cells occluded in the source
RES_ERR = (1.5, 0.0)  # residual-flow error on moving pixels, px
STATIC_RES = (0.3, 0.4)  # residual flow predicted on static pixels: |.| = 0.5 px
TRUE_RES = (3.0, -2.0)  # true residual motion of the moving object, px


def up(grid: torch.Tensor, k: int = 4) -> torch.Tensor:
    """B x C x h x w -> nearest upsampled x k (each grid cell a k x k block of the image)."""
    return grid.repeat_interleave(k, -2).repeat_interleave(k, -1)


def one_hot_cost(idx: torch.Tensor, d: int = D) -> torch.Tensor:
    """B x h x w bin indices -> B x D x h x w cost: 0.1 at the index, 1 elsewhere (an exact 0 would
    read as unobserved, as in the model)."""
    return 1.0 - 0.9 * F.one_hot(idx, d).permute(0, 3, 1, 2).float()


def cells(coords, shape=(B, h, w)) -> torch.Tensor:
    m = torch.zeros(shape, dtype=torch.bool)
    for y, x in coords:
        m[:, y, x] = True
    return m


def make_diag(**over) -> Diagnostics:
    bins = torch.linspace(2.0, 16.0, D)
    ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    true_idx = ((xs + ys) % D).unsqueeze(0)  # B x h x w
    gt = up((bins[true_idx] + OFFSET).unsqueeze(1))  # B x 1 x H x W
    moving_grid = torch.zeros(B, 1, h, w)
    moving_grid[..., list(MOVING_COLS)] = 1.0
    moving = up(moving_grid)
    occluded = up(cells(OCCLUDED).float().unsqueeze(1))
    K = torch.tensor([[[20.0, 0, 16], [0, 20.0, 12], [0, 0, 1]]])
    T = torch.eye(4).unsqueeze(0)
    T[0, 0, 3] = 0.5
    on_moving = moving > 0.5
    gt_flow = rigid_flow(gt, K, T) + torch.tensor(TRUE_RES).view(1, 2, 1, 1) * moving
    target = gt_flow - rigid_flow(gt, K, T)
    res = torch.where(on_moving, target + torch.tensor(RES_ERR).view(1, 2, 1, 1),
                      torch.tensor(STATIC_RES).view(1, 2, 1, 1).expand(B, 2, H, W))
    choice = torch.full((B, h, w), 2, dtype=torch.uint8)
    choice[:, 0:4, list(MOVING_COLS)] = 1  # 8 of the 12 moving cells kept CV_D, 4 took the min
    choice[:, :, 7] = 0  # the 6 cells of the last column kept CV_S (all static-visible)
    g = torch.Generator().manual_seed(0)
    color = torch.rand(B, 3, H, W, generator=g)
    cost_s, cost_d = one_hot_cost(true_idx), one_hot_cost((true_idx + 3) % D)
    zeros3, zeros1 = torch.zeros(B, 3, H, W), torch.zeros(B, 1, H, W)
    kw = dict(
        depth_bins=bins, cost_static=cost_s, cost_dynamic=cost_d, cost_fused=0.5 * cost_s,
        missing_static=torch.zeros(B, D, h, w, dtype=torch.bool), missing_dynamic=torch.zeros(B, D, h, w, dtype=torch.bool),
        # static mask: 3 of the 4 occluded cells + 1 false positive; dynamic: 2 of 4 + 1 false positive on the object
        occlusion_static=cells(OCCLUDED[:3] + ((4, 6),)), occlusion_dynamic=cells(OCCLUDED[:2] + ((0, 0),)),
        fusion_choice=choice, lowest_cost_depth_static=bins[cost_s.argmin(1)],
        lowest_cost_depth_dynamic=bins[cost_d.argmin(1)], lowest_cost_depth_fused=bins[cost_s.argmin(1)],
        residual_flow=res, rigid_flow=rigid_flow(gt, K, T), consistency_mask=torch.ones(B, H, W, dtype=torch.bool),
        mono_depth=gt.clone(), depth=gt.clone(), warped_static=zeros3, warped_dynamic=zeros3,
        photometric_error_static=zeros1, photometric_error_dynamic=zeros1, pose=T, K=K, color=color,
        color_source=color.roll(2, -1), gt_depth=gt, gt_dynamic_mask=moving, gt_flow=gt_flow,
        gt_occlusion=occluded, gt_pose=T,
    )
    kw.update(over)
    return Diagnostics(**kw)


def true_idx_grid():
    ys, xs = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    return (xs + ys) % D


def region_cells():
    """Grid cells of each region, by hand from the constants above."""
    moving = torch.zeros(h, w, dtype=torch.bool)
    moving[:, list(MOVING_COLS)] = True
    occ = cells(OCCLUDED)[0]
    return {"all": torch.ones(h, w, dtype=torch.bool), "static_visible": ~moving & ~occ, "moving": moving,
            "occluded": occ}


def test_argmin_at_true_bin_everywhere():
    m = diagnostic_metrics(make_diag(), scaling="none")
    bins = torch.linspace(2.0, 16.0, D).double()
    idx = true_idx_grid()
    p_true = 1.0 / (1.0 + (D - 1) * math.exp(-0.9 / 0.1))  # softmax(-cost / 0.1): cost 0.1 vs 7 x cost 1
    for r, sel in region_cells().items():
        g = bins[idx][sel] + OFFSET
        assert m[f"static/top1/{r}"] == 1.0 and m[f"static/within2/{r}"] == 1.0
        assert m[f"static/abs_rel/{r}"] == pytest.approx(float((OFFSET / g).mean()), rel=1e-6)  # bin quantisation
        assert m[f"static/a1/{r}"] == 1.0  # worst ratio 2.4 / 2 = 1.2 < 1.25
        assert m[f"static/prob_true/{r}"] == pytest.approx(p_true, rel=1e-5)
        # the last bin's truth (16.4 m) lies beyond the bins (16 m): out of range, yet its nearest bin
        assert m[f"static/in_range/{r}"] == pytest.approx(float((idx[sel] != D - 1).double().mean()))
        # the dynamic volume's argmin is 3 bins off (mod 8: 3 or 5 away): never top-1, never within 2
        assert m[f"dynamic/top1/{r}"] == 0.0 and m[f"dynamic/within2/{r}"] == 0.0
        assert m[f"pixels/grid/{r}"] == float(sel.sum()) and m[f"pixels/image/{r}"] == 16.0 * float(sel.sum())
        assert m[f"depth/abs_rel/{r}"] == 0.0 and m[f"depth/a1/{r}"] == 1.0
    assert m["scale/ratio"] == 1.0 and m["scale/median_scaled"] == 0.0
    # the fused volume is the static one at half contrast: still right, less sure (cost 0.05 vs 0.5)
    assert m["fused/top1/all"] == 1.0
    assert m["fused/prob_true/all"] == pytest.approx(1.0 / (1.0 + (D - 1) * math.exp(-0.45 / 0.1)), rel=1e-5)
    assert (m["bins/min"], m["bins/max"]) == (2.0, 16.0)


def test_residual_flow_off_by_a_known_vector():
    m = diagnostic_metrics(make_diag(), oracle=False)
    assert m["residual_flow/epe/moving"] == pytest.approx(1.5, abs=1e-4)
    assert m["residual_flow/magnitude/static_visible"] == pytest.approx(0.5, abs=1e-5)
    assert m["residual_flow/epe/static_visible"] == pytest.approx(0.5, abs=1e-4)  # the true residual is ~0 there
    assert m["residual_flow/target_magnitude/static_visible"] == pytest.approx(0.0, abs=1e-4)
    assert m["residual_flow/target_magnitude/moving"] == pytest.approx(math.sqrt(13.0), abs=1e-4)
    assert m["residual_flow/magnitude/moving"] == pytest.approx(math.hypot(4.5, -2.0), abs=1e-4)


def test_occlusion_precision_recall():
    m = diagnostic_metrics(make_diag(), oracle=False)
    assert m["static/occ_precision/all"] == pytest.approx(3 / 4)  # 3 of 4 flagged are occluded
    assert m["static/occ_recall/all"] == pytest.approx(3 / 4)  # 3 of the 4 occluded found
    assert m["dynamic/occ_precision/all"] == pytest.approx(2 / 3)
    assert m["dynamic/occ_recall/all"] == pytest.approx(2 / 4)
    assert m["fused/occ_precision/all"] == 1.0 and m["fused/occ_recall/all"] == pytest.approx(0.5)  # S and D
    assert m["dynamic/occ_precision/moving"] == 0.0  # its false positive sits on the object
    assert math.isnan(m["dynamic/occ_recall/moving"]) and math.isnan(m["static/occ_precision/moving"])
    assert m["static/occ_flagged/occluded"] == pytest.approx(3 / 4)
    assert m["static/occ_flagged/static_visible"] == pytest.approx(1 / 32)
    # off the grid's 2-px border (rows 2-3, columns 2-5 of the 6 x 8 grid) only cell (2, 4) is flagged:
    # the false positive (4, 6) and the occluded row 1 lie on the border
    assert m["static/occ_flagged_off_border/occluded"] == pytest.approx(1 / 4)
    assert m["static/occ_flagged_off_border/static_visible"] == 0.0
    assert m["static/occ_flagged_off_border/all"] == pytest.approx(1 / 48)


def test_fusion_choice_shares():
    m = diagnostic_metrics(make_diag(), oracle=False)
    assert m["fusion/dynamic_share/moving"] == pytest.approx(8 / 12)
    assert m["fusion/min_share/moving"] == pytest.approx(4 / 12)
    assert m["fusion/static_share/moving"] == 0.0
    assert m["fusion/static_share/static_visible"] == pytest.approx(6 / 32)
    assert m["fusion/min_share/static_visible"] == pytest.approx(26 / 32)
    assert m["fusion/dynamic_share/static_visible"] == 0.0
    assert m["fusion/min_share/occluded"] == 1.0


def test_swapped_field_changes_exactly_the_dynamic_keys():
    d = make_diag()
    before = diagnostic_metrics(d, oracle=False)
    after = diagnostic_metrics(dataclasses.replace(d, cost_dynamic=d.cost_static.clone()), oracle=False)
    changed = {k for k in before if not (before[k] == after[k] or (math.isnan(before[k]) and math.isnan(after[k])))}
    assert changed and all(k.startswith("dynamic/") for k in changed), sorted(changed)
    for r in REGIONS:
        for metric in ("abs_rel", "a1", "top1", "within2", "prob_true"):
            assert after[f"dynamic/{metric}/{r}"] == after[f"static/{metric}/{r}"]
        assert f"dynamic/top1/{r}" in changed


def test_fused_activation_is_never_read_as_a_cost():
    d = make_diag()
    a = diagnostic_metrics(d)
    b = diagnostic_metrics(dataclasses.replace(d, fused_activation=torch.full_like(d.cost_fused, float("nan"))))
    assert json.dumps(to_jsonable(a)) == json.dumps(to_jsonable(b))


def test_median_scaling_removes_a_global_scale():
    d = make_diag()
    T3 = d.gt_pose.clone()
    T3[:, :3, 3] *= 3.0  # the same world, 3x larger: depth and translation scale, flows do not
    d3 = dataclasses.replace(d, gt_depth=d.gt_depth * 3.0, gt_pose=T3)
    a, b = diagnostic_metrics(d, scaling="median"), diagnostic_metrics(d3, scaling="median")
    assert a["scale/ratio"] == 1.0 and b["scale/ratio"] == pytest.approx(3.0)
    skip = {"scale/ratio"}
    for k in a:
        if k in skip:  # the oracle too: built on the bins in metres, it tests the same hypotheses
            continue
        if math.isnan(a[k]):
            assert math.isnan(b[k]), k
        else:
            assert b[k] == pytest.approx(a[k], rel=1e-5, abs=1e-5), k
    none = diagnostic_metrics(d3, scaling="none", oracle=False)
    assert none["depth/abs_rel/all"] == pytest.approx(2 / 3, rel=1e-6)  # |3g - g| / 3g
    assert none["static/top1/all"] < 1.0


# a textured plane: fronto-parallel at 8 m, camera moved 2 m along x: every pixel shifts 16 px (4 grid px) in
# the source; bins 2, 4, ..., 32 m (the truth is bin 3). Texture: noise at grid resolution, 4x4 blocks.
HH, WW, DD = 64, 96, 16


def plane_diag(cur, src, gt_flow_extra=None, moving=None):
    """Diagnostics of the textured plane (module constants HH, WW, DD) with random filler volumes; cur, src:
    1 x 3 x HH x WW; gt_flow_extra: 1 x 2 x HH x WW px added to the rigid flow (a moving object's own motion),
    moving: 1 x 1 x HH x WW its mask."""
    hh, ww = HH // 4, WW // 4
    g = torch.Generator().manual_seed(1)
    K = torch.tensor([[[64.0, 0, 48], [0, 64.0, 32], [0, 0, 1]]])
    T = torch.eye(4).unsqueeze(0)
    T[0, 0, 3] = 2.0
    gt = torch.zeros(1, 1, HH, WW)
    gt[..., 8:-8, 8:-8] = 8.0  # the volume's 2-px grid border is unobserved by construction
    occ = torch.zeros(1, 1, HH, WW)
    occ[..., 72:] = 1.0  # these pixels land beyond the source's usable view
    bins = torch.linspace(2.0, 32.0, DD)
    filler = torch.rand(1, DD, hh, ww, generator=g)
    gt_flow = rigid_flow(torch.full_like(gt, 8.0), K, T)
    if gt_flow_extra is not None:
        gt_flow = gt_flow + gt_flow_extra
    return make_diag(
        depth_bins=bins, cost_static=filler, cost_dynamic=filler, cost_fused=filler,
        missing_static=torch.zeros(1, DD, hh, ww, dtype=torch.bool), missing_dynamic=torch.zeros(1, DD, hh, ww, dtype=torch.bool),
        occlusion_static=torch.zeros(1, hh, ww, dtype=torch.bool), occlusion_dynamic=torch.zeros(1, hh, ww, dtype=torch.bool),
        fusion_choice=torch.zeros(1, hh, ww, dtype=torch.uint8), lowest_cost_depth_static=torch.ones(1, hh, ww),
        lowest_cost_depth_dynamic=torch.ones(1, hh, ww), lowest_cost_depth_fused=torch.ones(1, hh, ww),
        residual_flow=torch.zeros(1, 2, HH, WW), rigid_flow=torch.zeros(1, 2, HH, WW),
        consistency_mask=torch.ones(1, HH, WW, dtype=torch.bool), mono_depth=torch.full((1, 1, HH, WW), 8.0),
        depth=torch.full((1, 1, HH, WW), 8.0), warped_static=torch.zeros(1, 3, HH, WW),
        warped_dynamic=torch.zeros(1, 3, HH, WW), photometric_error_static=torch.zeros(1, 1, HH, WW),
        photometric_error_dynamic=torch.zeros(1, 1, HH, WW), pose=T, K=K, color=cur, color_source=src,
        gt_depth=gt, gt_dynamic_mask=torch.zeros(1, 1, HH, WW) if moving is None else moving, gt_flow=gt_flow,
        gt_occlusion=occ, gt_pose=T)


def plane_texture():
    g = torch.Generator().manual_seed(1)
    noise = up(torch.rand(1, 3, HH // 4, WW // 4 + 4, generator=g))
    return noise[..., 16:16 + WW].contiguous(), noise[..., :WW].contiguous()  # src(x + 16) = cur(x)


def test_oracle_matches_a_textured_translation():
    cur, src = plane_texture()
    bins = torch.linspace(2.0, 32.0, DD)
    d = plane_diag(cur, src)
    m = diagnostic_metrics(d)
    assert m["pixels/grid/static_visible"] == 12 * 16
    assert m["oracle/top1/static_visible"] >= 0.95
    assert m["oracle/abs_rel/static_visible"] <= 0.05
    assert m["oracle/prob_true/static_visible"] > m["static/prob_true/static_visible"]
    assert m["static/top1/static_visible"] < 0.5  # the random filler volume knows nothing
    assert m["oracle/occ_recall/all"] == 1.0  # its missing mask covers the pixels beyond the view
    assert math.isnan(m["oracle/top1/moving"])
    # a non-metric model (depths and bins in units of 50 m): the oracle tests its bins in metres
    units = dataclasses.replace(d, depth=d.depth / 50, mono_depth=d.mono_depth / 50, depth_bins=bins / 50)
    mu = diagnostic_metrics(units)
    assert mu["scale/ratio"] == pytest.approx(50.0)
    assert mu["oracle/top1/static_visible"] == m["oracle/top1/static_visible"]
    assert mu["oracle/abs_rel/static_visible"] == pytest.approx(m["oracle/abs_rel/static_visible"], abs=1e-6)
    assert diagnostic_metrics(units, scaling="none")["oracle/in_range/static_visible"] == 0.0


def test_dynamic_oracle_follows_the_true_residual_flow():
    # a block of the plane moves 8 px (2 grid px) further along x than the camera motion explains: the
    # static oracle cannot match it at 8 m, the dynamic one (the true residual added, Eq. 13) can
    cur, src = plane_texture()
    moving = torch.zeros(1, 1, HH, WW)
    moving[..., 16:48, 24:56] = 1.0
    src = src.clone()
    src[..., 16:48, 24 + 24:56 + 24] = cur[..., 16:48, 24:56]  # src(x + 16 + 8) = cur(x) on the block
    extra = torch.tensor([8.0, 0.0]).view(1, 2, 1, 1) * moving
    m = diagnostic_metrics(plane_diag(cur, src, extra, moving))
    assert m["pixels/grid/moving"] == 8 * 8
    assert m["oracle_dynamic/top1/moving"] >= 0.95
    # the static oracle matches only the block's first 2 of 8 grid columns, whose static hypothesis lands on
    # source texture the paste left as it was
    assert m["oracle/top1/moving"] <= 0.3
    for k in ("top1", "a1"):  # 0 residual on static pixels: the same costs there, but for the SSIM window of
        # the static pixels beside the block, which reads the block's warped neighbours (1 of 128 pixels here)
        assert m[f"oracle_dynamic/{k}/static_visible"] == pytest.approx(m[f"oracle/{k}/static_visible"], abs=0.02)
    # the flow must be the true RESIDUAL: a dynamic oracle given the full flow would shift static pixels too
    assert m["oracle/top1/static_visible"] >= 0.8


def test_empty_region_is_nan_and_missing_truth_raises():
    d = make_diag(gt_dynamic_mask=torch.zeros(B, 1, H, W))
    m = diagnostic_metrics(d)
    assert m["pixels/grid/moving"] == 0.0
    assert all(math.isnan(v) for k, v in m.items() if k.endswith("/moving") and not k.startswith("pixels/"))
    assert all(math.isfinite(m[k]) for k in ("static/abs_rel/all", "oracle/top1/all", "residual_flow/epe/all"))
    for name in ("gt_depth", "gt_pose", "gt_flow"):
        with pytest.raises(ValueError, match=f"no ground truth: Diagnostics.{name}"):
            diagnostic_metrics(dataclasses.replace(d, **{name: None}))
    with pytest.raises(ValueError, match="scaling"):
        diagnostic_metrics(d, scaling="mean")
    with pytest.raises(ValueError, match="occlusion_static must be 1 x 6 x 8"):
        diagnostic_metrics(dataclasses.replace(d, occlusion_static=torch.zeros(1, H, W, dtype=torch.bool)))


def test_to_grid_reads_the_pixel_on_the_grid_ray():
    x = torch.arange(H * W, dtype=torch.float32).view(1, 1, H, W)
    gx = to_grid(x, (h, w))
    assert gx.shape == (1, 1, h, w)
    assert gx[0, 0, 2, 3] == x[0, 0, 8, 12]  # grid (x=3, y=2) <- full-res (12, 8)


def test_format_table_and_json():
    m = diagnostic_metrics(make_diag(gt_dynamic_mask=torch.zeros(B, 1, H, W)), oracle=False)
    text = format_table(m)
    header = next(line for line in text.splitlines() if line.startswith("quantity"))
    assert header.split() == ["quantity", *REGIONS]
    assert "scale/median_scaled: 1.000" in text
    row = next(line for line in text.splitlines() if line.startswith("static/top1 "))
    assert row.split()[1:] == ["1.000", "1.000", "n/a", "1.000"]
    js = json.loads(json.dumps(to_jsonable(m), allow_nan=False))
    assert js["static/top1/moving"] is None and js["static/top1/all"] == 1.0


def test_real_tiny_model_forward():
    from tests.conftest import make_batch, model_config
    from dsdepth.model.model import DSDepth

    torch.manual_seed(0)
    cfg = model_config("tiny", height=64, width=64)
    model = DSDepth(cfg)
    batch = make_batch(cfg, batch_size=1, gt=True)
    with torch.no_grad():
        diag = model.eval()(batch, diagnostics=True).diagnostics
    assert diag.gt_pose is not None
    m = diagnostic_metrics(diag)
    # every key of the module's table, named here
    vol = [f"{v}/{q}/{r}" for v in ("static", "dynamic", "fused", "oracle", "oracle_dynamic")
           for q in ("abs_rel", "a1", "top1", "within2", "prob_true", "in_range", "occ_flagged",
                     "occ_flagged_off_border") for r in REGIONS]
    vol += [f"{v}/{q}/{r}" for v in ("static", "dynamic", "fused", "oracle", "oracle_dynamic")
            for q in ("occ_precision", "occ_recall") for r in ("all", "moving")]
    want = ([f"pixels/{g}/{r}" for g in ("image", "grid") for r in REGIONS]
            + ["scale/ratio", "scale/median_scaled", "bins/min", "bins/max"]
            + [f"{k}/{q}/{r}" for k in ("depth", "teacher") for q in ("abs_rel", "a1") for r in REGIONS] + vol
            + [f"residual_flow/{q}/{r}" for q in ("epe", "magnitude", "target_magnitude") for r in REGIONS]
            + [f"fusion/{q}_share/{r}" for q in ("static", "dynamic", "min", "sum") for r in REGIONS])
    assert sorted(m) == sorted(want) and len(m) == 236 and all(isinstance(v, float) for v in m.values())
    # the values the batch fixes: 64 x 64 pixels, a 16 x 16 grid, all valid (gt = 10 m), none moving or occluded
    assert [m[f"pixels/{g}/{r}"] for g in ("image", "grid") for r in REGIONS] == [4096, 4096, 0, 0, 256, 256, 0, 0]
    assert (m["bins/min"], m["bins/max"]) == pytest.approx((float(model.min_depth_bin), float(model.max_depth_bin)))
    depth = diag.depth[0, 0].double()
    ratio = 10.0 / depth.median().item() if depth.numel() % 2 else 10.0 / depth.flatten().sort().values[
        depth.numel() // 2 - 1:depth.numel() // 2 + 1].mean().item()  # numpy's median: the mean of the middle two
    assert m["scale/median_scaled"] == 1.0 and m["scale/ratio"] == pytest.approx(ratio, rel=1e-6)
    assert m["depth/abs_rel/all"] == pytest.approx(((depth * ratio).clamp(1e-3, 80) - 10).abs().mean().item() / 10,
                                                   rel=1e-6)
    # the static volume's top-1: its argmin (an exact 0 never wins) against the bin nearest 10 m (scaled bins)
    cost = diag.cost_static[0].double()
    idx = cost.masked_fill(cost == 0, 100.0).argmin(0)
    true_bin = (diag.depth_bins.double() * ratio - 10.0).abs().argmin()
    assert m["static/top1/all"] == pytest.approx((idx == true_bin).double().mean().item())
    assert m["static/within2/all"] == pytest.approx(((idx - true_bin).abs() <= 2).double().mean().item())
    assert m["static/within2/all"] > 0  # something to compare
    choice = diag.fusion_choice[0]
    for k, c in (("static", 0), ("dynamic", 1), ("min", 2)):
        assert m[f"fusion/{k}_share/all"] == pytest.approx((choice == c).double().mean().item()), k
    # the batch's truth has no moving and no occluded pixel: those regions are empty, the others not
    for k, v in m.items():
        if k.endswith(("/moving", "/occluded")) and not k.startswith("pixels/"):
            assert math.isnan(v), k
        if k.endswith("/all") and "occ_" not in k:
            assert math.isfinite(v), k
    model.train()
    rel = volume_reliance(model, batch)
    assert model.training  # the mode is put back
    assert rel["zero_motion/volume_observed"] == 0.0  # an all-zero pose leaves no cost volume
    for k in ("own_pose/abs_rel/all", "true_pose/abs_rel/all", "zero_motion/abs_rel/all",
              "true_pose/change/all", "zero_motion/change/all", "scale/ratio"):
        assert math.isfinite(rel[k]), k
    assert math.isnan(rel["true_pose/change/moving"])
    assert rel["zero_motion/change/all"] > 0.0  # removing the volume moves the depth
    # given the model's own pose as the "true" one (unscaled), the true-pose run is the own run; had the
    # batch's zero pose/-1 been used for the own run, the two would differ
    with torch.no_grad():
        own_pose = model.eval()(batch).poses[-1]
    same = volume_reliance(model, {**batch, "pose/-1": torch.eye(4).expand(1, 4, 4) * 0}, gt_pose=own_pose,
                           scaling="none")
    assert same["true_pose/change/all"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="no ground truth"):
        volume_reliance(model, {k: v for k, v in batch.items() if k != "gt_depth"})


def test_dynamic_ceiling_scores_the_rgb_volume_with_the_models_own_flow():
    """benchmarks/dynamic_ceiling.py: its "model's flow as the truth" Diagnostics has the model's residual
    flow as its true residual (EPE 0, the truth's magnitude = the prediction's), and the pooled table reads
    each row from its own dict."""
    from tests.benchmark_scripts import load_benchmark

    from dsdepth.evaluation.diagnostic_metrics import true_residual_flow
    from dsdepth.model.model import DSDepth
    from tests.conftest import make_batch, model_config

    dc = load_benchmark("dynamic_ceiling")
    d = make_diag()
    m = diagnostic_metrics(dc.with_model_flow_as_truth(d), oracle=False)
    assert m["residual_flow/epe/all"] == pytest.approx(0.0, abs=1e-5)
    assert m["residual_flow/target_magnitude/moving"] == pytest.approx(
        math.hypot(TRUE_RES[0] + RES_ERR[0], TRUE_RES[1] + RES_ERR[1]), rel=1e-5)
    assert diagnostic_metrics(d, oracle=False)["residual_flow/epe/moving"] == pytest.approx(math.hypot(*RES_ERR), rel=1e-5)
    valid = (d.gt_depth[:, 0] > 0)
    assert torch.allclose(true_residual_flow(dc.with_model_flow_as_truth(d), valid), d.residual_flow, atol=1e-5)

    torch.manual_seed(0)
    cfg = model_config("tiny", height=64, width=64)
    res = dc.ceiling(DSDepth(cfg), [make_batch(cfg, batch_size=1, gt=True)])
    res["m"]["oracle_dynamic/a1/static_visible"] = 0.123  # each row from its own dict
    text = dc.table(res)
    assert "| RGB, true motion + the model's residual flow | 0.123 |" in text
    assert f"| model: static volume | {res['t']['static/a1/static_visible']:.3f} |" in text


def test_pose_volume_mixes_the_two_motions_and_runs_the_model_under_each():
    """benchmarks/pose_volume.py: each hybrid takes the part it names from each motion, and the "true" run
    is the model's diagnostics under the given true pose."""
    from tests.benchmark_scripts import load_benchmark

    from dsdepth.model.geometry import transformation_from_parameters
    from dsdepth.model.model import DSDepth
    from tests.conftest import make_batch, model_config

    pv = load_benchmark("pose_volume")
    own = transformation_from_parameters(torch.tensor([[0.0, 0.01, 0.0]]), torch.tensor([[0.1, 0.0, -1.1]]))
    true = transformation_from_parameters(torch.tensor([[0.0, 0.0, 0.002]]), torch.tensor([[0.0, 0.0, -1.0]]))
    h = pv.hybrid_poses(own, true)
    assert torch.equal(h["own"], own) and torch.equal(h["true"], true)
    a = h["true direction, own length"]
    assert torch.equal(a[:, :3, :3], true[:, :3, :3]) and torch.allclose(a[:, :3, 3], -own[:, :3, 3].norm() * torch.tensor([[0.0, 0.0, 1.0]]))
    b = h["own direction, true length"]
    assert torch.equal(b[:, :3, :3], own[:, :3, :3]) and b[:, :3, 3].norm().item() == pytest.approx(1.0)
    assert torch.allclose(torch.nn.functional.normalize(b[:, :3, 3], dim=1), torch.nn.functional.normalize(own[:, :3, 3], dim=1))
    c = h["own rotation, true translation"]
    assert torch.equal(c[:, :3, :3], own[:, :3, :3]) and torch.equal(c[:, :3, 3], true[:, :3, 3])

    torch.manual_seed(0)
    cfg = model_config("tiny", height=64, width=64)
    model = DSDepth(cfg).eval()
    batch = make_batch(cfg, batch_size=1, gt=True)
    res = pv.score(model, [batch])
    with torch.no_grad():
        d = model({**batch, "pose/-1": batch["gt_pose/-1"]}, diagnostics=True, source_frames=[-1]).diagnostics
    ref = diagnostic_metrics(d, scaling="none")
    for k in ("static/a1/static_visible", "oracle/a1/static_visible", "dynamic/a1/moving"):
        assert res["true"][k] == pytest.approx(ref[k], nan_ok=True)
    assert "oracle/a1/static_visible" not in res["own"]  # the oracle (true motion) is scored once
    assert f"| true | {res['true']['static/a1/static_visible']:.3f} |" in pv.table(res)
