"""Training-step speed on the CPU: the default path against the path main had before the parity
refactor, plus a peer anchor (the paper-sized DS-Depth against ManyDepth 1.0.0's networks). Prints
one Markdown table.

    OMP_NUM_THREADS=1 taskset -c 0 .venv/bin/python benchmarks/bench_training.py [--steps 6] [--repeats 2]
        [--ref GITREF] [--no-manydepth] [--no-peer]

Every row is a server process that builds its trainer, warms up (compiles) and then times one
training step (forward, losses, backward, Adam step) per request; the rows' steps are requested in
ABBA order (A B B A, repeated), so a change in machine load hits every row alike. Same samples for
all: rendered synthetic frames, saved once.

Rows:
  tiny, default        the `tiny` preset, batch 4, 256x96: cost volumes under no_grad, compiled
                       cost volume and photometric errors (dsdepth.model.compiled)
  tiny, before         the same with `--set model.cost_volume_grad=true --set train.channels_last=false`
                       and DSVIZ_NO_COMPILE=1: what main trained before the refactor (gradient through
                       the volume, all eager, contiguous)
  tiny, REF            (--ref) the code of a git revision, run as it is (cost_volume_grad=true where
                       that field exists, DSVIZ_NO_COMPILE=1): checks that "before" is what it was
  paper, default       paper-kitti (ResNet-18, 96 bins, both volumes, flow net), batch 2, 320x96
  ManyDepth 1.0.0      its networks (matching encoder + depth decoder, pose encoder + decoder, teacher
                       encoder + decoder) at the same size, with a loss of the same form: per scale,
                       their SSIM + L1 reprojection with automasking (teacher) or the consistency mask
                       (multi-frame), their consistency loss and smoothness; from PyPI in its own venv
                       (benchmarks/.venv-manydepth, see bench_inference.py)
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
# today's path kept selectable: gradient through the cost volume, contiguous tensors on the CPU (channels-last
# was CUDA-only), and DSVIZ_NO_COMPILE=1 (the env of that row). Adam is fused on both (~15 ms of a step);
# --ref times the old code itself.
BEFORE = ["model.cost_volume_grad=true", "train.channels_last=false"]
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

# Runs in this project's venv (PYTHONPATH picks the code): one Trainer, one step per "run" request.
OURS_RUNNER = r"""
import json, sys, tempfile, time, warnings
import torch
torch.set_num_threads(int(sys.argv[5]))
import dsdepth
from dsdepth.config import get_preset
from dsdepth.training.trainer import Trainer
try:
    from dsdepth.config import apply_overrides
except ImportError:  # older trees (--ref)
    from dsviz.commands.train import apply_overrides
preset, batch_file, bsz, overrides = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
samples = torch.load(batch_file, weights_only=True)
cfg = get_preset(preset)
h, w = samples[0]["color/0"].shape[1:]
cfg.model.height, cfg.model.width = h, w
cfg = apply_overrides(cfg, overrides)
cfg.train.batch_size, cfg.train.num_workers = bsz, 0
t0 = time.perf_counter()
tr = Trainer(cfg, tempfile.mkdtemp(), datasets=(samples, None), log=lambda *a: None)
batches = [tr._to_device(b) for b, _ in zip(tr.train_loader, range(2))]
tr.model.train()
for i in range(2):  # compiles (or loads the inductor cache), first-touch allocations
    tr.train_step(batches[i % 2])
print(json.dumps({"ready": True, "warm_up_s": time.perf_counter() - t0, "code": dsdepth.__file__,
                  "compiled": bool(getattr(tr, "compiled", False)), "params": tr.model.num_parameters()}), flush=True)
i = 0
for line in sys.stdin:
    if line.strip() != "run":
        break
    t, c = time.perf_counter(), time.process_time()
    tr.train_step(batches[i % 2]); i += 1
    print(json.dumps({"s": time.perf_counter() - t, "cpu": time.process_time() - c}), flush=True)
