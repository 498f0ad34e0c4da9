"""The Rerun sink flags shared by `dsviz train` and `dsviz infer` (mirroring rr.script_add_args)."""
from __future__ import annotations


def add_rerun_arguments(p):
    g = p.add_argument_group("Rerun")
    g.add_argument("--log-rerun", action="store_true", help="stream diagnostics to Rerun (default sink: a .rrd file)")
    g.add_argument("--rerun-save", metavar="FILE.rrd", help="save the recording to this file")
    g.add_argument("--rerun-connect", metavar="URL", help="stream to a running viewer/server (rerun+http://...)")
    g.add_argument("--rerun-spawn", action="store_true", help="start the native viewer and stream to it")


def rerun_requested(args) -> bool:
    return bool(getattr(args, "log_rerun", False) or getattr(args, "rerun_save", None)
                or getattr(args, "rerun_connect", None) or getattr(args, "rerun_spawn", False))
