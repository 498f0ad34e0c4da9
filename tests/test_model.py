"""DSDepth forward/backward, Diagnostics contract, pose injection, freezing, adaptive bins and
matching augmentation (dsdepth/model/model.py). Small inputs (64 x 64 / 64 x 128) keep the CPU time low;
the networks are the same as at full size."""
from dataclasses import replace

import pytest
import torch

from tests.conftest import make_batch, model_config, moving_block_batch
from dsdepth.config import LossConfig, get_preset
from dsdepth.model.cost_volume import build_cost_volumes
from dsdepth.training.losses import DSDepthLoss
from dsdepth.model.model import DSDepth
from dsdepth.model.networks.matching_encoder import FUSION_MODES
from dsdepth.model.outputs import DIAGNOSTIC_FIELDS

UNUSED = (".fc.",)  # torchvision's classifier, kept only so that ImageNet/official files load strictly


def build(preset="tiny", seed=0, **overrides):
    torch.manual_seed(seed)
    return DSDepth(model_config(preset, **overrides))


def grad_report(model):
    none = [n for n, p in model.named_parameters() if not any(u in n for u in UNUSED)
            and (p.grad is None or p.grad.abs().sum() == 0)]
    return none


def photometric_grads(model, loss):
    """Which learnable parts the multi-frame photometric (APM) loss alone reaches."""
    names = [n for n, p in model.named_parameters() if n.startswith(("flow.", "encoder.reduce."))]
    params = [p for n, p in model.named_parameters() if n in names]
    grads = torch.autograd.grad(loss["photometric"], params, retain_graph=True, allow_unused=True)
    return {n: (g is not None and g.abs().sum().item() > 0) for n, g in zip(names, grads)}


@pytest.mark.parametrize("preset, overrides, b", [
    ("tiny", {}, 1),                                  # the tiny preset at its own 256 x 96
    ("tiny", dict(flow_correlation=2), 1),            # ... with the flow net's correlation volume
    ("tiny", dict(flow_block_match=2), 1),            # ... with the flow net's block match (its gates start at 0)
    ("tiny", dict(flow_block_match=2, flow_match_gate=True), 1),  # ... its gates reading the match too
    ("paper-kitti", dict(height=64, width=64), 1),    # the paper's networks, reduced input
])
def test_forward_backward_every_parameter_learns(preset, overrides, b):
    model = build(preset, **overrides).train()
    batch = make_batch(model.cfg, b)
    out = model(batch)
    loss_cfg = get_preset(preset).loss
    if preset == "tiny":
        # at initialisation the teacher predicts ~0.2 while the tiny preset's bins start at 1..40, so the
        # consistency mask rejects every pixel; switch it off to see where the APM loss reaches
        loss_cfg = replace(loss_cfg, consistency=False)
    L = DSDepthLoss(loss_cfg, model.cfg.fusion)(batch, out)
    assert all(torch.isfinite(v) for v in L.values()), L
    assert L["photometric"] > 0
    reached = photometric_grads(model, L)
    assert reached and all(reached.values()), [n for n, ok in reached.items() if not ok]
    L["total"].backward()
    assert grad_report(model) == []
    assert out.depth.shape == (b, 1, model.cfg.height, model.cfg.width)
    assert set(out.disp) == {0, 1, 2, 3} and set(out.poses) == {-1, 1}


def resnet18_parameters(widths, in_channels=3, classes=1000):
    """Parameters of torchvision's ResNet-18 layout with stage widths `widths` (7x7 stem, two BasicBlocks
    per stage, a 1x1 downsample where the width changes, batch norms with weight and bias, the classifier)."""
    conv = lambda i, o, k: i * o * k * k
    n = conv(in_channels, widths[0], 7) + 2 * widths[0]
    prev = widths[0]
    for w in widths:
        for block in range(2):
            i = prev if block == 0 else w
            n += conv(i, w, 3) + 2 * w + conv(w, w, 3) + 2 * w
            if block == 0 and i != w:
                n += conv(i, w, 1) + 2 * w
        prev = w
    return n + widths[-1] * classes + classes


