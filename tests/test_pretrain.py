"""The pretraining stages (`dsdepth.training.pretrain`, `dsviz pretrain`) and the camera rule they train on:
the targets are the renderer's truth, a stage trains only its modules, runs resume and join."""
from pathlib import Path

import numpy as np
import pytest
import torch

from dsdepth.data.synthetic import SyntheticDataset
from dsdepth.data.synthetic_scene import default_intrinsics, window_intrinsics
from dsdepth.evaluation.pose_errors import pose_errors
from dsdepth.model.geometry import normalised_to_pixels
from dsdepth.model.model import DSDepth
from dsdepth.model.networks.decoders import disp_to_depth
from dsdepth.training import pretrain as P
from tests.benchmark_scripts import load_benchmark
from tests.train_utils import micro_config

REPO = Path(__file__).resolve().parents[1]


def _arg(cmd, flag):
    """Every value given to flag in a command line (a list of arguments)."""
    return [cmd[i + 1] for i, a in enumerate(cmd) if a == flag]


@pytest.mark.parametrize("margin", [0.0, 0.25, 0.5])
def test_windows_keep_the_principal_point_inside_with_the_margin(margin):
    for seed in range(40):
        K = window_intrinsics(seed, 256, 96, (1280, 384), margin)
        assert margin * 256 - 8 <= K[0, 2] <= (1 - margin) * 256 + 8, (seed, K[0, 2])
        assert margin * 96 - 8 <= K[1, 2] <= (1 - margin) * 96 + 8, (seed, K[1, 2])
        assert K[0, 0] == default_intrinsics(1280, 384)[0, 0]  # the sensor's focal length


