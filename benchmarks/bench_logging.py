"""What `--log-rerun` and `--log-viser` cost training: the same tiny run (same steps, seed and data)
without a viewer, with the Rerun observer and with the live Viser browser, in alternating order so a
busy machine slows every arm alike; prints a table and each arm's ratio of medians to the bare run.

    .venv/bin/python benchmarks/bench_logging.py [--steps 40] [--repeats 2] [--log-every N] [--viewers rerun,viser]

Order per repeat: none, rerun, viser, then reversed (ABBA). Each viewer arm includes everything a user
waits for: the diagnostics forward on logging steps, the worker thread sharing the CPU, and close()
flushing the queue (the .rrd file; the viser server). The Viser arm has one client connected (a
websocket reader in its own process standing in for a browser tab), so the server really serialises
and sends every cloud; drawing them is the browser's work and is not counted.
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


_CLIENT = """
import sys, viser
from websockets.sync.client import connect
n = 0
with connect(sys.argv[1], subprotocols=["viser-v" + viser.__version__], max_size=None) as ws:
    print("connected", flush=True)
    try:
        for msg in ws:
            n += len(msg)
    except Exception:
        pass
print(n, flush=True)
"""


class ViserClient:
    """Reads every message a viser server sends, as a browser tab would (no drawing), in its own
    process: a tab does not share the training process's interpreter lock."""

    def __init__(self, port: int):
        import subprocess

        # a tab is not pinned with the trainer: under `taskset` the client may use every core
        self.proc = subprocess.Popen([sys.executable, "-c", _CLIENT, f"ws://127.0.0.1:{port}"],
                                     stdout=subprocess.PIPE, text=True,
                                     preexec_fn=lambda: os.sched_setaffinity(0, range(os.cpu_count())))
        assert self.proc.stdout.readline().strip() == "connected"
        self.bytes = 0

    def close(self):  # the server has stopped: the client's loop ends and it prints what it read
        out, _ = self.proc.communicate(timeout=30)
        self.bytes = int(out.split()[-1]) if out.split() else 0


def run_once(cfg, datasets, device, arm="none", rrd=None, every=None):
    """One training run; returns (seconds, stats) where stats = (logged steps, dropped, bytes written or sent)."""
    from dsdepth.training.trainer import Trainer

    observers, obs, client = [], None, None
    with tempfile.TemporaryDirectory() as run_dir:
        if arm == "rerun":
            from dsviz.rerun.observer import RerunObserver
            from dsviz.rerun.sinks import Sink

            obs = RerunObserver(Sink("save", str(rrd)), every=every, announce=False)
        elif arm == "viser":
            from dsviz.viser.live import ViserObserver

            obs = ViserObserver.serve("127.0.0.1", 0, out_dir=run_dir, every=every)
            client = ViserClient(obs.browser.server.get_port())
        if obs is not None:
            observers.append(obs)
        tr = Trainer(cfg, run_dir, device=device, observers=observers, datasets=datasets, log=lambda m: None)
        t0 = time.perf_counter()
        tr.fit()  # closes the observers (flushes the recording, stops the server) before returning
        dt = time.perf_counter() - t0
        tr.close()
    if arm == "rerun":
        stats = (obs.logged_steps, obs.dropped, rrd.stat().st_size if rrd.exists() else 0)
    elif arm == "viser":
        client.close()
        stats = (len(obs.browser.entries), 0, client.bytes)
    else:
        stats = (0, 0, 0)
    return dt, stats


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=2, help="pairs of (without, with) runs")
    ap.add_argument("--log-every", type=int, help="default: the tiny preset's train.log_every")
    ap.add_argument("--batch-size", type=int)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--viewers", default="rerun,viser", help="comma-separated: rerun, viser")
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
    for i in range(len(train)):  # render/cache every frame first: all runs read the same warm data
        train[i]
    datasets = (train, None)
    tmp = Path(tempfile.mkdtemp(prefix="bench_logging_"))
    rrd = Path(args.out) if args.out else tmp / "bench.rrd"
    arms = ["none"] + [v for v in args.viewers.split(",") if v]
    for v in arms[1:]:
        if v not in ("rerun", "viser"):
            ap.error(f"--viewers: unknown viewer {v!r} (rerun, viser)")
    run_once(cfg, datasets, args.device)  # warm-up (allocator, kernels, page cache), not counted
    times = {a: [] for a in arms}
    stats = {}
    for r in range(args.repeats):  # ABBA order: a drift in machine speed favours no arm
        for arm in (arms if r % 2 == 0 else arms[::-1]):
            dt, st = run_once(cfg, datasets, args.device, arm, rrd, every)
            times[arm].append(dt)
            stats[arm] = st
            print(f"repeat {r}: {arm:<6} {dt:.2f} s", file=sys.stderr, flush=True)
    print(f"tiny preset, {args.steps} steps, batch {cfg.train.batch_size}, --log-every {every}, device {args.device}, "
          f"torch threads {torch.get_num_threads()}, {os.cpu_count()} CPUs, {args.repeats} repeats (ABBA)")
    base = statistics.median(times["none"])
    label = {"none": "no viewer", "rerun": "--log-rerun", "viser": "--log-viser (1 client)"}
    print(f"| {'arm':<22} | {'runs (s)':<24} | {'median s':>8} | {'ratio':>6} | {'logged':>6} | {'MB out':>7} | {'MB/logged step':>14} |")
    print(f"|{'-' * 24}|{'-' * 26}|{'-' * 10}|{'-' * 8}|{'-' * 8}|{'-' * 9}|{'-' * 16}|")
    for arm in arms:
        med = statistics.median(times[arm])
        n, _, size = stats.get(arm, (0, 0, 0))
        runs = ", ".join(f"{t:.1f}" for t in times[arm])
        per = f"{size / 1e6 / n:.3f}" if n else "-"
        print(f"| {label[arm]:<22} | {runs:<24} | {med:>8.2f} | {med / base:>6.3f} | {n:>6} | {size / 1e6:>7.2f} | {per:>14} |")
    for arm in arms[1:]:
        ratio = statistics.median(times[arm]) / base
        print(f"{label[arm]}: ratio of medians {ratio:.3f} ({(ratio - 1) * 100:+.1f}%)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
