"""Losses of the paper's Sec. Loss Function against small hand-computed cases (dsdepth/training/losses.py)."""
import math
from dataclasses import replace

import pytest
import torch

from dsdepth.config import LossConfig
from dsdepth.training.losses import (DSDepthLoss, adaptive_photometric_error, consistency_loss, edge_aware_smoothness,
                            flow_smoothness, min_reprojection_with_automask, pyramid_distillation,
                            reprojection_error, robust_penalty, ssim_map)
from dsdepth.model.networks.decoders import disp_to_depth
from dsdepth.model.outputs import Outputs

C1 = 0.01 ** 2


def const(v, h=6, w=7, c=3):
    return torch.full((1, c, h, w), float(v))


def ssim_const(a, b):
    """SSIM of two constant images: variances and covariance are 0, so the contrast-structure factor
    is C2 / C2 = 1 and SSIM = (2 a b + C1) / (a^2 + b^2 + C1)."""
    return (2 * a * b + C1) / (a * a + b * b + C1)


def test_reprojection_error_identical_is_zero():
    x = torch.rand(2, 3, 8, 9, generator=torch.Generator().manual_seed(0))
    assert reprojection_error(x, x).abs().max().item() < 1e-6
    assert reprojection_error(x, x).shape == (2, 1, 8, 9)


def test_reprojection_error_constant_offset_hand_computed():
    # a = 0.25, b = 0.5: SSIM = (0.25 + 1e-4) / (0.0625 + 0.25 + 1e-4) = 0.2501 / 0.3126 = 0.800064
    # -> 0.85 * (1 - 0.800064) / 2 + 0.15 * 0.25 = 0.084973 + 0.0375 = 0.122473 (not just 0.15 * c:
    # the SSIM luminance term sees the offset)
    assert ssim_map(const(0.25), const(0.5)).mean().item() == pytest.approx(0.2501 / 0.3126, abs=1e-5)
    err = reprojection_error(const(0.25), const(0.5))
    assert torch.allclose(err, torch.full_like(err, 0.1224728), atol=1e-5)


