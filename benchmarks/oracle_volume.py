"""Could anything match in these frames? The oracle cost volume (raw RGB, the true motion, the true
intrinsics, `dsdepth.model.oracle`) on synthetic frames, at several volume grids and on full-focal crops.

Protocol (fixed, so that grids and crops compare: can any volume match here?): 96 linear bins over
1-80 m, photometric cost (0.4 SSIM + 0.6 L1), source = the previous frame. Scored pixels: static
(not dynamic), visible in the source (GT occlusion 0), depth > 0 -- on the grid, all input pixels
under a grid pixel's box must be such (`truth_on_grid`, true depth = their mean) -- with the true
depth inside 1-80 m and its nearest bin observed in the source (`--observed all`: observed at every
bin). Scores of the lowest-cost depth against it: δ<1.25,
AbsRel, top-1 bin, within ±2 bins, pooled over all frames' pixels.

Grids: the 640x192 frame box-filtered onto each grid (`resize_to_grid`, the model's grid: K subsampled), and
crops of the full frame (full focal length, principal point shifted) at 1/4, as random
full-resolution training crops would be (and one at 1/2): 9 crops per frame at uniformly random
(seeded) positions, as random-crop training draws them. A fresh render also scores the same scenes
rendered at other sizes (`--extra`): 256x96 is the `tiny` preset's own frame (its 64x24 volume), and
crops of 1280x384 have twice the focal length in pixels.

    .venv/bin/python benchmarks/oracle_volume.py                   # fresh render, this renderer (~4 min)
    .venv/bin/python benchmarks/oracle_volume.py --data before=DIR1 --data after=DIR2
DIRs are folders written by `dsviz synth --size 640x192 --split test --sequences 10 --frames 3`
(10 target frames, one per sequence), e.g. by an older checkout's renderer.
"""
import argparse
import time

import numpy as np
import torch

from dsdepth.model.cost_volume import depth_bins
from dsdepth.data.synthetic import SyntheticDataset, relative_pose
from dsdepth.data.transforms import to_tensor_rgb
from dsdepth.model.oracle import oracle_cost_volume, oracle_scores, truth_on_grid

GRIDS = ((640, 192), (320, 96), (160, 48), (80, 24), (64, 24))
CROPS = ((256, 96, 4), (320, 96, 4), (256, 96, 2))  # W x H at full resolution, volume at 1/factor
CROPS_PER_FRAME = 9


def frames(ds, n):
    """The first n target frames of ds (a SyntheticDataset) as (cur, src, T, K, depth, valid) at full
    resolution (B = 1); the source is the previous frame (only the two frames are read or rendered)."""
    for s, t in ds.index[:n]:
        seq = ds.sequences[s]
        cur, prev = seq.frame(t), seq.frame(t - 1)
        dyn = cur["dynamic"] if "dynamic" in cur else seq.dynamic_mask(cur["obj_id"])
        depth = torch.from_numpy(cur["depth"].astype("float32"))[None, None]
        valid = (depth > 0) & ~torch.from_numpy(dyn)[None, None] & ~torch.from_numpy(cur["occlusion"])[None, None]
        T = torch.from_numpy(relative_pose(seq.pose(t), seq.pose(t - 1))).float()[None]
        yield (to_tensor_rgb(cur["rgb"])[None], to_tensor_rgb(prev["rgb"])[None], T,
               torch.from_numpy(seq.K).float()[None], depth, valid)


def crop(x, x0, y0, w, h):
    return x[..., y0:y0 + h, x0:x0 + w]


