"""Shared set-up of the trainer tests: the tiny preset shrunk further (narrow layers, 8 depth bins,
64 x 64 frames, one short synthetic sequence) so each step costs well under a second on an idle CPU,
and a runner for `dsviz train` in a subprocess."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

MICRO = {"model.enc_widths": "8,8,16,16", "model.dec_widths": "4,4,8,8,16", "model.pose_dec_width": "16",
         "model.flow_conv": "8,8,8,8,8,8,8", "model.flow_up": "8,8,8,8,8,8,8", "model.num_depth_bins": "8"}
MICRO_FLAGS = [a for k, v in MICRO.items() for a in ("--set", f"{k}={v}")]
REPO = Path(__file__).resolve().parent.parent


def micro_config(steps: int = 4, samples: int = 1, **train):
    """Config of the micro model on `samples` synthetic samples (one sequence), no validation set."""
    from dsdepth.config import get_preset
    from dsdepth.config import apply_overrides

    cfg = apply_overrides(get_preset("tiny"), [f"{k}={v}" for k, v in MICRO.items()])
    cfg.model.height = cfg.model.width = 64
    cfg.train.crop, cfg.data.synthetic_sensor = None, None
    cfg.model.adaptive_bins = True  # the trainer tests follow ManyDepth's teacher-following bins
    cfg.data.synthetic_sequences, cfg.data.synthetic_frames, cfg.data.synthetic_val_sequences = 1, samples + 2, 0
    cfg.train.batch_size, cfg.train.steps = 1, steps
    for k, v in train.items():
        setattr(cfg.train, k, v)
    return cfg


def env(cache_dir, **extra) -> dict:
    """Environment of a `dsviz` subprocess: one thread, a shared synthetic cache, no telemetry."""
    e = dict(os.environ, XDG_CACHE_HOME=str(cache_dir), OMP_NUM_THREADS="1", RERUN_TELEMETRY_ENABLED="false",
             PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    e.pop("DSVIZ_DEBUG", None)
    e.update({k: str(v) for k, v in extra.items()})
    return e


def dsviz_cmd(*args) -> list:
    return [sys.executable, "-m", "dsviz.cli", *map(str, args)]


def popen(args, cache_dir, **extra) -> subprocess.Popen:
    return subprocess.Popen(dsviz_cmd(*args), cwd=REPO, env=env(cache_dir, **extra), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


TRAIN_MICRO = ["train", "--size", "64x64", "--synthetic-sequences", "1", "--batch-size", "1", "--threads", "1",
               "--no-snapshots", "--set", "data.synthetic_val_sequences=0", "--set", "train.crop=null",
               "--set", "data.synthetic_sensor=null", "--set", "train.val_every=null", *MICRO_FLAGS]


def _cache_fixture():
    import pytest

    @pytest.fixture(scope="session")
    def synth_cache(tmp_path_factory):
        """One synthetic-render cache for every trainer test (rendering is the slow part of a sample)."""
        d = tmp_path_factory.mktemp("synth_cache")
        old = os.environ.get("XDG_CACHE_HOME")
        os.environ["XDG_CACHE_HOME"] = str(d)
        yield d
        if old is None:
            os.environ.pop("XDG_CACHE_HOME", None)
        else:
            os.environ["XDG_CACHE_HOME"] = old

    return synth_cache


synth_cache = _cache_fixture()


class Poller:
    """Lists a run folder every few ms on a thread. `partial`: visible weights_* folders that lacked a
    file; `inodes`: {folder name: set of inodes seen} (two inodes = the folder was written twice)."""

    WANT = ("encoder.pth", "depth.pth", "mono_encoder.pth", "mono_depth.pth", "pose_encoder.pth", "pose.pth",
            "flow.pth", "trainer_state.pth", "dsviz_config.json")

    def __init__(self, folder):
        import threading

        self.folder, self.partial, self.inodes = Path(folder), [], {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(5)

    @property
    def seen(self):
        return set(self.inodes)

    def poll(self):
        import re

        if not self.folder.is_dir():
            return
        for p in list(self.folder.iterdir()):
            if not re.match(r"^weights_\d+$", p.name):
                continue
            try:
                ino = os.stat(p).st_ino
                names = set(os.listdir(p))
            except FileNotFoundError:  # pruned between the two listings: fine
                continue
            if not set(self.WANT) <= names and p.exists():
                self.partial.append((p.name, sorted(names)))
            self.inodes.setdefault(p.name, set()).add(ino)

    def _loop(self):
        import time

        while not self._stop.is_set():
            self.poll()
            time.sleep(0.005)


def train_writing_parameter_hashes(hash_dir, argv) -> int:
    """`dsviz <argv>` in which every rank, after training, writes hash_dir/rank<r>.sha256 of its parameters
    (DDP replicas must agree); the hook lives here, not in the trainer."""
    from dsdepth.training import distributed, trainer
    from dsviz.cli import main

    fit = trainer.Trainer.fit

    def fit_and_hash(self):
        result = fit(self)
        Path(hash_dir).mkdir(parents=True, exist_ok=True)
        digest = distributed.parameter_hash(self.model, buffers=False)
        (Path(hash_dir) / f"rank{self.dist.rank}.sha256").write_text(digest + "\n")
        return result

    trainer.Trainer.fit = fit_and_hash
    return main(list(argv))


if __name__ == "__main__":  # torchrun ... -m tests.train_utils HASH_DIR <dsviz arguments>
    sys.exit(train_writing_parameter_hashes(sys.argv[1], sys.argv[2:]))