def test_ssim_map_and_its_gradient_equal_avg_pool_reference():
    # ssim_map uses separable shifted sums with a hand-written backward; the reference is Monodepth2's
    # formulation with avg_pool2d and autograd
    import torch.nn.functional as F

    def reference(x, y):
        x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
        mx, my = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
        sx = F.avg_pool2d(x * x, 3, 1) - mx ** 2
        sy = F.avg_pool2d(y * y, 3, 1) - my ** 2
        sxy = F.avg_pool2d(x * y, 3, 1) - mx * my
        return (2 * mx * my + C1) * (2 * sxy + 0.03 ** 2) / ((mx ** 2 + my ** 2 + C1) * (sx + sy + 0.03 ** 2))

    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 3, 9, 11, generator=g, dtype=torch.float64, requires_grad=True)
    y = torch.rand(2, 3, 9, 11, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.allclose(ssim_map(x, y), reference(x, y), atol=1e-12)
    w = torch.rand(2, 3, 9, 11, generator=g, dtype=torch.float64)
    got = torch.autograd.grad((ssim_map(x, y) * w).sum(), (x, y))
    want = torch.autograd.grad((reference(x, y) * w).sum(), (x, y))
    assert got[0].abs().sum() > 0
    for a, b in zip(got, want):
        assert torch.allclose(a, b, atol=1e-10)
    assert torch.autograd.gradcheck(ssim_map, (x[:1, :1, :6, :7].detach().requires_grad_(),
                                               y[:1, :1, :6, :7].detach().requires_grad_()))


def test_apm_takes_max_ssim_and_min_l1():
    target, A, B = const(0.5), const(0.3), const(0.75)
    # A: L1 0.20, SSIM (0.3 + C1) / (0.34 + C1)    = 0.882388  -> A wins L1
    # B: L1 0.25, SSIM (0.75 + C1) / (0.8125 + C1) = 0.923086  -> B wins SSIM
    sA, sB = ssim_const(0.3, 0.5), ssim_const(0.75, 0.5)
    assert sB > sA
    expected = 0.85 / 2 * (1 - sB) + 0.15 * 0.2  # = 0.0626883, below both single-view errors
    apm = adaptive_photometric_error(target, A, B)
    assert apm.shape == (1, 1, 6, 7)
    assert torch.allclose(apm, torch.full_like(apm, expected), atol=1e-5)
    assert expected == pytest.approx(0.0626883, abs=1e-6)
    assert apm.max() < reprojection_error(A, target).min() - 0.005
    assert apm.max() < reprojection_error(B, target).min() - 0.005
    # symmetric in the two views
    assert torch.allclose(adaptive_photometric_error(target, B, A), apm)


def test_apm_per_pixel_combination():
    # left half: A is the perfect view; right half: B is. APM is 0 everywhere except near the seam.
    g = torch.Generator().manual_seed(0)
    target = torch.rand(1, 3, 8, 12, generator=g)
    A, B = target.clone(), target.clone()
    A[..., 6:] += 0.3
    B[..., :6] -= 0.3
    apm = adaptive_photometric_error(target, A, B)
    assert apm[..., :5].abs().max() < 1e-5 and apm[..., 7:].abs().max() < 1e-5
    assert reprojection_error(A, target)[..., 7:].min() > 0.04


def test_automask_drops_pixels_where_the_unwarped_source_is_better():
    # pixel 0: warped 0.1 < unwarped 0.3 -> kept; pixel 1: warped 0.5 > unwarped 0.2 -> dropped
    err = torch.tensor([0.1, 0.5]).view(1, 1, 1, 2)
    ident = torch.tensor([0.3, 0.2]).view(1, 1, 1, 2)
    assert min_reprojection_with_automask([err], [ident]).item() == pytest.approx(0.1, abs=1e-6)
    # without auto-masking: the plain mean
    assert min_reprojection_with_automask([err], None).item() == pytest.approx(0.3, abs=1e-6)
    # two sources: per-pixel min over them (0.1, 0.15), all beat their identity errors
    err2 = torch.tensor([0.4, 0.15]).view(1, 1, 1, 2)
    ident2 = torch.tensor([0.9, 0.9]).view(1, 1, 1, 2)
    assert min_reprojection_with_automask([err, err2], [ident2, ident2]).item() == pytest.approx(0.125, abs=1e-6)
    # an extra mask restricts the pixels further
    m = torch.tensor([0.0, 1.0]).view(1, 1, 1, 2)
    assert min_reprojection_with_automask([err, err2], [ident2, ident2], m).item() == pytest.approx(0.15, abs=1e-6)
    # a static camera (source == target) is masked out entirely
    assert min_reprojection_with_automask([err], [torch.zeros_like(err)]).item() == 0.0


def test_edge_aware_smoothness_constant_and_ramp():
    img = torch.rand(1, 3, 5, 4, generator=torch.Generator().manual_seed(0))
    assert edge_aware_smoothness(torch.full((1, 1, 5, 4), 0.3), img).item() == pytest.approx(0.0, abs=1e-7)
    # ramp d = x + 1 over 4 columns: mean 2.5, so |dx (d / 2.5)| = 0.4 and dy = 0.
    ramp = (torch.arange(4.0) + 1).view(1, 1, 1, 4).expand(1, 1, 5, 4)
    assert edge_aware_smoothness(ramp, torch.zeros(1, 3, 5, 4)).item() == pytest.approx(0.4, abs=1e-5)
    # an image step of 1 between columns 1 and 2 weighs that gradient by e^-1: 0.4 (2 + e^-1) / 3
    step = torch.zeros(1, 3, 5, 4)
    step[..., 2:] = 1.0
    assert edge_aware_smoothness(ramp, step).item() == pytest.approx(0.4 * (2 + math.exp(-1)) / 3, abs=1e-5)
    # scale invariant (mean-normalised disparity)
    assert edge_aware_smoothness(3 * ramp, step).item() == pytest.approx(0.4 * (2 + math.exp(-1)) / 3, abs=1e-5)


def test_robust_penalty_values():
    x = torch.tensor([0.0, -0.9, 3.1])
    # (|x| + 0.1)^0.4: 0.1^0.4 = 0.398107, 1^0.4 = 1, 3.2^0.4 = 1.592429
    assert robust_penalty(x).tolist() == pytest.approx([0.398107, 1.0, 1.592429], abs=1e-5)


def test_pyramid_distillation_equal_scales_and_gradients():
    disps = {s: torch.full((1, 1, 16 >> s, 32 >> s), 0.4, requires_grad=True) for s in range(4)}
    loss = pyramid_distillation(disps)
    # three coarser scales, each mean F(0) = 0.1^0.4
    assert loss.item() == pytest.approx(3 * 0.1 ** 0.4, abs=1e-5)
    # gradients (away from |x| = 0, where d|x|/dx = 0): the coarse scales only
    disps = {s: torch.full((1, 1, 16 >> s, 32 >> s), 0.4 + 0.1 * s, requires_grad=True) for s in range(4)}
    pyramid_distillation(disps).backward()
    assert disps[0].grad is None  # the full-resolution disparity is a (detached) pseudo-label
    assert all(disps[s].grad is not None and (disps[s].grad > 0).all() for s in (1, 2, 3))
    # one coarse scale off by 0.9 everywhere: that term becomes F(0.9) = 1
    disps = {s: torch.full((1, 1, 16 >> s, 32 >> s), 0.05) for s in range(4)}
    disps[2] = disps[2] + 0.9
    assert pyramid_distillation(disps).item() == pytest.approx(2 * 0.1 ** 0.4 + 1.0, abs=1e-5)


def test_consistency_loss_uses_only_masked_out_pixels():
    depth = torch.tensor([[[[1.0, 5.0, 9.0, 2.0]]]], requires_grad=True)
    mono = torch.tensor([[[[100.0, 3.0, 7.0, 50.0]]]], requires_grad=True)
    mask = torch.tensor([[[[1.0, 0.0, 0.0, 1.0]]]])  # 1 = trusted multi-frame depth: no teacher loss there
    loss = consistency_loss(depth, mono, mask)
    # ManyDepth's mean over all 4 pixels of the masked L1: (0 + |5 - 3| + |9 - 7| + 0) / 4
    assert loss.item() == pytest.approx(1.0)
    loss.backward()
    assert mono.grad is None  # the teacher is not pulled towards the student
    assert depth.grad[0, 0, 0].tolist() == pytest.approx([0.0, 0.25, 0.25, 0.0])
    assert consistency_loss(depth, mono, torch.ones_like(mask)).item() == 0.0


def test_flow_smoothness_constant_and_ramp():
    img = torch.rand(1, 3, 4, 8, generator=torch.Generator().manual_seed(0))
    assert flow_smoothness(torch.full((1, 2, 4, 8), 3.0), img).item() == pytest.approx(0.0, abs=1e-7)
    # x-flow = column index (normalised units): dx = 1 on channel 0, 0 on channel 1 -> channel mean 0.5
    ramp = torch.zeros(1, 2, 4, 8)
    ramp[:, 0] = torch.arange(8.0)
    assert flow_smoothness(ramp, torch.zeros(1, 3, 4, 8)).item() == pytest.approx(0.5, abs=1e-6)


# ---------------------------------------------------------------------------------- DSDepthLoss

H, W = 32, 64


def fake_outputs(batch, seed=0, flow_px=1.5):
    """Outputs with learnable-looking tensors (leaves that require grad) in the shapes of `outputs.py`."""
    g = torch.Generator().manual_seed(seed)
    b = batch["color/0"].shape[0]

    def disps():
        return {s: torch.sigmoid(torch.randn(b, 1, H >> s, W >> s, generator=g)).requires_grad_() for s in range(4)}

    disp, mono = disps(), disps()
    T = torch.eye(4).repeat(b, 1, 1)
    T[:, 0, 3] = 0.05
    flows = {f: {s: (flow_px * torch.randn(b, 2, H >> s, W >> s, generator=g)).requires_grad_() for s in range(4)}
             for f in (-1, 1)}
    cm = torch.ones(b, 1, H, W)
    cm[..., : H // 2, :] = 0
    return Outputs(disp=disp, depth=disp_to_depth(disp[0])[1], mono_disp=mono, mono_depth=disp_to_depth(mono[0])[1],
                   residual_flow=flows, poses={-1: T, 1: T.clone()}, consistency_mask=cm,
                   augmentation_mask=torch.zeros(b, 1, 1, 1))


@pytest.fixture
def batch():
    from tests.conftest import make_batch, model_config
    return make_batch(model_config("tiny", height=H, width=W), 2)


def test_dsdepth_loss_finite_and_total_is_the_sum(batch):
    out = fake_outputs(batch)
    L = DSDepthLoss(LossConfig())(batch, out)
    expected = {"photometric", "smoothness", "consistency", "pyramid_distillation", "teacher_photometric",
                "teacher_smoothness", "flow_smoothness", "total"}
    assert set(L) == expected
    assert all(torch.isfinite(v) and v.dim() == 0 for v in L.values())
    assert L["total"].item() == pytest.approx(sum(v.item() for k, v in L.items() if k != "total"), rel=1e-6)
    assert all(L[k] > 0 for k in expected)
    L["total"].backward()
    assert out.residual_flow[-1][0].grad.abs().sum() > 0  # the flow gets gradients from APM + smoothness
    assert out.mono_disp[0].grad.abs().sum() > 0


@pytest.mark.parametrize("switch, value, gone", [
    ("pyramid_distillation", False, "pyramid_distillation"),
    ("consistency", False, "consistency"),
    ("flow_smoothness", 0.0, "flow_smoothness"),
    ("teacher", False, "teacher_photometric"),
])
def test_each_switch_removes_its_term(batch, switch, value, gone):
    L = DSDepthLoss(replace(LossConfig(), **{switch: value}))(batch, fake_outputs(batch))
    assert gone not in L
    assert all(torch.isfinite(v) for v in L.values())
    if switch == "teacher":
        assert "teacher_smoothness" not in L


def test_smoothness_weight_zero_and_scaling(batch):
    out = fake_outputs(batch)
    assert DSDepthLoss(replace(LossConfig(), smoothness=0.0))(batch, out)["smoothness"].item() == 0.0
    a = DSDepthLoss(replace(LossConfig(), smoothness=1e-3))(batch, out)["smoothness"].item()
    b = DSDepthLoss(replace(LossConfig(), smoothness=2e-3))(batch, out)["smoothness"].item()
    assert b == pytest.approx(2 * a, rel=1e-5) and a > 0


def test_apm_switch_uses_the_dynamic_view_alone(batch):
    out = fake_outputs(batch, flow_px=3.0)
    on = DSDepthLoss(replace(LossConfig(), automask=False, consistency=False))(batch, out)["photometric"]
    off = DSDepthLoss(replace(LossConfig(), automask=False, consistency=False, apm=False))(batch, out)["photometric"]
    assert on < off  # APM combines the best of both views per pixel, so it can only be lower
    # with zero residual flow the dynamic and static views coincide: APM = plain reprojection
    for f in out.residual_flow:
        out.residual_flow[f] = {s: torch.zeros_like(v) for s, v in out.residual_flow[f].items()}
    on = DSDepthLoss(replace(LossConfig(), automask=False))(batch, out)["photometric"]
    off = DSDepthLoss(replace(LossConfig(), automask=False, apm=False))(batch, out)["photometric"]
    assert on.item() == pytest.approx(off.item(), rel=1e-5)


def test_automask_switch_on_a_static_camera(batch):
    # every source equals the current frame (static camera) but the pose moves: the unwarped source
    # beats every warp, so auto-masking drops every pixel of the teacher's loss. The multi-frame net is
    # not auto-masked (ManyDepth: its consistency and augmentation masks replace auto-masking).
    static = dict(batch)
    for f in (-1, 1):
        static[f"color/{f}"] = batch["color/0"]
    out = fake_outputs(static)
    on = DSDepthLoss(LossConfig())(static, out)
    off = DSDepthLoss(replace(LossConfig(), automask=False))(static, out)
    assert on["teacher_photometric"].item() == 0.0 and off["teacher_photometric"] > 1e-3
    assert on["photometric"] > 1e-3
    assert on["photometric"].item() == pytest.approx(off["photometric"].item(), rel=1e-6)


def test_multi_frame_loss_does_not_train_the_pose_net(batch):
    out = fake_outputs(batch)
    for f in out.poses:
        out.poses[f].requires_grad_()
    L = DSDepthLoss(LossConfig())(batch, out)
    multi = torch.autograd.grad(L["photometric"], list(out.poses.values()), retain_graph=True, allow_unused=True)
    assert all(g is None for g in multi)
    teacher = torch.autograd.grad(L["teacher_photometric"], list(out.poses.values()), allow_unused=True)
    assert all(g is not None and g.abs().sum() > 0 for g in teacher)


def test_augmentation_and_consistency_masks_remove_pixels(batch):
    out = fake_outputs(batch)
    cfg = replace(LossConfig(), automask=False)
    full = DSDepthLoss(cfg)(batch, out)["photometric"]
    cons = DSDepthLoss(cfg)(batch, out)["consistency"]
    # consistency_mask trusts the lower half: the loss is the mean over all pixels of the upper half's L1
    l1 = (out.depth - out.mono_depth).abs()
    assert cons.item() == pytest.approx((l1[..., : H // 2, :].sum() / l1.numel()).item(), rel=1e-5)
    out.augmentation_mask = torch.ones(2, 1, 1, 1)  # both samples augmented: no multi-frame photometric loss
    L = DSDepthLoss(cfg)(batch, out)
    assert L["photometric"].item() == 0.0
    assert L["consistency"].item() == pytest.approx(l1.mean().item(), rel=1e-5)  # ... but consistency everywhere
    out.augmentation_mask = torch.zeros(2, 1, 1, 1)
    out.consistency_mask = torch.zeros(2, 1, H, W)  # nothing trusted: only the consistency loss remains
    assert DSDepthLoss(cfg)(batch, out)["photometric"].item() == 0.0
    assert full > 0


def test_teacher_motion_mask_leaves_out_the_pixels_of_long_residual_flow(batch):
    from dsdepth.training.losses import residual_motion_mask
    out = fake_outputs(batch, flow_px=0.0)
    for f in out.residual_flow:  # a "moving object": 4 px of residual flow in the left quarter, frame -1 only
        out.residual_flow[f] = {s: torch.zeros_like(v) for s, v in out.residual_flow[f].items()}
    out.residual_flow[-1][0] = out.residual_flow[-1][0].detach().clone()
    out.residual_flow[-1][0][:, 0, :, : W // 4] = 4.0 / ((W - 1) / 2.0)  # normalised units
    keep = residual_motion_mask(out.residual_flow, (H, W), 2.0)
    assert keep.shape == (2, 1, H, W) and keep[..., : W // 4].sum() == 0 and keep[..., W // 4:].min() == 1
    assert residual_motion_mask(out.residual_flow, (H, W), 5.0).min() == 1  # shorter than 5 px: kept
    cfg = replace(LossConfig(), automask=False)
    plain = DSDepthLoss(cfg)(batch, out)
    masked = DSDepthLoss(replace(cfg, teacher_motion_mask_px=2.0))(batch, out)
    # the teacher's loss is the mean over the kept pixels; the multi-frame net's is untouched
    assert masked["photometric"].item() == plain["photometric"].item()
    assert masked["teacher_photometric"].item() != pytest.approx(plain["teacher_photometric"].item(), rel=1e-4)
    g = torch.autograd.grad(masked["teacher_photometric"], out.mono_disp[0])[0]
    # (the teacher's disparity is upsampled bilinearly, so the rim column next to the mask may still feel it)
    assert g[..., : W // 4 - 1].abs().sum() == 0 and g[..., W // 4 + 1:].abs().sum() > 0


def test_pose_supervision_loss():
    from dsdepth.training.losses import pose_supervision_loss

    gt = torch.eye(4).repeat(2, 1, 1)
    gt[:, 2, 3] = 1.5  # 1.5 m forward
    T = gt.clone().requires_grad_()
    batch = {"gt_pose/-1": gt}
    assert pose_supervision_loss({-1: T}, batch).item() == 0.0
    off = gt.clone()
    off[:, 0, 3] += 1.5  # as far sideways as forward: 45 degrees off
    off.requires_grad_()
    loss = pose_supervision_loss({-1: off}, batch)
    assert loss.item() == pytest.approx(2 ** -0.5 + (1 - 2 ** -0.5))  # |x| + |z - 1| of the unit vectors
    scaled = gt.clone()
    scaled[:, 2, 3] = 0.01  # the right direction at the network's own scale costs nothing
    assert pose_supervision_loss({-1: scaled.requires_grad_()}, batch).item() == pytest.approx(0.0, abs=1e-6)
    loss.backward()
    assert off.grad[:, 0, 3].abs().sum() > 0
    assert pose_supervision_loss({-1: off}, {}) is None  # no ground truth: no term
    assert pose_supervision_loss({-1: off}, {**batch, "pose/-1": gt}) is None  # a given pose is not learnt


def test_pose_supervision_weighs_its_rotation_term():
    from dsdepth.model.geometry import transformation_from_parameters
    from dsdepth.training.losses import pose_supervision_loss

    gt = torch.eye(4).unsqueeze(0)
    gt[0, 2, 3] = 1.0
    T = transformation_from_parameters(torch.tensor([[0.0, 1e-3, 0.0]]), torch.tensor([[0.0, 0.0, 1.1]]))
    batch = {"gt_pose/-1": gt}
    trans, rot = 0.1, (T[0, :3, :3] - gt[0, :3, :3]).abs().sum().item()  # 0.1 m; 2 sin(1e-3) + (1 - cos)
    for w in (0.0, 1.0, 100.0):
        loss = pose_supervision_loss({-1: T.clone().requires_grad_()}, batch, "metres", rotation_weight=w)
        assert loss.item() == pytest.approx(trans + w * rot, rel=1e-4)
    assert rot == pytest.approx(2e-3, rel=1e-3)  # 1/50 of the translation's term at weight 1


def test_pose_supervision_in_metres_turns_a_backward_pose_round():
    # the direction-only term has no gradient at the antiparallel pose; the metric one pulls it through
    from dsdepth.training.losses import pose_supervision_loss

    T = torch.eye(4).unsqueeze(0)
    T[0, 2, 3] = -1.0
    gt = torch.eye(4).unsqueeze(0)
    gt[0, 2, 3] = 1.0
    grads = {}
    for mode in ("direction", "metres"):
        t = T.clone().requires_grad_(True)
        pose_supervision_loss({-1: t}, {"gt_pose/-1": gt}, mode).backward()
        grads[mode] = t.grad[0, 2, 3].item()
    assert grads["direction"] == 0.0 and grads["metres"] < 0  # descent moves t_z up, towards +1
    with pytest.raises(ValueError, match="direction"):
        pose_supervision_loss({-1: T.clone().requires_grad_(True)}, {"gt_pose/-1": gt}, "sideways")


def test_loss_balance_measures_each_terms_gradient_on_the_depth_decoder():
    """benchmarks/loss_balance.py: the consistency term's gradient on the multi-frame depth decoder
    follows its weight (x2 weight, x2 norm; weight 0, none), the photometric term's does not, and the
    inconsistent share is that of the loss's own mask."""
    from tests.benchmark_scripts import load_benchmark

    from dsdepth.config import get_preset
    from dsdepth.model.model import DSDepth
    from tests.conftest import make_batch, model_config

    lb = load_benchmark("loss_balance")
    cfg = get_preset("tiny")
    cfg.model = model_config("tiny", height=64, width=64)
    torch.manual_seed(0)
    model = DSDepth(cfg.model).train()
    batch = make_batch(cfg.model, 2)

    def run(weight):
        cfg.loss.consistency_weight = weight
        return lb.balance(model, cfg, [batch])

    a, b, zero = run(0.05), run(0.1), run(0.0)
    assert b["consistency"]["grad"][0] == pytest.approx(2 * a["consistency"]["grad"][0], rel=1e-4)
    assert b["photometric"]["grad"][0] == pytest.approx(a["photometric"]["grad"][0], rel=1e-4)
    assert zero["consistency"]["grad"][0] == 0.0 and a["consistency"]["grad"][0] > 0
    assert 0.0 < a["inconsistent"][0] <= 1.0
    assert "| consistency |" in lb.table(a)
    # the consistent share per region: the mask's mean over the truth's moving / static pixels of the items
    # matching augmentation left alone (here none is augmented)
    batch["gt_depth"] = torch.full((2, 1, 64, 64), 10.0)
    batch["gt_dynamic_mask"] = torch.zeros(2, 1, 64, 64)
    batch["gt_dynamic_mask"][..., :32] = 1.0
    cfg.train.matching_augmentation = False
    r = lb.balance(model, cfg, [batch])
    with torch.no_grad():
        mask = model(batch).consistency_mask
    assert r["consistent_moving"][0] / r["consistent_moving"][1] == pytest.approx(float(mask[..., :32].mean()), abs=1e-6)
    assert r["consistent_static"][0] / r["consistent_static"][1] == pytest.approx(float(mask[..., 32:].mean()), abs=1e-6)
    assert "moving pixels " in lb.table(r)


def test_pose_pretraining_loss_adds_the_weighted_direction_term():
    # `dsviz pretrain pose`'s direction_weight: w x |t/|t| - t_gt/|t_gt||_1 on top of the metric terms
    from types import SimpleNamespace

    from dsdepth.training.pretrain import pose_loss

    gt = torch.eye(4).unsqueeze(0)
    gt[0, 2, 3] = 1.0
    T = gt.clone()
    T[0, 0, 3], T[0, 2, 3] = 2 ** -0.5, 2 ** -0.5  # the true length, 45 degrees sideways
    model = SimpleNamespace(predict_pose=lambda cur, src, f: T.clone().requires_grad_())
    batch = {"color_aug/0": None, "color_aug/-1": None, "color_aug/1": None, "gt_pose/-1": gt, "gt_pose/1": gt}
    base, _ = pose_loss(model, batch, rotation_weight=1.0)
    assert base.item() == pytest.approx(2 ** -0.5 + (1 - 2 ** -0.5), rel=1e-5)  # |t - t_gt|_1; length exact
    direction = 2 ** -0.5 + (1 - 2 ** -0.5)  # the unit vectors' L1, as in pose_supervision_loss's test
    for w in (0.0, 3.0):
        loss, _ = pose_loss(model, batch, rotation_weight=1.0, direction_weight=w)
        assert loss.item() == pytest.approx(base.item() + w * direction, rel=1e-5)
