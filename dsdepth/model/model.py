"""DSDepth: the single-frame teacher, pose net, residual-flow net and the multi-frame net composed
into one forward. It returns `Outputs` and, on request, `Diagnostics`; it never logs.

Forward order (Fig. 4 of the paper): pose net -> teacher depth -> rigid flow of the teacher ->
residual-flow net -> static + dynamic cost volumes at 1/4 resolution -> fusion -> depth decoder.
Which of the paper's and the authors' variants each step follows is the config's (docs/FIDELITY.md).
"""
from __future__ import annotations

from typing import Dict, Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from dsdepth.config import ModelConfig
from dsdepth.model.cost_volume import CostForm, build_cost_volumes, depth_bins, lowest_cost_depth, without_matching
from dsdepth.model.geometry import (normalised_to_pixels, residual_of_rigid, rigid_flow, transformation_from_parameters,
                                    warp_by_flow)
from dsdepth.model.networks.decoders import DepthDecoder, PoseDecoder, disp_to_depth
from dsdepth.model.networks.flow_net import ResidualFlowNet, flow_net_input, rigid_error_norm
from dsdepth.model.networks.matching_encoder import MatchingEncoder
from dsdepth.model.networks.resnet import IMAGENET_MEAN, IMAGENET_STD, ResnetEncoder
from dsdepth.model.oracle import oracle_cost_volume
from dsdepth.model.outputs import Diagnostics, Outputs
from dsdepth.model.photometric import reprojection_error

Tensor = torch.Tensor


def cost_form(cfg: ModelConfig) -> CostForm:
    return CostForm(cfg.cost_metric, cfg.cost_alpha, 0.5 if cfg.cost_ssim_term == "authors" else 1.0,
                    cfg.cost_l1_term == "shared_min", cfg.cost_edge_mask)


ORACLE_FLOW_FIELDS = ("gt_flow", "gt_depth", "gt_pose/-1")


def true_residual_flows(batch: Dict[str, Tensor], like: Dict[int, Tensor]) -> Dict[int, Tensor]:
    """`model.oracle_residual_flow`: frame -1's true residual flow, gt_flow minus the rigid flow of gt_depth
    under gt_pose/-1 (0 where gt_depth is 0), in the flow net's normalised units at each of its scales
    (`like`: {s: B x 2 x h_s x w_s}, the net's own output, for the sizes). The unit is resolution-free, so
    each scale is the full-resolution flow resized bilinearly."""
    missing = [k for k in ORACLE_FLOW_FIELDS if k not in batch]
    if missing:
        raise ValueError(f"model.oracle_residual_flow needs the true flow: the batch has no {', '.join(missing)} "
                         f"(synthetic data only)")
    valid = batch["gt_depth"] > 0
    res = residual_of_rigid(batch["gt_flow"], batch["gt_depth"], valid, batch["K/0"], batch["gt_pose/-1"])
    H, W = res.shape[2:]
    norm = res * valid / res.new_tensor([(W - 1) / 2.0, (H - 1) / 2.0]).view(1, 2, 1, 1)
    return {s: norm if f.shape[2:] == (H, W) else
            F.interpolate(norm, size=f.shape[2:], mode="bilinear", align_corners=True) for s, f in like.items()}