def test_tiny_preset_is_small():
    model = build("tiny")
    part = lambda m: sum(p.numel() for p in m.parameters())
    widths = model.cfg.enc_widths
    assert widths == (16, 32, 64, 128)
    # the teacher's encoder is a ResNet-18 at the tiny widths; the pose encoder, at twice them, takes the two
    # frames stacked
    assert part(model.mono_encoder) == resnet18_parameters(widths) == 831096
    assert model.cfg.pose_enc_widths == tuple(2 * w for w in widths)
    assert part(model.pose_encoder) == resnet18_parameters(model.cfg.pose_enc_widths, in_channels=6) == 3060584
    parts = {n: part(getattr(model, n)) for n in ("encoder", "depth", "mono_encoder", "mono_depth", "pose_encoder",
                                                  "pose", "flow")}
    assert parts["depth"] == parts["mono_depth"]  # one decoder design for the student and the teacher
    assert model.num_parameters() == sum(parts.values()) == 6380364, parts  # 6.4 M, exactly


def test_pose_encoder_widths_are_their_own(tmp_path):
    from dsdepth.checkpoint import load_weights_folder, save_weights_folder
    from dsdepth.config import get_preset

    model = build("tiny", pose_enc_widths=(24, 48, 96, 192))
    part = lambda m: sum(p.numel() for p in m.parameters())
    assert part(model.pose_encoder) == resnet18_parameters((24, 48, 96, 192), in_channels=6)
    assert part(model.mono_encoder) == resnet18_parameters((16, 32, 64, 128))  # the rest keeps enc_widths
    cfg = get_preset("tiny")
    cfg.model = model.cfg
    save_weights_folder(model, tmp_path / "w", cfg)
    loaded, loaded_cfg = load_weights_folder(tmp_path / "w")  # strict: the config rebuilds that width
    assert loaded_cfg.model.pose_enc_widths == (24, 48, 96, 192)
    assert all(torch.equal(a, b) for a, b in zip(model.pose_encoder.state_dict().values(),
                                                  loaded.pose_encoder.state_dict().values()))


EXPECTED = {  # name: (shape with B=2, D=32, h=w=16, H=W=64, dtype)
    "depth_bins": ((32,), torch.float32),
    "cost_static": ((2, 32, 16, 16), torch.float32), "cost_dynamic": ((2, 32, 16, 16), torch.float32),
    "cost_fused": ((2, 32, 16, 16), torch.float32),
    "missing_static": ((2, 32, 16, 16), torch.bool), "missing_dynamic": ((2, 32, 16, 16), torch.bool),
    "occlusion_static": ((2, 16, 16), torch.bool), "occlusion_dynamic": ((2, 16, 16), torch.bool),
    "fusion_choice": ((2, 16, 16), torch.uint8),
    "lowest_cost_depth_static": ((2, 16, 16), torch.float32),
    "lowest_cost_depth_dynamic": ((2, 16, 16), torch.float32),
    "lowest_cost_depth_fused": ((2, 16, 16), torch.float32),
    "residual_flow": ((2, 2, 64, 64), torch.float32), "rigid_flow": ((2, 2, 64, 64), torch.float32),
    "consistency_mask": ((2, 64, 64), torch.bool),
    "mono_depth": ((2, 1, 64, 64), torch.float32), "depth": ((2, 1, 64, 64), torch.float32),
    "warped_static": ((2, 3, 64, 64), torch.float32), "warped_dynamic": ((2, 3, 64, 64), torch.float32),
    "photometric_error_static": ((2, 1, 64, 64), torch.float32),
    "photometric_error_dynamic": ((2, 1, 64, 64), torch.float32),
    "pose": ((2, 4, 4), torch.float32), "K": ((2, 3, 3), torch.float32),
    "color": ((2, 3, 64, 64), torch.float32), "color_source": ((2, 3, 64, 64), torch.float32),
    "gt_depth": ((2, 1, 64, 64), torch.float32), "gt_dynamic_mask": ((2, 1, 64, 64), torch.float32),
    "gt_flow": ((2, 2, 64, 64), torch.float32), "gt_occlusion": ((2, 1, 64, 64), torch.float32),
    "gt_pose": ((2, 4, 4), torch.float32), "fused_activation": ((2, 32, 16, 16), torch.float32),
    "cost_oracle": ((2, 32, 16, 16), torch.float32), "lowest_cost_depth_oracle": ((2, 16, 16), torch.float32),
}


