"""torch.distributed set-up for `dsviz train` under `torchrun` (one process per GPU or CPU worker).

Started by torchrun (WORLD_SIZE > 1 in the environment) we join the process group: `nccl` when
training on CUDA, `gloo` on the CPU. Rank 0 alone validates, logs and writes checkpoints; the
others only train. Without torchrun everything here is a no-op (rank 0 of 1).
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from typing import List

import torch
import torch.distributed as dist


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    initialised_here: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def env_rank() -> int:
    """The global rank torchrun gives this process (0 outside torchrun), before any set-up."""
    return int(os.environ.get("RANK", "0"))


def init(device: str) -> DistInfo:
    """Joins the process group when launched by torchrun; returns this process's place in it."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo()
    local = int(os.environ.get("LOCAL_RANK", "0"))
    here = False
    if not dist.is_initialized():
        cuda = str(device).startswith("cuda")
        if cuda:
            torch.cuda.set_device(local)
        dist.init_process_group("nccl" if cuda else "gloo")
        here = True
    return DistInfo(dist.get_rank(), dist.get_world_size(), local, here)


def device_for(device: str, info: DistInfo) -> torch.device:
    """`cuda` becomes this process's own GPU (cuda:LOCAL_RANK) under torchrun."""
    d = torch.device(device)
    if d.type == "cuda" and d.index is None and info.enabled:
        return torch.device("cuda", info.local_rank)
    return d


def wrap(model: torch.nn.Module, info: DistInfo, device: torch.device) -> torch.nn.Module:
    """DDP over the parameters that currently learn. Rebuilt after freezing the teacher: DDP fixes
    its parameter set at construction. find_unused_parameters: some heads (e.g. coarse flow scales)
    get no gradient in some loss configurations."""
    if not info.enabled:
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [device.index] if device.type == "cuda" else None
    return DDP(model, device_ids=ids, find_unused_parameters=True)


def all_gather_objects(obj, info: DistInfo) -> List[object]:
    """[obj of rank 0, obj of rank 1, ...] on every rank (a list of one without torchrun)."""
    if not info.enabled:
        return [obj]
    out = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()


def close(info: DistInfo) -> None:
    if info.initialised_here and dist.is_initialized():
        dist.destroy_process_group()


def parameter_hash(model: torch.nn.Module, buffers: bool = True) -> str:
    """sha256 over the parameters (and buffers), names and bytes: equal hashes = identical replicas.
    Under DDP only parameters must agree: BN statistics and depth bins are rank 0's, broadcast at
    the start of each forward, then updated locally by it."""
    h = hashlib.sha256()
    items = model.state_dict().items() if buffers else model.named_parameters()
    for name, t in sorted(items, key=lambda kv: kv[0]):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()
