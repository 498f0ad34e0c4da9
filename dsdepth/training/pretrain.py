"""Pretraining stages from the renderer's truth: the stand-ins for the paper's ImageNet encoder and for
the synthetic ground-truth flow (FlyingChairs/Things) that flow networks are pretrained on.

Each stage trains one part of DS-Depth with a supervised loss on synthetic data and writes a run folder
(`weights_<step>/` in the official layout with the stage's state in its `trainer_state.pth`, `last`,
`pretrain.jsonl`, `report.json`) that the
next stage or `dsviz train --weights RUN_DIR` starts from:

- `pose`: the pose net (pose encoder + decoder) regresses T_cur_to_src of both source frames:
  `losses.pose_supervision_loss` (metres) plus the relative length error | |t| / |t_gt| - 1 |, which
  weighs a slow pair's error as much as a fast one's (the tail of the length error is the target);
  `train.pose_pretrain_rotation_weight` weighs the rotation term, `train.pose_pretrain_direction_weight`
  adds a direction term.
- `matching`: the matching encoder's layers 0-1 (the features the cost volumes compare) so that their
  own static volume, built under the true motion, puts the matching probability on the true depth bin:
  cross-entropy over the D hypotheses of softmax(-cost * s) (s a learnt sharpness), on static visible
  pixels whose true bin is observed in the source; `train.matching_pretrain_moving_weight` adds the same
  on moving pixels, of the dynamic volume under the true motion and the true residual flow.
- `flow`: the residual-flow net on the true residual flow, the true flow minus the rigid flow of the
  true depth and pose (pixels), as multi-scale end-point error (scale s weighted 2^-s); its input is
  what the model builds at inference from a teacher disparity that equals the truth, under the true pose
  (`train.flow_pretrain_input="truth"`), or from the loaded model's own teacher and pose net ("model": the
  refit of a trained model's flow net on the input it meets at inference).

Every stage resumes from its newest checkpoint (`resume=True`), as training does.
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable, Dict, Optional

import torch
import torch.nn.functional as F

from dsdepth.checkpoint import (STATE_FILE, CheckpointError, config_from_folder, load_state_into, resolve_weights,
                                save_weights_folder)
from dsdepth.config import Config
from dsdepth.evaluation.diagnostic_metrics import flow_to_grid, region_masks
from dsdepth.model.cost_volume import build_cost_volumes, nearest_bin
from dsdepth.model.geometry import normalised_to_pixels, residual_of_rigid
from dsdepth.model.model import DSDepth
from dsdepth.model.networks.decoders import widen_depth_decoder
from dsdepth.model.networks.flow_net import added_parts, grow_flow_net
from dsdepth.model.oracle import truth_on_grid
from dsdepth.training import run_dir as run_folder
from dsdepth.training.flying_patches import paste_flying_patches
from dsdepth.training.losses import pose_supervision_loss
from dsdepth.training.sampling import ResumableBatchSampler, SeededDataset, capture_rng, restore_rng
from dsdepth.training.train_data import build_datasets

STAGES = ("pose", "matching", "flow")
LOG_FILE = "pretrain.jsonl"
Tensor = torch.Tensor


def stage_modules(model: DSDepth, stage: str):
    """The modules a stage trains (everything else keeps its weights and gets no gradient)."""
    if stage == "pose":
        return [model.pose_encoder, model.pose]
    if stage == "matching":
        return [model.encoder.layer0, model.encoder.layer1]
    if stage == "flow":
        if model.flow is None:
            raise ValueError("pretrain flow: this model has no residual-flow net (model.use_flow_net=false)")
        return [model.flow]
    raise ValueError(f"pretraining stage must be one of {', '.join(STAGES)}, got {stage!r}")


def _static_visible(batch: Dict[str, Tensor]) -> Tensor:
    """B x 1 x H x W bool: the diagnostic numbers' `static_visible` region (valid depth, not moving,
    visible in the previous frame), so pretraining and its report score the pixels the evaluation does."""
    return region_masks(batch["gt_depth"], batch["gt_dynamic_mask"], batch["gt_occlusion"])["static_visible"][:, None]


def pose_loss(model: DSDepth, batch: Dict[str, Tensor], rotation_weight: float = 1.0,
              direction_weight: float = 0.0):
    """Supervised pose of frames -1 and +1: pose_supervision_loss (metres; its rotation term x
    rotation_weight) + mean relative length error + direction_weight x the direction term
    (|t/|t| - t_gt/|t_gt||_1, pose_supervision_loss's "direction" translation without its rotation)."""
    cur = batch["color_aug/0"]
    poses = {f: model.predict_pose(cur, batch[f"color_aug/{f}"], f) for f in (-1, 1)}
    loss = pose_supervision_loss(poses, batch, "metres", rotation_weight)
    if direction_weight:
        loss = loss + direction_weight * pose_supervision_loss(poses, batch, "direction", 0.0)
    rel = []
    for f, T in poses.items():
        n_gt = batch[f"gt_pose/{f}"][:, :3, 3].norm(dim=1)
        rel.append(((T[:, :3, 3].norm(dim=1) - n_gt).abs() / n_gt.clamp_min(0.05)))
    rel = torch.cat(rel)
    return loss + rel.mean(), {"length_error_median": float(rel.detach().median())}


def _moving_visible(batch: Dict[str, Tensor]) -> Tensor:
    """B x 1 x H x W bool: moving pixels (the diagnostic numbers' `moving` region) visible in frame -1."""
    regions = region_masks(batch["gt_depth"], batch["gt_dynamic_mask"], batch["gt_occlusion"])
    return (regions["moving"] & ~regions["occluded"])[:, None]


def true_residual_on_grid(batch: Dict[str, Tensor], size) -> Tensor:
    """B x 2 x h x w: the true residual flow of frame -1 in grid pixels (`flow_to_grid`), as the diagnostics'
    `oracle_dynamic` adds it (at the true depth a moving pixel's hypothesis then lands on its true
    correspondence, Eq. 13)."""
    return flow_to_grid(true_residual_flow(batch)[0], size)


def _scored_pixels(batch: Dict[str, Tensor], region: Tensor, size, bins: Tensor, volumes):
    """(true depth B x h x w, its nearest bin, keep B x h x w bool) of a region's grid pixels (`truth_on_grid`)
    whose true depth lies in the bins and whose true bin every one of `volumes` observes."""
    depth, valid = truth_on_grid(batch["gt_depth"], region, size)
    true_bin = nearest_bin(depth, bins)
    keep = valid & (depth >= bins[0]) & (depth <= bins[-1])
    for v in volumes:
        keep &= ~v.missing.gather(1, true_bin.unsqueeze(1))[:, 0]
    return depth, true_bin, keep


def matching_loss(model: DSDepth, batch: Dict[str, Tensor], log_sharpness: Tensor, moving_weight: float = 0.0):
    """Cross-entropy of the true bin under softmax(-cost * exp(log_sharpness)) of the static volume that
    layers 0-1 build between frames 0 and -1 under the true pose, at the model's bins and 1/4 grid, on static
    visible pixels. moving_weight > 0 (`train.matching_pretrain_moving_weight`) adds, with that weight, the
    same cross-entropy on moving pixels visible in the source, of the dynamic volume: the true pose plus the
    true residual flow (`true_residual_on_grid`), so the features also learn to match the moving objects."""
    enc = model.encoder
    _, cur = enc.extract(batch["color_aug/0"])
    _, src = enc.extract(batch["color_aug/-1"])
    bins, size = model.bins(), cur.shape[2:]
    flows = [None] + ([true_residual_on_grid(batch, size)] if moving_weight else [])
    vols = build_cost_volumes(cur, src, batch["gt_pose/-1"], batch["K/2"], bins, flows, enc.form)
    terms = [(vols[0], _static_visible(batch), 1.0, "")]
    if moving_weight:
        terms.append((vols[1], _moving_visible(batch), moving_weight, "_moving"))
    loss, info = None, {}
    for vol, region, weight, tag in terms:
        _, true_bin, keep = _scored_pixels(batch, region, size, bins, [vol])
        if not keep.any():
            continue
        logits = -vol.cost * log_sharpness.exp()
        ce = weight * F.cross_entropy(logits.permute(0, 2, 3, 1)[keep], true_bin[keep])
        loss = ce if loss is None else loss + ce
        info["top1" + tag] = float((vol.cost.argmin(1)[keep] == true_bin[keep]).float().mean())
    return loss, info


def true_disparity(depth: Tensor, min_depth: float, max_depth: float) -> Tensor:
    """The sigmoid disparity (disp_to_depth's input) that maps to `depth` (B x 1 x H x W metres; 0 =
    no depth, e.g. sky: the far end) in [min_depth, max_depth]."""
    d = torch.where(depth > 0, depth, torch.full_like(depth, max_depth)).clamp(min_depth, max_depth)
    return ((1.0 / d - 1.0 / max_depth) / (1.0 / min_depth - 1.0 / max_depth)).clamp(0, 1)


def true_residual_flow(batch: Dict[str, Tensor]):
    """(residual B x 2 x H x W pixels, valid B x 1 x H x W): gt_flow minus the rigid flow of the true
    depth and pose, where there is a depth."""
    valid = batch["gt_depth"] > 0
    return residual_of_rigid(batch["gt_flow"], batch["gt_depth"], valid, batch["K/0"], batch["gt_pose/-1"]) * valid, valid


FLOW_INPUTS = ("truth", "model")


def check_flow_input(teacher: str) -> None:
    """ValueError naming `train.flow_pretrain_input` unless `teacher` is one of FLOW_INPUTS."""
    if teacher not in FLOW_INPUTS:
        raise ValueError(f"train.flow_pretrain_input must be one of {', '.join(FLOW_INPUTS)}, got {teacher!r}")


def flow_input_motion(model: DSDepth, batch: Dict[str, Tensor], cur: Tensor, src: Tensor, teacher: str = "truth"):
    """(teacher disparity B x 1 x H x W, T_cur_to_src B x 4 x 4) the flow net's input is built from for
    the current frame `cur` and the source `src` (frame -1 of `batch`, B x 3 x H x W): "truth" the true
    depth's disparity and the true pose; "model" the teacher's disparity and the pose net's motion (no
    gradient; those nets are in eval mode during the flow stage), as at inference."""
    if teacher == "truth":
        cfg = model.cfg
        return true_disparity(batch["gt_depth"], cfg.min_depth, cfg.max_depth), batch["gt_pose/-1"]
    check_flow_input(teacher)
    nets = (model.mono_encoder, model.mono_depth, model.pose_encoder, model.pose)
    modes = [m.training for m in nets]
    try:
        for m in nets:
            m.eval()
        with torch.no_grad():
            return model.predict_mono(cur)[0], model.predict_pose(cur, src, -1)
    finally:
        for m, was in zip(nets, modes):
            m.train(was)


def flow_loss(model: DSDepth, batch: Dict[str, Tensor], teacher: str = "truth"):
    """Multi-scale EPE (pixels of each scale, weight 2^-s) of the residual-flow net for frame -1, the mean
    over moving pixels and the mean over static ones weighted alike: with one mean over all pixels (95%
    static, target 0) the net found exact zero everywhere, its last ReLUs dead (1% active after 800 steps).
    teacher: what the input is built from (`flow_input_motion`); the target is the true residual."""
    cur, src = batch["color_aug/0"], batch["color_aug/-1"]
    disp, T = flow_input_motion(model, batch, cur, src, teacher)
    flows = model.predict_residual_flow(cur, src, disp, batch["K/0"], T)
    target, valid = true_residual_flow(batch)
    H, W = target.shape[2:]
    loss, epe0 = 0.0, None
    for s, f in flows.items():
        h, w = f.shape[2:]
        m = F.adaptive_avg_pool2d(valid.float(), (h, w))
        t = F.adaptive_avg_pool2d(target, (h, w)) / m.clamp_min(1e-6) * target.new_tensor([w / W, h / H]).view(1, 2, 1, 1)
        epe = (normalised_to_pixels(f) - t).norm(dim=1, keepdim=True)
        dyn = F.adaptive_avg_pool2d(batch["gt_dynamic_mask"] * valid, (h, w)) / m.clamp_min(1e-6)
        term = 0.0
        for region in ((m > 0.5) & (dyn >= 0.5), (m > 0.5) & (dyn < 0.5)):
            if region.any():
                term = term + 0.5 * (epe * region).sum() / region.sum()
        loss = loss + term * 2.0 ** -s
        if s == 0:
            moving = (batch["gt_dynamic_mask"] > 0.5) & valid
            epe0 = float((epe.detach() * moving).sum() / moving.sum().clamp_min(1)) if moving.any() else float("nan")
    return loss, {"epe_moving_px": epe0}


def _narrower_decoder(donor: DSDepth, model: DSDepth, left) -> bool:
    """Whether the tensors `left` unloaded are all the multi-frame depth decoder's and the donor's is a
    narrower one of the same encoder widths, which `widen_depth_decoder` can widen."""
    a, b = donor.depth.num_ch_dec, model.depth.num_ch_dec
    ia, ib = donor.depth.image_channels, model.depth.image_channels
    return (bool(left) and all(k.startswith("depth.") for k in left) and (a != b or ia != ib) and len(a) == len(b)
            and all(x <= y for x, y in zip(a, b)) and donor.depth.num_ch_enc == model.depth.num_ch_enc
            and ia in (0, ib))


def _flow_net_grown(donor: DSDepth, model: DSDepth, left) -> str:
    """What this model's flow net adds to the donor's (`added_parts`, joined for the log), where the tensors `left`
    unloaded are all the flow net's and the two nets have the same widths, so `grow_flow_net` can fill it; else ""."""
    if not (left and all(k.startswith("flow.") for k in left) and donor.flow is not None and model.flow is not None
            and (donor.cfg.flow_conv, donor.cfg.flow_up) == (model.cfg.flow_conv, model.cfg.flow_up)):
        return ""
    try:
        return " and ".join(added_parts(donor.flow, model.flow))
    except ValueError:
        return ""


def _widening(donor: DSDepth, model: DSDepth) -> str:
    a, b = donor.depth.num_ch_dec, model.depth.num_ch_dec
    parts = [f"widened from {a} to {b}"] if a != b else []
    if model.depth.image_channels > donor.depth.image_channels:
        parts.append("given the image at full resolution")
    return " and ".join(parts)


def load_weights(model: DSDepth, weights, log: Callable[[str], None] = print, any_size: bool = False) -> None:
    """weights: one folder/run, or a list: the first is loaded whole, each further one must be a
    pretraining run (or one of its checkpoints) and gives only the modules its stage trained -- so
    stages that train different parts can run side by side and be joined (pose + matching -> flow).
    The first folder may hold parts this model lacks (an ablation row: the static-only model has no flow
    net and no concat branch); those are left out and the log says so. Alone, it must then hold every
    tensor of this model, at its frame size; in a list, the further folders may give what it lacks.
    any_size: the weights may have been saved for another frame size (`train.weights_any_size`)."""
    items = [weights] if isinstance(weights, (str, Path)) else list(weights)
    first = resolve_weights(items[0], newest_without_last=True)
    try:
        load_state_into(model, first, any_size)
        log(f"starting from the weights in {first}")
    except CheckpointError as e:  # an ablation row without some part (the static row has no flow net)
        donor_cfg = config_from_folder(first).model
        same_size = any_size or (donor_cfg.width, donor_cfg.height) == (model.cfg.width, model.cfg.height)
        if len(items) == 1 and not same_size:
            raise
        donor = DSDepth(donor_cfg)
        load_state_into(donor, first)
        theirs, mine = donor.state_dict(), model.state_dict()
        take = {k: v for k, v in theirs.items() if k in mine and mine[k].shape == v.shape}
        left = sorted(set(mine) - set(take))
        widened = _narrower_decoder(donor, model, left)
        if widened:  # a multi-frame decoder saved narrower (`model.multi_dec_widths`): widened, its function kept
            left = [k for k in left if not k.startswith("depth.")]
        grown = _flow_net_grown(donor, model, left)
        if grown:  # a flow net saved without a correlation volume or block match: given them, its flow kept
            left = []
        if len(items) == 1 and left:  # alone, it must be a superset of this model
            raise
        model.load_state_dict(take, strict=False)
        if widened:
            widen_depth_decoder(donor.depth, model.depth)
        if grown:
            grow_flow_net(donor.flow, model.flow)
        log(f"starting from the weights in {first}: {len(take)} of {len(mine)} tensors ({e}); "
            f"not in it: {', '.join(left[:4])}{' ...' if len(left) > 4 else ''}" if left else
            f"starting from the weights in {first}, its multi-frame depth decoder {_widening(donor, model)} "
            f"with its function kept" if widened else
            f"starting from the weights in {first}, its flow net given {grown} with its flow kept" if grown else
            f"starting from the weights in {first} ({len(take)} tensors; its extra parts left out)")
    for item in items[1:]:
        folder = resolve_weights(item, newest_without_last=True)
        stage = pretrain_stage(folder)
        if stage is None:
            raise ValueError(f"{item}: not a `dsviz pretrain` run; only the first --weights may be any weights folder")
        donor = DSDepth(config_from_folder(folder).model)
        load_state_into(donor, folder)
        for mine, theirs in zip(stage_modules(model, stage), stage_modules(donor, stage)):
            mine.load_state_dict(theirs.state_dict())
        log(f"  + the {stage} stage's modules from {folder}")


def load_teacher(model: DSDepth, weights, log: Callable[[str], None] = print) -> None:
    """The single-frame teacher (mono encoder and decoder) from another weights folder, in place of the
    one loaded with the rest: the multi-frame net of one run fine-tuned against another run's teacher
    (`dsviz train --teacher`). The teacher's depth is the consistency loss's target and the residual-flow
    net's input, so both follow it; the encoders must have the same widths."""
    folder = resolve_weights(weights, newest_without_last=True)
    donor = DSDepth(config_from_folder(folder).model)
    load_state_into(donor, folder)
    for name in ("mono_encoder", "mono_depth"):
        mine, theirs = getattr(model, name).state_dict(), getattr(donor, name).state_dict()
        bad = [k for k in mine if k not in theirs or theirs[k].shape != mine[k].shape]
        if bad:
            raise CheckpointError(f"--teacher {weights}: its {name} does not fit this model ({bad[0]})")
        getattr(model, name).load_state_dict(theirs)
    log(f"  + the teacher (mono encoder and decoder) from {folder}")


@torch.no_grad()
def stage_report(model: DSDepth, stage: str, dataset, device="cpu", batch_size: int = 4) -> Dict[str, float]:
    """Held-out numbers of a stage (eval mode): pose -> `pose_errors`; matching -> top-1 and δ<1.25 of the
    features' and of the raw-RGB oracle's lowest-cost depth under the true motion, same pixels (static
    visible, true bin observed by both); flow -> EPE of the full-resolution residual flow on moving pixels,
    the true residual's mean magnitude there, and the flow's mean magnitude on static pixels (px), with the
    input built from the truth and (`model_input_*`) from the model's teacher and pose net."""
    from dsdepth.evaluation.pose_errors import pose_errors
    from dsdepth.model.oracle import oracle_cost_volume

    if stage == "pose":
        return pose_errors(model, dataset, batch_size, device)
    was = model.training
    model.eval()
    acc: Dict[str, float] = {}

    def add(k, v, n):
        acc[k] = acc.get(k, 0.0) + float(v)
        acc["n_" + k] = acc.get("n_" + k, 0.0) + float(n)

    try:
        for batch in torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False):
            batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
            if stage == "matching":
                enc, bins = model.encoder, model.bins()
                _, cur = enc.extract(batch["color/0"])
                _, src = enc.extract(batch["color/-1"])
                size = cur.shape[2:]
                res = true_residual_on_grid(batch, size)
                static_vol, dynamic_vol = build_cost_volumes(cur, src, batch["gt_pose/-1"], batch["K/2"], bins,
                                                             [None, res], enc.form)
                rgb = lambda flow: oracle_cost_volume(batch["color/0"], batch["color/-1"], batch["gt_pose/-1"],  # noqa: E731
                                                      batch["K/0"], bins, size, residual_flow=flow)
                # static visible pixels in the static volumes; moving ones (visible in the source) in the
                # dynamic volumes, with the true residual flow: `*_moving`
                for tag, region, vols in (("", _static_visible(batch), {"features": static_vol, "oracle": rgb(None)}),
                                          ("_moving", _moving_visible(batch),
                                           {"features": dynamic_vol, "oracle": rgb(res)})):
                    depth, true_bin, keep = _scored_pixels(batch, region, size, bins, vols.values())
                    for name, v in vols.items():
                        arg = v.cost.argmin(1)
                        pred = bins[arg]
                        add(f"{name}_top1{tag}", (arg == true_bin)[keep].sum(), keep.sum())
                        add(f"{name}_delta{tag}",
                            (torch.maximum(pred / depth.clamp_min(1e-6), depth / pred) < 1.25)[keep].sum(), keep.sum())
            else:
                target, valid = true_residual_flow(batch)
                moving = valid & (batch["gt_dynamic_mask"] > 0.5)
                static = valid & (batch["gt_dynamic_mask"] < 0.5)
                add("true_residual_moving_px", (target.norm(dim=1, keepdim=True) * moving).sum(), moving.sum())
                cur, src = batch["color/0"], batch["color/-1"]
                for teacher, prefix in (("truth", ""), ("model", "model_input_")):
                    disp, T = flow_input_motion(model, batch, cur, src, teacher)
                    pred = normalised_to_pixels(model.predict_residual_flow(cur, src, disp, batch["K/0"], T)[0])
                    add(prefix + "epe_moving_px", ((pred - target).norm(dim=1, keepdim=True) * moving).sum(), moving.sum())
                    add(prefix + "flow_static_px", (pred.norm(dim=1, keepdim=True) * static).sum(), static.sum())
    finally:
        model.train(was)
    return {k: acc[k] / max(acc["n_" + k], 1) for k in acc if not k.startswith("n_")}


