"""Viser browser benchmarks; prints tables.

    .venv/bin/python benchmarks/bench_viser.py slider   [--frames 50 --size 640x192]
    .venv/bin/python benchmarks/bench_viser.py training [--steps 30 --every 10 --repeats 2]
    .venv/bin/python benchmarks/bench_viser.py costs    [--every 10 --repeats 2]
    .venv/bin/python benchmarks/bench_viser.py size

slider: a 50-frame sequence at 640x192 (96 bins) in the browser; server-side time per slider step
  cold (clouds built on first visit) and warm (visibility toggles), accumulated, voxelised, and
  the points drawn. Frames: one synthetic frame rendered at that size, its true depth as the
  "prediction", the camera moving 0.5 m per frame (the content does not change the cost).
training: the same `tiny` training run with and without `ViserObserver` (diagnostics forward every
  `every` steps + live clouds), alternating A/B runs in one process; the ratio of step times.
costs: the same cost taken apart (diagnostics forward, training-thread copy, worker) against a
  step: the ratio without the A/B noise of a shared machine.
size: bytes per snapshot file (2 samples) at the tiny and the paper resolution.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def synthetic_frame(size):
    from dsdepth.data.synthetic import SequenceRenderer

    r = SequenceRenderer(seed=11, size=size, num_frames=2, cache_dir=None)
    f = r.frame(1)
    return f["rgb"], f["depth"].astype(np.float32), r.K


def diagnostics_like(rgb, depth, K, D=96, seed=0):
    """A Diagnostics batch of 1 with the shapes of a real one at rgb's size (true depth as depth)."""
    import torch

    from dsdepth.model.outputs import Diagnostics

    g = np.random.default_rng(seed)
    H, W = depth.shape
    h, w = H // 4, W // 4
    bins = np.linspace(1, 80, D).astype(np.float32)
    d4 = depth[::4, ::4][:h, :w]
    idx = np.abs(bins[:, None, None] - d4[None]).argmin(0)
    cost = (np.abs(np.arange(D)[:, None, None] - idx[None]) / D + g.random((D, h, w)) * 0.05).astype(np.float32)[None]
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a))
    img = t(rgb.transpose(2, 0, 1)[None].astype(np.float32) / 255)
    dep = t(depth[None, None])
    pose = np.eye(4, dtype=np.float32)
    pose[2, 3] = -0.5
    z = lambda *s: t(np.zeros(s, np.float32))
    return Diagnostics(
        depth_bins=t(bins), cost_static=t(cost), cost_dynamic=t(cost), cost_fused=t(cost),
        missing_static=t(np.zeros(cost.shape, bool)), missing_dynamic=t(np.zeros(cost.shape, bool)),
        occlusion_static=t(g.random((1, h, w)) > 0.9), occlusion_dynamic=t(g.random((1, h, w)) > 0.95),
        fusion_choice=t(g.integers(0, 3, (1, h, w)).astype(np.uint8)),
        lowest_cost_depth_static=t(bins[idx][None]), lowest_cost_depth_dynamic=t(bins[idx][None]),
        lowest_cost_depth_fused=t(bins[idx][None]), residual_flow=z(1, 2, H, W), rigid_flow=z(1, 2, H, W),
        consistency_mask=t(np.ones((1, H, W), bool)), mono_depth=dep * 1.05, depth=dep, warped_static=img,
        warped_dynamic=img, photometric_error_static=z(1, 1, H, W), photometric_error_dynamic=z(1, 1, H, W),
        pose=t(pose[None]), K=t(K[None].astype(np.float32)), color=img, color_source=img, gt_depth=dep)


