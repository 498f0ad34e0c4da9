"""The Rerun sink flags shared by `dsviz train` and `dsviz infer` (mirroring rr.script_add_args),
and their translation into values: the only module of dsviz.rerun that reads an argparse Namespace."""
from __future__ import annotations

from pathlib import Path
from typing import Optional


def add_rerun_arguments(p):
    g = p.add_argument_group("Rerun")
    g.add_argument("--log-rerun", action="store_true", help="stream diagnostics to Rerun (default sink: a .rrd file)")
    g.add_argument("--rerun-save", metavar="FILE.rrd", help="save the recording to this file")
    g.add_argument("--rerun-connect", metavar="URL", help="stream to a running viewer/server (rerun+http://...)")
    g.add_argument("--rerun-spawn", action="store_true", help="start the native viewer and stream to it")


def rerun_requested(args) -> bool:
    return bool(getattr(args, "log_rerun", False) or getattr(args, "rerun_save", None)
                or getattr(args, "rerun_connect", None) or getattr(args, "rerun_spawn", False))


def sink_from_args(args, default_path=None):
    """The sink the flags ask for (first of --rerun-save, --rerun-connect, --rerun-spawn; then
    --log-rerun alone: a file at default_path), None when no Rerun flag is given (or --log-rerun
    alone without a default_path)."""
    from dsviz.rerun.sinks import Sink, normalise_url

    if getattr(args, "rerun_save", None):
        return Sink("save", str(args.rerun_save))
    if getattr(args, "rerun_connect", None):
        return Sink("connect", normalise_url(args.rerun_connect))
    if getattr(args, "rerun_spawn", False):
        return Sink("spawn")
    if getattr(args, "log_rerun", False) and default_path is not None:
        return Sink("save", str(default_path))
    return None


def observer_from_args(args, run_dir, every: Optional[int] = None, **kw):
    """`dsviz train`'s RerunObserver, None when no Rerun flag is set; --log-rerun alone records into
    the run folder (`RerunObserver.for_run`)."""
    from dsviz.rerun.observer import RerunObserver

    if not rerun_requested(args):
        return None
    every = every if every is not None else getattr(args, "log_every", None) or 50
    kw.setdefault("num_samples", getattr(args, "rerun_samples", None) or 2)
    kw.setdefault("has_gt", getattr(args, "data", "synthetic") in (None, "synthetic"))
    return RerunObserver.for_run(run_dir, sink_from_args(args), every=every, **kw)


def prediction_sink(args):
    """`dsviz infer`'s sink: the flags', or prediction.rrd next to --out."""
    out = Path(getattr(args, "out", None) or "prediction.npz")
    return sink_from_args(args, out.parent / "prediction.rrd")