def with_patches(batch: Dict[str, Tensor], cfg: Config, step: int) -> Dict[str, Tensor]:
    """The flow stage's batch with `train.flow_pretrain_patches` flying patches per sample, drawn from a
    generator seeded by (train.seed, step): a resumed run pastes the same patches at the same step."""
    g = torch.Generator().manual_seed(cfg.train.seed * 1_000_003 + step)
    W = batch["gt_depth"].shape[-1]
    return paste_flying_patches(batch, cfg.train.flow_pretrain_patches, cfg.train.flow_pretrain_patch_residual * W,
                                g, cfg.model.max_depth)


def pretrain_stage(folder: Path) -> Optional[str]:
    """The stage a weights folder was pretrained by (its trainer_state.pth says), else None."""
    f = Path(folder) / STATE_FILE
    if not f.is_file():
        return None
    state = torch.load(f, map_location="cpu", weights_only=False)
    return state.get("stage") if isinstance(state, dict) else None


def _newest(out: Path) -> Optional[Path]:
    newest = run_folder.newest_checkpoint(out)
    return newest if newest is not None and pretrain_stage(newest) else None


def stage_loss(model: DSDepth, stage: str, batch: Dict[str, Tensor], log_sharpness: Optional[Tensor],
               flow_teacher: str = "truth", rotation_weight: float = 1.0, direction_weight: float = 0.0,
               moving_weight: float = 0.0):
    """(loss or None, info) of one batch for `stage`; flow_teacher: `flow_input_motion`'s choice;
    rotation_weight, direction_weight: `pose_loss`'s; moving_weight: `matching_loss`'s."""
    if stage == "pose":
        return pose_loss(model, batch, rotation_weight, direction_weight)
    if stage == "matching":
        return matching_loss(model, batch, log_sharpness, moving_weight)
    return flow_loss(model, batch, flow_teacher)


