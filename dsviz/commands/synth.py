"""`dsviz synth`: write the embedded synthetic driving data set to a folder (layout: the folder's
README, or `dsdepth/data/synthetic.py`).

`--preset tiny` (the default) writes the camera the preset trains with: its frame size and, where the
preset has one (`data.synthetic_sensor`), each sequence as a window of that larger sensor, rendered by the
same `SequenceRenderer` path as the training data, so `dsviz eval --data-path` on the folder evaluates the
shipped model on its own focal length. `--preset none` renders the camera's whole field of view instead."""
from __future__ import annotations


def add_arguments(p):
    from dsdepth.config import PRESETS

    p.add_argument("--out", required=True, help="output folder (created; its parent must exist)")
    p.add_argument("--preset", default="tiny", choices=sorted(PRESETS) + ["none"],
                   help="whose camera: a preset's frame size, seed and sensor windows (default tiny, the demo "
                        "model's), or none (the whole field of view at --size)")
    p.add_argument("--sequences", type=int, default=2, help="number of sequences (default 2)")
    p.add_argument("--frames", type=int, default=20, help="frames per sequence (default 20)")
    p.add_argument("--size", help="WxH in pixels (default: the preset's model size; 256x96 with --preset none)")
    p.add_argument("--seed", type=int, help="base seed (default: the preset's data.seed; 0 with --preset none)")
    p.add_argument("--split", default="train", choices=("train", "val", "test"),
                   help="which split's scenes (the same as the data set's; default train)")


def camera_of(args):
    """(size (W, H), seed, sensor or None) that --preset / --size / --seed ask for."""
    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import parse_size

    if args.preset == "none":
        size, seed, sensor = (256, 96), 0, None
    else:
        cfg = get_preset(args.preset)
        size, seed, sensor = (cfg.model.width, cfg.model.height), cfg.data.seed, cfg.data.synthetic_sensor
    size = parse_size(args.size) if args.size else size  # a bad size fails before the renderer's heavy parts
    return size, (seed if args.seed is None else args.seed), (tuple(sensor) if sensor else None)


def run(args) -> int:
    from dsdepth.data.synthetic import write_sequences

    size, seed, sensor = camera_of(args)
    out = write_sequences(args.out, sequences=args.sequences, frames=args.frames, size=size,
                          seed=seed, split=args.split, sensor=sensor)
    cam = f"windows of a {sensor[0]}x{sensor[1]} sensor (preset {args.preset})" if sensor else "whole field of view"
    print(f"wrote {args.sequences} sequence(s) of {args.frames} frames {size[0]}x{size[1]}, {cam}, seed {seed}, "
          f"to {out} (layout: {out / 'README'})")
    return 0
