"""`dsviz cache [--prune | --clear]`: the synthetic renderer's disk cache, its size and its bounds
(`dsdepth/data/scene_cache.py`); --prune removes the least recently used sequences down to the bound,
--clear removes them all (they are rendered again when next read)."""
from __future__ import annotations


def add_arguments(p):
    g = p.add_mutually_exclusive_group()
    g.add_argument("--prune", action="store_true", help="remove least recently used sequences down to DSVIZ_CACHE_MAX_GB")
    g.add_argument("--clear", action="store_true", help="remove every cached sequence")


def run(args) -> int:
    import shutil

    from dsdepth.data import scene_cache
    from dsdepth.data.synthetic import default_cache_dir

    root, GB = default_cache_dir(), scene_cache.GB
    rows = scene_cache.folders(root)
    total = sum(r[1] for r in rows)
    print(f"{root}: {len(rows)} sequences, {total / GB:.2f} GB (bound DSVIZ_CACHE_MAX_GB="
          f"{scene_cache.max_bytes() / GB:g}, no writes under DSVIZ_CACHE_MIN_FREE_GB="
          f"{scene_cache.min_free_bytes() / GB:g} free; {shutil.disk_usage(root if root.exists() else root.anchor).free / GB:.1f} GB free now)")
    if args.prune or args.clear:
        n, freed = scene_cache.prune(root, 0 if args.clear else scene_cache.max_bytes())
        print(f"removed {n} sequences, {freed / GB:.2f} GB")
    return 0
