"""Frames per second of the synthetic renderer (single process, CPU), with and without the
ground truth (flow + occlusion need the previous frame's render too: `frame()` reuses it).

    .venv/bin/python benchmarks/bench_synthetic.py [--frames 20]
"""
import argparse
import time

from dsdepth.data import synthetic_render
from dsdepth.data.synthetic import SequenceRenderer, sequence_seed


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20, help="frames per measurement")
    args = ap.parse_args()
    print(f"| size | render only (fps) | render + GT, sequential frames (fps) | objects |")
    print(f"|---|---|---|---|")
    for W, H in ((256, 96), (640, 192)):
        seq = SequenceRenderer(sequence_seed(0, "train", 0), (W, H), args.frames, cache_dir=None, lru=2)
        synthetic_render.render_frame(seq.spec, 0)  # warm-up (imports, thread pools)
        t0 = time.perf_counter()
        for t in range(args.frames):
            synthetic_render.render_frame(seq.spec, t)
        raw = args.frames / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        for t in range(args.frames):
            seq.frame(t)
        full = args.frames / (time.perf_counter() - t0)
        print(f"| {W}x{H} | {raw:.1f} | {full:.1f} | {seq.spec.num_objects} |")


if __name__ == "__main__":
    main()