def timed(fn, n=1):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def bench_slider(a):
    from dsviz.snapshots import Snapshot
    from dsviz.viser.server import Browser

    w, h = (int(v) for v in a.size.split("x"))
    t0 = time.perf_counter()
    rgb, depth, K = synthetic_frame((w, h))
    print(f"rendered one {w}x{h} frame in {time.perf_counter() - t0:.1f} s")
    diag = diagnostics_like(rgb, depth, K)
    b = Browser(port=0, unit="frame", max_depth=80.0, accumulate=False)
    for i in range(a.frames):
        C = np.eye(4)
        C[2, 3] = 0.5 * i
        b.add_snapshot(Snapshot(diagnostics=diag, step=i, label=f"{i:06d}"), camera_to_world=C, show=False)
    n = a.frames
    rows = []

    def sweep(name):
        ts = []
        for i in range(n):
            t = time.perf_counter()
            b.show(i)
            ts.append(time.perf_counter() - t)
        ts = np.array(ts)
        rows.append((name, 1e3 * np.median(ts), 1e3 * ts.max(), 1.0 / np.median(ts), b.drawn_points()))

    sweep("cold: first visit builds the cloud")
    sweep("warm: slider toggles visibility")
    b.layers.boxes["teacher depth"].value = True
    b.layers.boxes["lowest-cost fused"].value = True
    sweep("cold, 3 layers")
    sweep("warm, 3 layers")
    b.layers.boxes["teacher depth"].value = False
    b.layers.boxes["lowest-cost fused"].value = False
    b.style.accumulate.value = True
    sweep("accumulate (all frames up to i), warm")
    t_vox = timed(lambda: setattr(b.style.voxel, "value", 0.2))  # rebuilds all 50 accumulated frames
    sweep("accumulate + voxel 0.2 m, warm")
    b.style.accumulate.value = False
    t_color = timed(lambda: setattr(b.style.color, "value", "AbsRel error"))
    b.stop()
    print(f"\nslider over {n} frames at {w}x{h} (server side: clouds built + viser messages queued)")
    print(f"{'case':44s} {'median ms':>10s} {'max ms':>8s} {'steps/s':>8s} {'points drawn':>13s}")
    for r in rows:
        print(f"{r[0]:44s} {r[1]:10.1f} {r[2]:8.1f} {r[3]:8.1f} {r[4]:13,d}")
    print(f"voxel 0.2 m switched on with all {n} frames accumulated (rebuilds them): {t_vox:.2f} s = "
          f"{1e3 * t_vox / n:.0f} ms per frame; colour mode change (one frame): {1e3 * t_color:.0f} ms")
    print("warm steps send only visibility flags, so the browser's own drawing sets the frame rate it shows")


def bench_training(a):
    import torch

    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.training.trainer import Trainer
    from dsviz.viser.live import ViserObserver

    torch.set_num_threads(int(os.environ.get("BENCH_THREADS", "2")))
    cfg = get_preset("tiny")
    cfg.train.steps = a.steps
    cfg.train.log_every = a.every
    cfg.train.checkpoint_every = 0
    cfg.train.val_every = None
    train = SyntheticDataset(split="train", num_sequences=2, frames_per_sequence=10,
                             size=(cfg.model.width, cfg.model.height), augment=True)
    [train[i] for i in range(len(train))]  # render (and cache) before timing
    times = {"without": [], "with --log-viser": []}
    order = ["without", "with --log-viser"] * a.repeats
    if a.repeats > 1:
        order = order[:2] + order[2:][::-1] + order[4:]  # A B B A ...: cancels drift of a shared machine
    for kind in order:
        run = Path(tempfile.mkdtemp(prefix="bench-viser-"))
        obs = []
        if kind != "without":
            obs = [ViserObserver.serve("127.0.0.1", 0, out_dir=run, every=a.every)]
        tr = Trainer(cfg, run, device="cpu", observers=obs, datasets=(train, None), log=lambda *x: None)
        t0 = time.perf_counter()
        tr.fit()
        dt = (time.perf_counter() - t0) / a.steps
        n_steps = len(obs[0].browser.entries) if obs else 0
        times[kind].append(dt)
        print(f"  {kind:18s} {dt:.3f} s/step" + (f" ({n_steps} steps in the browser)" if obs else ""), flush=True)
    base, viser = np.median(times["without"]), np.median(times["with --log-viser"])
    print(f"\ntiny preset, batch {cfg.train.batch_size}, {a.steps} steps per run, diagnostics every {a.every} steps")
    print(f"{'':20s} {'s/step (median)':>16s}")
    print(f"{'without':20s} {base:16.3f}")
    print(f"{'with --log-viser':20s} {viser:16.3f}")
    print(f"ratio with/without: {viser / base:.3f} (bound 1.05)")


