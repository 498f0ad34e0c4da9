"""Diagnostics with known content for the Viser/snapshot tests (no model, milliseconds), and a
snapshot of a random-weight tiny model on synthetic data (real shapes, ground truth).

fake_diagnostics: the cost of cell (i, j) is lowest at bin (i + j) % D, so each pixel's matching
curve says where it came from; depth is a ramp 5..10 m along x; the pose moves the source 0.5 m back.
"""
import numpy as np
import torch

from dsdepth.outputs import Diagnostics


def fake_diagnostics(B=2, H=32, W=64, D=8, gt=True, seed=0):
    g = np.random.default_rng(seed)
    h, w = H // 4, W // 4
    bins = np.linspace(1, 20, D).astype(np.float32)
    # cost minimum at bin (i + j) % D for cell (i, j): each pixel's curve is recognisable
    ii, jj = np.mgrid[0:h, 0:w]
    best = (ii + jj) % D
    cost = np.abs(np.arange(D)[:, None, None] - best[None]).astype(np.float32) / D
    cost = np.repeat(cost[None], B, 0)
    depth = np.full((B, 1, H, W), 5.0, np.float32) + np.linspace(0, 5, W, dtype=np.float32)
    K = np.array([[0.58 * W, 0, W / 2], [0, 1.92 * H, H / 2], [0, 0, 1]], np.float32)
    pose = np.eye(4, dtype=np.float32); pose[2, 3] = -0.5
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))
    kw = dict(depth_bins=t(bins), cost_static=t(cost), cost_dynamic=t(cost * 0.5), cost_fused=t(cost * 0.25),
              missing_static=t(np.zeros_like(cost, bool)), missing_dynamic=t(np.zeros_like(cost, bool)),
              occlusion_static=t(np.zeros((B, h, w), bool)), occlusion_dynamic=t(np.zeros((B, h, w), bool)),
              fusion_choice=t(np.zeros((B, h, w), np.uint8)),
              lowest_cost_depth_static=t(bins[np.repeat(best[None], B, 0)]),
              lowest_cost_depth_dynamic=t(bins[np.repeat(best[None], B, 0)]),
              lowest_cost_depth_fused=t(bins[np.repeat(best[None], B, 0)]),
              residual_flow=t(g.normal(size=(B, 2, H, W)).astype(np.float32)),
              rigid_flow=t(np.zeros((B, 2, H, W), np.float32)),
              consistency_mask=t(np.ones((B, H, W), bool)), mono_depth=t(depth * 1.1), depth=t(depth),
              warped_static=t(g.random((B, 3, H, W), np.float32)), warped_dynamic=t(g.random((B, 3, H, W), np.float32)),
              photometric_error_static=t(g.random((B, 1, H, W), np.float32)),
              photometric_error_dynamic=t(g.random((B, 1, H, W), np.float32)),
              pose=t(np.repeat(pose[None], B, 0)), K=t(np.repeat(K[None], B, 0)),
              color=t(g.random((B, 3, H, W), np.float32)), color_source=t(g.random((B, 3, H, W), np.float32)))
    if gt:
        kw.update(gt_depth=t(depth * 1.05), gt_dynamic_mask=t((g.random((B, 1, H, W)) > 0.8).astype(np.float32)),
                  gt_flow=t(np.zeros((B, 2, H, W), np.float32)), gt_occlusion=t(np.zeros((B, 1, H, W), np.float32)))
    return Diagnostics(**kw)


def fake_snapshot(step=0, **kw):
    from dsviz.snapshots import Snapshot

    return Snapshot(diagnostics=fake_diagnostics(**kw), step=step, label=f"step {step}", losses={"loss": 1.0 / (step + 1)})


def tiny_model_outputs(batch_size=2, seed=0, size=(128, 64)):
    """(batch, outputs) of a random-weight `tiny` DSDepth (at size W x H) on a synthetic batch with
    ground truth."""
    from dataclasses import replace

    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.model import DSDepth

    ds = SyntheticDataset(num_sequences=1, frames_per_sequence=batch_size + 2, seed=seed, size=size)
    batch = torch.utils.data.default_collate([ds[i] for i in range(batch_size)])
    torch.manual_seed(seed)
    model = DSDepth(replace(get_preset("tiny").model, width=size[0], height=size[1])).eval()
    with torch.no_grad():
        out = model(batch, diagnostics=True)
    return batch, out
