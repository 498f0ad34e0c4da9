"""Helpers of the Gradio page that need no Gradio: reading uploads with one-line reasons, parsing
the intrinsics / known-motion fields, the app's temporary workspace, the shipped example pairs and
their ground truth, and the .glb surface (gr.Model3D's format) through the products' back-projected points.

Every function that rejects input raises ValueError with a message meant for the page as is.
"""
from __future__ import annotations

import hashlib
import io
import shutil
import tempfile
from collections import deque
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from dsviz.examples import EXAMPLES_DIR  # noqa: E402  (package data, so a wheel has them)
MAX_UPLOAD = "10mb"          # the server refuses bigger uploads (gradio's max_file_size)
MAX_PIXELS = 40_000_000      # decoded-size guard (a small file can still decode to a huge image)
MAX_SIDE = 1280              # frames above this are downscaled first: the model runs at 256x96 anyway
CUR, PREV = "current", "previous"


# ---------------------------------------------------------------- uploads
def _payload_path(payload) -> Tuple[Optional[str], Optional[bytes], str]:
    """(path, bytes, display name) of what gradio hands over with preprocess=False: a FileData dict,
    a path string, or a data: URL (pasted images in some browsers)."""
    if isinstance(payload, dict):
        name = payload.get("orig_name") or Path(payload.get("path") or "image").name
        url = payload.get("url") or ""
        if not payload.get("path") and url.startswith("data:"):
            import base64
            return None, base64.b64decode(url.split(",", 1)[1]), name
        return payload.get("path"), None, name
    if isinstance(payload, (str, Path)):
        return str(payload), None, Path(payload).name
    raise ValueError(f"unsupported upload of type {type(payload).__name__}")


def read_image(payload, which: str) -> Tuple[np.ndarray, List[str]]:
    """Upload -> H x W x 3 uint8 and the warnings to show. Raises ValueError naming the frame and
    the problem: missing, not an image, corrupt/truncated, too many pixels. Grayscale, 16-bit,
    palette and RGBA images are converted (with a warning). EXIF rotation is applied."""
    from PIL import Image, ImageOps, UnidentifiedImageError

    if payload is None or (isinstance(payload, dict) and not (payload.get("path") or payload.get("url"))):
        raise ValueError(f"the {which} frame is missing: upload, paste or pick an example for both frames")
    if isinstance(payload, np.ndarray):
        return _array_to_rgb(payload, which)
    path, data, name = _payload_path(payload)
    warnings: List[str] = []
    Image.MAX_IMAGE_PIXELS = MAX_PIXELS
    try:
        im = Image.open(io.BytesIO(data) if data is not None else path)
        im.load()  # decodes now, so a truncated file fails here and not half-way through
    except Image.DecompressionBombError:
        raise ValueError(f"the {which} frame ({name}) has more than {MAX_PIXELS // 1_000_000} million pixels")
    except UnidentifiedImageError:
        raise ValueError(f"the {which} frame ({name}) is not an image PIL can read (PNG, JPEG, WebP, BMP, ...)")
    except (OSError, SyntaxError, ValueError) as e:
        raise ValueError(f"the {which} frame ({name}) is corrupt or truncated: {str(e).splitlines()[0]}")
    try:
        im = ImageOps.exif_transpose(im)
    except Exception:  # a broken EXIF block is not worth refusing the frame for
        pass
    mode = im.mode
    if mode in ("I;16", "I;16B", "I;16L", "I", "F"):
        a = np.asarray(im, dtype=np.float64)
        hi = a.max() if a.size and a.max() > 0 else 1.0
        im = Image.fromarray((a / hi * 255).astype(np.uint8))
        warnings.append(f"the {which} frame is a {mode} single-channel image: scaled to 8 bit and used as grayscale")
        mode = "L"
    if mode in ("L", "LA", "1"):
        warnings.append(f"the {which} frame is grayscale: converted to RGB (the model was trained on colour)")
    elif mode in ("RGBA", "LA", "PA") or (mode == "P" and "transparency" in im.info):
        warnings.append(f"the {which} frame has an alpha channel: dropped")
    elif mode not in ("RGB", "P", "CMYK", "YCbCr"):
        warnings.append(f"the {which} frame is in mode {mode}: converted to RGB")
    return np.array(im.convert("RGB"), dtype=np.uint8), warnings


def _array_to_rgb(a: np.ndarray, which: str) -> Tuple[np.ndarray, List[str]]:
    from dsdepth.predictor import validate_frame

    warnings = []
    if a.ndim == 2 or (a.ndim == 3 and a.shape[2] == 1):
        warnings.append(f"the {which} frame is grayscale: converted to RGB (the model was trained on colour)")
    elif a.ndim == 3 and a.shape[2] == 4:
        warnings.append(f"the {which} frame has an alpha channel: dropped")
    return validate_frame(a, which), warnings


