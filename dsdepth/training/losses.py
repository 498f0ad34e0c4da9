"""Losses of the paper's Sec. Loss Function, named after it, each switchable by `LossConfig`.

Images are B x 3 x H x W in [0, 1]; per-pixel errors B x 1 x H x W.
"""
from __future__ import annotations

from typing import Callable, Dict, NamedTuple, Optional

import torch
import torch.nn as nn
import torch.nn.functional as F

from dsdepth.config import LossConfig
from dsdepth.model.geometry import normalised_to_pixels, rigid_flow, warp_by_flow
from dsdepth.model.networks.decoders import disp_to_depth
# SSIM and Eq. 8 live on the model side (the networks and the diagnostics use them too)
from dsdepth.model.photometric import reprojection_error, ssim_map  # noqa: F401

Tensor = torch.Tensor


def adaptive_photometric_error(target: Tensor, pred_static: Tensor, pred_dynamic: Tensor, alpha: float = 0.85) -> Tensor:
    """APM, Eq. 08-090: alpha/2 (1 - max(SSIM_static, SSIM_dynamic)) + (1 - alpha) min(L1_static, L1_dynamic),
    SSIM and L1 averaged over channels per pixel first. B x 1 x H x W."""
    s_st = ssim_map(pred_static, target).mean(1, keepdim=True)
    s_dy = ssim_map(pred_dynamic, target).mean(1, keepdim=True)
    l_st = (pred_static - target).abs().mean(1, keepdim=True)
    l_dy = (pred_dynamic - target).abs().mean(1, keepdim=True)
    S = (1 - torch.maximum(s_st, s_dy)).clamp(0, 2)
    return alpha / 2 * S + (1 - alpha) * torch.minimum(l_st, l_dy)


def adaptive_photometric_error_authors(target: Tensor, pred_static: Tensor, pred_dynamic: Tensor,
                                       alpha: float = 0.85) -> Tensor:
    """The authors' APM (their compute_reprojection_loss1): alpha times the mean of the two views'
    (1 - SSIM) / 2, plus (1 - alpha) times the channel mean of the element-wise min of the L1 errors."""
    l1 = torch.minimum((pred_static - target).abs(), (pred_dynamic - target).abs()).mean(1, keepdim=True)
    ds = ((1 - ssim_map(pred_static, target)) / 2).clamp(0, 1).mean(1, keepdim=True)
    dd = ((1 - ssim_map(pred_dynamic, target)) / 2).clamp(0, 1).mean(1, keepdim=True)
    return alpha * 0.5 * (ds + dd) + (1 - alpha) * l1


def min_reprojection_with_automask(errors, identity_errors: Optional[list], mask: Optional[Tensor] = None,
                                   noise: float = 1e-5) -> Tensor:
    """Monodepth2's per-pixel min over source frames with auto-masking: a pixel counts only where
    some warped source beats every *unwarped* source (so static-camera frames and objects moving with
    the camera drop out). `mask` (B x 1 x H x W) further restricts the pixels. Returns the mean loss."""
    err = torch.cat(errors, 1)
    if identity_errors:
        ident = torch.cat(identity_errors, 1)
        ident = ident + noise * torch.randn_like(ident)  # break ties, as Monodepth2
        combined = torch.cat([ident, err], 1)
        val, idx = combined.min(1, keepdim=True)
        keep = (idx >= ident.shape[1]).float()
    else:
        val = err.min(1, keepdim=True)[0]
        keep = torch.ones_like(val)
    if mask is not None:
        keep = keep * mask
        return (val * keep).sum() / keep.sum().clamp_min(1.0)
    return (val * keep).sum() / keep.sum().clamp_min(1.0) if identity_errors else val.mean()


