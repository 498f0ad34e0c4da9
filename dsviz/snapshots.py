"""Diagnostics snapshots: what a viewer needs to browse a run after the fact, without the model.

Writer: `SnapshotObserver(run_dir, every=N, samples=2, keep=24)`, a trainer observer. Every N steps
it asks the trainer for diagnostics and keeps the first `samples` samples that matching augmentation left
alone (`matched_samples`: a static-camera sample's volume was matched against the current frame, not the
stored source; when a batch has none, the next step is taken instead), then writes `RUN_DIR/snapshots/step_%08d.npz` on a background
thread (compressed, atomic: `dsdepth.io.write_npz`), at most `keep` files per run: when one more
arrives, the interior snapshot whose removal leaves the smallest step gap goes, so old history
thins out evenly while the first and newest stay.

File format (one `np.savez_compressed` archive; `dsviz infer`'s .npz reads the same way):
  every `Diagnostics` field for the first `samples` samples of the batch, keyed by field name;
  cost volumes (the oracle's too, where the data had the true pose), flows and photometric errors as float16, colour images (`color`, `color_source`,
  `warped_*`) as uint8 (listed in `_uint8_fields`), depths, bins, K and pose float32, masks bool;
  `_format` ("dsviz-snapshot-1"), `step`, `epoch`, `_losses` / `_info` (JSON text),
  optionally `gt_pose` (S x 4 x 4 T_cur_to_src, the Diagnostics field or the batch's) and `index`
  (sample ids). Optional Diagnostics fields (ground truth, `fused_activation`) may be absent.
Size per snapshot (2 samples, random weights, `benchmarks/bench_viser.py size`): tiny preset (256x96,
32 bins) 1.5 MB; paper resolution (640x192, 96 bins) 9.9 MB, so `keep=24` bounds a run at 36 / 240 MB.

Reader: `load_snapshot(path) -> Snapshot` (float32 Diagnostics again), `list_snapshots(run_dir)`.
"""
from __future__ import annotations

import json
import queue
import threading
import warnings
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from dsdepth.io import write_npz  # noqa: F401  (atomic, compressed; re-exported for the writers here)
from dsdepth.model.outputs import DIAGNOSTIC_FIELDS, Diagnostics
from dsviz.products.sample import SHARED, head, matched_samples

FORMAT = "dsviz-snapshot-1"
HALF_FIELDS = ("cost_static", "cost_dynamic", "cost_fused", "cost_oracle", "fused_activation", "residual_flow", "rigid_flow",
               "photometric_error_static", "photometric_error_dynamic", "gt_flow")
# fields a snapshot may lack: those with a default (None) in Diagnostics (ground truth, fused_activation)
OPTIONAL_FIELDS = tuple(f.name for f in fields(Diagnostics) if f.default is not MISSING)
UINT8_FIELDS = ("color", "color_source", "warped_static", "warped_dynamic")


@dataclass
class Snapshot:
    """One logging step (or one inference): `diagnostics` holds `num_samples` samples (float32)."""
    diagnostics: Diagnostics
    step: int = 0
    epoch: int = 0
    losses: Dict[str, float] = field(default_factory=dict)
    info: Dict[str, object] = field(default_factory=dict)
    gt_pose: Optional[np.ndarray] = None          # S x 4 x 4 T_cur_to_src, where the batch had it
    label: str = ""
    path: Optional[Path] = None

    @property
    def num_samples(self) -> int:
        return self.diagnostics.batch_size


# ------------------------------------------------------------------------------------------ encode
def _scalar(v) -> float:
    return float(v.detach().float().mean()) if hasattr(v, "detach") else float(v)