def test_windows_anywhere_is_the_old_rule_and_leaves_most_windows_without_the_principal_point():
    cx = [window_intrinsics(s, 256, 96, (1280, 384), None)[0, 2] for s in range(200)]
    inside = np.mean([0 <= c <= 255 for c in cx])
    assert 0.1 < inside < 0.45  # 33 of 129 positions hold it
    K = window_intrinsics(3, 256, 96, (1280, 384), None)
    rng = np.random.default_rng([3, 7])
    x0 = 8 * int(rng.integers(0, (1280 - 256) // 8 + 1))
    assert K[0, 2] == 640 - x0


def test_true_disparity_inverts_disp_to_depth_and_sends_sky_to_the_far_end():
    depth = torch.tensor([[[[2.0, 10.0, 55.0, 0.0]]]])
    disp = P.true_disparity(depth, 1.0, 80.0)
    _, back = disp_to_depth(disp, 1.0, 80.0)
    assert torch.allclose(back[..., :3], depth[..., :3], rtol=1e-5)
    assert back[..., 3].item() == pytest.approx(80.0)


@pytest.fixture(scope="module")
def batch():
    ds = SyntheticDataset(split="val", num_sequences=1, frames_per_sequence=4, size=(64, 64), cache_dir=False)
    return torch.utils.data.default_collate([ds[0], ds[1]])


def test_true_residual_flow_is_zero_on_the_static_scene_and_the_object_motion_on_movers(batch):
    res, valid = P.true_residual_flow(batch)
    static = valid & (batch["gt_dynamic_mask"] < 0.5)
    assert res.norm(dim=1, keepdim=True)[static].max() < 0.02  # px: the renderer's flow is the rigid flow there
    moving = valid & (batch["gt_dynamic_mask"] > 0.5)
    if moving.any():
        assert res.norm(dim=1, keepdim=True)[moving].mean() > 0.05


def test_flow_loss_is_zero_for_the_true_residual_and_grows_with_its_error(batch, monkeypatch):
    model = DSDepth(micro_config().model)
    target, _ = P.true_residual_flow(batch)

    def fake(scale):
        def predict(cur, src, disp, K, T):
            out = {}
            for s in range(4):
                h, w = cur.shape[2] >> s, cur.shape[3] >> s
                px = torch.nn.functional.adaptive_avg_pool2d(target, (h, w)) * torch.tensor([w / 64, h / 64]).view(1, 2, 1, 1)
                out[s] = scale * px / torch.tensor([(w - 1) / 2, (h - 1) / 2]).view(1, 2, 1, 1)
            return out
        return predict

    losses = {}
    for scale in (0.0, 1.0, 2.0):
        monkeypatch.setattr(model, "predict_residual_flow", fake(scale))
        losses[scale] = float(P.flow_loss(model, batch)[0])
    assert losses[1.0] < 0.05 * max(losses[0.0], 1e-3) + 0.05
    assert losses[2.0] > losses[1.0] and losses[0.0] > losses[1.0]


def test_flow_input_is_the_truth_or_what_the_model_feeds_its_flow_net_at_inference(batch):
    model = DSDepth(micro_config().model).train()
    cur, src = batch["color_aug/0"], batch["color_aug/-1"]
    disp, T = P.flow_input_motion(model, batch, cur, src, "truth")
    assert torch.equal(disp, P.true_disparity(batch["gt_depth"], model.cfg.min_depth, model.cfg.max_depth))
    assert torch.equal(T, batch["gt_pose/-1"])
    disp, T = P.flow_input_motion(model, batch, cur, src, "model")
    assert model.mono_encoder.training and model.pose.training  # the modes the stage set come back
    model.eval()
    with torch.no_grad():
        assert torch.allclose(disp, model.predict_mono(cur)[0])
        assert torch.allclose(T, model.predict_pose(cur, src, -1))
    assert not disp.requires_grad and not torch.allclose(T, batch["gt_pose/-1"])
    with pytest.raises(ValueError, match="flow_pretrain_input"):
        P.flow_input_motion(model, batch, cur, src, "teacher")


def test_matching_loss_prefers_features_that_match(batch):
    """The same cross-entropy is lower for features that keep the image (RGB-like) than for noise."""
    model = DSDepth(micro_config().model)
    sharp = torch.zeros(())
    ce_net, info = P.matching_loss(model, batch, sharp)
    assert ce_net is not None and ce_net.requires_grad and 0 <= info["top1"] <= 1
    ce_net.backward()
    grads = [p.grad for p in model.encoder.layer0.parameters() if p.grad is not None]
    assert grads and any(g.abs().sum() > 0 for g in grads)  # the volume's loss reaches the features
    assert all(p.grad is None for p in model.depth.parameters())  # and nothing else


def test_matching_loss_on_moving_pixels_matches_them_through_the_true_residual_flow():
    """train.matching_pretrain_moving_weight: moving pixels visible in the source are scored in the dynamic
    volume under the true residual flow on the grid (`true_residual_on_grid`; with it raw RGB finds their true
    bin 3x as often as without it and 6x as often as with it negated, so sign and grid units are right), and
    the term enters the loss linearly in its weight."""
    from dsdepth.config import get_preset
    from dsdepth.model.cost_volume import nearest_bin
    from dsdepth.model.oracle import oracle_cost_volume, truth_on_grid

    ds = SyntheticDataset(split="val", num_sequences=2, frames_per_sequence=5, size=(256, 96), cache_dir=False)
    batch = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    model = DSDepth(get_preset("tiny").model)
    bins, grid = model.bins(), (24, 64)
    depth, valid = truth_on_grid(batch["gt_depth"], P._moving_visible(batch), grid)
    true_bin, keep = nearest_bin(depth, bins), valid & (depth >= bins[0]) & (depth <= bins[-1])
    res = P.true_residual_on_grid(batch, grid)
    top1 = {}
    for name, flow in (("none", None), ("true", res), ("negated", -res)):
        v = oracle_cost_volume(batch["color/0"], batch["color/-1"], batch["gt_pose/-1"], batch["K/0"], bins, grid,
                               residual_flow=flow)
        top1[name] = float((v.cost.argmin(1) == true_bin)[keep].float().mean())
    assert keep.sum() > 300 and top1["true"] > 0.35 and top1["true"] > 2.5 * top1["none"] > 2.5 * top1["negated"], top1
    sharp = torch.zeros(())
    losses = {}
    for w in (0.0, 1.0, 2.0):
        loss, info = P.matching_loss(model, batch, sharp, moving_weight=w)
        losses[w] = float(loss.detach())
        assert ("top1_moving" in info) == (w > 0), info
    assert losses[1.0] > losses[0.0]
    assert abs((losses[2.0] - losses[0.0]) - 2 * (losses[1.0] - losses[0.0])) < 1e-4 * losses[2.0]


def test_pose_errors_are_zero_for_the_truth_and_see_a_long_translation(monkeypatch):
    ds = SyntheticDataset(split="val", num_sequences=1, frames_per_sequence=5, size=(64, 64), cache_dir=False)
    model = DSDepth(micro_config().model)
    truth = {}

    def fake(scale):
        def predict(cur, src, f):
            assert not torch.is_grad_enabled()  # the pose net runs without a graph
            i = predict.calls
            predict.calls += cur.shape[0]
            T = torch.stack([ds[j]["gt_pose/-1"] for j in range(i, i + cur.shape[0])]).clone()
            T[:, :3, 3] *= scale
            return T
        predict.calls = 0
        return predict

    monkeypatch.setattr(model, "predict_pose", fake(1.0))
    truth = pose_errors(model, ds, batch_size=2)
    assert truth["length_error_median"] < 1e-5 and truth["within_5pct"] == 1.0 and truth["direction_deg_median"] < 0.1
    monkeypatch.setattr(model, "predict_pose", fake(1.1))
    long = pose_errors(model, ds, batch_size=2)
    assert long["length_ratio_median"] == pytest.approx(1.1, rel=1e-4) and long["within_5pct"] == 0.0


def test_rotation_error_resolves_the_frame_to_frame_rotations():
    # frame-to-frame rotations are ~0.06 deg; the float32 arccos of (trace - 1) / 2 sees them in steps of ~0.02
    from dsdepth.evaluation.pose_errors import rotation_angle_deg
    from dsdepth.model.geometry import transformation_from_parameters

    deg = torch.tensor([0.01, 0.05, 0.0685, 0.2, 30.0])
    axis = torch.nn.functional.normalize(torch.tensor([[0.1, 1.0, 0.2]]), dim=1)
    R = transformation_from_parameters(axis * torch.deg2rad(deg)[:, None], torch.zeros(5, 3))[:, :3, :3]
    assert R.dtype == torch.float32
    assert torch.allclose(rotation_angle_deg(R), deg.double(), atol=2e-4, rtol=1e-5)
    assert torch.allclose(rotation_angle_deg(R @ R.transpose(1, 2)), torch.zeros(5, dtype=torch.float64), atol=1e-5)


def test_pose_stage_weighs_rotation_as_configured(monkeypatch):
    seen = []
    monkeypatch.setattr(P, "pose_supervision_loss", lambda poses, batch, tr, w=1.0: seen.append((tr, w)) or torch.zeros(()))
    ds = SyntheticDataset(split="val", num_sequences=1, frames_per_sequence=3, size=(64, 64), cache_dir=False)
    batch = {k: (v.unsqueeze(0) if torch.is_tensor(v) else v) for k, v in ds[0].items()}
    batch.update({f"color_aug/{f}": batch[f"color/{f}"] for f in (-1, 0, 1)})
    model = DSDepth(micro_config().model)
    P.stage_loss(model, "pose", batch, None)
    P.stage_loss(model, "pose", batch, None, "truth", 30.0)
    assert seen == [("metres", 1.0), ("metres", 30.0)]


@pytest.mark.slow
def test_stages_train_only_their_modules_resume_and_join(tmp_path):
    cfg = micro_config(samples=3)
    cfg.data.synthetic_val_sequences = 1
    quiet = lambda *a, **k: None  # noqa: E731
    P.pretrain(cfg, "pose", tmp_path / "pose", steps=2, log=quiet)
    r = P.pretrain(cfg, "pose", tmp_path / "pose", steps=3, resume=True, log=quiet)
    assert r["step"] == 3 and "length_error_median" in r["report"]
    r = P.pretrain(cfg, "matching", tmp_path / "match", steps=2, log=quiet)
    # static visible pixels in the static volumes, moving ones in the dynamic volumes (the true residual)
    assert {"features_top1", "oracle_delta", "features_top1_moving", "oracle_delta_moving"} <= set(r["report"])
    with pytest.raises(ValueError, match="already holds a run"):
        P.pretrain(cfg, "matching", tmp_path / "match", steps=2, log=quiet)
    r = P.pretrain(cfg, "flow", tmp_path / "flow", steps=2, weights=[tmp_path / "pose", tmp_path / "match"], log=quiet)
    assert {"epe_moving_px", "flow_static_px"} <= set(r["report"])

    def load(run):
        m = DSDepth(cfg.model)
        from dsdepth.checkpoint import load_state_into
        from dsdepth.training.run_dir import newest_checkpoint
        load_state_into(m, newest_checkpoint(run))
        return m

    torch.manual_seed(cfg.train.seed)  # the initial weights every stage started from
    fresh = DSDepth(cfg.model)
    pose, match, flow = load(tmp_path / "pose"), load(tmp_path / "match"), load(tmp_path / "flow")
    same = lambda a, b: all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))  # noqa: E731
    assert same(flow.pose_encoder, pose.pose_encoder) and same(flow.pose, pose.pose)
    assert same(flow.encoder.layer0, match.encoder.layer0) and same(flow.encoder.layer1, match.encoder.layer1)
    assert not same(flow.flow, pose.flow)  # the flow stage trained its net
    assert same(pose.depth, fresh.depth) and same(flow.depth, fresh.depth)  # no stage touched the decoder
    assert not same(pose.pose, fresh.pose) and not same(match.encoder.layer0, fresh.encoder.layer0)

    # dsviz train --weights FLOW --weights POSE: the joined start of the training run
    from dsdepth.training.trainer import Trainer
    tr = Trainer(cfg, tmp_path / "train", weights=[tmp_path / "flow", tmp_path / "pose"], log=quiet)
    try:
        assert same(tr.model.pose, pose.pose) and same(tr.model.flow, flow.flow)
        assert same(tr.model.encoder.layer1, match.encoder.layer1)
    finally:
        tr.close()

    # dsviz train --weights POSE --teacher OTHER: the teacher is OTHER's, everything else POSE's
    from dsdepth.checkpoint import CheckpointError, save_weights_folder
    torch.manual_seed(123)
    other = DSDepth(cfg.model)
    save_weights_folder(other, tmp_path / "other", cfg)
    assert not same(other.mono_encoder, pose.mono_encoder) and not same(other.mono_depth, pose.mono_depth)
    tr = Trainer(cfg, tmp_path / "teach", weights=tmp_path / "pose", teacher=tmp_path / "other", log=quiet)
    try:
        assert same(tr.model.mono_encoder, other.mono_encoder) and same(tr.model.mono_depth, other.mono_depth)
        assert same(tr.model.pose, pose.pose) and same(tr.model.flow, pose.flow) and same(tr.model.depth, pose.depth)
        assert same(tr.model.encoder, pose.encoder)
    finally:
        tr.close()
    wide = micro_config(samples=3)
    wide.model.enc_widths = [2 * w for w in wide.model.enc_widths]
    save_weights_folder(DSDepth(wide.model), tmp_path / "wide", wide)
    with pytest.raises(CheckpointError, match="--teacher .*mono_encoder does not fit"):
        P.load_teacher(DSDepth(cfg.model), tmp_path / "wide", log=quiet)

    # the refit on the model's own input: only the flow net learns; the teacher and pose nets it reads
    # run in eval mode, so not even their BN statistics move
    cfg.train.flow_pretrain_input = "model"
    r = P.pretrain(cfg, "flow", tmp_path / "refit", steps=2, weights=tmp_path / "flow", log=quiet)
    assert {"model_input_epe_moving_px", "model_input_flow_static_px"} <= set(r["report"])
    refit = load(tmp_path / "refit")
    assert same(refit.mono_encoder, flow.mono_encoder) and same(refit.mono_depth, flow.mono_depth)
    assert same(refit.pose_encoder, flow.pose_encoder) and same(refit.pose, flow.pose)
    assert not same(refit.flow, flow.flow)
    cfg.train.flow_pretrain_input = "teacher"
    with pytest.raises(ValueError, match="flow_pretrain_input"):
        P.pretrain(cfg, "flow", tmp_path / "bad", steps=1, weights=tmp_path / "flow", log=quiet)


