"""Reading the standard split files (they are the user's, passed with --splits-dir; never shipped).

Layout of a splits folder (as in Monodepth2/ManyDepth): `<splits_dir>/<split>/<which>_files.txt`,
e.g. `eigen_zhou/train_files.txt`, `eigen/test_files.txt`, `cityscapes/test_files.txt`,
`cityscapes_preprocessed/train_files.txt`. Line formats:
  KITTI       `<date>/<date>_drive_<n>_sync <frame_index> <l|r>`  (index may be zero-padded)
  Cityscapes  `<city> <city>_<seq>_<frame>`
"""
from __future__ import annotations

from pathlib import Path
from typing import List, NamedTuple, Sequence, Union

PathLike = Union[str, Path]


class KittiItem(NamedTuple):
    folder: str  # "<date>/<date>_drive_<n>_sync"
    frame: int
    side: str  # "l" (image_02) or "r" (image_03)

    @property
    def date(self) -> str:
        return self.folder.split("/")[0]


class CityscapesItem(NamedTuple):
    city: str
    frame_name: str  # "<city>_<seq>_<frame>"


def split_path(splits_dir: PathLike, split: str, which: str = "train") -> Path:
    """`<splits_dir>/<split>/<which>_files.txt` (which: train, val or test)."""
    return Path(splits_dir) / split / f"{which}_files.txt"


def read_split(path: PathLike) -> List[str]:
    """Non-empty, stripped lines of a split file. FileNotFoundError / ValueError name the file."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"split file not found: {p}")
    lines = [ln.strip() for ln in p.read_text().splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise ValueError(f"split file is empty: {p}")
    return lines


def parse_kitti_lines(lines: Sequence[str], source: str = "split") -> List[KittiItem]:
    """KITTI split lines -> KittiItem list; a malformed line raises ValueError naming it."""
    out = []
    for i, ln in enumerate(lines):
        parts = ln.split()
        if len(parts) != 3 or parts[2] not in ("l", "r") or not parts[1].isdigit():
            raise ValueError(f"{source} line {i + 1}: expected '<date>/<drive>_sync <frame> <l|r>', got {ln!r}")
        out.append(KittiItem(parts[0].strip("/"), int(parts[1]), parts[2]))
    return out


def parse_cityscapes_lines(lines: Sequence[str], source: str = "split") -> List[CityscapesItem]:
    """Cityscapes split lines -> CityscapesItem list; a malformed line raises ValueError naming it."""
    out = []
    for i, ln in enumerate(lines):
        parts = ln.split()
        if len(parts) != 2 or len(parts[1].split("_")) != 3:
            raise ValueError(f"{source} line {i + 1}: expected '<city> <city>_<seq>_<frame>', got {ln!r}")
        out.append(CityscapesItem(parts[0], parts[1]))
    return out


def load_items(split: Union[PathLike, Sequence[str]], parser):
    """Accepts a split file path or already-read lines; returns parsed items."""
    if isinstance(split, (str, Path)):
        return parser(read_split(split), source=str(split))
    lines = [ln.strip() for ln in split if ln.strip()]
    if not lines:
        raise ValueError("split is empty (no file lines given)")
    return parser(lines)
