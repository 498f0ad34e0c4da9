"""Cityscapes: ManyDepth's preprocessed training triplets, and the raw test set it evaluates on.

Training (`CityscapesPreprocessedDataset`, split `cityscapes_preprocessed/{train,val}_files.txt`):
  <root>/<city>/<city>_<seq>_<frame>.jpg      frames t-1 | t | t+1 side by side (3 x 1024 x 384
                                              as made by SfMLearner's prepare_train_data with
                                              --img_height 512, bottom 25 % already cut)
  <root>/<city>/<city>_<seq>_<frame>_cam.txt  "fx,0,cx,0,fy,cy,0,0,1": the 3x3 K row-major, comma
                                              separated, in *pixels of one frame* of the jpg.
  ManyDepth divides that K by fixed 1024 x 384; we divide by the frame's actual size (the same
  numbers for the standard files) and scale to the network size (default 512 x 192).

Test (`CityscapesEvalDataset`, split `cityscapes/test_files.txt`, 1525 lines): ManyDepth reads
the raw images, not triplets:
  <root>/leftImg8bit/test/<city>/<name>_leftImg8bit.png               frame t
  <root>/leftImg8bit_sequence/test/<city>/<city>_<seq>_<frame-2>_...  frame t-1 (2 frames back, 17 Hz)
  <root>/camera_trainvaltest/camera/test/<city>/<name>_camera.json    fx, fy, u0, v0 in pixels
  (`<root>/camera/test/...`, as the zip unpacks, is accepted too). Every image is cut to its top
  h * 3 // 4 rows (the ego car's bonnet removed) and resized to 416 x 128; t+1 is the frame 2
  ahead when present. Ground truth: ManyDepth's `gt_depths/<i:03d>_depth.npy` (i = line index,
  1024 x 2048 metres) — see `CityscapesGtDepths` and `dsdepth.evaluation.metrics.cityscapes_crop`.
Missing neighbour frames repeat the centre frame (the KITTI rule); unreadable files skip the
sample with one warning.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional, Sequence, Union

import numpy as np

from dsdepth.data import FRAME_IDS, NUM_SCALES
from dsdepth.data.kitti import RealFramesDataset, UnreadableSample, check_root, read_rgb_or_skip, resize_rgb
from dsdepth.data.splits import CityscapesItem, load_items, parse_cityscapes_lines
from dsdepth.model.geometry import resize_intrinsics

PathLike = Union[str, Path]


def read_cam_txt(path: PathLike) -> np.ndarray:
    """ManyDepth/SfMLearner `_cam.txt` -> 3x3 float64 K in pixels (fx = v[0], cx = v[2], fy = v[4], cy = v[5])."""
    p = Path(path)
    if not p.is_file():
        raise UnreadableSample(p, "missing intrinsics")
    try:
        v = np.array([float(x) for x in p.read_text().replace("\n", ",").split(",") if x.strip()])
    except ValueError:
        raise UnreadableSample(p, "unparsable intrinsics") from None
    if v.size != 9:
        raise UnreadableSample(p, f"expected 9 comma-separated values, got {v.size}")
    return np.array([[v[0], 0, v[2]], [0, v[4], v[5]], [0, 0, 1]], dtype=np.float64)


class CityscapesPreprocessedDataset(RealFramesDataset):
    """ManyDepth's preprocessed triplets at the network size (default 512 x 192)."""

    def __init__(self, root: PathLike, split, height: int = 192, width: int = 512,
                 frame_ids: Sequence[int] = FRAME_IDS, is_train: bool = False,
                 num_scales: int = NUM_SCALES, flip_p: Optional[float] = None, seed: Optional[int] = None):
        super().__init__(height, width, frame_ids, is_train, num_scales, flip_p, seed)
        if not set(self.frame_ids) <= {-1, 0, 1}:
            raise ValueError(f"preprocessed triplets hold frames -1, 0, 1 only, asked for {self.frame_ids}")
        self.root = check_root(root, "Cityscapes (preprocessed)")
        self.items: List[CityscapesItem] = _keep_present_cities(load_items(split, parse_cityscapes_lines),
                                                                lambda c: self.root / c, self.root)

    def __len__(self) -> int:
        return len(self.items)

    def _load(self, i: int):
        it = self.items[i]
        path = self.root / it.city / f"{it.frame_name}.jpg"
        img = read_rgb_or_skip(path)
        if img.shape[1] % 3:
            raise UnreadableSample(path, f"width {img.shape[1]} is not three frames side by side")
        w = img.shape[1] // 3
        K = read_cam_txt(self.root / it.city / f"{it.frame_name}_cam.txt")
        frames = {f: resize_rgb(np.ascontiguousarray(img[:, (f + 1) * w:(f + 2) * w]), self.width, self.height)
                  for f in self.frame_ids}
        return frames, resize_intrinsics(K, self.width / w, self.height / img.shape[0]).astype(np.float32)


