"""Bounds on the synthetic renderer's disk cache (one folder of `%06d.npz` frames per sequence, under
`synthetic.default_cache_dir()`).

Uncompressed frames are what keeps a 512x192 run fed (5.3 MB a 3-frame sequence, 16 GB for a 3000-sequence
training set), and nothing bounded them: a few experiments left 42 GB, and the next fresh venv install on
that disk failed with "No space left on device". Two bounds, read from the environment so that a laptop and
a training box can differ:

- DSVIZ_CACHE_MAX_GB (default 24): when a data set is built, the least recently used sequence folders of
  *other* data sets are removed until the cache fits (a data set marks its own folders used when built);
- DSVIZ_CACHE_MIN_FREE_GB (default 8): no frame is written while the disk has less free space than this;
  the frame is simply rendered again when it is next read, so a full disk costs speed, never a run.
"""
from __future__ import annotations

import os
import shutil
import warnings
from pathlib import Path
from typing import Iterable, List, Tuple

GB = 1 << 30
_warned: set = set()


def _env_gb(name: str, default: float) -> int:
    raw = os.environ.get(name)
    try:
        value = float(raw) if raw not in (None, "") else default
    except ValueError:
        raise ValueError(f"{name}={raw!r}: expected a number of GB") from None
    if value < 0:
        raise ValueError(f"{name}={raw!r}: must be >= 0")
    return int(value * GB)


def max_bytes() -> int:
    """The cache's size bound in bytes (DSVIZ_CACHE_MAX_GB, default 24)."""
    return _env_gb("DSVIZ_CACHE_MAX_GB", 24)


def min_free_bytes() -> int:
    """Free disk space in bytes below which no frame is written (DSVIZ_CACHE_MIN_FREE_GB, default 8)."""
    return _env_gb("DSVIZ_CACHE_MIN_FREE_GB", 8)


def mark_used(folder: Path) -> None:
    """Sets a sequence folder's mtime to now, the clock `prune` evicts by (reads alone leave no trace)."""
    try:
        os.utime(folder)
    except FileNotFoundError:
        pass


def folders(root: Path) -> List[Tuple[float, int, Path]]:
    """(mtime s, bytes, folder) of every sequence folder under `root`, least recently used first."""
    out = []
    try:
        entries = list(os.scandir(root))
    except FileNotFoundError:
        return out
    for e in entries:
        if not e.is_dir(follow_symlinks=False):
            continue
        try:
            size = sum(f.stat().st_size for f in os.scandir(e.path) if f.is_file(follow_symlinks=False))
            out.append((e.stat().st_mtime, size, Path(e.path)))
        except FileNotFoundError:  # removed by another process meanwhile
            continue
    return sorted(out, key=lambda r: r[0])


def prune(root: Path, limit: int, keep: Iterable[Path] = ()) -> Tuple[int, int]:
    """Removes the least recently used sequence folders under `root`, never those in `keep`, until the
    cache holds at most `limit` bytes. Returns (folders removed, bytes freed)."""
    keep = {Path(p) for p in keep}
    rows = folders(root)
    total = sum(r[1] for r in rows)
    removed = freed = 0
    for _, size, path in rows:
        if total <= limit:
            break
        if path in keep:
            continue
        shutil.rmtree(path, ignore_errors=True)
        total -= size
        removed, freed = removed + 1, freed + size
    return removed, freed


def has_room(folder: Path) -> bool:
    """True while the disk holding `folder` (or its nearest existing parent) keeps `min_free_bytes()` free;
    warns once per disk when it does not."""
    p = Path(folder)
    while not p.exists() and p != p.parent:
        p = p.parent
    free = shutil.disk_usage(p).free
    if free >= min_free_bytes():
        return True
    if str(p) not in _warned:
        _warned.add(str(p))
        warnings.warn(f"synthetic cache: {free / GB:.1f} GB free on the disk of {p}, under "
                      f"DSVIZ_CACHE_MIN_FREE_GB={min_free_bytes() / GB:g}; frames are rendered without being "
                      "cached", RuntimeWarning, stacklevel=3)
    return False
