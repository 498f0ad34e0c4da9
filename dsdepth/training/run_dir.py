"""The run folder: checkpoints, the `last` link, and the per-step logs — every change atomic.

    RUN_DIR/config.json          the resolved Config
    RUN_DIR/weights_<step>/      official layout + dsviz_config.json + trainer_state.pth
    RUN_DIR/last -> weights_<n>  the newest checkpoint (a relative symlink, swapped with os.replace)
    RUN_DIR/losses.jsonl         one line per training step: {"step", "epoch", "lr", "time", "losses": {...}}
    RUN_DIR/validation.jsonl     one line per validation: {"step", "epoch", "metrics": {...}}

A reader never sees a partial `weights_*` folder: they are written under a dot-prefixed name and
renamed into place (`checkpoint.save_weights_folder`), and removed the same way (renamed to a
dot-prefixed name first, then deleted).
"""
from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path
from typing import List, Optional

# the run folder's checkpoints are listed where the weights are resolved (inference reads run folders too)
from dsdepth.checkpoint import PARTS, STATE_FILE, checkpoints, newest_checkpoint, step_of  # noqa: F401

LOSSES, VALIDATION, CONFIG = "losses.jsonl", "validation.jsonl", "config.json"


def point_last(run_dir, folder) -> None:
    """RUN_DIR/last -> folder, swapped atomically (a temporary link renamed over the old one). A `last` that
    is a folder, not a link (a run copied with `cp -rL` or onto storage without links), is a checkpoint of
    its own: it is kept as weights_<its step> where that name is free, removed where that checkpoint exists (it
    is a copy of it), and kept as `last.copy` where it holds no trainer state (weights, not a checkpoint)."""
    run_dir = Path(run_dir)
    last = run_dir / "last"
    if last.is_dir() and not last.is_symlink():
        _retire_copied_last(run_dir, last)
    tmp = run_dir / f".last.tmp-{os.getpid()}"
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    os.symlink(Path(folder).name, tmp)
    os.replace(tmp, run_dir / "last")


def _retire_copied_last(run_dir: Path, last: Path) -> None:
    import torch

    state = last / STATE_FILE
    step = torch.load(state, map_location="cpu", weights_only=False).get("step") if state.is_file() else None
    if step is None:  # never deleted: it may be the only copy of these weights (an earlier one keeps its name)
        target, n = run_dir / "last.copy", 1
        while target.exists():
            n += 1
            target = run_dir / f"last.copy-{n}"
        os.rename(last, target)
    elif not (run_dir / f"weights_{step}").exists():
        os.rename(last, run_dir / f"weights_{step}")
    else:
        remove_atomically(last)


def remove_atomically(folder) -> None:
    folder = Path(folder)
    hidden = folder.with_name(f".{folder.name}.del-{os.getpid()}")
    os.rename(folder, hidden)
    shutil.rmtree(hidden, ignore_errors=True)


def prune(run_dir, keep: int) -> None:
    """Keeps the newest `keep` checkpoints (and never the one `last` points to)."""
    if keep is None or keep < 1:
        return
    run_dir = Path(run_dir)
    last = (run_dir / "last").resolve() if (run_dir / "last").exists() else None
    for p in checkpoints(run_dir)[:-keep]:
        if last is not None and p.resolve() == last:
            continue
        remove_atomically(p)


def is_complete(folder) -> bool:
    """Every official part file and the trainer state exist (what a reader of a checkpoint needs)."""
    folder = Path(folder)
    return all((folder / f"{p}.pth").is_file() for p in PARTS) and (folder / STATE_FILE).is_file()


def append_jsonl(path, record: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")


def truncate_jsonl(path, max_step: int) -> None:
    """Drops records after `max_step` (a resumed run re-logs them), rewriting atomically."""
    path = Path(path)
    if not path.is_file():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= max_step:
                keep.append(line)
        except (ValueError, KeyError, TypeError):
            continue  # a line cut by a kill
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text("".join(ln + "\n" for ln in keep))
    os.replace(tmp, path)


def read_jsonl(path) -> List[dict]:
    path = Path(path)
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except ValueError:
            continue
    return out


def write_text_atomic(path, text: str) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def clean_stale(run_dir) -> None:
    """Removes temporary folders/links a killed run left behind (dot-prefixed, never read)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return
    for p in run_dir.iterdir():
        if re.match(r"^\.(weights_\d+\.(tmp|old|del)-|last\.tmp-|.*\.jsonl\.tmp-)", p.name):
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