def _start(cfg: Config, stage: str, out: Path, weights, resume: bool, lr: float, device, log):
    """(model, optimizer, log-sharpness or None, step) of a new or resumed stage run in `out`; only the
    stage's modules (and the matching stage's sharpness) require a gradient."""
    torch.manual_seed(cfg.train.seed)
    model = DSDepth(cfg.model)
    started = out.exists() and any(out.glob("weights_*"))
    newest = _newest(out) if resume else None
    if resume and newest is None and started:
        raise ValueError(f"{out} has no pretraining checkpoint to resume")
    if not resume and started:
        raise ValueError(f"{out} already holds a run: pass --resume to continue it or choose another --out")
    if newest is not None:
        load_state_into(model, newest)
    elif weights:
        load_weights(model, weights, log, cfg.train.weights_any_size)
    model.to(device).train()
    model.requires_grad_(False)
    params = [p for m in stage_modules(model, stage) for p in m.parameters()]
    for p in params:
        p.requires_grad_(True)
    sharp = torch.zeros((), device=device, requires_grad=True) if stage == "matching" else None
    opt = torch.optim.Adam(params + ([sharp] if sharp is not None else []), lr=lr)
    if newest is None:
        return model, opt, sharp, 0
    state = torch.load(newest / STATE_FILE, map_location="cpu", weights_only=False)
    if state["stage"] != stage:
        raise ValueError(f"{out} is a {state['stage']!r} pretraining run, not {stage!r}")
    opt.load_state_dict(state["optimizer"])
    if sharp is not None:
        sharp.data.fill_(state["log_sharpness"])
    restore_rng(state["rng"])
    log(f"resuming {stage} pretraining at step {state['step']} from {newest}")
    return model, opt, sharp, state["step"]