class DSDepth(nn.Module):
    """Submodules map one-to-one onto the official weights folder: encoder (matching encoder),
    depth, mono_encoder, mono_depth, pose_encoder, pose, flow."""

    def __init__(self, cfg: ModelConfig = None):
        super().__init__()
        cfg = cfg or ModelConfig()
        if cfg.height % 32 or cfg.width % 32:
            raise ValueError(f"height and width must be multiples of 32, got {cfg.width}x{cfg.height}")
        self.cfg = cfg
        w = cfg.enc_widths
        self.encoder = MatchingEncoder(cfg.num_layers, w, cfg.num_depth_bins, cfg.fusion, cost_form(cfg),
                                       cfg.fusion_form, cfg.decoder_skip, cfg.cost_volume_grad, cfg.pretrained)
        self.depth = DepthDecoder(self.encoder.num_ch_enc, cfg.multi_dec_widths or cfg.dec_widths,
                                  image_channels=3 if cfg.decoder_image_skip else 0)
        self.mono_encoder = ResnetEncoder(cfg.num_layers, w, 1, cfg.pretrained)
        self.mono_depth = DepthDecoder(self.mono_encoder.num_ch_enc, cfg.dec_widths)
        self.pose_encoder = ResnetEncoder(cfg.num_layers, cfg.pose_enc_widths or w, 2, cfg.pretrained)
        self.pose = PoseDecoder(self.pose_encoder.num_ch_enc, cfg.pose_dec_width, translation_scale=cfg.pose_translation_scale)
        self.flow = (ResidualFlowNet(cfg.flow_conv, cfg.flow_up, cfg.flow_scale, cfg.flow_correlation,
                                     cfg.flow_block_match, cfg.flow_match_gate)
                     if cfg.use_flow_net else None)
        if cfg.init_depth:
            for dec in (self.depth, self.mono_depth):
                dec.init_depth(cfg.init_depth, cfg.min_depth, cfg.max_depth)
        if cfg.fusion != "static" and self.flow is None:
            raise ValueError(f"fusion {cfg.fusion!r} needs the residual-flow net (use_flow_net=True)")
        # adaptive depth-bin range, saved in encoder.pth as min_depth_bin / max_depth_bin
        self.register_buffer("min_depth_bin", torch.tensor(float(cfg.min_depth_bin)))
        self.register_buffer("max_depth_bin", torch.tensor(float(cfg.max_depth_bin)))
        # why parts are frozen: "teacher" (freeze_teacher_epoch), "matching", "flow", "pose" (train.freeze_*);
        # a module learns only while no reason holds it, so lifting one never thaws another's
        self._freeze = {"teacher": False, "matching": False, "flow": False, "pose": False}
        self.rigid_error_fn = rigid_error_norm  # or its compiled version (dsdepth.model.compiled)

    # ----------------------------------------------------------------- parts
    @property
    def frozen_modules(self):
        return [m for m in (self.mono_encoder, self.mono_depth, self.pose_encoder, self.pose, self.flow) if m is not None]

    def _freeze_groups(self) -> Dict[str, list]:
        return {"teacher": self.frozen_modules, "matching": [self.encoder.layer0, self.encoder.layer1],
                "flow": [self.flow] if self.flow is not None else [], "pose": [self.pose_encoder, self.pose]}

    def _set_frozen(self, reason: str, frozen: bool) -> None:
        """Records one reason and applies all: a module held by any reason has no gradient and eval-mode
        batch norm (its running statistics stay as loaded); the others learn."""
        self._freeze[reason] = frozen
        groups = self._freeze_groups()
        held = {id(m) for r, on in self._freeze.items() if on for m in groups[r]}
        for m in {id(m): m for ms in groups.values() for m in ms}.values():
            m.requires_grad_(id(m) not in held)
            m.train(self.training and id(m) not in held)

    @property
    def teacher_frozen(self) -> bool:
        return self._freeze["teacher"]

    @property
    def matching_frozen(self) -> bool:
        return self._freeze["matching"]

    @property
    def flow_frozen(self) -> bool:
        return self._freeze["flow"] and self.flow is not None

    def freeze_teacher_pose_flow(self, frozen: bool = True) -> None:
        """From `freeze_teacher_epoch` on: teacher, pose and flow nets stop learning (eval-mode BN)."""
        self._set_frozen("teacher", frozen)

    def freeze_matching_features(self, frozen: bool = True) -> None:
        """Layers 0-1 of the matching encoder (the features both volumes compare) stop learning and keep
        their batch-norm statistics (`train.freeze_matching_features`: after `dsviz pretrain matching`)."""
        self._set_frozen("matching", frozen)

    def freeze_flow_net(self, frozen: bool = True) -> None:
        """The residual-flow net stops learning from the first step, in eval mode (`train.freeze_flow_net`:
        after `dsviz pretrain flow`); the losses' gradient still passes through
        it into the teacher and pose nets (`model.flow_input_grad`)."""
        self._set_frozen("flow", frozen)

    def freeze_pose_net(self, frozen: bool = True) -> None:
        """The pose net (encoder and decoder) stops learning from the first step, in eval mode
        (`train.freeze_pose_net`: after `dsviz pretrain pose`, whose supervised motion the photometric loss
        would otherwise pull away from the truth); the teacher goes on learning."""
        self._set_frozen("pose", frozen)

    def train(self, mode: bool = True):
        super().train(mode)
        groups = self._freeze_groups()
        for r, on in self._freeze.items():
            for m in groups[r] if on else ():
                m.eval()
        return self

    def bins(self) -> Tensor:
        return depth_bins(self.min_depth_bin.item(), self.max_depth_bin.item(), self.cfg.num_depth_bins,
                          self.cfg.depth_binning, device=self.min_depth_bin.device)

    @torch.no_grad()
    def update_depth_bins(self, mono_depth: Tensor, momentum: float = 0.99) -> None:
        """EMA of the teacher's depth range (x0.9 min, x1.1 max), as ManyDepth's adaptive bins.
        mono_depth: B x 1 x H x W. As ManyDepth, each image's min/max is averaged over the batch (the
        batch-wide extremes would let one outlier image stretch the range of every step)."""
        d = mono_depth.detach().flatten(1)
        lo = (d.amin(1).mean() * 0.9).clamp_min(self.cfg.min_depth)
        hi = (d.amax(1).mean() * 1.1).clamp_max(self.cfg.max_depth)
        self.min_depth_bin.mul_(momentum).add_((1 - momentum) * lo)
        self.max_depth_bin.mul_(momentum).add_((1 - momentum) * hi)
        if self.max_depth_bin <= self.min_depth_bin * 1.01:
            self.max_depth_bin.copy_(self.min_depth_bin * 1.5)

    def predict_pose(self, cur: Tensor, src: Tensor, frame_id: int) -> Tensor:
        """T_cur_to_src (B x 4 x 4). Frames go into the pose net in temporal order (Monodepth2)."""
        pair = torch.cat([src, cur], 1) if frame_id < 0 else torch.cat([cur, src], 1)
        axisangle, translation = self.pose(self.pose_encoder(pair))
        return transformation_from_parameters(axisangle[:, 0], translation[:, 0], invert=frame_id < 0)

    def predict_mono(self, cur: Tensor) -> Dict[int, Tensor]:
        return self.mono_depth(self.mono_encoder(cur))

    def flow_input_layout(self) -> str:
        return self.cfg.flow_input_train if self.training else self.cfg.flow_input

    def predict_residual_flow(self, cur: Tensor, src: Tensor, mono_disp: Tensor, K: Tensor, T: Tensor):
        """Residual flow {s: B x 2 x H/2^s x W/2^s, normalised units} for the source `src`, from the
        teacher's disparity (B x 1 x H x W) and T_cur_to_src, in the configured input layout."""
        if self.flow is None:
            b, _, h, w = cur.shape
            return {s: cur.new_zeros(b, 2, h >> s, w >> s) for s in range(4)}
        if not self.cfg.flow_input_grad:
            mono_disp, T = mono_disp.detach(), T.detach()
        x, _ = flow_net_input(self.flow_input_layout(), cur, src, mono_disp, T, K,
                              (self.cfg.min_depth, self.cfg.max_depth),
                              (float(self.min_depth_bin), float(self.max_depth_bin)), self.rigid_error_fn)
        return self.flow(x)

    def volume_flow(self, flows: Dict[int, Tensor], h: int, w: int) -> Tensor:
        """The residual flow the dynamic volume adds (B x 2 x h x w, pixels of the h x w grid): the
        full-resolution head resized to the grid (the authors) or the 1/4 head."""
        if self.cfg.flow_volume_source == "full_resized":
            f = F.interpolate(flows[0], size=(h, w), mode="bilinear", align_corners=True)
        else:
            f = flows[2]
        return normalised_to_pixels(f, h, w)

    # ----------------------------------------------------------------- forward
    def forward(self, batch: Dict[str, Tensor], diagnostics: bool = False, matching_augmentation: bool = False,
                generator: Optional[torch.Generator] = None, source_frames=None, true_pose_warps: bool = False) -> Outputs:
        """batch: the sample dict of `dsdepth.data` (batched). A known pose `pose/-1` (B x 4 x 4,
        T_cur_to_src) replaces the pose net for frame -1 (all zeros: no cost volume). source_frames:
        frames that get a pose and a residual flow (default: -1 and, if present, +1). true_pose_warps
        (training on data with `gt_pose/<f>`, `train.warp_pose="ground_truth"`): everything downstream of
        the pose (warps, residual-flow input, cost volume, losses) uses the true pose; the pose net still
        runs, and its own estimate goes to `Outputs.pose_net` for the pose supervision."""
        cur = batch["color_aug/0"] if "color_aug/0" in batch else batch["color/0"]
        K, K4 = batch["K/0"], batch["K/2"]
        if source_frames is None:
            source_frames = [f for f in (-1, 1) if f"color/{f}" in batch]
        srcs = {f: batch.get(f"color_aug/{f}", batch[f"color/{f}"]) for f in source_frames}
        b = cur.shape[0]
        teacher_grad = torch.is_grad_enabled() and not self.teacher_frozen

        with torch.set_grad_enabled(teacher_grad):
            poses = {}
            for f in source_frames:
                poses[f] = batch[f"pose/{f}"] if f"pose/{f}" in batch else self.predict_pose(cur, srcs[f], f)
            pose_net = None
            if true_pose_warps:
                pose_net = {f: T for f, T in poses.items() if f"pose/{f}" not in batch}
                poses = {f: batch[f"gt_pose/{f}"] if f"gt_pose/{f}" in batch else T for f, T in poses.items()}
            mono_disp = self.predict_mono(cur)
            _, mono_depth = disp_to_depth(mono_disp[0], self.cfg.min_depth, self.cfg.max_depth)
            flows = {f: self.predict_residual_flow(cur, srcs[f], mono_disp[0], K, poses[f]) for f in source_frames}
            if self.cfg.oracle_residual_flow:
                flows[-1] = true_residual_flows(batch, flows[-1])

        # matching augmentation (ManyDepth): static camera (source := current) or no cost volume
        src_match = srcs[-1]
        no_matching = None
        aug_mask = cur.new_zeros(b, 1, 1, 1)
        if matching_augmentation:
            r = torch.rand(b, generator=generator).to(cur.device)
            static_cam = r < 0.25
            no_matching = (r >= 0.25) & (r < 0.5)
            current = batch["color/0"]  # the authors replace the lookup frame with the un-augmented current one
            src_match = torch.where(static_cam.view(-1, 1, 1, 1), current, src_match)
            aug_mask = (static_cam | no_matching).float().view(-1, 1, 1, 1)

        bins = self.bins()
        h, w = cur.shape[2] // 4, cur.shape[3] // 4
        m = self.encoder(cur, src_match, poses[-1], K4, bins, self.volume_flow(flows[-1], h, w), no_matching)
        disp = self.depth(m.features, image=(cur - IMAGENET_MEAN) / IMAGENET_STD if self.cfg.decoder_image_skip else None)
        _, depth = disp_to_depth(disp[0], self.cfg.min_depth, self.cfg.max_depth)
        volume = self._consistency_volume(m)
        lowest = lowest_cost_depth(volume.detach(), bins).unsqueeze(1)  # B x 1 x h x w
        consistency = self.consistency_mask(lowest, mono_depth, m.confidence)

        out = Outputs(disp=disp, depth=depth, mono_disp=mono_disp, mono_depth=mono_depth, residual_flow=flows,
                      poses=poses, pose_net=pose_net, lowest_cost_depth=lowest, consistency_mask=consistency,
                      confidence=m.confidence.unsqueeze(1).float(), augmentation_mask=aug_mask,
                      min_depth_bin=mono_depth.detach().amin(), max_depth_bin=mono_depth.detach().amax())
        if diagnostics:
            out.diagnostics = self._diagnostics(batch, out, m, bins, K, K4, no_matching)
        return out

    def _consistency_volume(self, m) -> Tensor:
        """The volume whose lowest-cost depth the consistency mask compares with the teacher's (B x D x h x w):
        CV_com (authors), the learned fused activation, or (an experiment) the dynamic volume alone."""
        form = self.cfg.consistency_cost
        if form == "complementary":
            return m.cost_com
        if form == "fused":
            return m.fused_activation
        if form == "dynamic":
            if m.dynamic is None:
                raise ValueError("model.consistency_cost=dynamic needs the dynamic volume (model.fusion is static)")
            return m.dynamic.cost
        raise ValueError(f"model.consistency_cost must be complementary, fused or dynamic, got {form!r}")

    @staticmethod
    def consistency_mask(lowest_cost_depth: Tensor, mono_depth: Tensor, confidence: Tensor) -> Tensor:
        """B x 1 x H x W float: 1 where the lowest-cost depth and the teacher depth differ by less than
        100% relative, both ways, and the cost volume observed the pixel (ManyDepth's matching mask)."""
        size = mono_depth.shape[2:]
        lc = F.interpolate(lowest_cost_depth, size=size, mode="nearest")
        conf = F.interpolate(confidence.unsqueeze(1).float(), size=size, mode="nearest") > 0.5
        md = mono_depth.detach()
        ok = ((lc - md) / md).abs() < 1.0
        ok = ok & (((md - lc) / lc).abs() < 1.0) & conf
        return ok.float()

    @torch.no_grad()
    def _diagnostics(self, batch, out: Outputs, m, bins, K, K4, no_matching) -> Diagnostics:
        src_color = batch["color/-1"]
        cur_color = batch["color/0"]
        static, dynamic = m.static, m.dynamic
        h, w = cur_color.shape[2] // 4, cur_color.shape[3] // 4
        # single-volume modes: build the other volume too, so every viewer can compare them
        if static is None or dynamic is None:
            # this extra feature pass is for the viewers only: in train mode it would move the BatchNorm
            # running statistics, so they are put back afterwards (observing must not change training)
            saved = [b.clone() for b in self.encoder.buffers()]
            _, cf = self.encoder.extract(batch.get("color_aug/0", cur_color))
            _, sf = self.encoder.extract(batch.get("color_aug/-1", src_color))
            for b, v in zip(self.encoder.buffers(), saved):
                b.copy_(v)
            flow4 = self.volume_flow(out.residual_flow[-1], h, w)
            pair = build_cost_volumes(cf, sf, out.poses[-1], K4, bins, [None, flow4], self.encoder.form,
                                      cost_fn=self.encoder.cost_fn)
            zero = out.poses[-1].flatten(1).abs().sum(1) == 0
            nm = zero if no_matching is None else (no_matching | zero)
            pair = [without_matching(v, nm) for v in pair]
            static = static if static is not None else pair[0]
            dynamic = dynamic if dynamic is not None else pair[1]
        T = out.poses[-1]
        H, W = cur_color.shape[2:]
        res0 = normalised_to_pixels(out.residual_flow[-1][0], H, W)
        rigid_final = rigid_flow(out.depth, K, T)
        warped_static = warp_by_flow(src_color, rigid_final)
        warped_dynamic = warp_by_flow(src_color, rigid_final + res0)
        learned = self.cfg.fusion in ("concatenate", "both")

        d = Diagnostics(
            depth_bins=bins.detach(), cost_static=static.cost.detach(), cost_dynamic=dynamic.cost.detach(),
            cost_fused=m.cost_com.detach(), missing_static=static.missing, missing_dynamic=dynamic.missing,
            occlusion_static=static.occlusion, occlusion_dynamic=dynamic.occlusion, fusion_choice=m.fusion_choice,
            lowest_cost_depth_static=lowest_cost_depth(static.cost, bins),
            lowest_cost_depth_dynamic=lowest_cost_depth(dynamic.cost, bins),
            lowest_cost_depth_fused=lowest_cost_depth(m.cost_com, bins), residual_flow=res0.detach(),
            rigid_flow=rigid_final, consistency_mask=out.consistency_mask[:, 0] > 0.5,
            mono_depth=out.mono_depth.detach(), depth=out.depth.detach(), warped_static=warped_static,
            warped_dynamic=warped_dynamic, photometric_error_static=reprojection_error(warped_static, cur_color),
            photometric_error_dynamic=reprojection_error(warped_dynamic, cur_color),
            pose=T.detach(), K=K[:, :3, :3].detach(), color=cur_color, color_source=src_color,
            fused_activation=m.fused_activation.detach() if learned else None,
        )
        for k in ("gt_depth", "gt_dynamic_mask", "gt_flow", "gt_occlusion"):
            if k in batch:
                setattr(d, k, batch[k])
        if "gt_pose/-1" in batch:
            d.gt_pose = batch["gt_pose/-1"]
            d.cost_oracle, d.lowest_cost_depth_oracle = self._oracle(batch, out.depth, bins, K, (h, w))
        return d

    @staticmethod
    def _oracle(batch, depth: Tensor, bins: Tensor, K: Tensor, size):
        """The oracle volume in the model's units: the true pose's translation divided by the sample's
        median ratio gt/depth (1 for a metric model; without gt_depth, 1)."""
        T = batch["gt_pose/-1"].clone()
        gt = batch.get("gt_depth")
        if gt is not None:
            ratios = []
            for g, p in zip(gt.flatten(1), depth.detach().flatten(1)):
                v = g > 0
                ratios.append((g[v].median() / p[v].median()) if v.any() else g.new_tensor(1.0))
            T[:, :3, 3] = T[:, :3, 3] / torch.stack(ratios).view(-1, 1).to(T.dtype)
        ov = oracle_cost_volume(batch["color/0"], batch["color/-1"], T, K, bins, size)
        b = ov.cost.shape[0]
        idx = ov.cost.argmin(1)  # noise-free RGB can match exactly: a 0 here is a match, not "unobserved"
        return ov.cost, bins.reshape(1, -1).expand(b, -1).gather(1, idx.flatten(1)).view(b, *size)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())
