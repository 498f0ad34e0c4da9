"""`dsviz view (--run RUN_DIR | --weights DIR --frames DIR) [--host 127.0.0.1] [--port 8080]`

Browse back-projected point clouds in Viser: a run's diagnostics snapshots (new ones appear while
the run trains), or a folder of frames run through a model pair by pair."""
from __future__ import annotations

import threading
import time


def add_arguments(p):
    from dsviz.commands import WEIGHTS_HELP, add_device_argument

    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--run", help="run folder with snapshots/step_*.npz (written during training), "
                                   "or one .npz (a snapshot or `dsviz infer --out`)")
    src.add_argument("--frames", help="folder of frames in name order (or a `dsviz synth` sequence folder)")
    p.add_argument("--weights", help=f"with --frames: {WEIGHTS_HELP}")
    p.add_argument("--intrinsics", help="fx,fy,cx,cy in pixels of the frames (default: K.txt in the folder)")
    p.add_argument("--poses", choices=("predicted", "gt"), default="predicted",
                   help="place the cameras by the predicted or (synth folders) the true poses")
    p.add_argument("--max-frames", type=int, help="use only the first N frames")
    p.add_argument("--host", default="127.0.0.1", help="interface to serve on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="0 = any free port")
    add_device_argument(p)
    p.add_argument("--max-depth", type=float, default=80.0, help="initial depth cap in metres")
    p.add_argument("--no-watch", action="store_true", help="with --run: do not pick up new snapshots")


def open_browser(args):
    """Validates the input, starts the browser and loads it; returns (browser, loader thread or None).
    All input errors are raised before the server binds its port."""
    from dsviz.snapshots import list_snapshots, load_snapshot
    from dsviz.viser.server import Browser

    if args.run:
        from pathlib import Path

        one = Path(args.run).suffix == ".npz"
        files = [Path(args.run)] if one else list_snapshots(args.run)
        first = load_snapshot(files[0])  # fail on an unreadable folder before serving it
        b = Browser(args.host, args.port, unit="step", max_depth=args.max_depth,
                    out_dir=str(Path(args.run).parent if one else args.run))
        b.add_snapshot(first, show=True)
        for f in files[1:]:
            b.add_snapshot(load_snapshot(f), show=False)
        b.show(len(b.entries) - 1)
        th = None if (args.no_watch or one) else _watch(b, args.run, {f.name for f in files})
        return b, th
    if not args.weights:
        raise ValueError("--frames needs --weights DIR (a weights folder, a run folder or 'demo')")
    from dsdepth.predictor import Predictor
    from dsviz.viser.frames import predict_sequence, scan_frames

    ff = scan_frames(args.frames, args.intrinsics, args.max_frames)
    predictor = Predictor.from_pretrained(args.weights, device=args.device)
    b = Browser(args.host, args.port, unit="frame", max_depth=args.max_depth, out_dir=args.frames)
    K = predictor.default_K(*ff.size) if ff.K is None else ff.K
    print(f"{len(ff.paths)} frames {ff.size[0]}x{ff.size[1]}, intrinsics fx={K[0, 0]:.1f} fy={K[1, 1]:.1f} "
          f"cx={K[0, 2]:.1f} cy={K[1, 2]:.1f} px from {ff.K_source}", flush=True)

    def load():
        for snap, c2w in predict_sequence(predictor, ff, use_gt_poses=args.poses == "gt"):
            b.add_snapshot(snap, camera_to_world=c2w)
        print(f"all {len(ff.paths)} frames loaded", flush=True)

    th = threading.Thread(target=load, daemon=True, name="dsviz-view-frames")
    th.start()
    return b, th


def _watch(b, run_dir, seen, period: float = 2.0):
    """Adds snapshots that a running training writes after the browser started."""
    from pathlib import Path

    from dsviz.snapshots import load_snapshot

    def loop():
        while True:
            time.sleep(period)
            for f in sorted((Path(run_dir) / "snapshots").glob("step_*.npz")):
                if f.name not in seen:
                    seen.add(f.name)
                    try:
                        b.add_snapshot(load_snapshot(f))
                    except (ValueError, FileNotFoundError):  # thinned away meanwhile
                        pass

    th = threading.Thread(target=loop, daemon=True, name="dsviz-view-watch")
    th.start()
    return th


def run(args) -> int:
    b, _ = open_browser(args)
    print(f"dsviz view: open {b.url} (Ctrl-C to stop)", flush=True)
    try:
        while True:
            time.sleep(3600)
    finally:
        b.stop()
