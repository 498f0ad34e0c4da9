"""`dsviz infer --weights DIR|demo --prev A.png --cur B.png [--intrinsics fx,fy,cx,cy] [--out OUT.npz]`"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from dsdepth.io import save_prediction  # noqa: F401  (the prediction's .npz has one home: dsdepth.io)


def add_arguments(p):
    from dsviz.commands import WEIGHTS_HELP, add_device_argument

    p.add_argument("--weights", default="demo", help=f"{WEIGHTS_HELP} (default demo)")
    p.add_argument("--prev", required=True, help="previous frame (t-1)")
    p.add_argument("--cur", required=True, help="current frame (t)")
    p.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels of the given images (default: K.txt beside "
                   "--cur, as `dsviz synth` and the examples write it, else the model's default)")
    p.add_argument("--pose", help="known T_cur_to_src as a text file with a 4x4 matrix (replaces the pose net)")
    p.add_argument("--out", default="prediction.npz", help="output .npz (depth + every diagnostic)")
    add_device_argument(p)
    p.add_argument("--fast", action="store_true", help="no-op: the compiled cost volume is the default now "
                   "(DSVIZ_NO_COMPILE=1 turns it off)")
    from dsviz.rerun.args import add_rerun_arguments
    add_rerun_arguments(p)


def intrinsics_of(args, w: int, h: int):
    """(K 3x3 or None = the model's default, where it came from): --intrinsics, else K.txt beside --cur."""
    from dsdepth.predictor import intrinsics_from_string, read_K_file

    if args.intrinsics:
        return intrinsics_from_string(args.intrinsics, w, h), "--intrinsics"
    k_txt = Path(args.cur).parent / "K.txt"
    if k_txt.is_file():
        return read_K_file(k_txt, w, h), str(k_txt)
    return None, "the model's default (no --intrinsics, no K.txt beside --cur)"


def run(args) -> int:
    from dsdepth.data.transforms import load_rgb
    from dsdepth.predictor import Predictor

    prev, cur = load_rgb(args.prev), load_rgb(args.cur)
    K, K_src = intrinsics_of(args, cur.shape[1], cur.shape[0])
    pose = None
    if args.pose:
        try:
            pose = np.loadtxt(args.pose).reshape(4, 4)
        except (OSError, ValueError) as e:
            raise ValueError(f"--pose {args.pose}: expected a text file with a 4x4 matrix ({e})")
    predictor = Predictor.from_pretrained(args.weights, device=args.device)
    from dsdepth.model.compiled import compile_disabled, warm_up
    # compiles now (seconds from inductor's disk cache after the first run), so the time below is the model's
    active = warm_up(predictor.model)
    print("fast: compiled cost volumes ready" if active else
          "fast: eager cost volumes (" + ("DSVIZ_NO_COMPILE is set)" if compile_disabled() else "compiling failed)"),
          flush=True)
    Kv = predictor.default_K(cur.shape[1], cur.shape[0]) if K is None else K
    print(f"intrinsics fx={Kv[0, 0]:.1f} fy={Kv[1, 1]:.1f} cx={Kv[0, 2]:.1f} cy={Kv[1, 2]:.1f} px "
          f"({cur.shape[1]}x{cur.shape[0]}) from {K_src}", flush=True)
    t0 = time.perf_counter()
    pred = predictor.predict(prev, cur, K=K, pose=pose)
    dt = time.perf_counter() - t0
    out = save_prediction(args.out, pred)
    for n in pred.notes:
        print(f"note: {n}")
    for m in pred.warnings:
        print(f"warning: {m}")
    d = pred.depth
    print(f"depth {d.shape[1]}x{d.shape[0]}: min {d.min():.2f} median {np.median(d):.2f} max {d.max():.2f} "
          f"({dt:.2f} s on {args.device}) -> {out}")
    from dsviz.rerun.args import prediction_sink, rerun_requested
    if rerun_requested(args):
        from dsviz.rerun.observer import log_prediction
        log_prediction(pred, prediction_sink(args))
    return 0
