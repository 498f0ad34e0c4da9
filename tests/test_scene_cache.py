"""The synthetic renderer's disk cache stays bounded (`dsdepth/data/scene_cache.py`): least recently used
sequences of other data sets go first, a data set's own never, and no frame is written on a nearly full disk."""
import os
import time
import warnings

import numpy as np
import pytest
import torch

from dsdepth.data import scene_cache
from dsdepth.data.synthetic import SyntheticDataset

W, H = 64, 32


def _fake(root, name, kb, age_s):
    d = root / name
    d.mkdir(parents=True)
    (d / "000000.npz").write_bytes(b"x" * (kb * 1024))
    t = time.time() - age_s
    os.utime(d, (t, t))
    return d


def test_prune_removes_least_recently_used_first_and_spares_keep(tmp_path):
    old, mid, new = _fake(tmp_path, "old", 40, 300), _fake(tmp_path, "mid", 40, 200), _fake(tmp_path, "new", 40, 100)
    assert [r[2].name for r in scene_cache.folders(tmp_path)] == ["old", "mid", "new"]
    assert scene_cache.prune(tmp_path, 100 * 1024, keep=[old]) == (1, 40 * 1024)  # 120 KB -> 80 KB: mid goes
    assert old.exists() and not mid.exists() and new.exists()
    assert scene_cache.prune(tmp_path, 10**9) == (0, 0)
    assert scene_cache.prune(tmp_path, 0) == (2, 80 * 1024) and not list(tmp_path.iterdir())


def test_a_data_set_evicts_other_sequences_over_the_bound_and_keeps_its_own(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("DSVIZ_CACHE_MIN_FREE_GB", "0")
    a = SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(W, H), seed=1, cache_dir=cache)
    a[0]
    own = a.sequences[0].cache_dir
    size = sum(f.stat().st_size for f in own.iterdir())
    stale = [_fake(cache, f"stale{i}", 64, 1000 + i) for i in range(3)]
    monkeypatch.setenv("DSVIZ_CACHE_MAX_GB", str((size + 64 * 1024 + 1) / scene_cache.GB))  # room for one stale
    b = SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(W, H), seed=1, cache_dir=cache)
    assert b.sequences[0].cache_dir == own and own.exists()
    assert [p.exists() for p in stale] == [True, False, False]  # the most recently used of them stays
    # over the bound with its own sequences alone: a data set removes everything else, never its own frames
    monkeypatch.setenv("DSVIZ_CACHE_MAX_GB", "0")
    SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(W, H), seed=1, cache_dir=cache)
    assert [p.name for p in cache.iterdir()] == [own.name] and len(list(own.iterdir())) == 3


def test_no_frame_is_written_under_the_free_space_floor(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setattr(scene_cache, "_warned", set())
    monkeypatch.setenv("DSVIZ_CACHE_MIN_FREE_GB", str(10**9))  # more than any disk has
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        full = SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(W, H), seed=2, cache_dir=cache)[0]
    assert not list(cache.rglob("*.npz"))
    assert sum("DSVIZ_CACHE_MIN_FREE_GB" in str(w.message) for w in caught) == 1  # once, not per frame
    monkeypatch.setenv("DSVIZ_CACHE_MIN_FREE_GB", "0")
    cached = SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(W, H), seed=2, cache_dir=cache)[0]
    assert len(list(cache.rglob("*.npz"))) == 3
    assert all(torch.equal(full[k], cached[k]) for k in full if k != "index")  # the same frames either way


def test_bounds_read_from_the_environment(monkeypatch):
    monkeypatch.delenv("DSVIZ_CACHE_MAX_GB", raising=False)
    monkeypatch.delenv("DSVIZ_CACHE_MIN_FREE_GB", raising=False)
    assert (scene_cache.max_bytes(), scene_cache.min_free_bytes()) == (24 * scene_cache.GB, 8 * scene_cache.GB)
    monkeypatch.setenv("DSVIZ_CACHE_MAX_GB", "0.5")
    assert scene_cache.max_bytes() == scene_cache.GB // 2
    for bad in ("lots", "-1"):
        monkeypatch.setenv("DSVIZ_CACHE_MAX_GB", bad)
        with pytest.raises(ValueError, match="DSVIZ_CACHE_MAX_GB"):
            scene_cache.max_bytes()


def test_dsviz_cache_reports_and_clears(tmp_path, monkeypatch, capsys):
    from dsviz.cli import main

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    root = tmp_path / "dsviz" / "synthetic"
    _fake(root, "a", 1024, 10), _fake(root, "b", 1024, 5)
    assert main(["cache"]) == 0
    assert f"{root}: 2 sequences, 0.00 GB" in capsys.readouterr().out
    assert main(["cache", "--clear"]) == 0
    assert "removed 2 sequences" in capsys.readouterr().out and not list(root.iterdir())
