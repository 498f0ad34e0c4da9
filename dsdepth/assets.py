"""Where the shipped assets (demo checkpoint, example frame pairs) are read from.

They live in the checkout's top-level ``assets/``. A wheel maps that folder into the package
``dsdepth._assets`` (pyproject.toml), so an installed copy finds them beside the code.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def asset_dir(*parts: str) -> Path:
    """Path of ``assets/<parts>``: the wheel's package data if installed so, else the checkout's."""
    packaged = Path(str(files("dsdepth"))) / "_assets"
    root = packaged if packaged.is_dir() else Path(__file__).resolve().parents[1] / "assets"
    return root.joinpath(*parts)