@pytest.mark.parametrize("fusion", FUSION_MODES)
def test_diagnostics_fields_shapes_dtypes(fusion):
    model = build("tiny", height=64, width=64, fusion=fusion).train()
    # a sideways camera motion and a residual flow against it (the untrained nets' are ~0): the static
    # hypotheses leave the frame on one side, the dynamic ones on the other, so every fusion case occurs
    model.flow.register_forward_hook(lambda m, i, o: {k: v + torch.tensor([0.3, 0.0]).view(1, 2, 1, 1)
                                                      for k, v in o.items()})
    batch = make_batch(model.cfg, 2, gt=True)
    batch["pose/-1"] = torch.eye(4).repeat(2, 1, 1)
    batch["pose/-1"][:, 0, 3] = 0.3
    out = model(batch, diagnostics=True)  # grad enabled: diagnostics must still come back detached
    d = out.diagnostics
    assert set(EXPECTED) == set(DIAGNOSTIC_FIELDS)
    for name, (shape, dtype) in EXPECTED.items():
        v = getattr(d, name)
        if name == "fused_activation" and fusion not in ("concatenate", "both"):
            assert v is None  # no learned branch: nothing that is not a cost
            continue
        assert v is not None, name
        assert tuple(v.shape) == shape and v.dtype == dtype, (name, tuple(v.shape), v.dtype)
        assert not v.requires_grad, name
        if v.is_floating_point():
            assert torch.isfinite(v).all(), name
    # Eq. 7 per pixel, written out here: CV_S where only the dynamic volume is occluded (0), CV_D where only
    # the static one is (1), their min elsewhere (2); a single-volume model keeps its own volume everywhere
    occ_s, occ_d = d.occlusion_static, d.occlusion_dynamic
    want = torch.full_like(d.fusion_choice, 2)
    want[occ_d & ~occ_s], want[occ_s & ~occ_d] = 0, 1
    if fusion in ("static", "dynamic"):
        want.fill_({"static": 0, "dynamic": 1}[fusion])
    else:  # each choice occurs, so each is tested where it must be
        assert all((want == c).any() for c in (0, 1, 2)), want.unique()
    assert torch.equal(d.fusion_choice, want)
    # cost_fused is a cost: the single volume itself, or CV_com; never the learned branch
    c = want.unsqueeze(1)
    com = torch.where(c == 0, d.cost_static, torch.where(c == 1, d.cost_dynamic,
                                                         torch.minimum(d.cost_static, d.cost_dynamic)))
    assert torch.equal(d.cost_fused, com)
    # missing entries follow the 2-px border rule of the current map
    assert d.missing_static[:, :, :2].all() and d.missing_static[..., -2:].all()
    assert torch.equal(d.occlusion_static, d.missing_static.any(1))
    assert d.depth_bins[0].item() == pytest.approx(model.min_depth_bin.item(), rel=1e-5)
    assert torch.equal(d.consistency_mask, out.consistency_mask[:, 0] > 0.5)


