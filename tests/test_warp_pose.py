"""train.warp_pose="ground_truth" (the tiny preset): the renderer's pose drives every warp and volume in
training, the pose net still runs and learns from the pose supervision alone."""
import pytest
import torch

from dsdepth.data.synthetic import SyntheticDataset
from dsdepth.training.losses import DSDepthLoss
from dsdepth.model.model import DSDepth
from tests.train_utils import micro_config


def _batch(cfg):
    ds = SyntheticDataset(split="train", num_sequences=1, frames_per_sequence=4, size=(64, 64), seed=3)
    s = ds[1]
    return {k: (v.unsqueeze(0) if torch.is_tensor(v) else v) for k, v in s.items()}


def test_true_pose_warps_use_the_renderers_pose_and_train_the_pose_net_by_supervision_only():
    torch.manual_seed(0)
    cfg = micro_config()
    model = DSDepth(cfg.model)
    batch = _batch(cfg)
    out = model(batch, true_pose_warps=True)
    for f in (-1, 1):
        assert torch.equal(out.poses[f], batch[f"gt_pose/{f}"])  # every warp sees the true motion
        assert not torch.allclose(out.pose_net[f], batch[f"gt_pose/{f}"], atol=1e-3)  # the net's own estimate
    pose_params = list(model.pose.parameters()) + list(model.pose_encoder.parameters())

    def pose_grad(loss):
        model.zero_grad(set_to_none=True)
        loss.backward(retain_graph=True)
        return sum(float(p.grad.abs().sum()) for p in pose_params if p.grad is not None)

    losses = DSDepthLoss(cfg.loss, fusion=cfg.model.fusion, min_depth=cfg.model.min_depth,
                         max_depth=cfg.model.max_depth)(batch, out)
    assert pose_grad(losses["teacher_photometric"]) == 0.0  # the photometric loss no longer reaches the pose net
    assert pose_grad(losses["pose_supervision"]) > 0.0      # the supervision does, on the net's own estimate
    # the same step with the pose net's pose: the photometric loss trains it (the paper's set-up)
    out = model(batch)
    assert out.pose_net is None
    losses = DSDepthLoss(cfg.loss, fusion=cfg.model.fusion, min_depth=cfg.model.min_depth,
                         max_depth=cfg.model.max_depth)(batch, out)
    assert pose_grad(losses["teacher_photometric"]) > 0.0


def test_warp_pose_needs_true_poses(tmp_path):
    from dsdepth.training.trainer import Trainer

    cfg = micro_config()
    cfg.train.warp_pose = "truth"
    with pytest.raises(ValueError, match="warp_pose"):
        Trainer(cfg, tmp_path / "a", log=lambda *a, **k: None)
    cfg.train.warp_pose, cfg.data.dataset = "ground_truth", "kitti"
    with pytest.raises(ValueError, match="only synthetic data"):
        Trainer(cfg, tmp_path / "b", log=lambda *a, **k: None)
