"""The paper-vs-authors switches (docs/FIDELITY.md) on hand-made inputs whose answers are known.
Inference parity with the authors' code as a whole is tests/test_parity_authors.py."""
from dataclasses import replace

import numpy as np
import pytest
import torch

from dsdepth.config import get_preset
from dsdepth.model.cost_volume import (CHOICE_MIN, CHOICE_SUM, CostForm, CostVolume, build_cost_volumes,
                                 complementary_volume, lowest_cost_index)
from dsdepth.model.geometry import normalised_to_pixels, warp_by_flow, warp_by_flow_w_normalised
from dsdepth.training.losses import (DSDepthLoss, adaptive_photometric_error, adaptive_photometric_error_authors,
                            flow_smoothness_authors, pyramid_distillation, pyramid_distillation_authors)
from dsdepth.model.model import DSDepth
from tests.conftest import make_batch, make_K


def _vol(cost, occluded_pixels):
    """A CostVolume with the given B x D x h x w cost, missing at every bin of the listed (b, y, x)."""
    missing = torch.zeros_like(cost, dtype=torch.bool)
    for b, y, x in occluded_pixels:
        missing[b, 0, y, x] = True
    return CostVolume(cost, missing)


def test_complementary_forms():
    s = torch.full((1, 3, 2, 2), 0.4)
    d = torch.full((1, 3, 2, 2), 0.1)
    s[0, 1] = 0.2
    static, dynamic = _vol(s, [(0, 0, 0)]), _vol(d, [(0, 0, 1), (0, 0, 0)])
    # pixel (0,0) occluded in both, (0,1) only in the dynamic volume, (1,*) in neither
    paper = complementary_volume(static, dynamic, "paper")
    assert paper.choice[0].tolist() == [[2, 0], [2, 2]]
    assert torch.equal(paper.cost[0, :, 0, 1], s[0, :, 0, 1])  # the visible static one kept (Eq. 7)
    assert torch.equal(paper.cost[0, :, 1, 0], torch.minimum(s, d)[0, :, 1, 0])
    authors = complementary_volume(static, dynamic, "authors")
    assert authors.choice[0].tolist() == [[CHOICE_MIN, CHOICE_SUM], [CHOICE_MIN, CHOICE_MIN]]
    # fed: min where both observed, the sum where exactly one, 0 where neither
    assert torch.equal(authors.fed[0, :, 1, 0], torch.minimum(s, d)[0, :, 1, 0])
    assert torch.allclose(authors.fed[0, :, 0, 1], (s + d)[0, :, 0, 1])
    assert (authors.fed[0, :, 0, 0] == 0).all()
    # the lowest-cost volume: min + sum where exactly one observes, min elsewhere
    assert torch.allclose(authors.cost[0, :, 0, 1], (torch.minimum(s, d) + s + d)[0, :, 0, 1])
    assert torch.equal(authors.cost[0, :, 0, 0], torch.minimum(s, d)[0, :, 0, 0])
    assert paper.confidence[0].tolist() == authors.confidence[0].tolist() == [[False, True], [True, True]]


def test_lowest_cost_index_never_picks_an_unobserved_zero():
    c = torch.tensor([0.0, 0.3, 0.2, 0.5]).view(1, 4, 1, 1)
    assert lowest_cost_index(c).item() == 2
    assert lowest_cost_index(torch.zeros(1, 4, 1, 1)).item() == 0