def test_pipeline_queue_trains_every_ablation_row_from_the_same_start():
    """benchmarks/pipeline_synthetic.py: each Table-5 row is the full run's command with its own
    fusion / APM / PD switches (and flow net off for static only), from the same pretraining and seed."""
    pipe = load_benchmark("pipeline_synthetic")
    jobs = pipe.jobs_for(Path("P"), [0, 2], [], 1000)
    assert set(jobs) >= {"full", "static", "full-s2", "static-s2", "row1", "row5", "row3-s2"}
    full = jobs["full"][0]
    for name, (fusion, apm, pd) in pipe.TABLE5_ROWS.items():
        cmd = jobs[f"row{name}"][0]
        assert _arg(cmd, "--fusion") == [fusion] and _arg(cmd, "--weights") == _arg(full, "--weights")
        assert f"loss.apm={str(apm).lower()}" in _arg(cmd, "--set")
        assert f"loss.pyramid_distillation={str(pd).lower()}" in _arg(cmd, "--set")
        assert _arg(cmd, "--steps") == ["1000"] and "train.seed=0" in _arg(cmd, "--set")
    assert "train.seed=2" in _arg(jobs["row3-s2"][0], "--set") and _arg(jobs["row3-s2"][0], "--out") == ["P/row3-s2"]
    assert _arg(jobs["static"][0], "--fusion") == ["static"] and "model.use_flow_net=false" in _arg(jobs["static"][0], "--set")
    assert _arg(full, "--fusion") == []  # the preset itself: both volumes, APM, PD
    # the shipped checkpoint's last stage: the full run's flow net refit on its own teacher's input
    for name in ("full-refit", "full-s2-refit"):
        cmd, needs = jobs[name]
        run = name[: -len("-refit")]
        assert needs == (run,) and _arg(cmd, "--weights") == [f"P/{run}/best"] and _arg(cmd, "--out") == [f"P/{name}"]
        assert cmd[cmd.index("pretrain") + 1] == "flow" and "train.flow_pretrain_input=model" in _arg(cmd, "--set")
        assert _arg(cmd, "--steps") == ["4800"]
    assert _arg(pipe.jobs_for(Path("P"), [0], [], pretrain_steps={"refit": 30})["full-refit"][0], "--steps") == ["30"]


