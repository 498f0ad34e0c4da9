"""`dsviz` command line. Each sub-command lives in `dsviz/commands/<name>.py` with
`add_arguments(parser)` and `run(args) -> int`. Building the parser imports every command module (for
its arguments); those modules import torch, the model and the viewers only inside `run`, so that
`dsviz --help` stays fast and one command's heavy imports never slow another."""
from __future__ import annotations

import argparse
import importlib
import os
import sys

COMMANDS = {
    "train": "train DS-Depth (synthetic, KITTI, Cityscapes), optionally streaming to Rerun/Viser",
    "pretrain": "supervised pretraining stages on synthetic data (pose | matching | flow)",
    "eval": "evaluate a weights folder with the paper's protocol",
    "infer": "two frames in, depth + diagnostics (.npz) out",
    "view": "browse back-projected point clouds in Viser",
    "demo": "the Gradio web page",
    "synth": "write the synthetic driving data set to disk",
    "demo-run": "what `make demo` runs",
    "export-gt": "write KITTI's ground-truth depths (gt_depths.npz) for dsviz eval",
    "cache": "the synthetic renderer's disk cache: size, bounds, --prune, --clear",
}


class UserError(Exception):
    """An error the user can fix; printed as one line, no traceback."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dsviz", description="DS-Depth with visual diagnostics")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, help_ in COMMANDS.items():
        sp = sub.add_parser(name, help=help_, description=help_)
        sp.set_defaults(_module=name)
        mod = _load(name, quiet=True)
        if mod is not None:
            mod.add_arguments(sp)
    return p


def _load(name, quiet=False):
    try:
        return importlib.import_module(f"dsviz.commands.{name.replace('-', '_')}")
    except ModuleNotFoundError as e:
        if quiet and e.name == f"dsviz.commands.{name.replace('-', '_')}":
            return None
        raise


def main(argv=None) -> int:
    os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")
    os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 2
    mod = _load(args._module)
    if mod is None:
        print(f"dsviz {args.command}: not available in this build", file=sys.stderr)
        return 2
    try:
        if getattr(args, "device", None) is not None:  # every command's --device, checked in one place
            from dsdepth.device import resolve_device
            args.device = resolve_device(args.device)
        return int(mod.run(args) or 0)
    except (UserError, FileNotFoundError, NotADirectoryError, ValueError) as e:
        if os.environ.get("DSVIZ_DEBUG"):
            raise
        print(f"dsviz {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"dsviz {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
