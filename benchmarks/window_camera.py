"""Which synthetic camera lets a cost volume see? The `tiny` preset's 256x96 windows of a 1280x384
sensor, with the window placed by different rules (`synthetic_scene.window_intrinsics`'s margin), and
256x96 frames of the whole field of view, scored with the oracle volume (raw RGB, the true motion,
the tiny preset's 32 bins over 1-80 m, its 64x24 grid, `dsdepth.model.oracle`).

Columns, over static visible grid pixels (`truth_on_grid`: every input pixel under the grid pixel is
static, visible in the source and has a depth), of the first target frame of each test sequence:
- `O share`: the static volume's occluded set O (a hypothesis of the pixel lands outside the source or
  on its 2-px border, or the pixel is on the current map's 2-px border), the share of static visible
  pixels that the paper-form mask zeroes; on a 64x24 grid the map's border alone is 21.9% of the pixels;
- `O interior`: the same share among pixels off that border, i.e. what the camera motion causes;
- `pp inside`: share of frames whose principal point lies inside the image;
- `δ<1.25` and `top-1` of the oracle's lowest-cost depth against the truth, on every static visible
  pixel whose true depth is in the bin range (`all seen`), and only where O is not set (`O clear`).

    .venv/bin/python benchmarks/window_camera.py --sequences 24      # ~2 min on 2 cores
"""
import argparse
import time

import numpy as np
import torch

from dsdepth.config import get_preset
from dsdepth.data.synthetic import SyntheticDataset, relative_pose
from dsdepth.data.transforms import to_tensor_rgb
from dsdepth.model.cost_volume import EDGE, depth_bins
from dsdepth.model.oracle import oracle_cost_volume, truth_on_grid


def score(ds, bins, grid):
    """Pooled scores of ds's first target frame per sequence (see the module doc)."""
    acc = dict(n=0, o=0, ni=0, oi=0, d_all=0.0, t_all=0.0, n_all=0, d_clear=0.0, t_clear=0.0, n_clear=0, pp=0, frames=0)
    for seq in ds.sequences:
        cur, prev = seq.frame(1), seq.frame(0)
        dyn = seq.dynamic_mask(cur["obj_id"]) if "dynamic" not in cur else cur["dynamic"]
        depth = torch.from_numpy(cur["depth"].astype("float32"))[None, None]
        valid = (depth > 0) & ~torch.from_numpy(dyn)[None, None] & ~torch.from_numpy(cur["occlusion"])[None, None]
        T = torch.from_numpy(relative_pose(seq.pose(1), seq.pose(0))).float()[None]
        K = torch.from_numpy(seq.K).float()[None]
        vol = oracle_cost_volume(to_tensor_rgb(cur["rgb"])[None], to_tensor_rgb(prev["rgb"])[None], T, K, bins, grid)
        d, v = truth_on_grid(depth, valid, grid)
        occluded = vol.occlusion
        in_range = v & (d >= bins[0]) & (d <= bins[-1])
        pred = bins[vol.cost.argmin(1)]
        true_bin = (d.unsqueeze(1) - bins.view(1, -1, 1, 1)).abs().argmin(1)
        good = torch.maximum(pred / d.clamp_min(1e-6), d / pred) < 1.25
        top1 = vol.cost.argmin(1) == true_bin
        acc["n"] += int(v.sum())
        acc["o"] += int((v & occluded).sum())
        inner = torch.zeros_like(v)
        inner[:, EDGE:-EDGE, EDGE:-EDGE] = True
        acc["ni"] += int((v & inner).sum())
        acc["oi"] += int((v & inner & occluded).sum())
        for tag, m in (("all", in_range), ("clear", in_range & ~occluded)):
            acc[f"d_{tag}"] += float(good[m].sum())
            acc[f"t_{tag}"] += float(top1[m].sum())
            acc[f"n_{tag}"] += int(m.sum())
        H, W = cur["rgb"].shape[:2]
        acc["pp"] += int(0 <= seq.K[0, 2] <= W - 1 and 0 <= seq.K[1, 2] <= H - 1)
        acc["frames"] += 1
    f = lambda a, b: a / max(b, 1)
    return dict(o_share=f(acc["o"], acc["n"]), o_inner=f(acc["oi"], acc["ni"]), pp=f(acc["pp"], acc["frames"]),
                d_all=f(acc["d_all"], acc["n_all"]), t_all=f(acc["t_all"], acc["n_all"]),
                d_clear=f(acc["d_clear"], acc["n_clear"]), t_clear=f(acc["t_clear"], acc["n_clear"]),
                n=acc["n"])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sequences", type=int, default=24, help="test sequences (one target frame each)")
    ap.add_argument("--margins", default="none,0,0.125,0.25,0.375,0.5",
                    help="window margins to compare (none = anywhere, the renderer before this rule)")
    ap.add_argument("--sensor", default="1280x384",
                    help="WxH sensor the windows are cut from (default 1280x384, the tiny preset's before it "
                         "took whole frames; its data.synthetic_sensor is None now)")
    args = ap.parse_args()
    torch.set_num_threads(2)
    c = get_preset("tiny")
    m = c.model
    bins = depth_bins(m.min_depth_bin, m.max_depth_bin, m.num_depth_bins, m.depth_binning)
    grid = (m.height // 4, m.width // 4)
    cases = [("whole field of view", None, None)]
    sensor = tuple(int(v) for v in args.sensor.lower().split("x"))
    cases += [(f"windows of {args.sensor}, margin {s}", sensor, None if s == "none" else float(s))
              for s in args.margins.split(",")]
    print(f"{args.sequences} test frames, {m.width}x{m.height} frames, {m.num_depth_bins} bins over "
          f"{m.min_depth_bin:g}-{m.max_depth_bin:g} m, grid {grid[1]}x{grid[0]}")
    print(f"| camera | pp inside | O share | O interior | δ<1.25 (all seen) | top-1 (all seen) | δ<1.25 (O clear) | top-1 (O clear) | pixels |")
    print("|---|---|---|---|---|---|---|---|---|")
    for name, sensor, margin in cases:
        t0 = time.time()
        ds = SyntheticDataset(split="test", num_sequences=args.sequences, frames_per_sequence=3,
                              size=(m.width, m.height), cache_dir=False, sensor=sensor, window_margin=margin)
        r = score(ds, bins, grid)
        print(f"| {name} | {r['pp']:.2f} | {r['o_share']:.3f} | {r['o_inner']:.3f} | {r['d_all']:.3f} | {r['t_all']:.3f} | "
              f"{r['d_clear']:.3f} | {r['t_clear']:.3f} | {r['n']} |  ({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
