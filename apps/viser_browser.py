"""Launcher of the Viser point-cloud browser: `python apps/viser_browser.py --run RUN_DIR` (or
`--weights DIR --frames DIR`), the same as `dsviz view`. The logic lives in dsviz/viser/."""
import sys

from dsviz.cli import main

if __name__ == "__main__":
    sys.exit(main(["view", *sys.argv[1:]]))
