"""training/flying_patches.py: FlyingChairs-style movers pasted into a synthetic batch, their truth exact."""
from dataclasses import replace

import math

import numpy as np
import pytest
import torch

from dsdepth.config import Config
from dsdepth.data.synthetic import SyntheticDataset
from dsdepth.model.geometry import rigid_flow, warp_by_flow
from dsdepth.training.flying_patches import paste_flying_patches
from dsdepth.training.pretrain import true_residual_flow, with_patches


@pytest.fixture(scope="module")
def batch():
    ds = SyntheticDataset(split="train", num_sequences=4, frames_per_sequence=3, size=(128, 48), cache_dir=False)
    return torch.utils.data.default_collate([ds[i] for i in range(4)])


def _patched(batch, n=3, seed=0, r=12.0):
    return paste_flying_patches(batch, n, r, torch.Generator().manual_seed(seed))


def test_the_source_warped_by_the_new_flow_reproduces_the_pasted_patches(batch):
    out = _patched(batch)
    moving_new = (out["gt_dynamic_mask"] > 0.5) & (batch["gt_dynamic_mask"] < 0.5)
    assert moving_new.float().mean() > 0.05  # the patches cover a share of the frames
    visible = out["gt_occlusion"] < 0.5
    for k in ("color/", "color_aug/"):
        err = (warp_by_flow(out[k + "-1"], out["gt_flow"]) - out[k + "0"]).abs().amax(1, keepdim=True)
        assert float(err[moving_new & visible].max()) < 1e-5  # integer shifts, no resampling: exact
        changed = (out[k + "0"] != batch[k + "0"]).any(1, keepdim=True)
        assert changed.any() and not (changed & (out["gt_dynamic_mask"] < 0.5)).any()  # only the patches change
    # the flow of the untouched, visible pixels is the renderer's
    keep = (out["gt_dynamic_mask"] < 0.5) & visible
    assert torch.equal(out["gt_flow"][keep.expand_as(out["gt_flow"])], batch["gt_flow"][keep.expand_as(batch["gt_flow"])])
    # frame +1 is not the flow stage's and stays as rendered
    assert torch.equal(out["color/1"], batch["color/1"])


def test_a_patch_moves_rigidly_by_a_residual_within_the_disc_and_in_every_direction(batch):
    angles = []
    for seed in range(12):
        out = _patched(batch, n=1, seed=seed, r=12.0)
        res, valid = true_residual_flow(out)
        for b in range(out["gt_depth"].shape[0]):
            m = (out["gt_dynamic_mask"][b, 0] > 0.5) & (batch["gt_dynamic_mask"][b, 0] < 0.5)
            if not m.any():
                continue
            flow = out["gt_flow"][b][:, m]
            assert torch.equal(flow, flow[:, :1].expand_as(flow))  # one integer displacement per patch
            assert torch.equal(flow, flow.round())
            z = out["gt_depth"][b, 0][m]
            assert torch.equal(z, z[:1].expand_as(z))  # a flat object at one depth
            # the residual target is that displacement minus the patch's own rigid flow
            rig = rigid_flow(out["gt_depth"][b:b + 1], out["K/0"][b:b + 1], out["gt_pose/-1"][b:b + 1])[0][:, m]
            torch.testing.assert_close(res[b][:, m], flow - rig, rtol=1e-4, atol=1e-4)
            centre = (flow - rig).mean(1)
            assert float(centre.norm()) < 12.0 + 2.0  # the disc, plus rounding and the rigid flow's spread
            angles.append(math.atan2(float(centre[1]), float(centre[0])))
    quadrants = {int((a + math.pi) // (math.pi / 2)) for a in angles}
    assert len(quadrants) == 4, angles  # no preferred direction


def test_pixels_hidden_by_a_pasted_source_patch_become_occluded(batch):
    out = _patched(batch, n=3, seed=1)
    newly = (out["gt_occlusion"] > 0.5) & (batch["gt_occlusion"] < 0.5) & (out["gt_dynamic_mask"] < 0.5)
    assert newly.any()
    # each of them lands, under its own (unchanged) flow, on a source pixel the paste changed
    src_changed = (out["color/-1"] != batch["color/-1"]).any(1)
    b, _, y, x = torch.nonzero(newly, as_tuple=True)
    fx = (x + batch["gt_flow"][b, 0, y, x]).round().long().clamp(0, 127)
    fy = (y + batch["gt_flow"][b, 1, y, x]).round().long().clamp(0, 47)
    assert src_changed[b, fy, fx].float().mean() > 0.9  # colours equal by chance make the rest


def test_the_draws_follow_the_generator_and_zero_patches_is_the_batch(batch):
    a, b = _patched(batch, seed=3), _patched(batch, seed=3)
    assert all(torch.equal(a[k], b[k]) for k in a if torch.is_tensor(a[k]))
    c = _patched(batch, seed=4)
    assert not torch.equal(a["gt_flow"], c["gt_flow"])
    same = paste_flying_patches(batch, 0, 12.0, torch.Generator().manual_seed(0))
    assert all(torch.equal(same[k], batch[k]) for k in batch if torch.is_tensor(batch[k]))
    assert same["gt_flow"] is not batch["gt_flow"]  # a copy: the loader's batch is never edited


def test_the_flow_stage_pastes_by_its_config_and_step(batch):
    cfg = Config()
    cfg = replace(cfg, train=replace(cfg.train, flow_pretrain_patches=2, flow_pretrain_patch_residual=0.1))
    x, y, z = with_patches(batch, cfg, 7), with_patches(batch, cfg, 7), with_patches(batch, cfg, 8)
    assert torch.equal(x["gt_flow"], y["gt_flow"]) and not torch.equal(x["gt_flow"], z["gt_flow"])
    res, valid = true_residual_flow(x)
    new = (x["gt_dynamic_mask"] > 0.5) & (batch["gt_dynamic_mask"] < 0.5)
    assert float(res.norm(dim=1, keepdim=True)[new].max()) < 0.1 * 128 + 4
    assert np.isfinite(res.numpy()).all()
