"""Where the shipped example frame pairs live: package data under dsviz/assets/examples/<name>/
(prev.png, cur.png, K.txt, optional pose.txt and depth.npz), found through importlib.resources so
that a wheel install has them too."""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

EXAMPLES_DIR = Path(str(files("dsviz") / "assets" / "examples"))
