"""How far the pose net's motion is from the truth (synthetic data): the volumes place their depth
hypotheses with it, so a translation 10% long shifts every bin by 10%.

Per test pair (frame 0 -> -1, the pair the volumes match): length ratio |t| / |t_gt|, relative length
error | ratio - 1 |, angle between t and t_gt (degrees) and the rotation error (degrees). Pairs that
move less than `min_motion` metres are left out (their ratio is noise over a tiny denominator).
"""
from __future__ import annotations

import math
from typing import Dict

import torch

from dsdepth.model.geometry import invert_pose

MIN_MOTION = 0.05  # metres


def rotation_angle_deg(R: torch.Tensor) -> torch.Tensor:
    """Angle (degrees) of each B x 3 x 3 rotation, as atan2(|axis| sin, cos) in float64: the arccos of
    (trace - 1) / 2 in float32 cannot tell angles below ~0.03 deg apart (1 - cos is then under a few ulp),
    and frame-to-frame rotations here are ~0.06 deg."""
    R = R.double()
    skew = torch.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], 1)
    return torch.rad2deg(torch.atan2(skew.norm(dim=1) / 2, (R.diagonal(dim1=1, dim2=2).sum(1) - 1) / 2))


@torch.no_grad()
def pose_errors(model, dataset, batch_size: int = 8, device="cpu", min_motion: float = MIN_MOTION,
                max_batches=None) -> Dict[str, float]:
    """Summary over the dataset's pairs: length_ratio_median, length_error_median, length_error_p90,
    within_5pct (share of pairs), direction_deg_median, rotation_deg_median, n_pairs."""
    was_training = model.training
    model.eval()
    ratios, dirs, rots = [], [], []
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False)
    try:
        for i, batch in enumerate(loader):
            if max_batches is not None and i >= max_batches:
                break
            cur, src = batch["color/0"].to(device), batch["color/-1"].to(device)
            T = model.predict_pose(cur, src, -1).float().cpu()
            G = batch["gt_pose/-1"].float()
            t, g = T[:, :3, 3], G[:, :3, 3]
            keep = g.norm(dim=1) > min_motion
            ratios.append((t.norm(dim=1) / g.norm(dim=1).clamp_min(1e-9))[keep])
            cos = (t * g).sum(1) / (t.norm(dim=1) * g.norm(dim=1)).clamp_min(1e-12)
            dirs.append(torch.rad2deg(torch.arccos(cos.clamp(-1, 1)))[keep])
            rots.append(rotation_angle_deg(T[:, :3, :3] @ invert_pose(G)[:, :3, :3])[keep])
    finally:
        model.train(was_training)
    r = torch.cat(ratios) if ratios else torch.zeros(0)
    if r.numel() == 0:
        nan = math.nan
        return dict(length_ratio_median=nan, length_error_median=nan, length_error_p90=nan, within_5pct=nan,
                    direction_deg_median=nan, rotation_deg_median=nan, n_pairs=0)
    err = (r - 1).abs()
    return dict(length_ratio_median=float(r.median()), length_ratio_p10=float(r.quantile(0.1)),
                length_ratio_p90=float(r.quantile(0.9)), length_error_median=float(err.median()),
                length_error_p90=float(err.quantile(0.9)), within_5pct=float((err <= 0.05).float().mean()),
                direction_deg_median=float(torch.cat(dirs).median()),
                rotation_deg_median=float(torch.cat(rots).median()), n_pairs=int(r.numel()))


def format_pose_errors(e: Dict[str, float]) -> str:
    return (f"pose net vs truth ({e['n_pairs']} pairs moving > {MIN_MOTION * 100:.0f} cm): length ratio median "
            f"{e['length_ratio_median']:.3f}, length error median {100 * e['length_error_median']:.1f}% / "
            f"90th percentile {100 * e['length_error_p90']:.1f}%, within 5%: {100 * e['within_5pct']:.0f}% of pairs; "
            f"direction {e['direction_deg_median']:.2f} deg, rotation {e['rotation_deg_median']:.3f} deg (medians)")
