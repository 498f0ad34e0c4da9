"""Random full-resolution crops for training: the crop keeps the frame's geometry (K shifted, flow and
pose unchanged), so the ground truth still explains the cropped pixels exactly."""
import numpy as np
import torch

from dsdepth.data.synthetic import SyntheticDataset
from dsdepth.data.transforms import RandomCrop, crop_sample
from dsdepth.model.geometry import rigid_flow


def test_crop_keeps_the_geometry():
    ds = SyntheticDataset(split="train", num_sequences=1, frames_per_sequence=3, size=(256, 96), cache_dir=False)
    full = ds[0]
    c = crop_sample(full, 64, 32, 128, 64)
    assert c["color/0"].shape == (3, 64, 128) and c["gt_flow"].shape == (2, 64, 128)
    assert torch.equal(c["color/-1"], full["color/-1"][:, 32:96, 64:192])
    assert c["K/0"][0, 2] == full["K/0"][0, 2] - 64 and c["K/0"][1, 2] == full["K/0"][1, 2] - 32
    assert c["K/0"][0, 0] == full["K/0"][0, 0] and torch.allclose(c["K/2"][:2], c["K/0"][:2] / 4)
    # the rigid flow of the true depth and pose under the cropped K is the true flow on static pixels
    static = (c["gt_dynamic_mask"][0] < 0.5) & (c["gt_depth"][0] > 0) & (c["gt_occlusion"][0] < 0.5)
    flow = rigid_flow(c["gt_depth"][None], c["K/0"][None], c["gt_pose/-1"][None])[0]
    err = (flow - c["gt_flow"]).norm(dim=0)[static]
    assert static.sum() > 1000 and err.max() < 1e-2, err.max()


def test_random_crop_is_seeded_and_aligned():
    ds = SyntheticDataset(split="train", num_sequences=1, frames_per_sequence=3, size=(256, 96), cache_dir=False)
    rc = RandomCrop(ds, (128, 64))
    np.random.seed(3)
    a = rc[0]
    np.random.seed(3)
    b = rc[0]
    assert torch.equal(a["color/0"], b["color/0"]) and torch.equal(a["K/0"], b["K/0"])
    x0, y0 = ds[0]["K/0"][0, 2] - a["K/0"][0, 2], ds[0]["K/0"][1, 2] - a["K/0"][1, 2]
    assert float(x0) % 8 == 0 and float(y0) % 8 == 0