"""

# Runs in ManyDepth's venv: their networks and layers, a loss of their form, Adam; one step per request.
MANYDEPTH_RUNNER = r"""
import json, sys, time
import torch, torch.nn.functional as F, torchvision.models as tvm
torch.set_num_threads(int(sys.argv[3]))
_r18 = tvm.resnet18
tvm.resnet18 = lambda pretrained=False, **kw: _r18(weights=None, **kw)  # torchvision >= 0.13 signature
from manydepth import networks
from manydepth.layers import SSIM, BackprojectDepth, Project3D, disp_to_depth, get_smooth_loss, transformation_from_parameters
samples = torch.load(sys.argv[1], weights_only=True)
B = int(sys.argv[2])
col = {f: torch.stack([s[f"color/{f}"] for s in samples[:B]]) for f in (-1, 0, 1)}
aug = {f: torch.stack([s[f"color_aug/{f}"] for s in samples[:B]]) for f in (-1, 0, 1)}
H, W = col[0].shape[2:]
K = {}
for s in range(4):
    k = torch.eye(4).repeat(B, 1, 1)
    k[:, :3, :3] = torch.stack([x[f"K/{s}"] for x in samples[:B]])
    K[s] = k
invK = {s: torch.inverse(K[s]) for s in K}
col0_s = {s: F.interpolate(col[0], size=(H >> s, W >> s), mode="area") if s else col[0] for s in range(4)}
torch.manual_seed(0)
enc = networks.ResnetEncoderMatching(18, False, input_height=H, input_width=W, adaptive_bins=True, min_depth_bin=0.1,
                                     max_depth_bin=20.0, depth_binning="linear", num_depth_bins=96)
dec = networks.DepthDecoder(enc.num_ch_enc, scales=range(4))
menc = networks.ResnetEncoder(18, False)
mdec = networks.DepthDecoder(menc.num_ch_enc, scales=range(4))
penc = networks.ResnetEncoder(18, False, num_input_images=2)
pdec = networks.PoseDecoder(penc.num_ch_enc, num_input_features=1, num_frames_to_predict_for=2)
nets = [enc, dec, menc, mdec, penc, pdec]
opt = torch.optim.Adam([p for n in nets for p in n.parameters()], 1e-4)
ssim, back, proj = SSIM(), BackprojectDepth(B, H, W), Project3D(B, H, W)

def pose(a, b, invert):
    axisangle, translation = pdec([penc(torch.cat([a, b], 1))])
    return transformation_from_parameters(axisangle[:, 0], translation[:, 0], invert=invert)

def reproj(pred, target):
    return 0.85 * ssim(pred, target).mean(1, True) + 0.15 * (target - pred).abs().mean(1, True)

def losses(disps, T, multi, lowest=None, mono_depths=None, cons=None):
    total = 0
    depths = {}
    for s in range(4):
        disp = F.interpolate(disps[("disp", s)], [H, W], mode="bilinear", align_corners=False)
        _, depth = disp_to_depth(disp, 0.1, 100.0)
        depths[s] = depth
        errs = []
        for f in (-1, 1):
            Tf = T[f].detach() if multi else T[f]
            pix = proj(back(depth, invK[0]), K[0], Tf)
            errs.append(reproj(F.grid_sample(col[f], pix, padding_mode="border", align_corners=True), col[0]))
        rep = torch.cat(errs, 1).min(1, keepdim=True)[0]
        ident = torch.cat([reproj(col[f], col[0]) for f in (-1, 1)], 1).min(1, keepdim=True)[0]
        ident = ident + torch.randn(ident.shape) * 1e-5
        mask = (torch.cat([rep, ident], 1).argmin(1, keepdim=True) == 0).float()
        loss = 0
        if multi:
            mask = cons.unsqueeze(1)
            loss = loss + ((depth - mono_depths[s].detach()).abs() * (1 - mask)).mean()
        loss = loss + (rep * mask).sum() / (mask.sum() + 1e-7)
        d = disps[("disp", s)]
        loss = loss + 1e-3 * get_smooth_loss(d / (d.mean(2, True).mean(3, True) + 1e-7), col0_s[s]) / 2 ** s
        total = total + loss
    return total / 4, depths