def test_pipeline_queue_ends_with_the_stages_that_made_the_shipped_checkpoint(tmp_path):
    """pipeline_synthetic: after full-refit, the shipped checkpoint's stages run in the README's order, each
    from the one before (a stage started from the wrong folder would ship another model), with the README's
    steps and rates; they are part of the default queue, once (not per seed)."""
    pipe = load_benchmark("pipeline_synthetic")
    jobs = pipe.jobs_for(Path("P"), [0, 1], [], 1000)
    chain = [("ship-pose", "pose", [], (), "4800", None), ("ship-refit", "flow", ["P/full-refit", "P/ship-pose"],
             ("full-refit", "ship-pose"), "1600", "1e-4"),
             ("ship-pose-ft", "pose", ["P/ship-refit"], ("ship-refit",), "2400", "1e-4"),
             ("ship-refit-ft", "flow", ["P/ship-pose-ft"], ("ship-pose-ft",), "1600", "1e-4"),
             ("ship-matching", "matching", ["P/ship-refit-ft"], ("ship-refit-ft",), "1200", "3e-4")]
    for name, stage, weights, needs, steps, lr in chain:
        cmd, deps = jobs[name]
        assert cmd[cmd.index("pretrain") + 1] == stage and _arg(cmd, "--weights") == weights, name
        assert deps == needs and _arg(cmd, "--steps") == [steps] and _arg(cmd, "--lr") == ([lr] if lr else []), name
        assert _arg(cmd, "--out") == [f"P/{name}"] and "--resume" in cmd
        assert ("train.flow_pretrain_input=model" in _arg(cmd, "--set")) == (stage == "flow"), name
        assert ("data.synthetic_sequences=3000" in _arg(cmd, "--set")) == (stage == "pose"), name
    for name, start, consistency in (("ship-final", "ship-matching", ["loss.consistency_weight=0.05"]),
                                     ("ship-final2", "ship-matching2", ["loss.consistency_weight=0.005"]),
                                     ("ship-final4", "ship-matching2", [])):  # the preset's weight now
        final, deps = jobs[name]
        assert final[final.index("-m") + 2] == "train" and _arg(final, "--weights") == [f"P/{start}"]
        assert deps == (start,) and _arg(final, "--steps") == ["1000"] and _arg(final, "--out") == [f"P/{name}"]
        assert _arg(final, "--set") == ["train.lr=1e-4", "train.freeze_teacher_epoch=0"] + consistency
    # session 14: the refit continued in a copy of its folder, then the features on the final net with that flow
    more, deps = jobs["ship-refit-more"]
    assert pipe.COPY_FIRST["ship-refit-more"] == "ship-refit-ft" and deps == ("ship-refit-ft",)
    assert _arg(more, "--weights") == [] and "--resume" in more and _arg(more, "--steps") == ["3200"]
    teach, deps = jobs["ship-teach"]
    assert _arg(teach, "--weights") == ["P/ship-final"] and deps == ("ship-final",) and _arg(teach, "--steps") == ["2400"]
    assert _arg(teach, "--set") == ["train.lr=1e-4", "train.freeze_pose_net=true", "train.freeze_flow_net=true"]
    match2, deps = jobs["ship-matching2"]
    assert _arg(match2, "--weights") == ["P/ship-teach", "P/ship-refit-more"] and deps == ("ship-teach", "ship-refit-more")
    assert list(pipe.SHIP_MATCHING2_SETS) == [x for x in _arg(match2, "--set")]
    # session 15: the teach run continued in a copy of its folder, then the features and the fine-tune on it
    teach2, deps = jobs["ship-teach2"]
    assert pipe.COPY_FIRST["ship-teach2"] == "ship-teach" and deps == ("ship-teach",)
    assert _arg(teach2, "--steps") == ["3600"] and _arg(teach2, "--set") == _arg(teach, "--set")
    match3, deps = jobs["ship-matching3"]
    assert _arg(match3, "--weights") == ["P/ship-teach2", "P/ship-refit-more"] and _arg(match3, "--set") == _arg(match2, "--set")
    final3, deps = jobs["ship-final3"]
    assert _arg(final3, "--weights") == ["P/ship-matching3"] and _arg(final3, "--set") == _arg(jobs["ship-final2"][0], "--set")
    # beyond the chain only the ablation on it (per seed), and none of that is in the default queue
    extra = {j for j in jobs if j.startswith("ship-") and j not in pipe.SHIP_JOBS}
    assert extra == {"ship-static", "ship-static-s1", "ship-final2-s1", "ship-static4", "ship-static4-s1",
                     "ship-final4-s1"} | {f"ship-row{r}{s}" for r in range(1, 6) for s in ("", "-s1")} | {
                     f"ship-{stage}5-1000x7" for stage in ("teach", "final")} | {"ship-final6-3000x3", "ship-final9", "ship-final10"} | {
                     f"ship-final{n}b" for n in (7, 8, 9, 10)} | {"ship-final8-noaug", "ship-final8b-noaug",
                                                                               "ship-final7-decay", "ship-final7b-decay"} | {
                     "ship-final9-noaug-decay", "ship-hybrid", "ship-teach6-mask", "ship-final11-mask"} | {
                     f"ship-final{n}-{arm}" for n in (9, 10) for arm in ("wide", "imgskip")} | {
                     "ship-teach7-decay", "ship-teach7-decay-noaug", "ship-final8-refit", "ship-final9-newflow"} | {
                     pipe.chain8_name(stage, row, seed) for stage in pipe.CHAIN8 for row in (0, 6) for seed in (0, 1)
                     if (row, seed) != (6, 0)} | {pipe.chain8_name(stage, row, 0) for stage in pipe.CHAIN8 for row in range(1, 6)} | {
                     pipe.chain8_name(stage, row, 1) for stage in pipe.CHAIN8 for row in (1, 4)} | {
                     pipe.chain8_name(stage, row, seed, "apma") for stage in pipe.CHAIN8 for row, seed in ((5, 0), (6, 0), (6, 1))} | {
                     f"ship-loss-{arm}{stage}{s}" for arm in ("ctrl", "nossim", "ssim50", "nosmooth")
                     for stage in ("", "-decay") for s in ("", "-s1")} | {
                     f"ship-{arm}{stage}{s}" for arm in ("bins-inverse", "bins-log", "size-512x192", "size-512x192-joint",
                                                         "size-256x96-joint", "size-512x192-joint-frozen",
                                                         "size-256x96-joint-frozen")
                     for stage in ("", "-decay") for s in ("", "-s1")} | {
                     f"ship-{size}-{stage}" for size in ("512", "256", "256r3") for stage in ("pose", "flow", "matching", "teach", "refit",
                                                                 "final", "final-decay") if size == "512" or stage not in ("pose", "flow", "matching")} | {"ship-512-final-f8feat", "ship-512-pose-more"} | {
                     f"ship-512p-{stage}" for stage in ("teach", "refit", "final", "final-decay")} | {
                     f"ship-256-{stage}-s1" for stage in ("teach", "refit", "final", "final-decay")}
    # session 26: ship-final8's chain at 512x192: pose and flow supervised, the teacher with them frozen, the refit
    # on its input, the fine-tune with all but the multi-frame net frozen; every stage at 512x192 on 3000 x 3 scenes
    big = ["model.width=512", "model.height=192", "train.weights_any_size=true"]
    for name, what, weights, steps in (("ship-512-pose", "pose", ["P/ship-final8"], "1200"),
                                       ("ship-512-flow", "flow", ["P/ship-final8"], "800"),
                                       ("ship-512-refit", "flow", ["P/ship-512-teach"], "1600"),
                                       ("ship-512-matching", "matching", ["P/ship-final8"], "1200")):
        cmd, deps = jobs[name]
        assert cmd[cmd.index("-m") + 2:cmd.index("-m") + 4] == ["pretrain", what] and _arg(cmd, "--weights") == weights
        assert _arg(cmd, "--steps") == [steps] and _arg(cmd, "--lr") == ["1e-4"] and _arg(cmd, "--set")[-3:] == big
        assert deps == (weights[0][2:],)
        assert pipe.done(tmp_path, name) is False
    assert "train.flow_pretrain_input=model" in _arg(jobs["ship-512-refit"][0], "--set")
    assert "train.matching_pretrain_moving_weight=1.0" in _arg(jobs["ship-512-matching"][0], "--set")
    teach512, deps = jobs["ship-512-teach"]
    assert deps == ("ship-final8", "ship-512-pose", "ship-512-flow")
    assert _arg(teach512, "--weights") == ["P/ship-final8", "P/ship-512-pose", "P/ship-512-flow"]
    assert _arg(teach512, "--set") == ["train.lr=1e-4", "train.freeze_teacher_epoch=99", "train.freeze_pose_net=true",
                                    "train.freeze_flow_net=true", "data.synthetic_sequences=3000",
                                    "data.synthetic_frames=3"] + big
    final512, deps = jobs["ship-512-final"]
    assert deps == ("ship-512-refit", "ship-512-matching")
    assert _arg(final512, "--weights") == ["P/ship-512-refit", "P/ship-512-matching"]
    assert _arg(final512, "--set") == _arg(jobs["ship-final4"][0], "--set") + [
        "data.synthetic_sequences=3000", "data.synthetic_frames=3"] + big
    decay512, deps = jobs["ship-512-final-decay"]
    assert deps == ("ship-512-final",) and _arg(decay512, "--set") == _arg(final512, "--set") + ["train.lr=1e-5"]
    more, deps = jobs["ship-512-pose-more"]  # the pose stage resumed in a copy of its folder, to 3600 steps
    assert pipe.COPY_FIRST["ship-512-pose-more"] == "ship-512-pose" and deps == ("ship-512-pose",)
    pose512 = jobs["ship-512-pose"][0]
    assert _arg(more, "--steps") == ["3600"] and _arg(pose512, "--steps") == ["1200"]
    assert [a for a in more if a not in ("3600", "--weights", "P/ship-final8")] == [
        a.replace("P/ship-512-pose", "P/ship-512-pose-more") for a in pose512 if a not in ("1200", "--weights", "P/ship-final8")]
    f8feat, deps = jobs["ship-512-final-f8feat"]  # the same fine-tune without the 512x192 features
    assert deps == ("ship-512-refit",) and _arg(f8feat, "--weights") == ["P/ship-512-refit"]
    i = final512.index("P/ship-512-matching")
    assert f8feat == [a.replace("P/ship-512-final", "P/ship-512-final-f8feat") for a in final512[:i - 1] + final512[i + 1:]]
    # the round again under the pose stage resumed to 3600 steps: ship-512-*'s commands, its own folders and
    # ship-512-pose-more's pose net in ship-512-pose's place
    round_dirs = {f"P/ship-512-{s}": f"P/ship-512p-{s}" for s in ("teach", "refit", "final", "final-decay")}
    round_dirs["P/ship-512-pose"] = "P/ship-512-pose-more"
    for stage in ("teach", "refit", "final", "final-decay"):
        assert jobs[f"ship-512p-{stage}"][0] == [round_dirs.get(a, a) for a in jobs[f"ship-512-{stage}"][0]]
    assert jobs["ship-512p-teach"][1] == ("ship-final8", "ship-512-pose-more", "ship-512-flow")
    assert jobs["ship-512p-final"][1] == ("ship-512p-refit", "ship-512-matching")
    assert pipe.done(tmp_path, "ship-512p-refit") is False
    # its control at 256x96: the same commands without the size and the size's pretraining
    size_stages = [f"P/ship-512-{s}" for s in ("pose", "flow", "matching")]

    def at_256(cmd):  # a ship-512 command without its size, its size's pretraining, and named ship-256
        pairs = [(a, b) for a, b in zip(cmd, cmd[1:] + [None])]
        keep, skip = [], False
        for a, b in pairs:
            if skip:
                skip = False
            elif (a == "--set" and b in big) or (a == "--weights" and b in size_stages):
                skip = True
            else:
                keep.append(a.replace("ship-512-", "ship-256-"))
        return keep

    for stage in ("teach", "refit", "final", "final-decay"):
        assert jobs[f"ship-256-{stage}"][0] == at_256(jobs[f"ship-512-{stage}"][0])
    assert jobs["ship-256-teach"][1] == ("ship-final8",) and jobs["ship-256-final"][1] == ("ship-256-refit",)
    # the third round: the second's commands from its end
    for stage in ("teach", "refit", "final", "final-decay"):
        r2 = [a.replace("ship-256-", "ship-256r3-") for a in jobs[f"ship-256-{stage}"][0]]
        assert jobs[f"ship-256r3-{stage}"][0] == [a.replace("P/ship-final8", "P/ship-256-final-decay") for a in r2]
    assert jobs["ship-256r3-teach"][1] == ("ship-256-final-decay",)
    # round 2's replicate: each stage's command with train.seed=1 and every folder -s1, the same start
    for stage in ("teach", "refit", "final", "final-decay"):
        s1 = jobs[f"ship-256-{stage}-s1"][0]
        assert "train.seed=1" in _arg(s1, "--set") and f"P/ship-256-{stage}-s1" in s1
        i = s1.index("train.seed=1")
        assert [a.replace("-s1", "") for a in s1[:i - 1] + s1[i + 1:]] == jobs[f"ship-256-{stage}"][0]
    assert jobs["ship-256-teach-s1"][1] == ("ship-final8",) and jobs["ship-256-final-s1"][1] == ("ship-256-refit-s1",)
    assert jobs["ship-256-final-decay-s1"][1] == ("ship-256-final-s1",)
    # sessions 23-24: the loss arms, ship-final8 + 1000 steps at 1e-4 + 1000 at 1e-5 on 3000 x 3 scenes, the
    # control with the preset's loss and each arm with exactly one --set more, the seed in train.seed
    scenes = ["data.synthetic_sequences=3000", "data.synthetic_frames=3"]
    for arm, sets in (("loss-ctrl", []), ("loss-nossim", ["loss.ssim_weight=0"]), ("loss-ssim50", ["loss.ssim_weight=0.5"]),
                      ("loss-nosmooth", ["loss.smoothness=0"]), ("bins-inverse", ["model.depth_binning=inverse"]),
                      ("bins-log", ["model.depth_binning=log"]),
                      ("size-512x192", ["model.width=512", "model.height=192", "train.weights_any_size=true"]),
                      ("size-512x192-joint", ["model.width=512", "model.height=192", "train.weights_any_size=true",
                                              "train.freeze_teacher_epoch=99"]),
                      ("size-256x96-joint", ["train.freeze_teacher_epoch=99"])):
        for seed, tail in ((0, ""), (1, "-s1")):
            first, deps = jobs[f"ship-{arm}{tail}"]
            assert deps == ("ship-final8",) and _arg(first, "--weights") == ["P/ship-final8"] and _arg(first, "--steps") == ["1000"]
            assert _arg(first, "--set") == _arg(jobs["ship-final4"][0], "--set") + scenes + [f"train.seed={seed}"] + sets
            decay, deps = jobs[f"ship-{arm}-decay{tail}"]
            assert deps == (f"ship-{arm}{tail}",) and _arg(decay, "--weights") == [f"P/ship-{arm}{tail}"]
            assert _arg(decay, "--set") == _arg(first, "--set") + ["train.lr=1e-5"]
    # session 26: after each -joint arm, the teacher frozen again (fine_tune's default) at that arm's size
    for size, sets in (("512x192", ["model.width=512", "model.height=192", "train.weights_any_size=true"]),
                       ("256x96", [])):
        for seed, tail in ((0, ""), (1, "-s1")):
            frozen, deps = jobs[f"ship-size-{size}-joint-frozen{tail}"]
            assert deps == (f"ship-size-{size}-joint{tail}",) and _arg(frozen, "--weights") == [f"P/ship-size-{size}-joint{tail}"]
            assert _arg(frozen, "--set") == _arg(jobs["ship-final4"][0], "--set") + scenes + [f"train.seed={seed}"] + sets
            decay, deps = jobs[f"ship-size-{size}-joint-frozen-decay{tail}"]
            assert deps == (f"ship-size-{size}-joint-frozen{tail}",) and _arg(decay, "--set") == _arg(frozen, "--set") + ["train.lr=1e-5"]
    # session 23: ship-final9 and ship-final10 again with the decoder arm's switch, nothing else changed
    for arm, sets in (("wide", ["model.multi_dec_widths=16,32,64,128,256"]), ("imgskip", ["model.decoder_image_skip=true"])):
        prev = "ship-final8"
        for n in (9, 10):
            cmd, deps = jobs[f"ship-final{n}-{arm}"]
            plain = jobs[f"ship-final{n}"][0]
            assert deps == (prev,) and _arg(cmd, "--weights") == [f"P/{prev}"] and _arg(cmd, "--set") == _arg(plain, "--set") + sets
            assert _arg(cmd, "--steps") == _arg(plain, "--steps") and _arg(cmd, "--out") == [f"P/ship-final{n}-{arm}"]
            prev = f"ship-final{n}-{arm}"
    # session 17: the teach run and the fine-tune on more scenes, ship-teach's and ship-final4's commands plus the data
    for tag, data in (("1000x7", ["data.synthetic_sequences=1000"]),
                      ("3000x3", ["data.synthetic_sequences=3000", "data.synthetic_frames=3"])):
        t5, deps = jobs[f"ship-teach5-{tag}"]
        assert _arg(t5, "--weights") == ["P/ship-final4"] and deps == ("ship-final4",)
        assert _arg(t5, "--steps") == ["2400"] and _arg(t5, "--set") == _arg(teach, "--set") + data
        f5, deps = jobs[f"ship-final5-{tag}"]
        assert _arg(f5, "--weights") == [f"P/ship-teach5-{tag}"] and deps == (f"ship-teach5-{tag}",)
        assert _arg(f5, "--set") == _arg(jobs["ship-final4"][0], "--set") + data
        f6, deps = jobs[f"ship-final6-{tag}"]  # ship-final4's fine-tune continued on the scenes
        assert _arg(f6, "--weights") == ["P/ship-final4"] and deps == ("ship-final4",)
        assert _arg(f6, "--set") == _arg(jobs["ship-final4"][0], "--set") + data and _arg(f6, "--steps") == ["1000"]
    # session 18: that fine-tune continued on 3000 then 6000 scenes, 2000 steps at 1e-4 and 1000 at 1e-5 each
    scenes3, scenes6 = (["data.synthetic_sequences=3000", "data.synthetic_frames=3"],
                        ["data.synthetic_sequences=6000", "data.synthetic_frames=3"])
    for chain, start in (("", "ship-final5-3000x3"), ("b", "ship-final6-1000x7")):
        for n, steps, rate, data in ((7, "2000", [], scenes3), (8, "1000", ["train.lr=1e-5"], scenes3),
                                     (9, "2000", [], scenes6), (10, "1000", ["train.lr=1e-5"], scenes6)):
            cmd, deps = jobs[f"ship-final{n}{chain}"]
            assert deps == (start,) and _arg(cmd, "--weights") == [f"P/{start}"] and _arg(cmd, "--steps") == [steps]
            assert _arg(cmd, "--set") == _arg(jobs["ship-final4"][0], "--set") + data + rate
            start = f"ship-final{n}{chain}"
        noaug, deps = jobs[f"ship-final8{chain}-noaug"]
        assert deps == (f"ship-final8{chain}",) and _arg(noaug, "--steps") == ["1000"]
        assert _arg(noaug, "--set") == _arg(jobs["ship-final4"][0], "--set") + scenes3 + ["train.matching_augmentation=false"]
        decay, deps = jobs[f"ship-final7{chain}-decay"]
        assert deps == (pipe.LONGER_CHAINS[chain],) and _arg(decay, "--steps") == ["1000"]
        assert _arg(decay, "--set") == _arg(jobs["ship-final4"][0], "--set") + scenes3 + ["train.lr=1e-5"]
    # session 19: the 1e-5 step after -noaug, chain ""'s net under chain "b"'s teacher, the masked teach run
    cmd, deps = jobs["ship-final9-noaug-decay"]
    assert deps == ("ship-final8-noaug",) and _arg(cmd, "--set") == _arg(jobs["ship-final8-noaug"][0], "--set") + ["train.lr=1e-5"]
    cmd, deps = jobs["ship-hybrid"]
    assert deps == ("ship-final8", "ship-final6-1000x7") and _arg(cmd, "--weights") == ["P/ship-final8"]
    assert _arg(cmd, "--teacher") == ["P/ship-final6-1000x7"] and _arg(cmd, "--steps") == ["1000"]
    assert _arg(cmd, "--set") == _arg(jobs["ship-final4"][0], "--set") + scenes3
    t6, deps = jobs["ship-teach6-mask"]  # ship-teach5-3000x3 with the teacher's motion mask
    t5 = jobs["ship-teach5-3000x3"][0]
    assert deps == ("ship-final4",) and _arg(t6, "--steps") == ["2400"] and _arg(t6, "--weights") == ["P/ship-final4"]
    assert sorted(_arg(t6, "--set")) == sorted(_arg(t5, "--set") + ["loss.teacher_motion_mask_px=1.0"])
    f11, deps = jobs["ship-final11-mask"]  # the 1e-5 step straight after it, as ship-final7-decay's
    assert deps == ("ship-teach6-mask",) and _arg(f11, "--set") == _arg(jobs["ship-final7-decay"][0], "--set")
    # session 21: the 1e-5 step with the teacher training (the teach run's freezes), from ship-final8 and -noaug
    for name, start, sets in (("ship-teach7-decay", "ship-final8", []),
                              ("ship-teach7-decay-noaug", "ship-final8-noaug", ["train.matching_augmentation=false"])):
        cmd, deps = jobs[name]
        assert deps == (start,) and _arg(cmd, "--weights") == [f"P/{start}"] and _arg(cmd, "--steps") == ["1000"]
        assert _arg(cmd, "--set") == _arg(teach, "--set") + scenes3 + sets + ["train.lr=1e-5"]
    refit, deps = jobs["ship-final8-refit"]  # the flow net refit on ship-final8's input, a pretraining job
    assert refit[refit.index("pretrain") + 1] == "flow" and _arg(refit, "--weights") == ["P/ship-final8"]
    assert deps == ("ship-final8",) and _arg(refit, "--steps") == ["1600"]
    assert _arg(refit, "--set") == ["train.flow_pretrain_input=model"] and _arg(refit, "--lr") == ["1e-4"]
    newflow, deps = jobs["ship-final9-newflow"]  # ship-final8's own stage (1000 steps at 1e-5) from the refit
    assert deps == ("ship-final8-refit",) and _arg(newflow, "--set") == _arg(jobs["ship-final8"][0], "--set")
    assert _arg(newflow, "--steps") == ["1000"]
    (tmp_path / "ship-final8-refit").mkdir()
    (tmp_path / "ship-final8-refit" / "report.json").write_text("{}")
    assert pipe.done(tmp_path, "ship-final8-refit")
    (tmp_path / "ship-256-refit-s1").mkdir()  # a seed's refit is a pretraining stage too
    (tmp_path / "ship-256-refit-s1" / "report.json").write_text("{}")
    assert pipe.done(tmp_path, "ship-256-refit-s1")
    (tmp_path / "ship-512-pose-more").mkdir()
    assert not pipe.done(tmp_path, "ship-512-pose-more")
    (tmp_path / "ship-512-pose-more" / "report.json").write_text("{}")
    assert pipe.done(tmp_path, "ship-512-pose-more")
    assert pipe.SHIP_JOBS[-1] == "ship-final8"  # the shipped checkpoint, last of the default chain
    # (since session 19: the teach run on 3000 x 3 scenes, its fine-tune, 2000 steps more and the 1e-5 step)
    assert pipe.SHIP_JOBS[-4:] == ("ship-teach5-3000x3", "ship-final5-3000x3", "ship-final7", "ship-final8")
    # a pretraining stage is done by its report, the training job by the queue's done.json
    (tmp_path / "ship-matching").mkdir()
    (tmp_path / "ship-final").mkdir()
    assert not pipe.done(tmp_path, "ship-matching") and not pipe.done(tmp_path, "ship-final")
    (tmp_path / "ship-matching" / "report.json").write_text("{}")
    (tmp_path / "ship-final" / "report.json").write_text("{}")
    assert pipe.done(tmp_path, "ship-matching") and not pipe.done(tmp_path, "ship-final")
    (tmp_path / "ship-final" / "done.json").write_text("{}")
    assert pipe.done(tmp_path, "ship-final")
    (tmp_path / "ship-teach").mkdir()
    (tmp_path / "ship-teach" / "report.json").write_text("{}")
    assert not pipe.done(tmp_path, "ship-teach")  # a training job: the queue's done.json, not a report


