"""Inference speed of the paper-kitti DS-Depth (default = compiled cost volume, and eager with
DSVIZ_NO_COMPILE=1), against ManyDepth's own multi-frame path, plus the peak memory of one training step.
Prints one Markdown table.

    .venv/bin/python benchmarks/bench_inference.py [--quick] [--runs 5] [--threads 2] [--no-manydepth]
    OMP_NUM_THREADS=1 taskset -c 1 .venv/bin/python benchmarks/bench_inference.py --threads 1  # steadier

Rows: (a) multi-frame path = matching encoder with the static and the dynamic cost volume, fusion,
depth decoder; (b) whole inference = pose net + teacher + residual-flow net + (a); (c) ManyDepth 1.0.0
(PyPI) matching encoder with its one static L1 volume + depth decoder, run from its own venv
(benchmarks/.venv-manydepth, created on first use: this interpreter's torch/torchvision through a .pth
file, manydepth and the modules its package imports: matplotlib, six) in a subprocess whose timed runs
interleave with ours; (d) peak RSS growth of one training step (forward + DSDepthLoss + backward) in a
fresh subprocess. Same random inputs for all, batch 1, eval, no_grad, --threads torch threads (both
sides), median of --runs after warm-up; eager and compiled runs alternate, so a change in machine load
hits both alike. "Compiled" is what the Predictor and `dsviz eval` run (dsdepth.model.compiled.prepare_inference:
compiled kernels + channels-last weights); "eager" is the same model with the kernels switched off.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# The two processes take turns; with OpenMP's default (active) wait policy the idle one's worker threads
# keep spinning after each parallel region and steal the cores from the one being timed (2 threads:
# both sides ran 4x slower than at 1 thread). Passive waiting removes that artefact; set it before
# torch (and its OpenMP runtime) loads, here and in the subprocesses.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MD_VENV = HERE / ".venv-manydepth"
MD_PACKAGES = ["manydepth==1.0.0", "six"]  # torch/torchvision: this interpreter's, through a .pth file
MD_DEPS = ["matplotlib"]  # manydepth/__init__.py imports it

# Runs inside ManyDepth's venv. torchvision >= 0.13 takes `weights=` only, ManyDepth passes `pretrained`
# positionally: the shim below adapts the call, ManyDepth's own code is untouched.
MANYDEPTH_RUNNER = r"""
import json, statistics, sys, time
import torch, torchvision.models as tvm
torch.set_num_threads(int(sys.argv[5]))
_r18 = tvm.resnet18
tvm.resnet18 = lambda pretrained=False, **kw: _r18(weights=None, **kw)
from manydepth import networks
H, W, runs, warm = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
torch.manual_seed(0)
enc = networks.ResnetEncoderMatching(18, False, input_height=H, input_width=W, adaptive_bins=True,
                                     min_depth_bin=0.1, max_depth_bin=20.0, depth_binning="linear",
                                     num_depth_bins=96).eval()
dec = networks.DepthDecoder(enc.num_ch_enc, scales=range(4)).eval()
cur, src = torch.rand(1, 3, H, W), torch.rand(1, 1, 3, H, W)
K = torch.eye(4)[None]
K[0, 0, 0], K[0, 1, 1], K[0, 0, 2], K[0, 1, 2] = 0.58 * W / 4, 1.92 * H / 4, 0.5 * W / 4, 0.5 * H / 4
pose = torch.eye(4)[None, None].clone()
pose[..., 2, 3] = -0.3
with torch.no_grad():
    def step():
        feats, _, _ = enc(cur, src, pose, K, torch.inverse(K), 0.1, 20.0)
        return dec(feats)
    for _ in range(warm):
        step()
    print("ready", flush=True)
    for line in sys.stdin:  # one timed run per request, so the caller can interleave them with its own
        if line.strip() != "run":
            break
        t = time.perf_counter(); step(); print(json.dumps({"s": time.perf_counter() - t}), flush=True)
