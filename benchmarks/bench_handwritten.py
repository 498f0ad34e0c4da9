"""Why two pieces stay hand-written where a library has one: prints a Markdown table.

- the 3 x 3 box filter of SSIM (`dsdepth.model.photometric._Box3`, separable shifted sums with a
  hand-written backward) against `F.avg_pool2d(3, 1)` (Monodepth2's SSIM), forward + backward of
  `ssim_map`, batch 4 at the tiny preset's 256 x 96 and at KITTI's 640 x 192;
- `dsdepth.data.transforms.ColorAug` (hue as one YIQ rotation) against torchvision's `ColorJitter`
  (RGB -> HSV -> RGB) with the same ranges, on one sample's three 3 x 96 x 256 frames.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/bench_handwritten.py [--runs 5]
"""
import argparse
import random
import time

import torch
import torch.nn.functional as F
from torchvision.transforms import ColorJitter

from dsdepth.data.transforms import ColorAug
from dsdepth.model.photometric import ssim_from_moments, ssim_map


def ssim_avg_pool(x, y):
    """Monodepth2's SSIM: reflection pad, avg_pool2d(3, 1) means."""
    x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
    pool = lambda t: F.avg_pool2d(t, 3, 1)  # noqa: E731
    mu_x, mu_y = pool(x), pool(y)
    return ssim_from_moments(mu_x, mu_y, pool(x * x) - mu_x ** 2, pool(y * y) - mu_y ** 2, pool(x * y) - mu_x * mu_y)


def best_of(fn, runs):
    fn()  # warm-up
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def ssim_step(ssim, x, y):
    def step():
        a = x.detach().requires_grad_()
        ssim(a, y).mean().backward()
    return step


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5, help="timed runs per row, the best is shown (default 5)")
    args = ap.parse_args()
    g = torch.Generator().manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s); best of {args.runs}\n")
    print("| what | hand-written | library | library / hand-written |\n|---|---|---|---|")
    for w, h in ((256, 96), (640, 192)):
        x, y = torch.rand(4, 3, h, w, generator=g), torch.rand(4, 3, h, w, generator=g)
        assert torch.allclose(ssim_map(x, y), ssim_avg_pool(x, y), atol=1e-5)
        ours = best_of(ssim_step(ssim_map, x, y), args.runs)
        lib = best_of(ssim_step(ssim_avg_pool, x, y), args.runs)
        print(f"| ssim_map fwd+bwd, 4 x 3 x {h} x {w} | {ours * 1e3:.1f} ms | avg_pool2d {lib * 1e3:.1f} ms "
              f"| {lib / ours:.1f}x |")
    frames = [torch.rand(3, 96, 256, generator=g) for _ in range(3)]
    aug = ColorAug(p=1.0, rng=random.Random(0))
    jitter = ColorJitter(0.2, 0.2, 0.2, 0.1)
    ours = best_of(lambda: aug(frames), args.runs * 4)
    lib = best_of(lambda: jitter(torch.stack(frames)), args.runs * 4)
    print(f"| colour augmentation, 3 frames 3 x 96 x 256 | ColorAug {ours * 1e3:.2f} ms | ColorJitter "
          f"{lib * 1e3:.2f} ms | {lib / ours:.1f}x |")


if __name__ == "__main__":
    main()