def test_ablation_on_the_shipped_recipe_differs_from_its_last_stage_only_by_the_volumes_and_the_seed(tmp_path):
    """pipeline_synthetic ship-static4[-sN] / ship-final4-sN: ship-final4's own command with train.seed (both rows
    from ship-matching2, so the same teacher, pose net and features), the static row without the dynamic
    volume and the flow net; ship-rowR the middle rows of Table 5 (seed 0); the same pair on ship-final2 at its
    pinned 0.005; none queued by default; ablation_synthetic --ship reads them."""
    import subprocess
    import sys

    pipe = load_benchmark("pipeline_synthetic")
    jobs = pipe.jobs_for(Path("P"), [0, 1, 2], [])
    for recipe, shipped_name, static_name in (("final4", "ship-final4", "ship-static4"),
                                               ("final2", "ship-final2", "ship-static")):
        shipped = jobs[shipped_name][0]
        base = _arg(shipped, "--set")
        for seed in (0, 1, 2):
            tail = "" if seed == 0 else f"-s{seed}"
            static, deps = jobs[pipe.ship_job_name(0, seed, recipe)]
            assert pipe.ship_job_name(0, seed, recipe) == static_name + tail
            assert deps == ("ship-matching2",) and _arg(static, "--fusion") == ["static"]
            assert _arg(static, "--set") == base + [f"train.seed={seed}", "model.use_flow_net=false"]
            # the static model lacks parts of ship-matching2: a further (pretraining) --weights lets the start
            # leave them out, and it is that folder's own matching stage
            assert _arg(static, "--weights") == ["P/ship-matching2", "P/ship-matching2"]
            assert _arg(static, "--steps") == _arg(shipped, "--steps") and _arg(static, "--out") == [f"P/{static_name}{tail}"]
            if seed:
                full, deps = jobs[pipe.ship_job_name(6, seed, recipe)]
                assert deps == ("ship-matching2",) and _arg(full, "--fusion") == []
                assert _arg(full, "--set") == base + [f"train.seed={seed}"] and _arg(full, "--weights") == ["P/ship-matching2"]
                same = [a.replace(f"P/{shipped_name}", f"P/{shipped_name}{tail}") for a in shipped]
                i = same.index("--num-workers")
                assert full == same[:i] + ["--set", f"train.seed={seed}"] + same[i:]  # nothing else differs
        assert pipe.ship_job_name(6, 0, recipe) == shipped_name  # the chain's own run is seed 0
    assert pipe.ship_job_name(6, 0) == "ship-final4"  # by default session 16's recipe (the shipped one continues it)
    assert "loss.consistency_weight=0.005" in _arg(jobs["ship-final2"][0], "--set")
    assert not [a for a in _arg(jobs["ship-final4"][0], "--set") if a.startswith("loss.consistency_weight")]
    # the middle rows of Table 5: the same start with that row's fusion, APM and PD, per seed
    base = _arg(jobs["ship-final4"][0], "--set")
    for row, (fusion, apm, pd) in pipe.TABLE5_ROWS.items():
        for seed in (0, 2):
            cmd, deps = jobs[pipe.ship_job_name(row, seed)]
            assert pipe.ship_job_name(row, seed) == f"ship-row{row}" + (f"-s{seed}" if seed else "")
            assert deps == ("ship-matching2",) and _arg(cmd, "--fusion") == [fusion]
            assert _arg(cmd, "--weights") == ["P/ship-matching2", "P/ship-matching2"]
            assert _arg(cmd, "--set") == base + [f"train.seed={seed}", f"loss.apm={str(apm).lower()}",
                                                 f"loss.pyramid_distillation={str(pd).lower()}"]
            assert _arg(cmd, "--steps") == ["1000"] and _arg(cmd, "--out") == [f"P/{pipe.ship_job_name(row, seed)}"]
    default = subprocess.run([sys.executable, str(REPO / "benchmarks" / "pipeline_synthetic.py"), "--out",
                              str(tmp_path), "--seeds", "0,1", "--status"], capture_output=True, text=True, timeout=120)
    listed = [line.split()[0] for line in default.stdout.splitlines()]
    assert "ship-final4" in listed and "ship-final2" in listed and "static-s1" in listed
    assert not {"ship-static", "ship-static-s1", "ship-final2-s1", "ship-static4", "ship-final4-s1",
                "ship-row1"} & set(listed), default.stdout
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "ablation_synthetic.py"), "--ship", "--eval-only",
                        "--rows", "all"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "give --pipeline" in r.stderr, r.stderr[-1000:]
    for flag, names in ((["--ship"], ["ship-static4", "ship-row3", "ship-final4-s1"]),
                        (["--ship", "final2"], ["ship-static", "ship-row3", "ship-final2-s1"])):
        r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "ablation_synthetic.py"), "--eval-only",
                            "--pipeline", str(tmp_path), "--rows", "0,3,6", "--seeds", "0,1", "--test-sequences", "1",
                            "--test-frames", "3", "--out", str(tmp_path / "abl")] + flag,
                           capture_output=True, text=True, timeout=300)
        skipped = [line.split(" in ")[-1].split(",")[0] for line in r.stdout.splitlines() if "no run in" in line]
        assert r.returncode == 0 and [str(tmp_path / n) for n in names] == [s for s in skipped if s.endswith(tuple(names))], r.stdout + r.stderr[-1000:]