"""

# Runs in a fresh process of this project's venv: peak RSS growth of one training step.
TRAIN_MEMORY_RUNNER = r"""
import json, resource, sys
import torch
torch.set_num_threads(2)
from dataclasses import replace
from dsdepth.config import get_preset
from dsdepth.training.losses import DSDepthLoss
from dsdepth.model.model import DSDepth
H, W, B = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
cfg = get_preset("paper-kitti")
cfg.model = replace(cfg.model, height=H, width=W)
model = DSDepth(cfg.model).train()
loss_fn = DSDepthLoss(cfg.loss, fusion=cfg.model.fusion)
g = torch.Generator().manual_seed(0)
base = torch.nn.functional.interpolate(torch.rand(B, 3, H // 8, W // 8 + 2, generator=g), size=(H, W + 16), mode="bilinear")
batch = {}
for f in (-1, 0, 1):
    batch[f"color/{f}"] = base[..., 8 + 2 * f: 8 + 2 * f + W].contiguous()
    batch[f"color_aug/{f}"] = batch[f"color/{f}"]
for s in range(4):
    h, w = H >> s, W >> s
    batch[f"K/{s}"] = torch.tensor([[0.58 * w, 0, 0.5 * w], [0, 1.92 * h, 0.5 * h], [0, 0, 1.0]]).expand(B, 3, 3).clone()
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()
before = rss()
out = model(batch, matching_augmentation=True, generator=torch.Generator().manual_seed(1))
loss_fn(batch, out)["total"].backward()
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"rss_before_mb": before / 2**20, "peak_mb": peak / 2**20, "delta_mb": (peak - before) / 2**20}))
"""


def load() -> str:
    return "%.1f" % os.getloadavg()[0]


def ensure_manydepth_venv() -> str:
    """Returns '' when ManyDepth's venv works, else why not. The venv sees this interpreter's torch and
    torchvision through a .pth file (the same build, no multi-GB download) and gets its own manydepth."""
    py = MD_VENV / "bin" / "python"
    check = [str(py), "-c", "import torch, torchvision, manydepth.networks"]
    if py.exists() and subprocess.run(check, capture_output=True).returncode == 0:
        return ""
    with tempfile.TemporaryDirectory() as tmp:  # can pip reach it at all?
        probe = subprocess.run([sys.executable, "-m", "pip", "download", "--no-deps", "-q", "-d", tmp,
                                "manydepth==1.0.0"], capture_output=True, text=True)
    if probe.returncode:
        return "pip cannot fetch manydepth==1.0.0: " + probe.stderr.strip().splitlines()[-1]
    print(f"creating {MD_VENV} (torch from this interpreter, manydepth from PyPI)...", file=sys.stderr)
    subprocess.run(["python3", "-m", "venv", str(MD_VENV)], check=True)
    (MD_VENV / ".gitignore").write_text("*\n")  # keep the venv out of `git status`
    import torch
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True).stdout.strip()
    Path(site, "project_torch.pth").write_text(str(Path(torch.__file__).resolve().parents[1]) + "\n")
    pip = [str(MD_VENV / "bin" / "pip"), "install", "-q"]
    r = subprocess.run(pip + ["--no-deps", *MD_PACKAGES], capture_output=True, text=True)
    if not r.returncode:
        r = subprocess.run(pip + MD_DEPS, capture_output=True, text=True)
    if r.returncode or subprocess.run(check, capture_output=True).returncode:
        return "installing manydepth failed: " + (r.stderr.strip().splitlines() or ["?"])[-1]
    return ""


class ManyDepth:
    """ManyDepth's multi-frame path in its own venv, as a subprocess that times one run per request."""

    def __init__(self, h, w, threads=2):
        self.proc, self.why = None, ensure_manydepth_venv()
        if self.why:
            return
        self.proc = subprocess.Popen([str(MD_VENV / "bin" / "python"), "-c", MANYDEPTH_RUNNER, str(h), str(w), "0", "1",
                                      str(threads)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, cwd=str(HERE))
        if self.proc.stdout.readline().strip() != "ready":
            self.why = "ManyDepth run failed: " + (self.proc.stderr.read().strip().splitlines() or ["?"])[-1]
            self.proc = None

    def run(self):
        if self.proc is None:
            return None
        self.proc.stdin.write("run\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())["s"]

    def close(self):
        if self.proc is not None:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.close()
            self.proc.wait()


def train_memory(h, w, b):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    r = subprocess.run([sys.executable, "-c", TRAIN_MEMORY_RUNNER, str(h), str(w), str(b)],
                       capture_output=True, text=True, env=env, cwd=str(ROOT))
    if r.returncode:
        return None, (r.stderr.strip().splitlines() or ["?"])[-1]
    return json.loads(r.stdout.strip().splitlines()[-1]), ""


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="320x96 input, 3 runs, training step at batch 1")
    ap.add_argument("--runs", type=int, default=None, help="timed runs per row (default 5, --quick 3)")
    ap.add_argument("--no-manydepth", action="store_true", help="skip ManyDepth (no venv is created)")
    ap.add_argument("--no-memory", action="store_true", help="skip the training-step memory row")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of both (default 2)")
    ap.add_argument("--no-eager", action="store_true", help="skip the eager runs (DSVIZ_NO_COMPILE=1's path)")
    args = ap.parse_args()
    H, W = (96, 320) if args.quick else (192, 640)
    runs = args.runs or (3 if args.quick else 5)
    train_batch = 1 if args.quick else 2

    import torch
    from dataclasses import replace

    from dsdepth.model import compiled as fast
    from dsdepth.config import get_preset
    from dsdepth.model.model import DSDepth

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    load0 = load()
    cfg = replace(get_preset("paper-kitti").model, height=H, width=W)
    model = DSDepth(cfg).eval()
    cur, src = torch.rand(1, 3, H, W), torch.rand(1, 3, H, W)
    batch = {"color/0": cur, "color/-1": src}
    for s in range(4):
        h, w = H >> s, W >> s
        batch[f"K/{s}"] = torch.tensor([[[0.58 * w, 0, 0.5 * w], [0, 1.92 * h, 0.5 * h], [0, 0, 1.0]]])
    T = torch.eye(4)[None].clone()
    T[0, 2, 3] = -0.3
    res = torch.randn(1, 2, H // 4, W // 4)
    bins = model.bins()

    def multi_frame():
        m = model.encoder(cur, src, T, batch["K/2"], bins, res)
        return model.depth(m.features)

    def whole():
        return model(batch, source_frames=[-1])

    with torch.no_grad():
        t0 = time.perf_counter()
        # what the Predictor and `dsviz eval` do: compiled cost volume + channels-last weights
        compiled = fast.prepare_inference(model) and fast.warm_up(model)
        compile_s = time.perf_counter() - t0
        kernels = model.encoder.cost_fn, model.rigid_error_fn

        def use(mode):  # eager = DSVIZ_NO_COMPILE=1 (same weights, same layout)
            if mode:
                model.encoder.cost_fn, model.rigid_error_fn = kernels
            else:
                fast.disable_fast_cost(model)

        rows = {("multi", False): [], ("multi", True): [], ("whole", False): [], ("whole", True): []}
        modes = ([True] if args.no_eager else [False, True]) if compiled else [False]
        for fn in (multi_frame, whole):  # warm-up, both modes
            for mode in modes:
                use(mode)
                fn()
        md = None if args.no_manydepth else ManyDepth(H, W, args.threads)
        md_times = []
        for _ in range(runs):
            for name, fn in (("multi", multi_frame), ("whole", whole)):
                for mode in modes:
                    use(mode)
                    t = time.perf_counter()
                    fn()
                    rows[(name, mode)].append(time.perf_counter() - t)
                if md is not None and md.proc is not None:
                    md_times.append(md.run())
    med = {k: statistics.median(v) for k, v in rows.items() if v}
    md_s = statistics.median(md_times) if md_times else None
    md_why = "skipped (--no-manydepth)" if md is None else md.why
    if md is not None:
        md.close()
    load1 = load()
    mem, mem_why = (None, "skipped (--no-memory)") if args.no_memory else train_memory(H, W, train_batch)
    load2 = load()

    def ratio(x):
        return f"{x / md_s:.2f}x" if (md_s and x is not None) else "n/a"

    def sec(x):
        return f"{x:.3f}" if x is not None else "n/a"

    print(f"\n{W}x{H}, batch 1, eval, no_grad, torch threads {args.threads} (OMP_WAIT_POLICY="
          f"{os.environ.get('OMP_WAIT_POLICY')}), median of {runs} runs (ManyDepth: {len(md_times)}, "
          f"interleaved) "
          f"(load avg {load0} -> {load1} -> {load2}); torch {torch.__version__}\n")
    print("| pipeline | eager (s) | compiled (s) | eager / ManyDepth | compiled / ManyDepth |")
    print("|---|---|---|---|---|")
    for name, label in (("multi", "(a) ours, multi-frame path: matching encoder (static + dynamic volume) + fusion + decoder"),
                        ("whole", "(b) ours, whole inference: pose + teacher + flow net + (a)")):
        e, c = med.get((name, False)), med.get((name, True))
        print(f"| {label} | {sec(e)} | {sec(c)} | {ratio(e)} | {ratio(c)} |")
    md_cell = sec(md_s) if md_s else md_why
    print(f"| (c) ManyDepth 1.0.0 (PyPI, own venv): matching encoder (one static L1 volume) + decoder | {md_cell} | | 1.00x | |")
    if mem:
        print(f"| (d) peak RSS growth of one paper-kitti training step (forward + DSDepthLoss + backward, eager), "
              f"{W}x{H}, batch {train_batch} | {mem['delta_mb']:.0f} MiB (peak {mem['peak_mb']:.0f} MiB) | | | |")
    else:
        print(f"| (d) training-step memory | {mem_why} | | | |")
    if compiled:
        print(f"\nCompiled = the default (`dsdepth.model.compiled.prepare_inference` + `warm_up`: took {compile_s:.1f} s, "
              f"inductor cache included); eager = DSVIZ_NO_COMPILE=1. Both channels-last. Ratios divide by "
              f"ManyDepth's median from the same invocation.")
    else:
        print("\nCompiled rows missing: DSVIZ_NO_COMPILE is set or compilation failed (see the warning).")


if __name__ == "__main__":
    main()
