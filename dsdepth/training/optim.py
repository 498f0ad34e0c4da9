"""The training schedule in steps: Adam, the paper's step decay, and when the teacher freezes.

The paper states its schedule in epochs (KITTI: 30 epochs, lr/10 every 10, teacher, pose and flow
frozen for the last 5). We count optimizer steps: with `--epochs` (or the preset's epochs) an
epoch is `batches_per_epoch` steps and every event lands exactly on the epoch boundary the paper
names; with `--steps N` the same events keep their *fraction* of the run (freeze at
N * freeze_teacher_epoch / epochs, decay every N * lr_step_epochs / epochs steps), so a short run
still sees the whole schedule.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from dsdepth.config import TrainConfig


@dataclass
class Schedule:
    total_steps: int
    batches_per_epoch: int
    freeze_step: int           # teacher/pose/flow frozen before this step runs (0-based step count)
    lr_step_size: int          # steps between lr decays

    @property
    def epochs(self) -> int:
        return math.ceil(self.total_steps / self.batches_per_epoch)


def make_schedule(cfg: TrainConfig, batches_per_epoch: int) -> Schedule:
    if batches_per_epoch < 1:
        raise ValueError("an epoch has no batch: the training set is smaller than the batch size")
    if cfg.steps is not None:
        if cfg.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {cfg.steps}")
        total = int(cfg.steps)
        per_epoch = total / max(cfg.epochs, 1)  # steps of one schedule epoch
    else:
        if cfg.epochs < 1:
            raise ValueError(f"--epochs must be >= 1, got {cfg.epochs}")
        total = int(cfg.epochs) * batches_per_epoch
        per_epoch = batches_per_epoch
    freeze = int(round(cfg.freeze_teacher_epoch * per_epoch))
    lr_step = max(1, int(round(cfg.lr_step_epochs * per_epoch)))
    return Schedule(total, batches_per_epoch, freeze, lr_step)


def make_optimizer(model: torch.nn.Module, cfg: TrainConfig, schedule: Schedule):
    """Adam over every parameter (frozen ones simply get no gradient and are skipped) and a StepLR
    stepped once per optimizer step."""
    params = list(model.parameters())
    # the fused kernel (CPU and CUDA) does the same update as the per-tensor loop, in one pass (~4x faster
    # on a CPU); other devices keep the default implementation
    fused = all(p.device.type in ("cpu", "cuda") for p in params) or None
    opt = torch.optim.Adam(params, lr=cfg.lr, fused=fused)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=schedule.lr_step_size, gamma=cfg.lr_gamma)
    return opt, sched