def test_authors_cost_form_shared_l1_halved_ssim_static_mask():
    g = torch.Generator().manual_seed(0)
    b, c, h, w = 1, 4, 10, 16
    cur, src = torch.rand(b, c, h, w, generator=g), torch.rand(b, c, h, w, generator=g)
    K, T = make_K(h, w), torch.eye(4).unsqueeze(0)
    T[0, 0, 3] = 0.3
    bins = torch.linspace(2.0, 10.0, 5)
    flow = torch.zeros(b, 2, h, w)
    flow[:, 0] = 3.0  # pushes some dynamic hypotheses past the right border
    paper_l1 = build_cost_volumes(cur, src, T, K, bins, [None, flow], CostForm("l1"))
    shared = build_cost_volumes(cur, src, T, K, bins, [None, flow], CostForm("l1", shared_l1=True))
    observed = ~paper_l1[0].missing & ~paper_l1[1].missing
    # the channel mean of an element-wise min is at most the min of the channel means (and below it here)
    expect = torch.minimum(paper_l1[0].cost, paper_l1[1].cost)
    assert (shared[0].cost[observed] <= expect[observed] + 1e-6).all()
    assert (shared[0].cost[observed] < expect[observed] - 1e-3).any()
    assert torch.equal(shared[0].cost[observed], shared[1].cost[observed])
    same = build_cost_volumes(cur, src, T, K, bins, [None, torch.zeros_like(flow)], CostForm("l1", shared_l1=True))
    assert torch.allclose(same[0].cost, paper_l1[0].cost)  # equal warps: the shared term is the own one
    ssim1 = build_cost_volumes(cur, src, T, K, bins, [None], CostForm("ssim"))[0]
    ssim_half = build_cost_volumes(cur, src, T, K, bins, [None], CostForm("ssim", ssim_scale=0.5))[0]
    assert torch.allclose(ssim_half.cost, ssim1.cost / 2)
    own = build_cost_volumes(cur, src, T, K, bins, [None, flow], CostForm("l1"))
    authors = build_cost_volumes(cur, src, T, K, bins, [None, flow], CostForm("l1", edge_mask="authors"))
    assert torch.equal(authors[0].missing, authors[1].missing)  # both volumes: the static locations' mask
    assert not torch.equal(own[0].missing, own[1].missing)
    assert authors[0].missing.sum() <= own[0].missing.sum()  # x <= w - 2 keeps one more column than w - 3


def test_zero_pose_means_no_cost_volume():
    cfg = replace(get_preset("authors-kitti").model, enc_widths=(8, 16, 16, 16), dec_widths=(4, 8, 8, 8, 8),
                  pose_dec_width=8, flow_conv=(8,) * 7, flow_up=(8,) * 7, num_depth_bins=8, height=64, width=64)
    torch.manual_seed(0)
    model = DSDepth(cfg).eval()
    batch = make_batch(cfg, 2)
    batch["pose/-1"] = torch.zeros(2, 4, 4)
    batch["pose/-1"][1] = torch.eye(4)
    batch["pose/-1"][1, 0, 3] = 0.2
    with torch.no_grad():
        d = model(batch, diagnostics=True).diagnostics
    assert (d.cost_static[0] == 0).all() and d.missing_static[0].all() and d.missing_dynamic[0].all()
    assert (d.cost_static[1] != 0).any() and not d.missing_static[1].all()
    # the authors' concat branch is not masked: the sample without a volume still gets ReLU(bias)
    bias = torch.relu(model.encoder.reduce[0].bias).view(-1, 1, 1)
    assert torch.allclose(d.fused_activation[0], bias.expand_as(d.fused_activation[0]), atol=1e-6)


def test_decoder_skip_and_cost_volume_grad():
    base = replace(get_preset("tiny").model, height=64, width=64, enc_widths=(8, 16, 16, 16),  # narrow: the paths
                   dec_widths=(4, 8, 8, 8, 8), pose_dec_width=8, flow_conv=(8,) * 7, flow_up=(8,) * 7,  # matter,
                   num_depth_bins=8)  # not the widths
    batch = make_batch(base, 1)
    grads = {}
    for skip in ("prematching", "postmatching"):
        for grad in (False, True):
            torch.manual_seed(0)
            model = DSDepth(replace(base, decoder_skip=skip, cost_volume_grad=grad)).train()
            seen = {}
            model.depth.register_forward_pre_hook(lambda m, i: seen.__setitem__("skip", i[0][1]))
            model.encoder.reduce_conv.register_forward_hook(lambda m, i, o: seen.__setitem__("post", o))
            model.encoder.layer1.register_forward_hook(
                lambda m, i, o: None if "pre" in seen else seen.__setitem__("pre", o))
            out = model(batch)
            assert seen["skip"] is (seen["pre"] if skip == "prematching" else seen["post"])
            out.depth.mean().backward()
            grads[skip, grad] = model.encoder.layer0[0].weight.grad.clone()
    for k, g in grads.items():  # layer 0 always learns from the depth (through layer 1 and the skips)
        assert torch.isfinite(g).all() and g.abs().sum() > 0, k
    for skip in ("prematching", "postmatching"):
        # with cost_volume_grad the gradient also reaches layer 0 through the volume: it differs
        assert not torch.allclose(grads[skip, False], grads[skip, True]), skip
    # the skip decides which features the decoder reads, so it changes layer 0's gradient too
    assert not torch.allclose(grads["prematching", False], grads["postmatching", False])