def bench_costs(a):
    """The parts of --log-viser's cost measured directly (robust to a shared machine's noise):
    the extra forward work for diagnostics, the copy on the training thread, the worker's cloud
    building; against one training step (forward + backward + Adam)."""
    import torch

    from dsdepth.config import get_preset
    from dsdepth.training.losses import DSDepthLoss
    from dsdepth.model.model import DSDepth
    from dsviz.viser.live import ViserObserver
    from tests.conftest import make_batch

    torch.set_num_threads(2)
    cfg = get_preset("tiny")
    batch = make_batch(cfg.model, cfg.train.batch_size, gt=True)
    model = DSDepth(cfg.model)
    loss_fn = DSDepthLoss(cfg.loss, cfg.model.fusion, cfg.model.min_depth, cfg.model.max_depth)
    opt = torch.optim.Adam(model.parameters(), 1e-4)
    obs = ViserObserver.serve("127.0.0.1", 0, out_dir="/tmp", every=a.every)
    rows = {"step": [], "step_diag": [], "on_step": [], "worker": []}
    for k in range(a.repeats + 1):
        for diag in (False, True):
            t0 = time.perf_counter()
            out = model(batch, diagnostics=diag, matching_augmentation=True)
            losses = loss_fn(batch, out)
            opt.zero_grad()
            losses["total"].backward()
            opt.step()
            rows["step_diag" if diag else "step"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        obs.on_step(a.every * (k + 1), batch, out, {n: v.detach() for n, v in losses.items()}, {"epoch": 0, "rank": 0})
        rows["on_step"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        obs.flush()
        rows["worker"].append(time.perf_counter() - t0)
    obs.close()
    m = {k: float(np.median(v[1:])) for k, v in rows.items()}  # the first round warms up
    extra = (m["step_diag"] - m["step"]) + m["on_step"] + m["worker"]
    print(f"\ntiny preset, batch {cfg.train.batch_size}, median of {a.repeats} rounds (seconds)")
    for k, label in (("step", "training step"), ("step_diag", "training step with diagnostics"),
                     ("on_step", "ViserObserver.on_step (training thread)"), ("worker", "worker: clouds -> viser")):
        print(f"  {label:42s} {m[k]:8.3f}")
    print(f"cost per logging step {extra:.3f} s; every {a.every} steps -> ratio {1 + extra / (a.every * m['step']):.3f}"
          f" (the diagnostics part is shared with the snapshots `dsviz train` always writes:"
          f" viewer alone -> {1 + (m['on_step'] + m['worker']) / (a.every * m['step']):.3f})")


def bench_size(a):
    import torch

    from dsdepth.config import get_preset
    from dsdepth.model.model import DSDepth
    from dsviz.snapshots import encode, write_npz
    from tests.conftest import make_batch

    torch.set_num_threads(2)
    print(f"{'preset':12s} {'size':>8s} {'bins':>5s} {'MB per snapshot (2 samples)':>28s}")
    for preset in ("tiny", "paper-kitti"):
        cfg = get_preset(preset).model
        if preset != "tiny":  # the paper's resolution and bins with narrow networks: the sizes are what matter
            from dataclasses import replace
            cfg = replace(get_preset("tiny").model, height=cfg.height, width=cfg.width, num_depth_bins=cfg.num_depth_bins)
        batch = make_batch(cfg, 2, gt=True)
        torch.manual_seed(0)
        with torch.no_grad():
            out = DSDepth(cfg).eval()(batch, diagnostics=True)
        with tempfile.TemporaryDirectory() as d:
            p = write_npz(Path(d) / "s.npz", encode(out.diagnostics, 2))
            mb = p.stat().st_size / 1e6
        print(f"{preset:12s} {cfg.width}x{cfg.height:<4d} {cfg.num_depth_bins:5d} {mb:28.2f}")
    print("(random weights: trained cost volumes compress a little better)")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("slider", "training", "costs", "size", "all"))
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--size", default="640x192")
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=2)
    a = ap.parse_args()
    for w in (("slider", bench_slider), ("size", bench_size), ("costs", bench_costs), ("training", bench_training)):
        if a.what in (w[0], "all"):
            w[1](a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