def pretrain(cfg: Config, stage: str, out, steps: int, weights=None, resume: bool = False, lr: float = 1e-3,
             device: str = "cpu", checkpoint_every: int = 250, log_every: int = 25,
             log: Callable[[str], None] = print) -> dict:
    """Runs one stage for `steps` optimizer steps on cfg's training data (batch cfg.train.batch_size;
    Adam at `lr`, a tenth of it for the last quarter of the steps);
    returns {"step", "folder", "metrics", "report"} (the last logged metrics, the held-out numbers).
    weights: what to start from (`load_weights`; ignored when resuming a run that has a checkpoint)."""
    check_flow_input(cfg.train.flow_pretrain_input)  # before any data is built
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    device = torch.device(device)
    model, opt, sharp, step = _start(cfg, stage, out, weights, resume, lr, device, log)
    train_set, val_set = build_datasets(cfg)
    sampler = ResumableBatchSampler(len(train_set), cfg.train.batch_size, cfg.train.seed)
    loader = torch.utils.data.DataLoader(SeededDataset(train_set), batch_sampler=sampler,
                                         num_workers=cfg.train.num_workers)
    metrics: Dict[str, float] = {}
    t0, done0 = time.time(), step

    def save():
        state = {"stage": stage, "step": step, "optimizer": opt.state_dict(), "rng": capture_rng(),
                 "log_sharpness": sharp.item() if sharp is not None else None}
        folder = save_weights_folder(model, out / f"weights_{step}", cfg, state)
        run_folder.point_last(out, folder)
        run_folder.prune(out, cfg.train.keep_checkpoints)
        return folder

    folder = None
    while step < steps:
        sampler.set_epoch(step // sampler.batches_per_epoch, step % sampler.batches_per_epoch)
        for batch in loader:
            batch = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
            if stage == "flow" and cfg.train.flow_pretrain_patches > 0:
                batch = with_patches(batch, cfg, step)
            loss, info = stage_loss(model, stage, batch, sharp, cfg.train.flow_pretrain_input,
                                    cfg.train.pose_pretrain_rotation_weight,
                                    cfg.train.pose_pretrain_direction_weight,
                                    cfg.train.matching_pretrain_moving_weight)
            if loss is None:
                continue
            for g in opt.param_groups:  # a tenth of the rate for the last quarter: the fine end of a regression
                g["lr"] = lr * (0.1 if step >= 0.75 * steps else 1.0)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            metrics = {"loss": float(loss.detach()), **info}
            if step % log_every == 0 or step == steps:
                rate = (step - done0) / max(time.time() - t0, 1e-6)
                run_folder.append_jsonl(out / LOG_FILE, {"step": step, **metrics})
                log(f"pretrain {stage}: step {step}/{steps} " + " ".join(f"{k} {v:.4g}" for k, v in metrics.items())
                    + f" ({rate:.2f} it/s)")
            if step % checkpoint_every == 0 or step == steps:
                folder = save()
            if step >= steps:
                break
    if folder is None:
        folder = _newest(out) or save()
    report = stage_report(model, stage, val_set, device) if val_set is not None and len(val_set) else {}
    if report:
        run_folder.write_text_atomic(out / "report.json", json.dumps({"step": step, **report}, indent=2))
        log(f"held-out ({len(val_set)} validation samples): " + ", ".join(f"{k} {v:.4g}" for k, v in report.items()))
    return {"step": step, "folder": str(folder), "metrics": metrics, "report": report}