def edge_aware_smoothness(disp: Tensor, img: Tensor) -> Tensor:
    """Eq. 9 on mean-normalised disparity: |dx d| e^{-|dx I|} + |dy d| e^{-|dy I|}."""
    d = disp / (disp.mean((2, 3), keepdim=True) + 1e-7)
    dx = (d[..., :, :-1] - d[..., :, 1:]).abs()
    dy = (d[..., :-1, :] - d[..., 1:, :]).abs()
    ix = (img[..., :, :-1] - img[..., :, 1:]).abs().mean(1, keepdim=True)
    iy = (img[..., :-1, :] - img[..., 1:, :]).abs().mean(1, keepdim=True)
    return (dx * torch.exp(-ix)).mean() + (dy * torch.exp(-iy)).mean()


def robust_penalty(x: Tensor, q: float = 0.4, eps: float = 0.1) -> Tensor:
    """F(x) = (|x| + eps)^q (DDFlow)."""
    return (x.abs() + eps) ** q


def pyramid_distillation(disps: Dict[int, Tensor], q: float = 0.4, eps: float = 0.1) -> Tensor:
    """Eq. 10: sum over the coarser scales i of mean F(D_f - up(D_i)); the final full-resolution
    disparity D_f is the (detached) pseudo-label."""
    target = disps[0].detach()
    loss = target.new_zeros(())
    for s, d in disps.items():
        if s == 0:
            continue
        up = F.interpolate(d, size=target.shape[2:], mode="bilinear", align_corners=False)
        loss = loss + robust_penalty(target - up, q, eps).mean()
    return loss


def pyramid_distillation_authors(disps: Dict[int, Tensor]) -> Tensor:
    """The authors' commented-out form (their trainer.compute_losses, `if robust:`): for each coarser
    scale, 0.001 * mean((|D_0 - up(D_s)| + 0.01)^0.4), D_0 not detached; averaged over the 4 scales
    with the rest of the per-scale loss (so / 4 here), the photometric loss kept at every scale."""
    target = disps[0]
    loss = target.new_zeros(())
    for s, d in disps.items():
        if s == 0:
            continue
        up = F.interpolate(d, size=target.shape[2:], mode="bilinear", align_corners=True)
        loss = loss + 0.001 * robust_penalty(target - up, 0.4, 0.01).mean()
    return loss / len(disps)


def consistency_loss(depth: Tensor, mono_depth: Tensor, consistency_mask: Tensor) -> Tensor:
    """ManyDepth: where the multi-frame depth is not trusted (mask 0), L1 to the (detached) teacher
    depth. As ManyDepth, the mean runs over *all* pixels, so the term shrinks with the untrusted area."""
    return ((depth - mono_depth.detach()).abs() * (1.0 - consistency_mask)).mean()


def flow_smoothness(flow: Tensor, img: Tensor) -> Tensor:
    """Edge-aware first-order smoothness of a flow (B x 2 x H x W, normalised units)."""
    f = flow
    fx = (f[..., :, :-1] - f[..., :, 1:]).abs().mean(1, keepdim=True)
    fy = (f[..., :-1, :] - f[..., 1:, :]).abs().mean(1, keepdim=True)
    ix = (img[..., :, :-1] - img[..., :, 1:]).abs().mean(1, keepdim=True)
    iy = (img[..., :-1, :] - img[..., 1:, :]).abs().mean(1, keepdim=True)
    return (fx * torch.exp(-ix)).mean() + (fy * torch.exp(-iy)).mean()


def pose_supervision_loss(poses: Dict[int, Tensor], batch, translation: str = "direction",
                          rotation_weight: float = 1.0) -> Optional[Tensor]:
    """Mean over source frames of a translation term + rotation_weight x |R - R_gt|_1 between the
    predicted T_cur_to_src (B x 4 x 4) and the batch's `gt_pose/<f>`; None without ground truth.

    translation "direction": |t/|t| - t_gt/|t_gt||_1 -- a self-supervised model's scale is its own, so
    only the direction is pulled; it has no gradient at the antiparallel solution (the normalisation
    projects the pull out), so it cannot turn a pose net that settled on backward motion round.
    "metres": |t - t_gt|_1, for a model meant to be metric (the tiny preset), which also flips it."""
    if translation not in ("direction", "metres"):
        raise ValueError(f"pose supervision translation must be 'direction' or 'metres', got {translation!r}")

    def unit(t):
        return t / t.norm(dim=1, keepdim=True).clamp_min(1e-6)

    def trans(t, g):
        return (unit(t) - unit(g)).abs().sum(1).mean() if translation == "direction" else (t - g).abs().sum(1).mean()

    terms = [trans(T[:, :3, 3], batch[f"gt_pose/{f}"][:, :3, 3])
             + rotation_weight * (T[:, :3, :3] - batch[f"gt_pose/{f}"][:, :3, :3]).abs().sum((1, 2)).mean()
             for f, T in poses.items() if f"gt_pose/{f}" in batch and f"pose/{f}" not in batch and T.requires_grad]
    return sum(terms) / len(terms) if terms else None


