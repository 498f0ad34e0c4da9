"""Data order and randomness that a checkpoint can capture exactly (for bitwise `--resume`).

- `ResumableBatchSampler`: one seeded permutation per epoch, sharded over DDP ranks (the
  `DistributedSampler` rule: padded to a multiple of the world size, rank r takes every r-th
  index), batches of `batch_size` (last partial batch dropped, as Monodepth2), and a start batch
  so an epoch can continue mid-way. It yields `(index, sample_seed)` pairs.
- `SeededDataset`: wraps any data set; each `(index, sample_seed)` item is loaded with python's
  `random`, numpy's and torch's global RNGs seeded by `sample_seed` (and restored afterwards), so
  a sample's augmentation depends on (seed, epoch, index) only — not on the number of workers,
  the process, or where a run was resumed.
- `capture_rng` / `restore_rng`: the process-global RNG states (torch CPU/CUDA, numpy, python),
  as tensors and tuples that `torch.load(weights_only=True)` accepts.
"""
from __future__ import annotations

import random
import warnings
from typing import Dict, Iterator, List, Tuple

import numpy as np
import torch


def sample_seed(seed: int, epoch: int, index: int) -> int:
    """31-bit seed of one sample draw (fits every RNG's seed range). Negative epochs/indices name
    other streams (e.g. the permutation of an epoch, a rank's matching augmentation)."""
    words = [abs(int(v)) * 2 + (int(v) < 0) for v in (seed, epoch, index)]  # SeedSequence wants >= 0
    return int(np.random.SeedSequence(words).generate_state(1)[0]) & 0x7FFFFFFF


class ResumableBatchSampler(torch.utils.data.Sampler):
    """Batches of (index, sample_seed) for one rank; see the module docstring.

    n: data set size; batch_size: per rank. `set_epoch(e, start_batch)` before each `iter()`.
    """

    def __init__(self, n: int, batch_size: int, seed: int = 0, shuffle: bool = True,
                 rank: int = 0, world_size: int = 1):
        if n < 1:
            raise ValueError("the training set is empty")
        if batch_size < 1:
            raise ValueError(f"batch size must be >= 1, got {batch_size}")
        per_rank = -(-n // world_size)
        if per_rank < batch_size:
            raise ValueError(f"the training set has {n} samples: too few for batch size {batch_size}"
                             + (f" on each of {world_size} processes" if world_size > 1 else "")
                             + "; lower --batch-size")
        self.n, self.batch_size, self.seed, self.shuffle = n, batch_size, int(seed), shuffle
        self.rank, self.world_size = rank, world_size
        self.epoch, self.start_batch = 0, 0

    @property
    def batches_per_epoch(self) -> int:
        return (-(-self.n // self.world_size)) // self.batch_size

    def set_epoch(self, epoch: int, start_batch: int = 0) -> None:
        if not 0 <= start_batch <= self.batches_per_epoch:
            raise ValueError(f"start batch {start_batch} outside 0..{self.batches_per_epoch}")
        self.epoch, self.start_batch = int(epoch), int(start_batch)

    def epoch_order(self, epoch: int) -> List[int]:
        """This rank's indices of an epoch, in order (before batching)."""
        if self.shuffle:
            g = torch.Generator().manual_seed(sample_seed(self.seed, epoch, -1))
            perm = torch.randperm(self.n, generator=g).tolist()
        else:
            perm = list(range(self.n))
        total = -(-self.n // self.world_size) * self.world_size
        perm += perm[: total - len(perm)]  # pad so every rank has the same number of batches
        return perm[self.rank::self.world_size]

    def __iter__(self) -> Iterator[List[Tuple[int, int]]]:
        order = self.epoch_order(self.epoch)
        bs = self.batch_size
        for b in range(self.start_batch, self.batches_per_epoch):
            yield [(i, sample_seed(self.seed, self.epoch, i)) for i in order[b * bs:(b + 1) * bs]]

    def __len__(self) -> int:
        return self.batches_per_epoch - self.start_batch


class SeededDataset(torch.utils.data.Dataset):
    """`dataset[(index, seed)]` with the global RNGs seeded by `seed` for that one call."""

    def __init__(self, dataset):
        self.dataset = dataset

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, item):
        if isinstance(item, tuple):
            index, seed = item
        else:
            index, seed = item, None
        if seed is None:
            return self.dataset[index]
        py, npy = random.getstate(), np.random.get_state()
        with torch.random.fork_rng(devices=[]):
            random.seed(seed)
            np.random.seed(seed)
            torch.manual_seed(seed)
            try:
                return self.dataset[index]
            finally:
                random.setstate(py)
                np.random.set_state(npy)


def _one_line_warning(message, category, filename, lineno, line=None):
    return f"warning: {message}\n"


class WorkerInit:
    """DataLoader worker set-up (picklable): one-line warnings (e.g. a skipped corrupt image)."""

    def __call__(self, worker_id: int) -> None:
        warnings.formatwarning = _one_line_warning


def capture_rng() -> Dict[str, object]:
    """Global RNG states of this process (torch CPU + initialised CUDA devices, numpy, python)."""
    np_state = np.random.get_state()
    py_version, py_state, py_gauss = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": (str(np_state[0]), torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]),
                  int(np_state[3]), float(np_state[4])),
        "python": (int(py_version), tuple(int(v) for v in py_state), py_gauss),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def restore_rng(state: Dict[str, object]) -> None:
    torch.set_rng_state(state["torch"])
    name, keys, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), pos, has_gauss, gauss))
    v, s, g = state["python"]
    random.setstate((v, tuple(s), g))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