def step():
    T = {-1: pose(aug[-1], aug[0], True), 1: pose(aug[0], aug[1], False)}
    with torch.no_grad():  # ManyDepth's matching poses: a second pose pass without gradients
        rel = pose(aug[-1], aug[0], True)
    mono = mdec(menc(aug[0]))
    mono_loss, mono_depths = losses(mono, T, False)
    feats, lowest, conf = enc(aug[0], aug[-1].unsqueeze(1), rel.unsqueeze(1), K[2], invK[2], 0.1, 20.0)
    multi = dec(feats)
    lc = F.interpolate(lowest.unsqueeze(1), [H, W], mode="nearest")[:, 0]
    cons = F.interpolate(conf.unsqueeze(1), [H, W], mode="nearest")[:, 0]
    md, mdep = mono_depths[0][:, 0].detach(), 1 / lc
    cons = cons * ((((mdep - md) / md) < 1.0) & (((md - mdep) / mdep) < 1.0)).float()
    multi_loss, _ = losses(multi, T, True, lowest, mono_depths, cons)
    opt.zero_grad()
    (multi_loss + mono_loss).backward()
    opt.step()

for n in nets:
    n.train()
t0 = time.perf_counter()
for _ in range(2):
    step()
print(json.dumps({"ready": True, "warm_up_s": time.perf_counter() - t0,
                  "params": sum(p.numel() for n in nets for p in n.parameters())}), flush=True)
for line in sys.stdin:
    if line.strip() != "run":
        break
    t, c = time.perf_counter(), time.process_time()
    step()
    print(json.dumps({"s": time.perf_counter() - t, "cpu": time.process_time() - c}), flush=True)