def fit_frames(prev: np.ndarray, cur: np.ndarray, max_side: int = MAX_SIDE):
    """Checks the pair (same size, >= 64 px) and downscales frames larger than `max_side` (area
    filter). Returns (prev, cur, scale, notes); scale = new / given size (multiply K by it)."""
    import cv2
    from dsdepth.predictor import validate_frame

    prev, cur = validate_frame(prev, PREV), validate_frame(cur, CUR)
    if prev.shape != cur.shape:
        raise ValueError(f"the two frames differ in size: previous {prev.shape[1]}x{prev.shape[0]}, "
                         f"current {cur.shape[1]}x{cur.shape[0]}; upload two frames of one camera")
    h, w = cur.shape[:2]
    s = min(1.0, max_side / max(h, w))
    if s == 1.0:
        return prev, cur, 1.0, []
    size = (max(64, round(w * s)), max(64, round(h * s)))
    rs = [cv2.resize(a, size, interpolation=cv2.INTER_AREA) for a in (prev, cur)]
    return rs[0], rs[1], size[0] / w, [f"frames downscaled from {w}x{h} to {size[0]}x{size[1]} "
                                       f"(the model runs at a lower resolution anyway)"]


# ---------------------------------------------------------------- numeric fields
def _blank(v) -> bool:
    return v is None or (isinstance(v, str) and not v.strip()) or (isinstance(v, float) and np.isnan(v))


def parse_intrinsics(fx, fy, cx, cy, w: int, h: int) -> Optional[np.ndarray]:
    """Four fields (pixels of the uploaded frames) -> 3x3 K, or None when all are blank (the
    model's default). Raises ValueError when only some are given or they make no sense."""
    from dsdepth.predictor import check_intrinsics

    vals = [fx, fy, cx, cy]
    if all(_blank(v) for v in vals):
        return None
    if any(_blank(v) for v in vals):
        raise ValueError("intrinsics: give all four of fx, fy, cx, cy (pixels) or leave all blank for the default")
    try:
        fx, fy, cx, cy = (float(v) for v in vals)
    except (TypeError, ValueError):
        raise ValueError(f"intrinsics must be numbers, got fx={vals[0]!r}, fy={vals[1]!r}, cx={vals[2]!r}, cy={vals[3]!r}")
    try:
        return check_intrinsics(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), w, h)
    except ValueError as e:
        raise ValueError(f"intrinsics: {e}")