def encode(diag: Diagnostics, samples: int, step: int = 0, epoch: int = 0, losses=None, info=None,
           gt_pose=None, index=None) -> Dict[str, np.ndarray]:
    """Diagnostics (B samples, any device) -> the arrays of one snapshot file (first `samples`)."""
    arrays: Dict[str, np.ndarray] = {}
    n = min(samples, diag.batch_size)
    uint8 = []
    for name, a in head(diag, n).as_numpy().items():
        if name in UINT8_FIELDS and a.dtype.kind == "f":
            a = (np.clip(a, 0, 1) * 255 + 0.5).astype(np.uint8)
            uint8.append(name)
        elif name in HALF_FIELDS:
            a = a.astype(np.float16)
        elif a.dtype.kind == "f":
            a = a.astype(np.float32)
        arrays[name] = a
    arrays["_uint8_fields"] = np.array(uint8)
    arrays["_format"] = np.array(FORMAT)
    arrays["step"] = np.array(int(step))
    arrays["epoch"] = np.array(int(epoch))
    arrays["_losses"] = np.array(json.dumps({k: _scalar(v) for k, v in (losses or {}).items()}))
    arrays["_info"] = np.array(json.dumps({k: (v if isinstance(v, (int, str, bool)) or v is None else _scalar(v))
                                           for k, v in (info or {}).items()}))
    if gt_pose is not None:
        arrays["gt_pose"] = _np(gt_pose)[:n].astype(np.float32)
    if index is not None:
        arrays["index"] = np.asarray(_np(index)).reshape(-1)[:n].astype(np.int64)
    return arrays


def take(diag: Diagnostics, idx: List[int]) -> Diagnostics:
    """The samples `idx` of a Diagnostics batch, on the CPU (copies; `head` for a prefix)."""
    import torch

    sel = torch.as_tensor(idx, dtype=torch.long)
    kw = {}
    for f in fields(diag):
        v = getattr(diag, f.name)
        kw[f.name] = None if v is None else (v.detach() if f.name in SHARED else v.detach().cpu()[sel]).cpu().clone()
    return type(diag)(**kw)


def _np(x):
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


# ------------------------------------------------------------------------------------------ decode
def decode(arrays, path: Optional[Path] = None) -> Snapshot:
    """Arrays of a snapshot (or of `dsviz infer`'s .npz) -> Snapshot with float32 Diagnostics."""
    keys = set(arrays.keys())
    required = {"depth_bins", "cost_static", "depth", "K", "color"}
    if not required <= keys:
        where = f"{path}: " if path else ""
        raise ValueError(f"{where}not a dsviz snapshot (missing {', '.join(sorted(required - keys))})")
    uint8 = set(str(s) for s in arrays["_uint8_fields"]) if "_uint8_fields" in keys else set()
    diag_arrays = {}
    for name in DIAGNOSTIC_FIELDS:
        if name not in keys:
            continue
        a = np.asarray(arrays[name])
        if name in uint8 or (name in UINT8_FIELDS and a.dtype == np.uint8):
            a = a.astype(np.float32) / 255.0
        elif a.dtype.kind == "f":
            a = a.astype(np.float32)
        diag_arrays[name] = np.ascontiguousarray(a)
    missing = [n for n in DIAGNOSTIC_FIELDS if n not in diag_arrays and n not in OPTIONAL_FIELDS]
    if missing:
        raise ValueError(f"{path or 'snapshot'}: lacks diagnostics {', '.join(missing)}")
    diag = Diagnostics.from_numpy(diag_arrays)

    def text(k):
        return json.loads(str(arrays[k])) if k in keys else {}

    step = int(arrays["step"]) if "step" in keys else 0
    return Snapshot(diagnostics=diag, step=step, epoch=int(arrays["epoch"]) if "epoch" in keys else 0,
                    losses=text("_losses"), info=text("_info"),
                    gt_pose=np.asarray(arrays["gt_pose"], np.float32) if "gt_pose" in keys else None,
                    label=f"step {step}" if "step" in keys else (path.stem if path else ""), path=path)


def load_snapshot(path) -> Snapshot:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"snapshot {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as e:  # truncated zip, not an npz, pickled objects: one line, whatever the cause
        raise ValueError(f"{path}: unreadable snapshot ({type(e).__name__}: {e})")
    return decode(arrays, path)