def test_flow_units_and_the_authors_warp():
    flow = torch.zeros(1, 2, 5, 9)
    flow[:, 0], flow[:, 1] = 0.5, -0.25
    px = normalised_to_pixels(flow)
    assert px[0, 0, 0, 0].item() == pytest.approx(0.5 * 8 / 2) and px[0, 1, 0, 0].item() == pytest.approx(-0.25 * 4 / 2)
    src = torch.arange(9.0).view(1, 1, 1, 9).expand(1, 1, 5, 9).contiguous()
    zero = torch.zeros(1, 2, 5, 9)
    assert torch.allclose(warp_by_flow(src, zero), src)
    # 2 / w normalisation: pixel x reads x (w - 1) / w
    got = warp_by_flow_w_normalised(src, zero)[0, 0, 0]
    assert torch.allclose(got, torch.arange(9.0) * 8 / 9, atol=1e-5)


def _ssim_by_hand(x, y, c1=0.01 ** 2, c2=0.03 ** 2):
    """Per-pixel, per-channel SSIM written out here (numpy, float64): 3 x 3 windows, the border
    reflected (Monodepth2's SSIM, which the paper's Eq. 8 uses)."""
    x, y = (np.pad(v.double().numpy(), ((0, 0), (0, 0), (1, 1), (1, 1)), mode="reflect") for v in (x, y))
    H, W = x.shape[-2] - 2, x.shape[-1] - 2
    box = lambda v: sum(v[..., i:i + H, j:j + W] for i in range(3) for j in range(3)) / 9
    mx, my = box(x), box(y)
    sx, sy, sxy = box(x * x) - mx ** 2, box(y * y) - my ** 2, box(x * y) - mx * my
    return (2 * mx * my + c1) * (2 * sxy + c2) / ((mx ** 2 + my ** 2 + c1) * (sx + sy + c2))


def test_apm_forms():
    g = torch.Generator().manual_seed(0)
    t, a, b = (torch.rand(1, 3, 8, 8, generator=g) for _ in range(3))
    b[..., :4] = t[..., :4] * 0.9 + 0.05  # the dynamic view matches better on the left, the static one elsewhere
    paper = adaptive_photometric_error(t, a, b).double().numpy()
    authors = adaptive_photometric_error_authors(t, a, b).double().numpy()
    sa, sb = _ssim_by_hand(a, t), _ssim_by_hand(b, t)
    ea, eb = (a - t).abs().double().numpy(), (b - t).abs().double().numpy()
    # the authors: alpha x the mean of both views' (1 - SSIM) / 2, (1 - alpha) x the channel mean of the min L1
    ds, dd = (np.clip((1 - s) / 2, 0, 1).mean(1, keepdims=True) for s in (sa, sb))
    np.testing.assert_allclose(authors, 0.85 * (ds + dd) / 2 + 0.15 * np.minimum(ea, eb).mean(1, keepdims=True),
                               atol=1e-5)
    # the paper (Eq. 08-090): alpha / 2 (1 - the better view's SSIM) + (1 - alpha) x the smaller L1, each
    # averaged over channels first
    best_ssim = np.maximum(sa.mean(1, keepdims=True), sb.mean(1, keepdims=True))
    small_l1 = np.minimum(ea.mean(1, keepdims=True), eb.mean(1, keepdims=True))
    np.testing.assert_allclose(paper, 0.85 / 2 * np.clip(1 - best_ssim, 0, 2) + 0.15 * small_l1, atol=1e-5)
    assert np.abs(paper - authors).max() > 1e-2
    same = adaptive_photometric_error_authors(t, a, a).double().numpy()
    np.testing.assert_allclose(same, 0.85 * ds + 0.15 * ea.mean(1, keepdims=True), atol=1e-5)