def flow_smoothness_authors(flow: Tensor) -> Tensor:
    """The authors' flow_smooth_loss: mean |dx| + mean |dy| of the (normalised) flow, not edge-aware."""
    return (flow[..., :, 1:] - flow[..., :, :-1]).abs().mean() + (flow[..., 1:, :] - flow[..., :-1, :]).abs().mean()


def velocity_supervision_loss(poses: Dict[int, Tensor], batch) -> Optional[Tensor]:
    """PackNet-SfM's velocity supervision: mean over source frames of | |t| - |t_gt| | (metres) between
    the translation of the predicted T_cur_to_src (B x 4 x 4) and the batch's `gt_pose/<f>`; None
    without ground truth. It gives the self-supervised depth a metric scale (the length of the camera
    motion); the direction and the depth stay the photometric loss's."""
    terms = [(T[:, :3, 3].norm(dim=1) - batch[f"gt_pose/{f}"][:, :3, 3].norm(dim=1)).abs().mean()
             for f, T in poses.items() if f"gt_pose/{f}" in batch and f"pose/{f}" not in batch and T.requires_grad]
    return sum(terms) / len(terms) if terms else None


def _up(x: Tensor, size) -> Tensor:
    """Bilinear, align_corners=True: the authors' upsampling of disparities and flows to full resolution."""
    return x if x.shape[2:] == size else F.interpolate(x, size=size, mode="bilinear", align_corners=True)


def _up_flow(flow: Tensor, size) -> Tensor:
    """Normalised flow at any scale -> pixels at `size` (units are resolution-free, so resize, then scale)."""
    return normalised_to_pixels(_up(flow, size), size[0], size[1])


def residual_motion_mask(residual_flow: Dict[int, Dict[int, Tensor]], size, max_px: float) -> Tensor:
    """B x 1 x H x W float, 1 where every source frame's full-resolution residual flow (normalised
    units, upsampled to `size` = (H, W)) is at most `max_px` pixels long, 0 elsewhere (no gradient):
    the pixels the flow net takes for static, which keep the teacher's photometric loss
    (`loss.teacher_motion_mask_px`)."""
    keep = None
    for flows in residual_flow.values():
        short = _up_flow(flows[0].detach(), size).norm(dim=1, keepdim=True) <= max_px
        keep = short if keep is None else keep & short
    return keep.float()


class PhotometricKernels(NamedTuple):
    """The per-pixel photometric errors `DSDepthLoss` calls: the eager functions above, or their
    compiled versions (`dsdepth.model.compiled.enable_fast_losses`), same numbers to float noise."""

    reprojection: Callable = reprojection_error
    apm: Callable = adaptive_photometric_error
    apm_authors: Callable = adaptive_photometric_error_authors


EAGER_KERNELS = PhotometricKernels()


