"""Seeded random weights in the official DS-Depth layout, for the parity test with the authors' code.

    python tests/parity_weights.py OUT_DIR [--seed 0] [--height 96] [--width 256]

writes OUT_DIR/{encoder,depth,mono_encoder,mono_depth,pose_encoder,pose,flow}.pth (the paper-kitti
architecture: ResNet-18, 96 bins) at a small input size. The tensors are rebuilt bit for bit from the
seed (CPU generator, one torch version), so the test regenerates them instead of shipping 100+ MB.

"Sane" rather than plain random: BatchNorm statistics are perturbed around (0, 1); the pose decoder's
bias gives ~0.6 m of forward motion with a small rotation, the residual-flow heads are scaled so
the flow is a few pixels, and the disparity heads so that the sigmoid spans a good part of (0, 1), so that every stage (volumes, masks, fusion) is exercised with
non-trivial values.
"""
from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import torch

from dsdepth.checkpoint import save_weights_folder
from dsdepth.config import get_preset
from dsdepth.model.model import DSDepth

MIN_DEPTH_BIN, MAX_DEPTH_BIN = 2.0, 30.0


def make_parity_model(height: int = 96, width: int = 256, seed: int = 0) -> DSDepth:
    cfg = replace(get_preset("paper-kitti").model, height=height, width=width)
    torch.manual_seed(seed)
    model = DSDepth(cfg)
    g = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                n = m.num_features
                m.weight.copy_(0.8 + 0.4 * torch.rand(n, generator=g))
                m.bias.copy_(0.05 * torch.randn(n, generator=g))
                m.running_mean.copy_(0.05 * torch.randn(n, generator=g))
                m.running_var.copy_(0.8 + 0.7 * torch.rand(n, generator=g))
                m.num_batches_tracked.fill_(1000)
        head = model.pose.net[3]  # 12 outputs: (axis-angle, translation) x 2 frames, times 0.01
        head.weight.mul_(0.05)
        head.bias.copy_(torch.tensor([0.3, -0.5, 0.2, 5.0, -2.0, -60.0] * 2) + 0.1 * torch.randn(12, generator=g))
        for lvl in (1, 2, 3, 4):
            conv = getattr(model.flow, f"flow{lvl}")
            conv.weight.copy_(0.5 * torch.randn(conv.weight.shape, generator=g))
            conv.bias.copy_(0.05 * torch.randn(2, generator=g))
        for dec in (model.depth, model.mono_depth):  # disparity heads: spread the sigmoid over (0.2, 0.8)
            for s in range(4):
                dec.decoder[10 + s].conv.weight.mul_(20.0)
        model.min_depth_bin.fill_(MIN_DEPTH_BIN)
        model.max_depth_bin.fill_(MAX_DEPTH_BIN)
    return model.eval()


def write_parity_folder(folder, height: int = 96, width: int = 256, seed: int = 0) -> Path:
    """The official layout only (no dsviz_config.json): it loads as an official folder would."""
    return save_weights_folder(make_parity_model(height, width, seed), folder)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", help="folder to write")
    ap.add_argument("--seed", type=int, default=0, help="weights seed")
    ap.add_argument("--height", type=int, default=96, help="input height (multiple of 32)")
    ap.add_argument("--width", type=int, default=256, help="input width (multiple of 32)")
    a = ap.parse_args()
    print(write_parity_folder(a.out, a.height, a.width, a.seed))