def test_pd_forms_and_flow_smoothness():
    disps = {0: torch.full((1, 1, 8, 8), 0.5, requires_grad=True), 1: torch.full((1, 1, 4, 4), 0.3),
             2: torch.full((1, 1, 2, 2), 0.5), 3: torch.full((1, 1, 1, 1), 0.5)}
    # paper: (|0.2| + 0.1)^0.4 + 2 * 0.1^0.4, target detached
    assert pyramid_distillation(disps).item() == pytest.approx(0.3 ** 0.4 + 2 * 0.1 ** 0.4, rel=1e-5)
    authors = pyramid_distillation_authors(disps)
    assert authors.item() == pytest.approx(0.001 * (0.21 ** 0.4 + 2 * 0.01 ** 0.4) / 4, rel=1e-5)
    authors.backward()
    assert disps[0].grad is not None and disps[0].grad.abs().sum() > 0  # their D_0 is not detached
    f = torch.zeros(1, 2, 4, 6)
    f[:, 0] = torch.arange(6.0) * 0.1
    assert flow_smoothness_authors(f).item() == pytest.approx(0.05, rel=1e-5)  # (0.1 + 0) / 2 channels


def test_presets_pick_their_forms():
    paper, authors, tiny = get_preset("paper-kitti"), get_preset("authors-kitti"), get_preset("tiny")
    for c in (paper, tiny):
        m = c.model
        assert (m.cost_ssim_term, m.cost_l1_term, m.cost_edge_mask, m.fusion_form) == ("paper", "own", "own", "paper")
        assert c.loss.apm_form == "paper" and m.flow_input_train == "authors_eval"
    m = authors.model
    assert (m.cost_ssim_term, m.cost_l1_term, m.cost_edge_mask, m.fusion_form) == ("authors", "shared_min",
                                                                                  "authors", "authors")
    assert m.flow_input == "authors_eval" and m.flow_input_train == "authors_train"
    assert authors.loss.apm_form == "authors" and not authors.loss.pyramid_distillation
    # the training layout is used in train mode, the evaluation layout otherwise
    model = DSDepth(replace(m, height=64, width=64, enc_widths=(8, 16, 16, 16), dec_widths=(4, 8, 8, 8, 8),
                            pose_dec_width=8, flow_conv=(8,) * 7, flow_up=(8,) * 7, num_depth_bins=8))
    assert model.train().flow_input_layout() == "authors_train" and model.eval().flow_input_layout() == "authors_eval"


def test_authors_loss_runs_every_scale_and_trains():
    cfg = get_preset("authors-kitti")
    model_cfg = replace(cfg.model, height=64, width=64, enc_widths=(8, 16, 16, 16), dec_widths=(4, 8, 8, 8, 8),
                        pose_dec_width=8, flow_conv=(8,) * 7, flow_up=(8,) * 7, num_depth_bins=8)
    torch.manual_seed(0)
    model = DSDepth(model_cfg).train()
    batch = make_batch(model_cfg, 2)
    out = model(batch)
    loss_fn = DSDepthLoss(cfg.loss, model_cfg.fusion)
    assert loss_fn.multi_scales(out.disp) == [0, 1, 2, 3]
    L = loss_fn(batch, out)
    assert "pyramid_distillation" not in L and "flow_smoothness" in L
    L["total"].backward()
    # the authors' flow-net input keeps its gradient: the multi-frame loss reaches the pose net
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in model.pose.parameters())