def offset_frame_name(frame_name: str, offset: int) -> str:
    """'ulm_000064_000012', -2 -> 'ulm_000064_000010'."""
    city, seq, num = frame_name.split("_")
    return f"{city}_{seq}_{int(num) + offset:06d}"


class CityscapesEvalDataset(RealFramesDataset):
    """ManyDepth's Cityscapes test images (raw layout), bonnet cut, at 416 x 128 by default."""

    FRAME_STEP = 2  # ManyDepth matches against the frame 2 earlier in leftImg8bit_sequence

    def __init__(self, root: PathLike, split, height: int = 128, width: int = 416,
                 frame_ids: Sequence[int] = FRAME_IDS, num_scales: int = NUM_SCALES, subset: str = "test"):
        super().__init__(height, width, frame_ids, False, num_scales, 0.0, 0)
        self.root = check_root(root, "Cityscapes")
        self.subset = subset
        self.items: List[CityscapesItem] = _keep_present_cities(
            load_items(split, parse_cityscapes_lines), lambda c: self.root / "leftImg8bit" / subset / c,
            self.root / "leftImg8bit" / subset)

    def __len__(self) -> int:
        return len(self.items)

    def image_path(self, city: str, name: str, sequence: bool) -> Path:
        folder = "leftImg8bit_sequence" if sequence else "leftImg8bit"
        return self.root / folder / self.subset / city / f"{name}_leftImg8bit.png"

    def camera_path(self, city: str, name: str) -> Path:
        rel = Path("camera") / self.subset / city / f"{name}_camera.json"
        p = self.root / "camera_trainvaltest" / rel
        return p if p.is_file() else self.root / rel

    def _read_K(self, city: str, name: str) -> np.ndarray:
        p = self.camera_path(city, name)
        if not p.is_file():
            raise UnreadableSample(p, "missing camera file")
        try:
            c = json.loads(p.read_text())["intrinsic"]
            return np.array([[c["fx"], 0, c["u0"]], [0, c["fy"], c["v0"]], [0, 0, 1]], dtype=np.float64)
        except (ValueError, KeyError, TypeError):
            raise UnreadableSample(p, "unparsable camera file") from None

    def _load(self, i: int):
        it = self.items[i]
        centre = read_rgb_or_skip(self.image_path(it.city, it.frame_name, sequence=False))
        h, w = centre.shape[:2]
        keep = h * 3 // 4  # cut the bonnet as ManyDepth's get_color does
        frames = {}
        for f in self.frame_ids:
            img = centre
            if f != 0:
                p = self.image_path(it.city, offset_frame_name(it.frame_name, f * self.FRAME_STEP), sequence=True)
                if p.is_file():
                    img = read_rgb_or_skip(p)
                    if img.shape != centre.shape:
                        raise UnreadableSample(p, "size differs from the centre frame's")
            frames[f] = resize_rgb(np.ascontiguousarray(img[:keep]), self.width, self.height)
        K = resize_intrinsics(self._read_K(it.city, it.frame_name), self.width / w, self.height / keep).astype(np.float32)
        return frames, K


class CityscapesGtDepths:
    """Lazy list of ManyDepth's Cityscapes ground truth: `<gt_dir>/<i:03d>_depth.npy` (1525 maps of
    1024 x 2048 float32 metres, ~12 GB together, so they are read one at a time)."""

    def __init__(self, gt_dir: PathLike, n: Optional[int] = None):
        self.dir = Path(gt_dir)
        if not self.dir.is_dir():
            raise FileNotFoundError(f"Cityscapes ground-truth folder not found: {self.dir}")
        self.n = n if n is not None else len(list(self.dir.glob("*_depth.npy")))
        if self.n == 0:
            raise ValueError(f"no <i:03d>_depth.npy files in {self.dir}")

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> np.ndarray:
        if not 0 <= i < self.n:
            raise IndexError(i)
        p = self.dir / f"{i:03d}_depth.npy"
        if not p.is_file():
            raise FileNotFoundError(f"Cityscapes ground truth not found: {p}")
        return np.load(str(p)).astype(np.float32)


def _keep_present_cities(items: List[CityscapesItem], city_dir, root: Path) -> List[CityscapesItem]:
    import warnings

    cities = {it.city for it in items}
    present = {c for c in cities if city_dir(c).is_dir()}
    if not present:
        raise FileNotFoundError(f"no city of the split found under {root} (first expected: {city_dir(items[0].city)})")
    kept = [it for it in items if it.city in present]
    if len(kept) < len(items):
        warnings.warn(f"{len(items) - len(kept)} split lines dropped: cities missing under {root}, "
                      f"e.g. {sorted(cities - present)[0]}", RuntimeWarning, stacklevel=3)
    return kept