class DSDepthLoss(nn.Module):
    """L = L_p + L_s + L_consistency + L_d (+ the teacher's own L_p + L_s, + flow smoothness).

    The multi-frame view: APM of the static and dynamic synthesised views (`apm`, in `apm_form`), else
    the dynamic view where a residual flow exists, else the static view (the ManyDepth baseline). As in
    ManyDepth, the multi-frame reprojection loss uses the pose detached and no auto-masking: its pixels
    are those of `multi_frame_mask`, the others get the consistency loss; auto-masking is the teacher's.
    Each scale's disparity is upsampled to full resolution; the per-scale terms (photometric,
    consistency, smoothness, flow smoothness) are averaged over the scales. With pyramid distillation in
    the paper's form the multi-frame net's terms are taken at full resolution only and the coarser
    scales are distilled from it (the paper: photometric error is unreliable at low resolution); the
    authors' commented-out form keeps every scale and adds a small distillation term.
    """

    def __init__(self, cfg: LossConfig = None, fusion: str = "both", min_depth=0.1, max_depth=100.0):
        super().__init__()
        self.cfg = cfg or LossConfig()
        if self.cfg.pd_form not in ("paper", "authors"):
            raise ValueError(f"loss.pd_form must be 'paper' or 'authors', got {self.cfg.pd_form!r}")
        if self.cfg.apm_form not in ("paper", "authors"):
            raise ValueError(f"loss.apm_form must be 'paper' or 'authors', got {self.cfg.apm_form!r}")
        if self.cfg.flow_smoothness_form not in ("authors", "edge_aware"):
            raise ValueError(f"loss.flow_smoothness_form must be 'authors' or 'edge_aware', got "
                             f"{self.cfg.flow_smoothness_form!r}")
        self.fusion = fusion
        self.min_depth, self.max_depth = min_depth, max_depth
        self.kernels = EAGER_KERNELS

    def _views(self, src, depth, K, T, flow):
        rigid = rigid_flow(depth, K, T)
        st = warp_by_flow(src, rigid)
        dy = warp_by_flow(src, rigid + flow) if flow is not None else None
        return st, dy

    def multi_frame_mask(self, target, outputs) -> Tensor:
        """B x 1 x H x W: pixels where the multi-frame net gets the reprojection loss (consistent and
        not removed by matching augmentation); the rest get the consistency loss."""
        mask = (1.0 - outputs.augmentation_mask).expand_as(target[:, :1])
        if self.cfg.consistency:
            mask = mask * outputs.consistency_mask
        return mask

    def multi_scales(self, disps) -> list:
        c = self.cfg
        return [0] if (c.pyramid_distillation and c.pd_form == "paper") else sorted(disps)

    def _apm(self, target, st, dy):
        if self.cfg.apm_form == "authors":
            return self.kernels.apm_authors(target, st, dy, self.cfg.ssim_weight)
        return self.kernels.apm(target, st, dy, self.cfg.ssim_weight)

    def photometric(self, batch, disps, outputs, multi: bool, scales=None) -> Tensor:
        c = self.cfg
        target = batch["color/0"]
        size = target.shape[2:]
        K = batch["K/0"]
        frames = list(outputs.poses.keys())
        scales = scales if scales is not None else (self.multi_scales(disps) if multi else sorted(disps))
        # ManyDepth: the multi-frame net is masked by consistency + augmentation *instead of* auto-masking
        identity = None
        if c.automask and not multi:
            identity = [self.kernels.reprojection(batch[f"color/{f}"], target, c.ssim_weight) for f in frames]
        mask = self.multi_frame_mask(target, outputs) if multi else None
        if not multi and c.teacher_motion_mask_px > 0 and outputs.residual_flow:
            mask = residual_motion_mask(outputs.residual_flow, size, c.teacher_motion_mask_px)
        total = target.new_zeros(())
        for s in scales:
            _, depth = disp_to_depth(_up(disps[s], size), self.min_depth, self.max_depth)
            errs = []
            for f in frames:
                src = batch[f"color/{f}"]
                use_flow = multi and self.fusion != "static" and f in outputs.residual_flow
                flow = _up_flow(outputs.residual_flow[f][s], size) if use_flow else None
                # the multi-frame loss does not train the pose net (ManyDepth detaches the pose there)
                T = outputs.poses[f].detach() if multi else outputs.poses[f]
                st, dy = self._views(src, depth, K, T, flow)
                if flow is None:
                    errs.append(self.kernels.reprojection(st, target, c.ssim_weight))
                elif c.apm:
                    errs.append(self._apm(target, st, dy))
                else:
                    errs.append(self.kernels.reprojection(dy, target, c.ssim_weight))
            total = total + min_reprojection_with_automask(errs, identity, mask)
        return total / len(scales)

    def smoothness(self, batch, disps, multi: bool) -> Tensor:
        scales = self.multi_scales(disps) if multi else sorted(disps)
        loss = 0.0
        for s in scales:
            img = F.interpolate(batch["color/0"], size=disps[s].shape[2:], mode="area") if s else batch["color/0"]
            loss = loss + edge_aware_smoothness(disps[s], img) / (2 ** s)
        return self.cfg.smoothness * loss / len(scales)

    def consistency(self, batch, outputs) -> Tensor:
        """ManyDepth's consistency loss at each multi-frame scale (depths upsampled to full resolution)."""
        mask = self.multi_frame_mask(batch["color/0"], outputs)
        size = batch["color/0"].shape[2:]
        scales = self.multi_scales(outputs.disp)
        total = 0.0
        for s in scales:
            _, d = disp_to_depth(_up(outputs.disp[s], size), self.min_depth, self.max_depth)
            _, md = disp_to_depth(_up(outputs.mono_disp[s], size), self.min_depth, self.max_depth)
            total = total + consistency_loss(d, md, mask)
        return self.cfg.consistency_weight * total / len(scales)

    def flow_smooth(self, batch, outputs) -> Optional[Tensor]:
        c = self.cfg
        if c.flow_smoothness_form == "authors":
            # every scale, 0.5^s, averaged over the 4 scales; the authors keep the last source frame's
            # term only (`smooth_flow_loss =`, not `+=`), so does this form
            f = max(outputs.residual_flow, key=lambda k: (k > 0, -abs(k)))
            flows = outputs.residual_flow[f]
            if not flows[0].requires_grad:
                return None
            return c.flow_smoothness * sum(flow_smoothness_authors(flows[s]) * 0.5 ** s for s in flows) / len(flows)
        fs = [flow_smoothness(flows[0], batch["color/0"]) for flows in outputs.residual_flow.values()
              if flows[0].requires_grad]
        return c.flow_smoothness * sum(fs) if fs else None

    def forward(self, batch, outputs) -> Dict[str, Tensor]:
        c = self.cfg
        L: Dict[str, Tensor] = {}
        L["photometric"] = self.photometric(batch, outputs.disp, outputs, multi=True)
        L["smoothness"] = self.smoothness(batch, outputs.disp, multi=True)
        if c.consistency:
            L["consistency"] = self.consistency(batch, outputs)
        teacher = c.teacher and outputs.mono_disp[0].requires_grad
        if c.pyramid_distillation:
            if c.pd_form == "paper":
                L["pyramid_distillation"] = c.pd_weight * pyramid_distillation(outputs.disp, c.pd_q, c.pd_eps)
            else:  # their compute_losses is shared by both nets, so the term would reach the teacher too
                L["pyramid_distillation"] = pyramid_distillation_authors(outputs.disp)
                if teacher:
                    L["teacher_pyramid_distillation"] = pyramid_distillation_authors(outputs.mono_disp)
        if teacher:
            L["teacher_photometric"] = self.photometric(batch, outputs.mono_disp, outputs, multi=False)
            L["teacher_smoothness"] = self.smoothness(batch, outputs.mono_disp, multi=False)
        if c.flow_smoothness and outputs.residual_flow and self.fusion != "static":
            fs = self.flow_smooth(batch, outputs)
            if fs is not None:
                L["flow_smoothness"] = fs
        net_poses = outputs.pose_net if outputs.pose_net is not None else outputs.poses
        if c.pose_supervision:
            ps = pose_supervision_loss(net_poses, batch, c.pose_supervision_translation)
            if ps is not None:
                L["pose_supervision"] = c.pose_supervision * ps
        if c.velocity_supervision:
            vs = velocity_supervision_loss(net_poses, batch)
            if vs is not None:
                L["velocity_supervision"] = c.velocity_supervision * vs
        L["total"] = sum(v for k, v in L.items())
        return L