def test_ablation_on_the_shipped_chain_repeats_its_three_stages_per_seed_and_row(tmp_path):
    """pipeline_synthetic ship-static5-3000x3 -> ship-static7 -> ship-static8 and ship-final5-3000x3-sN ->
    ship-final7-sN -> ship-final8-sN: each the shipped chain's stage with train.seed (and the static row's
    switches), from ship-teach5-3000x3, each stage from its row's one before; not queued by default;
    ablation_synthetic --ship final8 reads rows 0 and 6 from the last stage."""
    import subprocess
    import sys

    pipe = load_benchmark("pipeline_synthetic")
    jobs = pipe.jobs_for(Path("P"), [0, 1, 2], [])
    for seed in (0, 1, 2):
        tail = "" if seed == 0 else f"-s{seed}"
        for row, extra in ((6, []), (0, ["--fusion", "static", "--set", "model.use_flow_net=false"])):
            prev = "ship-teach5-3000x3"
            for stage in pipe.CHAIN8:
                name = pipe.chain8_name(stage, row, seed)
                assert name == (stage if row == 6 else stage.replace("-final", "-static")) + tail
                if name == stage:
                    assert (row, seed) == (6, 0)
                    prev = name
                    continue
                cmd, deps = jobs[name]
                assert deps == (prev,)
                shipped = [a.replace(f"P/{jobs[stage][1][0]}", f"P/{prev}").replace(f"P/{stage}", f"P/{name}")
                           for a in jobs[stage][0]]
                i = shipped.index("--num-workers")
                assert cmd == shipped[:i] + ["--set", f"train.seed={seed}"] + extra + shipped[i:]  # nothing else differs
                prev = name
        assert pipe.ship_job_name(0, seed, "final8") == "ship-static8" + tail
        assert pipe.ship_job_name(6, seed, "final8") == "ship-final8" + tail
    # Table 5's middle rows, seed 0 only (rows 1 and 4 every seed): the shipped stage's command with the row's fusion, APM and PD
    assert pipe.CHAIN8_SEEDED_ROWS == (1, 4)
    for row, (fusion, apm, pd) in pipe.TABLE5_ROWS.items():
        for seed in (0, 1, 2):
            prev, sfx = "ship-teach5-3000x3", "" if seed == 0 else f"-s{seed}"
            for stage, tail in zip(pipe.CHAIN8, ("5-3000x3", "7", "8")):
                name = pipe.chain8_name(stage, row, seed)
                assert name == f"ship-row{row}-{tail}{sfx}"
                if seed and row not in (1, 4):
                    assert name not in jobs
                    continue
                cmd, deps = jobs[name]
                assert deps == (prev,) and _arg(cmd, "--weights") == [f"P/{prev}"] and _arg(cmd, "--fusion") == [fusion]
                assert _arg(cmd, "--set") == _arg(jobs[stage][0], "--set") + [
                    f"train.seed={seed}", f"loss.apm={str(apm).lower()}", f"loss.pyramid_distillation={str(pd).lower()}"]
                prev = name
            if seed == 0 or row in (1, 4):
                assert pipe.ship_job_name(row, seed, "final8") == prev
    # session 23: rows 5 (seed 0) and 6 (every seed) again with the APM in the authors' form, nothing else changed
    for row, seed in ((5, 0), (6, 0), (6, 1), (6, 2), (5, 1)):
        prev, sfx = "ship-teach5-3000x3", "" if seed == 0 else f"-s{seed}"
        for stage, tail in zip(pipe.CHAIN8, ("5-3000x3", "7", "8")):
            name = pipe.chain8_name(stage, row, seed, "apma")
            assert name == (f"ship-final{tail}" if row == 6 else f"ship-row{row}-{tail}") + "-apma" + sfx
            if (row, seed) == (5, 1):
                assert name not in jobs
                continue
            cmd, deps = jobs[name]
            plain = jobs[pipe.chain8_name(stage, row, seed)][0]  # (6, 0): the shipped stage itself, no train.seed
            assert deps == (prev,) and _arg(cmd, "--weights") == [f"P/{prev}"] and _arg(cmd, "--out") == [f"P/{name}"]
            shipped_sets = _arg(plain, "--set")
            if (row, seed) == (6, 0):
                shipped_sets = shipped_sets + ["train.seed=0"]
            assert _arg(cmd, "--set") == shipped_sets + ["loss.apm_form=authors"]
            assert _arg(cmd, "--fusion") == _arg(plain, "--fusion") and _arg(cmd, "--steps") == _arg(plain, "--steps")
            prev = name
        if (row, seed) != (5, 1):
            assert pipe.ship_job_name(row, seed, "final8-apma") == prev
    assert {pipe.ship_job_name(r, 0, "final8-apma") for r in range(5)} == {pipe.ship_job_name(r, 0, "final8") for r in range(5)}
    assert _arg(jobs["ship-static8"][0], "--set")[-3:] == ["train.lr=1e-5", "train.seed=0", "model.use_flow_net=false"]
    assert "train.lr=1e-5" in _arg(jobs["ship-static8-s1"][0], "--set") and _arg(jobs["ship-static7"][0], "--steps") == ["2000"]
    default = subprocess.run([sys.executable, str(REPO / "benchmarks" / "pipeline_synthetic.py"), "--out",
                              str(tmp_path), "--seeds", "0,1", "--status"], capture_output=True, text=True, timeout=120)
    listed = {line.split()[0] for line in default.stdout.splitlines()}
    assert "ship-final8" in listed and not {"ship-static8", "ship-final8-s1", "ship-static5-3000x3"} & listed
    # a job whose start is neither done nor queued: one line naming it, not a queue that waits for ever
    lone = subprocess.run([sys.executable, str(REPO / "benchmarks" / "pipeline_synthetic.py"), "--out",
                           str(tmp_path), "--jobs", "ship-static8"], capture_output=True, text=True, timeout=120)
    assert lone.returncode == 1 and "needs ship-static7, not done" in lone.stdout, lone.stdout + lone.stderr[-500:]
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "ablation_synthetic.py"), "--eval-only",
                        "--pipeline", str(tmp_path), "--rows", "0,6", "--seeds", "0,1", "--test-sequences", "1",
                        "--test-frames", "3", "--out", str(tmp_path / "abl"), "--ship", "final8",
                        "--run", f"6:1={tmp_path / 'elsewhere'}"],  # a named run not trained yet is skipped too
                       capture_output=True, text=True, timeout=300)
    skipped = [line.split(" in ")[-1].split(",")[0] for line in r.stdout.splitlines() if "no run in" in line]
    assert r.returncode == 0 and skipped == [str(tmp_path / n) for n in ("ship-static8", "ship-static8-s1",
                                                                         "ship-final8", "elsewhere")], r.stdout + r.stderr[-1000:]