def direct_static_volume(model, cur, src, T, K4):
    """The static volume built here from the matching encoder's own features (no network around it)."""
    enc = model.encoder
    _, cf = enc.extract(cur)
    _, sf = enc.extract(src)
    return build_cost_volumes(cf, sf, T, K4, model.bins(), [None], enc.form)[0].cost


def test_known_pose_replaces_the_pose_net():
    model = build("tiny", height=64, width=64).eval()
    batch = make_batch(model.cfg, 2)
    T = torch.eye(4).repeat(2, 1, 1)
    T[:, 0, 3] = torch.tensor([0.3, -0.2])
    batch["pose/-1"] = T
    calls = []
    h = model.pose_encoder.register_forward_hook(lambda *a: calls.append(1))
    with torch.no_grad():
        out = model(batch, diagnostics=True)
        direct = direct_static_volume(model, batch["color_aug/0"], batch["color_aug/-1"], T, batch["K/2"])
    h.remove()
    assert torch.equal(out.poses[-1], T)
    assert torch.equal(out.diagnostics.pose, T)
    assert len(calls) == 1  # only frame +1 still asks the pose net
    assert torch.allclose(out.diagnostics.cost_static, direct, atol=1e-5)  # the cost volume used T


def test_freeze_teacher_pose_flow():
    model = build("tiny", height=64, width=64).train()
    batch = make_batch(model.cfg, 2)
    model.freeze_teacher_pose_flow()
    model.train()  # the trainer calls train() every epoch: frozen BN must stay in eval
    frozen = [model.mono_encoder, model.mono_depth, model.pose_encoder, model.pose, model.flow]
    bns = [m for f in frozen for m in f.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert bns and not any(m.training for m in bns)
    assert all(m.training for m in model.encoder.modules())
    stats = [m.running_mean.clone() for m in bns]
    out = model(batch)
    L = DSDepthLoss(LossConfig(), model.cfg.fusion)(batch, out)
    assert "teacher_photometric" not in L and "flow_smoothness" not in L
    L["total"].backward()
    for f in frozen:
        assert all(p.grad is None and not p.requires_grad for p in f.parameters())
    assert all(torch.equal(s, m.running_mean) for s, m in zip(stats, bns))
    assert any(p.grad is not None for p in model.encoder.parameters())
    assert any(p.grad is not None for p in model.depth.parameters())
    model.freeze_teacher_pose_flow(False)
    assert all(m.training for m in bns) and all(p.requires_grad for f in frozen for p in f.parameters())


def test_update_depth_bins_ema():
    model = build("tiny", height=64, width=64, min_depth_bin=1.0, max_depth_bin=40.0)
    mono = torch.empty(2, 1, 4, 4)
    mono[0].uniform_(5.0, 15.0)
    mono[1].uniform_(5.0, 25.0)
    mono[0, 0, 0, 0], mono[0, 0, 0, 1] = 2.0, 20.0
    mono[1, 0, 0, 0], mono[1, 0, 0, 1] = 4.0, 40.0
    model.update_depth_bins(mono, momentum=0.99)
    # ManyDepth: per-image min/max, averaged over the batch: min 3, max 30 -> x0.9 = 2.7, x1.1 = 33
    assert model.min_depth_bin.item() == pytest.approx(0.99 * 1.0 + 0.01 * 2.7, rel=1e-6)
    assert model.max_depth_bin.item() == pytest.approx(0.99 * 40.0 + 0.01 * 33.0, rel=1e-6)
    for _ in range(2000):
        model.update_depth_bins(mono)
    assert model.min_depth_bin.item() == pytest.approx(2.7, rel=1e-3)
    assert model.max_depth_bin.item() == pytest.approx(33.0, rel=1e-3)
    assert model.bins()[0].item() == pytest.approx(2.7, rel=1e-3)
    # the lower end never goes below the network's min_depth
    model.update_depth_bins(torch.full((1, 1, 2, 2), 0.01), momentum=0.0)
    assert model.min_depth_bin.item() == pytest.approx(model.cfg.min_depth)
    # the bins are a buffer: saved and restored with the state dict
    assert "min_depth_bin" in model.state_dict() and "max_depth_bin" in model.state_dict()


def test_matching_augmentation_seeded():
    model = build("tiny", height=64, width=64).eval()
    # a trained range: with bins down to 0.1 m a 0.2 m baseline pushes the near hypotheses out of
    # view at every pixel, and ManyDepth's confidence mask then (rightly) zeroes the whole volume
    model.min_depth_bin.fill_(2.0)
    model.max_depth_bin.fill_(20.0)
    b = 4
    batch = make_batch(model.cfg, b)
    T = torch.eye(4).repeat(b, 1, 1)
    T[:, 0, 3] = 0.2
    batch["pose/-1"] = T  # known pose, so the static volume depends only on the frames
    r = torch.rand(b, generator=torch.Generator().manual_seed(0))  # [0.50, 0.77, 0.09, 0.13]
    static_cam, no_match = r < 0.25, (r >= 0.25) & (r < 0.5)
    keep = ~(static_cam | no_match)
    assert static_cam.any() and no_match.any() and keep.any()  # the seed exercises every case
    with torch.no_grad():
        out = model(batch, diagnostics=True, matching_augmentation=True, generator=torch.Generator().manual_seed(0))
        cur, src = batch["color_aug/0"], batch["color_aug/-1"]
        # the authors replace the source with the un-augmented current frame
        vs_self = direct_static_volume(model, cur, batch["color/0"], T, batch["K/2"])
        vs_src = direct_static_volume(model, cur, src, T, batch["K/2"])
    assert torch.equal(out.augmentation_mask.view(b) > 0.5, static_cam | no_match)
    d = out.diagnostics
    # pose zeroed: no cost volume at all for those samples
    assert (d.cost_fused[no_match] == 0).all() and (out.confidence[no_match] == 0).all()
    assert (d.cost_fused[~no_match].flatten(1).abs().amax(1) > 0).all()
    # static camera: the source of the cost volume is the current frame itself
    assert torch.allclose(d.cost_static[static_cam], vs_self[static_cam], atol=1e-5)
    assert torch.allclose(d.cost_static[keep], vs_src[keep], atol=1e-5)
    assert not torch.allclose(vs_self[static_cam], vs_src[static_cam], atol=1e-3)


def test_diagnostics_do_not_change_training_state(fusion="static"):
    # single-volume modes build the other volume for the viewers; in train mode that extra feature pass
    # must not move the matching encoder's BatchNorm statistics (observing must not change training)
    model = build("tiny", height=64, width=64, fusion=fusion).train()
    batch = make_batch(model.cfg, 2)
    with torch.no_grad():
        model(batch)
        plain = {k: v.clone() for k, v in model.encoder.named_buffers()}
    model2 = build("tiny", height=64, width=64, fusion=fusion).train()
    with torch.no_grad():
        model2(batch, diagnostics=True)
    for k, v in model2.encoder.named_buffers():
        assert torch.equal(v, plain[k]), k


def test_oracle_volume_in_the_models_units():
    from dsdepth.model.oracle import oracle_cost_volume

    model = build("tiny", height=64, width=64).eval()
    batch = make_batch(model.cfg, 2, gt=True)
    T = torch.eye(4).repeat(2, 1, 1)
    T[:, 2, 3] = 2.0
    batch["gt_pose/-1"] = T
    with torch.no_grad():
        d = model(batch, diagnostics=True).diagnostics
    ratio = batch["gt_depth"].flatten(1).median(1).values / d.depth.flatten(1).median(1).values
    Ts = T.clone()
    Ts[:, :3, 3] /= ratio.view(-1, 1)
    ref = oracle_cost_volume(batch["color/0"], batch["color/-1"], Ts, batch["K/0"], d.depth_bins, (16, 16))
    assert torch.allclose(d.cost_oracle, ref.cost, atol=1e-6)
    assert torch.equal(d.lowest_cost_depth_oracle, d.depth_bins[ref.cost.argmin(1)])
    del batch["gt_pose/-1"]
    with torch.no_grad():
        d = model(batch, diagnostics=True).diagnostics
    assert d.cost_oracle is None and d.lowest_cost_depth_oracle is None  # no truth, no oracle


def test_freeze_flow_net_from_the_first_step():
    """train.freeze_flow_net: the residual-flow net alone stops learning (no gradient, eval mode), the
    teacher and pose nets still get the losses' gradient through its input, and the teacher freeze later
    does not thaw it."""
    model = build("tiny", height=64, width=64).train()
    batch = make_batch(model.cfg, 2)
    model.freeze_flow_net()
    model.train()
    assert not model.flow.training and model.mono_encoder.training and model.pose.training
    out = model(batch)
    DSDepthLoss(LossConfig(), model.cfg.fusion)(batch, out)["total"].backward()
    assert all(p.grad is None and not p.requires_grad for p in model.flow.parameters())
    for net in (model.mono_depth, model.pose, model.depth):
        assert any(p.grad is not None for p in net.parameters())
    model.freeze_teacher_pose_flow()
    model.freeze_teacher_pose_flow(False)
    assert not any(p.requires_grad for p in model.flow.parameters()) and not model.flow.training
    assert all(p.requires_grad for p in model.pose.parameters())


def test_freeze_pose_net_from_the_first_step():
    """train.freeze_pose_net: the pose net alone stops learning (no gradient, eval mode, its BN statistics
    kept) while the teacher, flow and multi-frame nets learn."""
    model = build("tiny", height=64, width=64).train()
    batch = make_batch(model.cfg, 2)
    model.freeze_pose_net()
    model.train()
    assert not model.pose.training and not model.pose_encoder.training and model.mono_encoder.training
    stats = {k: v.clone() for k, v in model.pose_encoder.state_dict().items() if "running_mean" in k}
    out = model(batch)
    assert stats and all(torch.equal(stats[k], model.pose_encoder.state_dict()[k]) for k in stats)
    DSDepthLoss(LossConfig(), model.cfg.fusion)(batch, out)["total"].backward()
    for net in (model.pose_encoder, model.pose):
        assert all(p.grad is None and not p.requires_grad for p in net.parameters())
    for net in (model.mono_depth, model.flow, model.depth):
        assert any(p.grad is not None for p in net.parameters())
    model.freeze_teacher_pose_flow()
    model.freeze_teacher_pose_flow(False)  # lifting the teacher freeze does not thaw the pose net
    assert not any(p.requires_grad for p in model.pose.parameters()) and not model.pose.training
    assert all(p.requires_grad for p in model.mono_depth.parameters())


def test_freeze_reasons_are_independent():
    """Each freeze is a reason of its own: lifting one never thaws a module another still holds (the flow
    net is held by the teacher freeze and by train.freeze_flow_net; the matching layers by their own)."""
    model = build("tiny", height=64, width=64).train()
    grads = lambda m: {p.requires_grad for p in m.parameters()}  # noqa: E731
    model.freeze_flow_net()
    model.freeze_teacher_pose_flow()
    model.freeze_matching_features()
    model.freeze_flow_net(False)  # the teacher freeze still holds the flow net
    model.train()
    assert grads(model.flow) == {False} and not model.flow.training
    model.freeze_teacher_pose_flow(False)
    model.train()
    assert grads(model.flow) == {True} and model.flow.training and grads(model.pose) == {True}
    assert grads(model.encoder.layer0) == grads(model.encoder.layer1) == {False}
    assert not model.encoder.layer1.training and model.encoder.layer2.training
    model.freeze_matching_features(False)
    assert grads(model.encoder) == {True} and all(m.training for m in model.modules())


def test_oracle_residual_flow_replaces_the_flow_net_in_volume_warps_and_diagnostics():
    torch.manual_seed(0)
    cfg = model_config("tiny", height=64, width=64)
    batch = moving_block_batch(cfg, residual=(3.0, -1.5))  # a block moving 3 px further than the camera explains
    extra = torch.zeros(1, 2, 64, 64)
    extra[:, 0, 16:48, 16:48] = 3.0
    extra[:, 1, 16:48, 16:48] = -1.5
    net = DSDepth(cfg).eval()
    oracle = DSDepth(replace(cfg, oracle_residual_flow=True)).eval()
    oracle.load_state_dict(net.state_dict())
    with torch.no_grad():
        d_net = net(batch, diagnostics=True).diagnostics
        out = oracle(batch, diagnostics=True)
    d = out.diagnostics
    assert torch.allclose(d.residual_flow, extra, atol=1e-4)  # the true residual, in pixels, in the diagnostics
    assert torch.allclose(out.residual_flow[-1][2].abs().amax(), torch.tensor(3.0 / 31.5), atol=1e-3)  # every scale
    assert not torch.allclose(d.cost_dynamic, d_net.cost_dynamic)  # the dynamic volume reads it
    assert torch.equal(d.cost_static, d_net.cost_static)  # the static one does not
    with pytest.raises(ValueError, match="oracle_residual_flow needs the true flow: the batch has no gt_flow"):
        oracle({k: v for k, v in batch.items() if k != "gt_flow"})


def test_consistency_cost_dynamic_reads_the_dynamic_volume():
    from dsdepth.model.cost_volume import lowest_cost_depth

    torch.manual_seed(0)
    # a moving block (the true residual flow in the dynamic volume), so that CV_com and CV_D differ
    cfg = replace(model_config("tiny", height=64, width=64), oracle_residual_flow=True)
    batch = moving_block_batch(cfg, residual=(6.0, 0.0))
    lowest = {}
    for form in ("dynamic", "complementary"):
        torch.manual_seed(0)
        model = DSDepth(replace(cfg, consistency_cost=form)).eval()
        with torch.no_grad():
            out = model(batch, diagnostics=True)
        lowest[form] = out.lowest_cost_depth[:, 0]
        dyn = lowest_cost_depth(out.diagnostics.cost_dynamic, out.diagnostics.depth_bins)
    assert torch.equal(lowest["dynamic"], dyn)
    assert not torch.equal(lowest["complementary"], dyn)  # the default reads CV_com, not CV_D
    with pytest.raises(ValueError, match="must be complementary, fused or dynamic"):
        DSDepth(replace(cfg, consistency_cost="static")).eval()(batch)


def test_local_correlation_peaks_at_the_displacement_and_each_channel_is_its_own():
    """local_correlation(a, b, r) channel (dy + r)(2r + 1) + (dx + r) is mean_c a(p) b(p + d): b a copy of a
    moved by (dx, dy) = (2, -1) cells peaks there on interior cells; one channel against a direct product."""
    from dsdepth.model.networks.flow_net import local_correlation

    torch.manual_seed(0)
    a = torch.randn(2, 64, 12, 20)
    b = torch.roll(a, shifts=(-1, 2), dims=(2, 3))  # b(p + (2, -1)) = a(p)
    c = local_correlation(a, b, 3)
    assert c.shape == (2, 49, 12, 20)
    assert (c[:, :, 3:-3, 3:-3].argmax(1) == (-1 + 3) * 7 + (2 + 3)).all()
    dy, dx = 1, -2
    direct = (a[:, :, 4:9, 6:14] * b[:, :, 4 + dy:9 + dy, 6 + dx:14 + dx]).mean(1)
    assert torch.allclose(c[:, (dy + 3) * 7 + dx + 3, 4:9, 6:14], direct)
    assert (c[:, 0, 0, :] == 0).all()  # p + d above the top row: zero