def parse_translation(tx, ty, tz) -> Optional[np.ndarray]:
    """Known camera motion: the current camera's position in the previous camera's frame (x right,
    y down, z forward, metres), no rotation -> 4x4 T_cur_to_src (X_prev = X_cur + t), or None when
    all blank (the pose net estimates it). Blank components count as 0."""
    vals = [tx, ty, tz]
    if all(_blank(v) for v in vals):
        return None
    try:
        t = np.array([0.0 if _blank(v) else float(v) for v in vals])
    except (TypeError, ValueError):
        raise ValueError(f"camera translation must be numbers in metres, got {vals}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"camera translation must be finite, got {t.tolist()}")
    n = float(np.linalg.norm(t))
    if n > 100:
        raise ValueError(f"camera translation of {n:g} m between two frames is implausible (expected < 100 m)")
    if n < 1e-6:
        raise ValueError("camera translation is zero: without motion the cost volume sees no parallax; "
                         "leave the fields blank to let the pose net estimate it")
    T = np.eye(4)
    T[:3, 3] = t
    return T


def choose_camera(K_fields: Optional[np.ndarray], T_fields: Optional[np.ndarray],
                  example: Optional[Dict[str, object]]):
    """What a request runs on -> (K or None = the model's default, where K came from, T_cur_to_src or
    None = the pose net, where T came from). K_fields / T_fields: `parse_intrinsics` / `parse_translation`
    of the page's fields; example: the `GroundTruthIndex.example` the frames are, or None.

    The fields win. Blank intrinsics on an example's frames take its K.txt (its frames are a window of a
    larger sensor: the default K would put every volume on the wrong rays). A translation equal to the
    example's pose.txt translation (the known-motion example's row fills it, rounded to 0.1 mm) runs on
    the whole pose.txt, rotation included; any other translation is the given one, without rotation."""
    name = example["name"] if example else None
    K, K_src = K_fields, "given"
    if example is not None and example["K"] is not None:
        K_ex = np.asarray(example["K"], np.float64)
        if K is None:
            K, K_src = K_ex, f"example {name}'s K.txt (recognised by its pixels)"
        elif np.allclose(K, K_ex, rtol=1e-6, atol=1e-3):
            K_src = f"example {name}'s K.txt"
    elif K is None:
        K_src = "the model's default"
    T, T_src = T_fields, ("given translation" if T_fields is not None else "pose net")
    if T is not None and example is not None and example["pose"] is not None:
        T_ex = np.asarray(example["pose"], np.float64).reshape(4, 4)
        if np.allclose(T[:3, 3], T_ex[:3, 3], atol=1e-4):
            T, T_src = T_ex, f"example {name}'s pose.txt (rotation and translation)"
    return K, K_src, T, T_src


# ---------------------------------------------------------------- workspace
class Workspace:
    """The app's one temporary folder: gradio's cache (GRADIO_TEMP_DIR) and one sub-folder per
    request, the oldest deleted once more than `keep` exist (their downloads are stale by then).
    `close()` deletes everything."""

    def __init__(self, keep: int = 8):
        self._tmp = tempfile.TemporaryDirectory(prefix="dsviz-demo-")
        self.root = Path(self._tmp.name)
        self.gradio_cache = self.root / "gradio"
        self.gradio_cache.mkdir()
        self._requests: deque = deque()
        self.keep = keep

    def request_dir(self) -> Path:
        d = Path(tempfile.mkdtemp(prefix="req-", dir=self.root))
        self._requests.append(d)
        while len(self._requests) > self.keep:
            shutil.rmtree(self._requests.popleft(), ignore_errors=True)
        return d

    def close(self):
        self._tmp.cleanup()


# ---------------------------------------------------------------- examples
def _digest(rgb: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(rgb).tobytes()).hexdigest()


from dsviz.examples import GROUND_TRUTH_FILES, list_examples, load_ground_truth  # noqa: E402,F401  (their home)


class GroundTruthIndex:
    """Recognises an example by its pixels (whatever path gradio copied the frames to): the pair of
    frames gives the example itself (`example`: its K.txt and pose.txt) and its full truth
    (`load_ground_truth`); its current frame alone (with another previous frame) only the true depth,
    since flow, occlusion and motion belong to the pair."""

    def __init__(self, examples: List[Dict[str, object]]):
        from PIL import Image

        self._pairs, self._depths, self._examples = {}, {}, {}
        for e in examples:
            rgb = lambda k: np.asarray(Image.open(e[k]).convert("RGB"))
            cur = _digest(rgb("cur"))
            self._pairs[(_digest(rgb("prev")), cur)] = e["dir"]
            self._examples[e["dir"]] = e
            if e["depth"]:
                self._depths[cur] = e["dir"]

    def example(self, prev_rgb: Optional[np.ndarray], cur_rgb: np.ndarray) -> Optional[Dict[str, object]]:
        """The example (a `list_examples` entry: name, K, pose, ...) whose two frames these are, or None."""
        if prev_rgb is None:
            return None
        d = self._pairs.get((_digest(prev_rgb), _digest(cur_rgb)))
        return None if d is None else self._examples[d]

    def lookup(self, prev_rgb: Optional[np.ndarray], cur_rgb: np.ndarray) -> Optional[Dict[str, np.ndarray]]:
        """The truth known for this pair (a dict as `load_ground_truth`), or None."""
        cur = _digest(cur_rgb)
        d = self._pairs.get((_digest(prev_rgb), cur)) if prev_rgb is not None else None
        if d is not None:
            return load_ground_truth(d) or None
        d = self._depths.get(cur)
        return None if d is None else {"depth": load_ground_truth(d)["depth"]}


# ---------------------------------------------------------------- renderings
def write_glb_surface(path, points_hw3: np.ndarray, colors_hw3: np.ndarray, valid: np.ndarray,
                      max_jump: float = 0.08) -> Path:
    """A coloured triangle mesh through the back-projected pixels (H x W x 3, camera frame x right,
    y down, z forward) as .glb for gr.Model3D: a surface is readable in a browser where 1-px points
    are not. Triangles across depth edges (relative jump > max_jump) or invalid pixels are dropped.
    Written in glTF axes (y up, camera looking along -z)."""
    import trimesh

    h, w = valid.shape
    idx = np.arange(h * w).reshape(h, w)
    z = points_hw3[..., 2]
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    zz = np.stack([z[:-1, :-1], z[:-1, 1:], z[1:, :-1], z[1:, 1:]], -1)
    ok = valid[:-1, :-1] & valid[:-1, 1:] & valid[1:, :-1] & valid[1:, 1:]
    ok &= (zz.max(-1) - zz.min(-1)) <= max_jump * zz.min(-1)
    faces = np.concatenate([np.stack([a, c, b], -1)[ok], np.stack([b, c, d], -1)[ok]])
    v = points_hw3.reshape(-1, 3) * np.array([1.0, -1.0, -1.0])
    col = np.concatenate([colors_hw3.reshape(-1, 3), np.full((h * w, 1), 255, np.uint8)], 1)
    mesh = trimesh.Trimesh(vertices=v, faces=faces, vertex_colors=col, process=False)
    mesh.remove_unreferenced_vertices()
    path = Path(path)
    mesh.export(path, file_type="glb")
    return path