"""


class Server:
    """A row: a subprocess that times one step per request."""

    def __init__(self, name, cmd, env, cwd):
        self.name, self.times, self.cpu, self.info, self.why = name, [], [], {}, ""
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env=env, cwd=str(cwd))
        line = self.proc.stdout.readline()
        try:
            self.info = json.loads(line)
        except ValueError:
            self.why = (self.proc.stderr.read().strip().splitlines() or ["?"])[-1]
            self.proc = None

    def run(self):
        if self.proc is not None:
            self.proc.stdin.write("run\n")
            self.proc.stdin.flush()
            r = json.loads(self.proc.stdout.readline())
            self.times.append(r["s"])
            self.cpu.append(r["cpu"])

    def close(self):
        if self.proc is not None:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.close()
            self.proc.wait()


def render_samples(w, h, n, path):
    import torch

    from dsdepth.data.synthetic import SyntheticDataset

    ds = SyntheticDataset(split="train", num_sequences=1, frames_per_sequence=n + 2, size=(w, h), seed=0, augment=True)
    samples = []
    for i in range(n):
        torch.manual_seed(i)  # the colour augmentation draws from the global RNG
        s = ds[i]
        samples.append({k: v for k, v in s.items() if torch.is_tensor(v)})
    torch.save(samples, path)


def export_ref(ref, dest) -> str:
    """The files of git revision `ref` in `dest` (git archive); returns its short hash."""
    h = subprocess.run(["git", "rev-parse", "--short", ref], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    tar = subprocess.run(["git", "archive", ref], cwd=ROOT, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tar, check=True)
    return h


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=6, help="timed steps per row and repeat (default 6)")
    ap.add_argument("--repeats", type=int, default=2, help="ABBA rounds (default 2)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads of every row (default 1)")
    ap.add_argument("--ref", help="also time the code of this git revision (e.g. a6c3e36), as it is")
    ap.add_argument("--proposal", action="append", default=[], metavar="KEY=VALUE",
                    help="an extra tiny row: the default with these --set overrides (repeatable), e.g. a "
                         "slimmer flow net")
    ap.add_argument("--no-peer", action="store_true", help="skip the paper-sized rows")
    ap.add_argument("--no-manydepth", action="store_true", help="skip ManyDepth's row (no venv is created)")
    args = ap.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix="bench_training_"))
    tiny_file, paper_file = tmp / "tiny.pt", tmp / "paper.pt"
    render_samples(256, 96, 8, tiny_file)
    if not args.no_peer:
        render_samples(320, 96, 4, paper_file)
    py = sys.executable
    base_env = dict(os.environ, OMP_NUM_THREADS=str(args.threads), PYTHONPATH=str(ROOT))
    base_env.pop("DSVIZ_NO_COMPILE", None)
    eager_env = dict(base_env, DSVIZ_NO_COMPILE="1")
    th = str(args.threads)
    rows = []  # (label, server)

    def ours(label, preset, file, bsz, overrides, env, cwd=ROOT):
        print(f"starting: {label}", file=sys.stderr, flush=True)
        s = Server(label, [py, "-c", OURS_RUNNER, preset, str(file), str(bsz), json.dumps(overrides), th], env, cwd)
        rows.append(s)

    ours("tiny, default (no_grad volumes, compiled)", "tiny", tiny_file, 4, [], base_env)
    ours("tiny, before (cost_volume_grad=true, channels_last=false, DSVIZ_NO_COMPILE=1)", "tiny", tiny_file, 4,
         BEFORE, eager_env)
    if args.proposal:
        ours("tiny, default + " + " ".join(args.proposal), "tiny", tiny_file, 4, args.proposal, base_env)
    if args.ref:
        d = tmp / "ref"
        d.mkdir()
        h = export_ref(args.ref, d)
        has_field = "cost_volume_grad" in (d / "dsdepth" / "config.py").read_text()
        ours(f"tiny, code of {h} as it is" + (" (cost_volume_grad=true)" if has_field else ""),
             "tiny", tiny_file, 4, ["model.cost_volume_grad=true"] if has_field else [],
             dict(eager_env, PYTHONPATH=str(d)), cwd=d)
    if not args.no_peer:
        ours("paper-kitti, default (ResNet-18, 96 bins, both volumes + flow net)", "paper-kitti", paper_file, 2, [],
             base_env)
        if not args.no_manydepth:
            from bench_inference import MD_VENV, ensure_manydepth_venv

            why = ensure_manydepth_venv()
            if why:
                print(f"ManyDepth row skipped: {why}", file=sys.stderr)
            else:
                print("starting: ManyDepth", file=sys.stderr, flush=True)
                s = Server("ManyDepth 1.0.0 networks, same size (matching enc + decoder, pose, teacher)",
                           [str(MD_VENV / "bin" / "python"), "-c", MANYDEPTH_RUNNER, str(paper_file), "2", th],
                           base_env, HERE)
                rows.append(s)
    live = [s for s in rows if s.proc is not None]
    load0 = os.getloadavg()[0]
    for _ in range(args.repeats):
        for order in (live, live[::-1]):  # A B ... B A
            for s in order:
                for _ in range(args.steps):
                    s.run()
    load1 = os.getloadavg()[0]
    for s in rows:
        s.close()
    shutil.rmtree(tmp, ignore_errors=True)

    import torch

    med = {s.name: statistics.median(s.times) for s in rows if s.times}
    cpu = {s.name: statistics.median(s.cpu) for s in rows if s.cpu}
    print(f"\nTraining step (forward + losses + backward + Adam), torch threads {args.threads}, "
          f"median of {args.steps * 2 * args.repeats} steps per row in ABBA order (load avg {load0:.1f} -> "
          f"{load1:.1f} on {os.cpu_count()} cores); torch {torch.__version__}\n")
    print("| row | wall s / step | it / s | CPU s / step | warm-up (s) | params |")
    print("|---|---|---|---|---|---|")
    for s in rows:
        if s.name in med:
            m = med[s.name]
            print(f"| {s.name} | {m:.3f} | {1 / m:.2f} | {statistics.median(s.cpu):.3f} | "
                  f"{s.info.get('warm_up_s', 0):.1f} | {s.info.get('params', 0) / 1e6:.2f}M |")
        else:
            print(f"| {s.name} | failed: {s.why} | | | |")
    names = [s.name for s in rows]
    if names[0] in med and names[1] in med:
        print(f"\nspeed-up of the tiny default over before: {med[names[1]] / med[names[0]]:.2f}x wall, "
              f"{cpu[names[1]] / cpu[names[0]]:.2f}x CPU time")
        for n in names[2:]:
            if n.startswith("tiny") and n in med:
                print(f"speed-up of [{n}] over before: {med[names[1]] / med[n]:.2f}x wall, "
                      f"{cpu[names[1]] / cpu[n]:.2f}x CPU time; the default over it: {med[n] / med[names[0]]:.2f}x wall")
    peer = [n for n in names if n.startswith("paper")]
    md = [n for n in names if n.startswith("ManyDepth")]
    if peer and md and peer[0] in med and md[0] in med:
        print(f"paper-sized DS-Depth step / ManyDepth step: {med[peer[0]] / med[md[0]]:.2f}x wall, "
              f"{cpu[peer[0]] / cpu[md[0]]:.2f}x CPU time")


if __name__ == "__main__":
    main()
