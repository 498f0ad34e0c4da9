"""`dsviz synth`: write the embedded synthetic driving data set to a folder (layout: the folder's
README, or `dsdepth/data/synthetic.py`)."""
from __future__ import annotations


def add_arguments(p):
    p.add_argument("--out", required=True, help="output folder (created; its parent must exist)")
    p.add_argument("--sequences", type=int, default=2, help="number of sequences (default 2)")
    p.add_argument("--frames", type=int, default=20, help="frames per sequence (default 20)")
    p.add_argument("--size", default="256x96", help="WxH in pixels (default 256x96; 640x192 = KITTI-like)")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--split", default="train", choices=("train", "val", "test"),
                   help="which split's scenes (the same as the data set's; default train)")


def run(args) -> int:
    from dsdepth.data.synthetic import parse_size, write_sequences

    size = parse_size(args.size)  # fail on a bad size before importing the renderer's heavy parts
    out = write_sequences(args.out, sequences=args.sequences, frames=args.frames, size=size,
                          seed=args.seed, split=args.split)
    print(f"wrote {args.sequences} sequence(s) of {args.frames} frames to {out} (layout: {out / 'README'})")
    return 0