def test_a_continued_training_job_starts_as_a_copy_that_resumes_without_start_weights(tmp_path):
    """pipeline_synthetic.prepare: ship-teach2 copies ship-teach (its checkpoints, not its done.json) and then
    resumes it, so its --weights are dropped (dsviz train --resume refuses them); a fresh training job keeps
    its start weights; an existing copy is not made again."""
    pipe = load_benchmark("pipeline_synthetic")
    jobs = pipe.jobs_for(tmp_path, [0], [])
    teach = tmp_path / "ship-teach"
    (teach / "weights_2400").mkdir(parents=True)
    (teach / "last").symlink_to("weights_2400")
    (teach / "done.json").write_text("{}")
    cmd = pipe.prepare(tmp_path, "ship-teach2", jobs["ship-teach2"][0])
    copy = tmp_path / "ship-teach2"
    assert (copy / "weights_2400").is_dir() and (copy / "last").is_symlink() and not (copy / "done.json").exists()
    assert "--weights" not in cmd and "--resume" in cmd and _arg(cmd, "--steps") == ["3600"]
    assert not pipe.done(tmp_path, "ship-teach2")
    fresh = pipe.prepare(tmp_path, "ship-final3", jobs["ship-final3"][0])
    assert _arg(fresh, "--weights") == [str(tmp_path / "ship-matching3")]
    (copy / "weights_2550").mkdir()
    pipe.prepare(tmp_path, "ship-teach2", jobs["ship-teach2"][0])
    assert (copy / "weights_2550").is_dir()  # its own progress is kept
    # a started run under another run's teacher resumes without --weights and --teacher (both refused then)
    assert _arg(pipe.prepare(tmp_path, "ship-hybrid", jobs["ship-hybrid"][0]), "--teacher") == [
        str(tmp_path / "ship-final6-1000x7")]
    (tmp_path / "ship-hybrid" / "weights_250").mkdir(parents=True)
    resumed = pipe.prepare(tmp_path, "ship-hybrid", jobs["ship-hybrid"][0])
    assert "--weights" not in resumed and "--teacher" not in resumed and "--resume" in resumed