def list_snapshots(run_dir) -> List[Path]:
    """Snapshot files of a run folder in step order; raises a one-line error where there are none."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run folder {run_dir} does not exist")
    files = sorted((run_dir / "snapshots").glob("step_*.npz"))
    if not files:
        raise FileNotFoundError(f"{run_dir} has no snapshots (expected {run_dir / 'snapshots'}/step_*.npz; "
                                f"train with --log-every N or pass --weights DIR --frames DIR)")
    return files


# ------------------------------------------------------------------------------------------ thinning
def to_drop(steps: List[int], keep: int) -> List[int]:
    """Steps to delete so that at most `keep` remain: repeatedly the interior one whose removal
    leaves the smallest gap between its neighbours (the oldest on ties). First and last stay."""
    steps = sorted(steps)
    keep = max(keep, 2)
    dropped = []
    while len(steps) > keep:
        gaps = [steps[i + 1] - steps[i - 1] for i in range(1, len(steps) - 1)]
        i = 1 + int(np.argmin(gaps))
        dropped.append(steps.pop(i))
    return dropped


class SnapshotObserver:
    """Trainer observer writing diagnostics snapshots every `every` steps (see module docstring).

    The protocol: `wants_diagnostics(step)`, `on_step(step, batch, outputs, losses, info)`,
    `on_validation(step, epoch, metrics)`, `close()`. Only rank 0 writes.
    """

    def __init__(self, run_dir, every: int = 50, samples: int = 2, keep: int = 24, background: bool = True):
        if every < 1:
            raise ValueError(f"snapshot interval must be >= 1 step, got {every}")
        self.dir = Path(run_dir) / "snapshots"
        self.every, self.samples, self.keep = int(every), int(samples), int(keep)
        self.written: List[int] = sorted(int(p.stem.split("_")[1]) for p in self.dir.glob("step_*.npz"))
        self.error: Optional[BaseException] = None
        self._pending = False  # the last wanted step had only matching-augmented samples
        self._queue: "queue.Queue" = queue.Queue(maxsize=2)  # bounded: a slow disk slows training, never fills RAM
        self._thread = None
        if background:
            self._thread = threading.Thread(target=self._work, name="dsviz-snapshots", daemon=True)
            self._thread.start()

    def wants_diagnostics(self, step: int) -> bool:
        return step % self.every == 0 or self._pending

    def on_step(self, step, batch, outputs, losses, info) -> None:
        diag = getattr(outputs, "diagnostics", None)
        if diag is None or not self.wants_diagnostics(step) or int((info or {}).get("rank", 0)) != 0:
            return
        # only samples whose volumes belong to the shown pair; none left: the next step is taken instead
        idx = matched_samples(outputs, diag.batch_size)[:self.samples]
        self._pending = not idx
        if not idx:
            return
        sel = np.asarray(idx)
        gt_pose = _np(batch["gt_pose/-1"])[sel] if isinstance(batch, dict) and "gt_pose/-1" in batch else None
        index = batch.get("index") if isinstance(batch, dict) else None
        index = None if index is None else np.asarray(_np(index)).reshape(-1)[sel]
        job = (step, take(diag, idx), losses, dict(info or {}), gt_pose, index)
        if self._thread is None:
            self._write(*job)
        else:
            self._queue.put(job)

    def on_validation(self, step, epoch, metrics) -> None:
        pass

    def _write(self, step, diag, losses, info, gt_pose, index):
        arrays = encode(diag, self.samples, step=step, epoch=int(info.get("epoch", 0)), losses=losses, info=info,
                        gt_pose=gt_pose, index=index)
        write_npz(self.dir / f"step_{int(step):08d}.npz", arrays)
        if step not in self.written:
            self.written.append(int(step))
        for s in to_drop(self.written, self.keep):
            self.written.remove(s)
            (self.dir / f"step_{s:08d}.npz").unlink(missing_ok=True)

    def _work(self):
        while True:
            job = self._queue.get()
            try:
                if job is None:
                    return
                self._write(*job)
            except Exception as e:  # a full disk must not kill training; say so once
                if self.error is None:
                    warnings.warn(f"snapshot writing failed: {e}")
                self.error = e
            finally:
                self._queue.task_done()

    def flush(self) -> None:
        if self._thread is not None:
            self._queue.join()

    def close(self) -> None:
        if self._thread is not None and self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
