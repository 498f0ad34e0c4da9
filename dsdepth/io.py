"""The project's file writers, one of each: an atomic .npz, a PNG, and the prediction's .npz.

    write_npz(path, arrays, compress=True)   readers never see a half-written file (temp file + os.replace)
    write_png(path, image, compression=None) H x W x 3 uint8 RGB, or H x W uint8 / uint16 (masks, ids)
    save_prediction(path, pred, compress=True)  a `Prediction` as `dsviz infer --out` and the Gradio page
                                             write it; `dsviz view --run FILE.npz` reads it back

The prediction's keys: every `Diagnostics` field (network resolution, batch of 1), `depth_full` and
`mono_depth_full` (H x W float32, the given frames' resolution) and `input_size` ((W, H) of those frames).
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Dict, Optional

import numpy as np


def write_npz(path, arrays: Dict[str, np.ndarray], compress: bool = True) -> Path:
    """Writes `arrays` to `path` atomically: into a temporary file of the same folder, then renamed over
    `path`, so a reader (a viewer watching a run, a second process) never sees a partial archive. The
    folder is created. compress=False skips zlib (~1.5 s on a prediction's float maps)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp.npz")
    try:
        with os.fdopen(fd, "wb") as f:  # a file object, so numpy appends no second .npz to the name
            (np.savez_compressed if compress else np.savez)(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_png(path, image: np.ndarray, compression: Optional[int] = None) -> Path:
    """H x W x 3 uint8 RGB (stored as RGB), or H x W uint8 / uint16 single-channel -> PNG (lossless, so
    masks and ids stay exact). compression: zlib level 0-9 (None = OpenCV's default 3; 1 is several
    times faster on the page's maps for slightly bigger files). OSError naming the file on failure."""
    import cv2

    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 3:
        a = a[..., ::-1]  # OpenCV writes BGR
    elif a.ndim != 2:
        raise ValueError(f"a PNG needs H x W x 3 RGB or H x W, got shape {a.shape}")
    params = [] if compression is None else [cv2.IMWRITE_PNG_COMPRESSION, int(compression)]
    path = Path(path)
    if not cv2.imwrite(str(path), np.ascontiguousarray(a), params):
        raise OSError(f"could not write {path}")
    return path


def prediction_arrays(pred) -> Dict[str, np.ndarray]:
    """The arrays of a prediction's .npz (module docstring)."""
    arrays = pred.diagnostics.as_numpy()
    arrays["depth_full"] = np.asarray(pred.depth, np.float32)
    arrays["mono_depth_full"] = np.asarray(pred.mono_depth, np.float32)
    arrays["input_size"] = np.array(pred.input_size)
    return arrays


def save_prediction(path, pred, compress: bool = True) -> Path:
    """A `dsdepth.predictor.Prediction` -> .npz (module docstring), atomically."""
    return write_npz(path, prediction_arrays(pred), compress=compress)