def score_cases(samples, bins, observed, extra=False):
    """{case name: pooled scores} over all samples. extra: only the frame at 1/4 and the 1/4 crops that
    are smaller than the frame (for the extra render sizes)."""
    acc = {}
    rng = np.random.default_rng(0)  # the same crop positions for every renderer

    def add(name, vol, depth, valid):
        sc = oracle_scores(vol, bins, depth, valid, observed)
        a = acc.setdefault(name, dict(delta=0.0, absrel=0.0, top1=0.0, within2=0.0, n=0))
        for k in ("delta", "absrel", "top1", "within2"):
            a[k] += sc[k] * sc["n"] if sc["n"] else 0.0
        a["n"] += sc["n"]

    for cur, src, T, K, depth, valid in samples:
        H, W = cur.shape[2:]
        grids, crops = GRIDS, CROPS
        if extra:
            grids = ((W // 4, H // 4),)
            crops = [c for c in CROPS if c[2] == 4 and (c[0], c[1]) != (W, H) and c[0] <= W and c[1] <= H]
        for gw, gh in grids:
            if gw > W or gh > H:
                continue
            vol = oracle_cost_volume(cur, src, T, K, bins, (gh, gw))
            add(f"{W}x{H} -> {gw}x{gh}", vol, *truth_on_grid(depth, valid, (gh, gw)))
        for cw, ch, f in crops:
            xs, ys = rng.integers(0, W - cw + 1, CROPS_PER_FRAME), rng.integers(0, H - ch + 1, CROPS_PER_FRAME)
            for x0, y0 in zip(xs.tolist(), ys.tolist()):
                Kc = K.clone()
                Kc[:, 0, 2] -= x0
                Kc[:, 1, 2] -= y0
                g = (ch // f, cw // f)
                c = lambda x: crop(x, x0, y0, cw, ch)
                vol = oracle_cost_volume(c(cur), c(src), T, Kc, bins, g)
                add(f"crop {cw}x{ch} of {W}x{H} -> {g[1]}x{g[0]}", vol, *truth_on_grid(c(depth), c(valid), g))
    return {k: {**{m: v[m] / max(v["n"], 1) for m in ("delta", "absrel", "top1", "within2")}, "n": v["n"]}
            for k, v in acc.items()}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", action="append", default=[], metavar="LABEL=DIR",
                    help="a `dsviz synth` folder (repeatable); default: render fresh with this checkout")
    ap.add_argument("--frames", type=int, default=10, help="target frames scored per data set (default 10)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the fresh render (test split)")
    ap.add_argument("--observed", default="true_bin", choices=("true_bin", "all"))
    ap.add_argument("--bins", type=int, default=96, help="number of bins over 1-80 m (tiny uses 32)")
    ap.add_argument("--binning", default="linear", choices=("linear", "inverse"),
                    help="bin spacing: linear in depth (ManyDepth's default, tiny) or in 1/depth (model.depth_binning)")
    ap.add_argument("--sensor", default=None, help="fresh render only: see every sequence through a window of a "
                    "WxH camera (data.synthetic_sensor, e.g. 1280x384 for the tiny preset); --extra then names window sizes")
    ap.add_argument("--extra", default="256x96,1280x384", help="fresh render only: also render the same scenes at "
                    "these sizes (256x96: the tiny preset's own frames) and score them and their 1/4 crops at 1/4 "
                    "('' = none)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    sets = []
    for item in args.data:
        label, _, path = item.partition("=")
        if not path:
            ap.error(f"--data must be LABEL=DIR, got {item!r}")
        sets.append((label, SyntheticDataset(root=path)))
    extra = []
    if not sets:
        sensor = tuple(int(v) for v in args.sensor.split("x")) if args.sensor else None
        fresh = lambda size: SyntheticDataset(split="test", num_sequences=args.frames, frames_per_sequence=3,
                                              size=size, seed=args.seed, cache_dir=False, sensor=sensor)
        sets.append(("this renderer" + (f", windows of {args.sensor}" if sensor else ""), fresh((640, 192))))
        extra = [fresh(size) for size in args.extra.split(",") if size]
    bins = depth_bins(1.0, 80.0, args.bins, args.binning)
    results = []
    for label, ds in sets:
        t0 = time.perf_counter()
        results.append(score_cases(frames(ds, args.frames), bins, args.observed))
        for ds_extra in extra:
            results[-1].update(score_cases(frames(ds_extra, args.frames), bins, args.observed, extra=True))
        print(f"{label}: {min(args.frames, len(ds))} frames scored in {time.perf_counter() - t0:.0f} s")
    print(f"\nOracle volume, static visible pixels (observed: {args.observed}), {args.bins} {args.binning} bins 1-80 m\n")
    head = " | ".join(f"{lab}: δ<1.25 | AbsRel | top-1 bin | ±2 bins | pixels" for lab, _ in sets)
    print(f"| grid | {head} |")
    print("|---" * (1 + 5 * len(sets)) + "|")
    for case in results[0]:
        if any(case not in r for r in results):
            continue
        cells = " | ".join(f"{r[case]['delta']:.3f} | {r[case]['absrel']:.3f} | {r[case]['top1']:.3f} | "
                           f"{r[case]['within2']:.3f} | {r[case]['n']}" for r in results)
        print(f"| {case} | {cells} |")


if __name__ == "__main__":
    main()
