"""Where the shipped example frame pairs live: package data under assets/examples/<name>/
(prev.png, cur.png, K.txt, optional pose.txt and depth.npz), found through dsdepth.assets so that a
wheel install has them too."""
from __future__ import annotations

from pathlib import Path

from dsdepth.assets import asset_dir

EXAMPLES_DIR = asset_dir("examples")
