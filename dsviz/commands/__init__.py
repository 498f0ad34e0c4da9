"""One module per `dsviz` sub-command: `add_arguments(parser)` and `run(args) -> int`.

Flags that several commands share are added here, so they are spelt, documented and checked the
same way everywhere: `--device` defaults to `auto` (cuda when available, else cpu) in every command and is checked once,
in `dsviz.cli.main`, before a command runs."""

from dsdepth.device import DEVICE_HELP

WEIGHTS_HELP = "weights folder (official layout), a run folder (its newest checkpoint), or 'demo' (the shipped tiny model)"


def add_device_argument(p, default: str = "auto"):
    p.add_argument("--device", default=default, help=f"{DEVICE_HELP} (default {default})")