def test_pipeline_queue_at_another_size_fine_tunes_every_stage_from_init():
    """pipeline_synthetic.jobs_for(size=, init=, pretrain_steps=): every job (pretraining included) runs at
    the size; each stage starts from init's same stage, accepting its other size; the step counts apply."""
    pipe = load_benchmark("pipeline_synthetic")
    jobs = pipe.jobs_for(Path("P"), [0], [], 1000, size=(512, 192), init="I", pretrain_steps={"pose": 300, "flow": 40},
                        pretrain_lr={"pose": 1e-4})
    for name, (cmd, _) in jobs.items():
        assert {"model.width=512", "model.height=192"} <= set(_arg(cmd, "--set")), name
    assert _arg(jobs["pose"][0], "--weights") == ["I/pre-pose"] and _arg(jobs["pose"][0], "--steps") == ["300"]
    assert _arg(jobs["pose"][0], "--lr") == ["0.0001"] and _arg(jobs["matching"][0], "--lr") == []
    assert _arg(jobs["matching"][0], "--weights") == ["I/pre-matching"] and _arg(jobs["matching"][0], "--steps") == []
    assert _arg(jobs["flow"][0], "--weights") == ["P/pre-matching", "I/pre-flow"] and _arg(jobs["flow"][0], "--steps") == ["40"]
    for stage in ("pose", "matching", "flow"):
        assert "train.weights_any_size=true" in _arg(jobs[stage][0], "--set")
    assert "train.weights_any_size=true" not in _arg(jobs["full"][0], "--set")  # it starts from P's own stages
    assert _arg(jobs["full"][0], "--weights") == ["P/pre-flow", "P/pre-pose"]
    plain = pipe.jobs_for(Path("P"), [0], [], 1000)
    assert not any(s.startswith("model.width") for s in _arg(plain["pose"][0], "--set"))


def test_pipeline_queue_from_one_weights_folder_starts_every_stage_from_it():
    """pipeline_synthetic.jobs_for(init_weights=W): pose and matching start from W; the flow stage loads W
    whole and then this queue's matching layers (a swapped order would throw the new matching stage away);
    init and init_weights together are refused."""
    pipe = load_benchmark("pipeline_synthetic")
    jobs = pipe.jobs_for(Path("P"), [0], [], 1000, size=(512, 192), init_weights="demo")
    assert _arg(jobs["pose"][0], "--weights") == ["demo"] and _arg(jobs["matching"][0], "--weights") == ["demo"]
    assert _arg(jobs["flow"][0], "--weights") == ["demo", "P/pre-matching"]
    for stage in ("pose", "matching", "flow"):
        assert "train.weights_any_size=true" in _arg(jobs[stage][0], "--set")
    assert _arg(jobs["full"][0], "--weights") == ["P/pre-flow", "P/pre-pose"]
    same_size = pipe.jobs_for(Path("P"), [0], [], 1000, init_weights="W")
    assert "train.weights_any_size=true" not in _arg(same_size["pose"][0], "--set")
    with pytest.raises(ValueError, match="not both"):
        pipe.jobs_for(Path("P"), [0], [], 1000, init="I", init_weights="W")


def test_ablation_reads_each_row_from_the_queue_job_that_trains_it():
    """benchmarks/ablation_synthetic.py --pipeline: row i, seed s is the folder of the queue's job that runs
    row i's switches (a swapped name would score one row as another), and it is refused without --eval-only."""
    import subprocess
    import sys

    abl, pipe = load_benchmark("ablation_synthetic"), load_benchmark("pipeline_synthetic")
    jobs = pipe.jobs_for(Path("P"), [0, 1], [], 1000)
    for i, (_, fusion, apm, pd) in enumerate(abl.ROWS):
        for seed in (0, 1):
            cmd = jobs[pipe.job_name(i, seed)][0]
            sets = _arg(cmd, "--set")
            assert _arg(cmd, "--out") == [f"P/{pipe.job_name(i, seed)}"] and f"train.seed={seed}" in sets
            assert (_arg(cmd, "--fusion") or ["both"]) == [fusion], (i, cmd)
            if i not in (0, 6):  # the two ends are the preset (6) and the preset with one volume (0)
                assert f"loss.apm={str(apm).lower()}" in sets and f"loss.pyramid_distillation={str(pd).lower()}" in sets
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "ablation_synthetic.py"), "--pipeline", "P"],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "add --eval-only" in r.stderr, r.stderr[-1000:]


def test_ablation_caches_each_test_split_in_its_own_file(tmp_path, monkeypatch):
    """ablation_synthetic.evaluate: a run scored on a larger test split keeps the default split's scores
    (one file per split), and each split's scores come back from its own cache."""
    abl = load_benchmark("ablation_synthetic")
    run = tmp_path / "run"
    (run / "best").mkdir(parents=True)
    (run / "best" / "depth.pth").write_bytes(b"w")
    calls = []
    monkeypatch.setattr(abl, "_evaluate", lambda folder, test: calls.append(test) or {"whole/abs_rel": float(len(test))})
    small = dict(split="test", sequences=6, frames=12, seed=0, size=[256, 96])
    big = dict(small, sequences=12)
    assert abl.evaluate(run, "x" * 6, small) == {"whole/abs_rel": 6.0}
    assert abl.evaluate(run, "x" * 12, big) == {"whole/abs_rel": 12.0}
    assert abl.evaluate(run, "unused", small) == {"whole/abs_rel": 6.0}  # from its cache, not replaced
    assert abl.evaluate(run, "unused", big) == {"whole/abs_rel": 12.0}
    assert len(calls) == 2
    assert sorted(p.name for p in run.glob("ablation_eval*.json")) == ["ablation_eval.json", "ablation_eval_12x12.json"]


def test_a_single_start_folder_may_hold_more_than_the_model_but_not_less(tmp_path):
    """load_weights with one folder: the static-only ablation row starts from a full DS-Depth checkpoint (its
    flow net and concat branch left out, the log says so); the full model from a static-only folder, or a
    folder of another frame size, is refused as before."""
    from dsdepth.checkpoint import CheckpointError, save_weights_folder

    cfg = micro_config(samples=3)
    torch.manual_seed(5)
    full = DSDepth(cfg.model)
    save_weights_folder(full, tmp_path / "full", cfg)
    static_cfg = micro_config(samples=3)
    static_cfg.model.fusion, static_cfg.model.use_flow_net = "static", False
    static = DSDepth(static_cfg.model)
    said = []
    P.load_weights(static, tmp_path / "full", log=said.append)
    assert "extra parts left out" in said[-1], said
    theirs = full.state_dict()
    mine = static.state_dict()
    assert set(mine) < set(theirs) and all(torch.equal(v, theirs[k]) for k, v in mine.items())
    save_weights_folder(static, tmp_path / "static", static_cfg)
    with pytest.raises(CheckpointError):  # the full model would lack its flow net
        P.load_weights(DSDepth(cfg.model), tmp_path / "static", log=said.append)
    other = micro_config(samples=3)
    other.model.width, other.model.height = cfg.model.width + 32, cfg.model.height
    save_weights_folder(DSDepth(other.model), tmp_path / "other", other)
    with pytest.raises(CheckpointError, match="saved for"):
        P.load_weights(DSDepth(static_cfg.model), tmp_path / "other", log=said.append)
