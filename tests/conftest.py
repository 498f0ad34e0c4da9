"""Shared test set-up: quiet viewers, eager models (compiling: tests/test_fast.py), two CPU threads (one under xdist), and a
random batch in the loaders' format."""
import os

os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")
os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
# eager by default (here and in every `dsviz` subprocess): compiling costs 20-60 s per graph on a cold cache
# and seconds of tracing per process on a warm one, and no other claim depends on it. The compiled path is
# tested where it is the claim -- tests/test_fast.py, whose tests unset this (its `fresh_state` fixture) and
# check the compiled numbers against these eager ones. Export DSVIZ_NO_COMPILE=0 to run everything compiled.
os.environ.setdefault("DSVIZ_NO_COMPILE", "1")
# inductor's compiled kernels (dsdepth.model.compiled) are cached on disk: pin the folder before any test moves
# XDG_CACHE_HOME to a temporary one, so this session and its `dsviz` subprocesses reuse earlier compiles
os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", os.path.join(
    os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "dsviz", "inductor"))

import pytest  # noqa: E402
import torch  # noqa: E402

# two threads, or one per pytest-xdist worker (`make test` runs one worker per core)
torch.set_num_threads(1 if os.environ.get("PYTEST_XDIST_WORKER") else 2)


def make_K(h: int, w: int, b: int = 1) -> torch.Tensor:
    """B x 3 x 3 intrinsics of a KITTI-like camera (fx = 0.58 W, fy = 1.92 H, centred) at h x w."""
    K = torch.tensor([[0.58 * w, 0.0, 0.5 * w], [0.0, 1.92 * h, 0.5 * h], [0.0, 0.0, 1.0]])
    return K.expand(b, 3, 3).clone()


def model_config(preset: str = "tiny", **overrides):
    """The ModelConfig of a preset, with field overrides (e.g. height=64, width=128)."""
    from dataclasses import replace

    from dsdepth.config import get_preset

    return replace(get_preset(preset).model, **overrides)


def make_batch(preset="tiny", batch_size: int = 2, seed: int = 0, frames=(-1, 0, 1), aug: bool = True,
               gt: bool = False) -> dict:
    """A batched sample dict as `dsdepth.data` returns it (see its table) at the input size of
    `preset` (a preset name or a ModelConfig): `color/f`, `color_aug/f` (B x 3 x H x W in [0, 1]),
    `K/0`..`K/3` at H/2^s x W/2^s, `index`; with gt, constant ground truth. Frames are smooth random
    images, the previous/next frame shifted by 2 px, so the warps have something to match."""
    cfg = model_config(preset) if isinstance(preset, str) else preset
    height, width = cfg.height, cfg.width
    g = torch.Generator().manual_seed(seed)
    base = torch.rand(batch_size, 3, height // 8 + 2, width // 8 + 2, generator=g)
    big = torch.nn.functional.interpolate(base, size=(height + 8, width + 8), mode="bilinear", align_corners=False)
    batch = {}
    for f in frames:
        off = 4 + 2 * f
        img = big[:, :, 4:4 + height, off:off + width].contiguous()
        batch[f"color/{f}"] = img
        if aug:
            batch[f"color_aug/{f}"] = (img * 0.9 + 0.05).clamp(0, 1)
    for s in range(4):
        batch[f"K/{s}"] = make_K(height >> s, width >> s, batch_size)
    batch["index"] = torch.arange(batch_size)
    if gt:
        batch["gt_depth"] = torch.full((batch_size, 1, height, width), 10.0)
        batch["gt_dynamic_mask"] = torch.zeros(batch_size, 1, height, width)
        batch["gt_flow"] = torch.zeros(batch_size, 2, height, width)
        batch["gt_occlusion"] = torch.zeros(batch_size, 1, height, width)
        batch["gt_pose/-1"] = torch.eye(4).expand(batch_size, 4, 4).clone()
    return batch


def moving_block_batch(cfg, residual=(3.0, -1.5)) -> dict:
    """`make_batch(cfg, batch_size=1, gt=True)` (cfg at least 48 x 48; the tests use 64 x 64) with the camera
    moving 0.5 along x (gt_pose/-1) and a 32 x 32 block (rows and columns 16-47) moving `residual` px (x, y)
    further than that motion explains: gt_flow = the rigid flow of gt_depth + that residual, gt_dynamic_mask = 1 on the block."""
    from dsdepth.model.geometry import rigid_flow

    batch = make_batch(cfg, batch_size=1, gt=True)
    T = batch["gt_pose/-1"].clone()
    T[:, 0, 3] = 0.5
    batch["gt_pose/-1"] = T
    extra = torch.zeros(1, 2, cfg.height, cfg.width)
    extra[:, 0, 16:48, 16:48] = residual[0]
    extra[:, 1, 16:48, 16:48] = residual[1]
    batch["gt_flow"] = rigid_flow(batch["gt_depth"], batch["K/0"], T) + extra
    batch["gt_dynamic_mask"][:, :, 16:48, 16:48] = 1.0
    return batch

@pytest.fixture
def batch_factory():
    return make_batch
