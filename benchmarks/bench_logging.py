"""What `--log-rerun` costs training: the same tiny run (same steps, same seed, same data) with and
without the Rerun observer, alternated so a busy machine slows both alike; prints a table and the
ratio of the medians.

    .venv/bin/python benchmarks/bench_logging.py [--steps 40] [--repeats 2] [--log-every N] [--device cpu]

Runs alternate ABBA. The Rerun side includes everything a user waits for: the diagnostics forward on logging steps,
the worker thread sharing the CPU, and close() flushing the queue into the .rrd file.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def run_once(cfg, datasets, device, rerun_path=None, every=None):
    from dsdepth.train import Trainer
    from dsviz.rerun_log import RerunObserver, Sink

    observers = []
    obs = None
    if rerun_path is not None:
        obs = RerunObserver(Sink("save", str(rerun_path)), every=every, announce=False)
        observers.append(obs)
    with tempfile.TemporaryDirectory() as run_dir:
        tr = Trainer(cfg, run_dir, device=device, observers=observers, datasets=datasets, log=lambda m: None)
        t0 = time.perf_counter()
        tr.fit()  # closes the observers (flushes the recording) before returning
        dt = time.perf_counter() - t0
        tr.close()
    return dt, obs


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=2, help="pairs of (without, with) runs")
    ap.add_argument("--log-every", type=int, help="default: the tiny preset's train.log_every")
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", help="keep the last recording here (default: a temporary folder)")
    args = ap.parse_args(argv)

    import torch

    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import SyntheticDataset

    torch.set_num_threads(max(1, torch.get_num_threads()))
    cfg = get_preset("tiny")
    cfg.train.steps = args.steps
    cfg.train.checkpoint_every = 0
    if args.batch_size:
        cfg.train.batch_size = args.batch_size
    every = args.log_every or cfg.train.log_every
    m, d = cfg.model, cfg.data
    train = SyntheticDataset(split="train", num_sequences=d.synthetic_sequences, frames_per_sequence=d.synthetic_frames,
                             size=(m.width, m.height), seed=d.seed, augment=True)
    for i in range(len(train)):  # render/cache every frame first: both runs read the same warm data
        train[i]
    datasets = (train, None)
    tmp = Path(tempfile.mkdtemp(prefix="bench_logging_"))
    rrd = Path(args.out) if args.out else tmp / "bench.rrd"
    run_once(cfg, datasets, args.device)  # warm-up (allocator, kernels, page cache), not counted
    rows = []
    for r in range(args.repeats):  # ABBA order: a drift in machine speed favours neither side
        if r % 2 == 0:
            base, _ = run_once(cfg, datasets, args.device)
            rr_t, obs = run_once(cfg, datasets, args.device, rerun_path=rrd, every=every)
        else:
            rr_t, obs = run_once(cfg, datasets, args.device, rerun_path=rrd, every=every)
            base, _ = run_once(cfg, datasets, args.device)
        size = rrd.stat().st_size if rrd.exists() else 0
        rows.append((r, base, rr_t, rr_t / base, obs.logged_steps, obs.dropped, size))
        print(f"pair {r}: without {base:.2f} s, with --log-rerun {rr_t:.2f} s", file=sys.stderr, flush=True)
    print(f"tiny preset, {args.steps} steps, batch {cfg.train.batch_size}, --log-every {every}, device {args.device}, "
          f"torch threads {torch.get_num_threads()}, {os.cpu_count()} CPUs")
    print(f"{'pair':>4} {'without s':>10} {'with rerun s':>13} {'ratio':>7} {'logged':>7} {'dropped':>8} {'rrd MB':>7} {'MB/logged step':>15}")
    for r, b, t, q, n, dr, sz in rows:
        print(f"{r:>4} {b:>10.2f} {t:>13.2f} {q:>7.3f} {n:>7} {dr:>8} {sz / 1e6:>7.2f} {sz / 1e6 / max(n, 1):>15.3f}")
    ratio = statistics.median(t for _, _, t, *_ in rows) / statistics.median(b for _, b, *_ in rows)
    print(f"ratio of medians (with / without --log-rerun): {ratio:.3f}  ({(ratio - 1) * 100:+.1f}%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
