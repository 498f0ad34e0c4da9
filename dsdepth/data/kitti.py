"""KITTI raw in the Monodepth2 layout, and its evaluation ground truth.

Layout under `root`:
  <date>/calib_cam_to_cam.txt, <date>/calib_velo_to_cam.txt
  <date>/<date>_drive_<n>_sync/image_02/data/<10 digits>.jpg|png   (left; image_03 = right)
  <date>/<date>_drive_<n>_sync/velodyne_points/data/<10 digits>.bin
  <date>/<date>_drive_<n>_sync/proj_depth/groundtruth/image_02/<10 digits>.png   (eigen_benchmark:
      the KITTI depth-completion "annotated" maps, moved into the raw drive folders as Monodepth2
      expects; `<root>/{train,val}/<drive>_sync/proj_depth/...` as unzipped is also accepted)

Intrinsics: K = P_rect_02[:3, :3] (P_rect_03 for right images) of the date's calib_cam_to_cam,
scaled from the image's own size to the network size. Monodepth2/ManyDepth use one fixed
normalised K for every date (fx = 0.58 W, fy = 1.92 H, cx = 0.5 W, cy = 0.5 H); the calibration
differs per date by up to ~1.5 % in fx and ~10 px in cx, so we read it, and fall back to the
fixed K (one warning per date) only when the calibration file is absent.

Neighbour frames: a missing t-1 / t+1 file (start or end of a drive) is replaced by the
centre frame. With Monodepth2's auto-masking that frame reprojects with zero error at zero
motion, so it is masked out of the photometric loss instead of feeding it black pixels
(ManyDepth fills a black dummy and marks the pose None). The eigen_zhou lists avoid such
frames, so this matters only for custom splits.
Unreadable images (corrupt file, or a centre frame that is missing): the sample is skipped
with one warning naming the file and the next index is tried.
"""
from __future__ import annotations

import random
import warnings
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from dsdepth.data import FRAME_IDS, NUM_SCALES
from dsdepth.data.splits import KittiItem, load_items, parse_kitti_lines
from dsdepth.data.transforms import ColorAug, hflip_sample, intrinsics_pyramid, load_rgb, to_tensor_rgb
from dsdepth.model.geometry import resize_intrinsics

PathLike = Union[str, Path]
SIDE_TO_CAM = {"l": 2, "r": 3}
# Monodepth2's fixed KITTI intrinsics, normalised by the image size.
FIXED_K_NORMALISED = np.array([[0.58, 0, 0.5], [0, 1.92, 0.5], [0, 0, 1]], dtype=np.float32)
MAX_SKIP = 16  # consecutive unreadable samples before giving up


class UnreadableSample(Exception):
    """A file of the sample cannot be used; `path` names it."""

    def __init__(self, path, why: str):
        super().__init__(f"{why}: {path}")
        self.path = str(path)


def resize_rgb(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """H x W x 3 uint8 -> height x width x 3 (area when shrinking, linear when growing)."""
    import cv2

    if img.shape[1] == width and img.shape[0] == height:
        return img
    interp = cv2.INTER_AREA if width < img.shape[1] else cv2.INTER_LINEAR
    return cv2.resize(img, (width, height), interpolation=interp)


def read_rgb_or_skip(path: Path) -> np.ndarray:
    """Full-size RGB uint8; raises UnreadableSample if the file is missing or cannot be decoded."""
    if not path.is_file():
        raise UnreadableSample(path, "missing image")
    try:
        return load_rgb(path)
    except ValueError:
        raise UnreadableSample(path, "corrupt image") from None


def check_root(root: PathLike, what: str) -> Path:
    """The data root as a Path; FileNotFoundError / ValueError (one line) when missing or empty."""
    p = Path(root)
    if not p.is_dir():
        raise FileNotFoundError(f"{what} data root not found: {p}")
    if not any(p.iterdir()):
        raise ValueError(f"{what} data root is empty: {p}")
    return p


class RealFramesDataset(torch.utils.data.Dataset):
    """Shared sample assembly for the real-data sets (see `dsdepth.data` for the sample dict).

    Subclasses implement `_load(i) -> (frames {frame_id: H x W x 3 uint8 at network size},
    K 3 x 3 float32 pixels at network size)` and raise UnreadableSample for a bad file.
    Training (`is_train`) adds the shared colour jitter and a horizontal flip with prob. flip_p
    (all frames together; cx becomes (W - 1) - cx, the mirror of the integer pixel grid).
    """

    def __init__(self, height: int, width: int, frame_ids: Sequence[int], is_train: bool,
                 num_scales: int = NUM_SCALES, flip_p: Optional[float] = None, seed: Optional[int] = None):
        if height % 2 ** (num_scales - 1) or width % 2 ** (num_scales - 1):
            raise ValueError(f"network size {width}x{height} must be divisible by {2 ** (num_scales - 1)}")
        self.height, self.width = int(height), int(width)
        self.frame_ids = tuple(frame_ids)
        self.is_train = is_train
        self.num_scales = num_scales
        self.flip_p = (0.5 if is_train else 0.0) if flip_p is None else flip_p
        # seed=None: the global `random`, which DataLoader re-seeds in every worker (a Random()
        # made here would be copied into each worker and give them all the same jitter).
        self.rng = random if seed is None else random.Random(seed)
        self.color_aug = ColorAug(p=0.5 if is_train else 0.0, rng=self.rng)
        self._warned = set()

    def __len__(self) -> int:
        raise NotImplementedError

    def _load(self, i: int):
        raise NotImplementedError

    def _warn_once(self, key: str, message: str):
        if key not in self._warned:
            self._warned.add(key)
            warnings.warn(message, RuntimeWarning, stacklevel=3)

    def __getitem__(self, index: int) -> Dict[str, torch.Tensor]:
        n = len(self)
        last = None
        for attempt in range(min(MAX_SKIP, n)):
            i = (index + attempt) % n
            try:
                frames, K = self._load(i)
            except UnreadableSample as e:
                self._warn_once(e.path, f"skipping sample {i}: {e}")
                last = e
                continue
            return self._assemble(i, frames, K)
        raise ValueError(f"{min(MAX_SKIP, n)} consecutive samples unreadable from index {index}; last: {last}")

    def _assemble(self, i: int, frames: Dict[int, np.ndarray], K: np.ndarray) -> Dict[str, torch.Tensor]:
        K = np.asarray(K, dtype=np.float32).copy()
        flip = self.flip_p > 0 and self.rng.random() < self.flip_p
        ids = list(self.frame_ids)
        colors = [to_tensor_rgb(frames[f]) for f in ids]
        augs = self.color_aug(colors)
        sample = {}
        for f, c, a in zip(ids, colors, augs):
            sample[f"color/{f}"] = c
            sample[f"color_aug/{f}"] = a
        sample.update(intrinsics_pyramid(K, self.num_scales))
        sample["index"] = i
        # the jitter is global per frame (brightness, contrast, saturation, hue), so mirroring after it is
        # mirroring before it; hflip_sample is the one mirror rule (images, cx -> (W - 1) - cx, the pyramid)
        return hflip_sample(sample) if flip else sample


# ----------------------------------------------------------------------------- calibration

def read_calib_file(path: PathLike) -> Dict[str, Union[np.ndarray, str]]:
    """KITTI `key: values` calibration file -> {key: float64 array} (non-numeric values kept as str)."""
    out: Dict[str, Union[np.ndarray, str]] = {}
    with open(path) as f:
        for line in f:
            if ":" not in line:
                continue
            key, value = line.split(":", 1)
            value = value.strip()
            try:
                out[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
            except ValueError:
                out[key.strip()] = value
    return out


def read_kitti_intrinsics(calib_dir: PathLike, cam: int = 2) -> Tuple[np.ndarray, Tuple[int, int]]:
    """(K 3x3 float64 in pixels of the rectified image, (W, H) from S_rect_0{cam}) of one date."""
    c = read_calib_file(Path(calib_dir) / "calib_cam_to_cam.txt")
    key = f"P_rect_0{cam}"
    if key not in c:
        raise ValueError(f"{key} missing in {Path(calib_dir) / 'calib_cam_to_cam.txt'}")
    P = np.asarray(c[key]).reshape(3, 4)
    size = np.asarray(c.get(f"S_rect_0{cam}", [0, 0])).astype(int)
    return P[:, :3].copy(), (int(size[0]), int(size[1]))


def load_velodyne_points(path: PathLike) -> np.ndarray:
    """N x 4 float32 (x forward, y left, z up, reflectance) from a KITTI .bin file."""
    return np.fromfile(str(path), dtype=np.float32).reshape(-1, 4)


def velodyne_to_image(calib_dir: PathLike, cam: int = 2) -> Tuple[np.ndarray, Tuple[int, int]]:
    """3x4 matrix P_rect_0{cam} @ R_rect_00 @ [R|T]_velo_to_cam mapping homogeneous velodyne points
    to homogeneous image coordinates, and the image size (W, H)."""
    calib_dir = Path(calib_dir)
    c2c = read_calib_file(calib_dir / "calib_cam_to_cam.txt")
    v2c = read_calib_file(calib_dir / "calib_velo_to_cam.txt")
    velo_to_cam = np.eye(4)
    velo_to_cam[:3, :3] = np.asarray(v2c["R"]).reshape(3, 3)
    velo_to_cam[:3, 3] = np.asarray(v2c["T"]).reshape(3)
    rect = np.eye(4)
    rect[:3, :3] = np.asarray(c2c["R_rect_00"]).reshape(3, 3)
    P = np.asarray(c2c[f"P_rect_0{cam}"]).reshape(3, 4)
    w, h = np.asarray(c2c[f"S_rect_0{cam}"]).astype(int)
    return P @ rect @ velo_to_cam, (int(w), int(h))


def generate_depth_map(calib_dir: PathLike, velo_path: PathLike, cam: int = 2,
                       depth_from: str = "velodyne_x") -> np.ndarray:
    """Sparse H x W float32 depth (metres, 0 = none) from one velodyne scan, the standard
    Monodepth2 procedure (its export for the eigen split):
      - keep points with velodyne x >= 0 (in front of the car);
      - project with P_rect @ R_rect_00 @ velo_to_cam; pixel = round(u) - 1, round(v) - 1
        (the "- 1" reproduces the KITTI devkit's MATLAB 1-based indexing, and with it the
        published gt_depths.npz; np.round rounds halves to even, as there);
      - depth = the point's velodyne x ("velodyne_x", what Monodepth2 exports with vel_depth=True)
        or the projective depth z ("camera_z");
      - where several points land on one pixel, the nearest is kept. (Monodepth2's duplicate
        search uses a flawed linear index that also merges pixel (r, W-1) with (r+1, 0); we do not
        reproduce that quirk, which touches only the first/last image column.)
    """
    if depth_from not in ("velodyne_x", "camera_z"):
        raise ValueError(f"depth_from must be 'velodyne_x' or 'camera_z', got {depth_from!r}")
    P, (w, h) = velodyne_to_image(calib_dir, cam)
    pts = load_velodyne_points(velo_path).astype(np.float64)
    pts = pts[pts[:, 0] >= 0]
    hom = np.concatenate([pts[:, :3], np.ones((len(pts), 1))], axis=1)
    im = hom @ P.T
    z = im[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u, v = im[:, 0] / z, im[:, 1] / z
    d = pts[:, 0] if depth_from == "velodyne_x" else z
    col = np.round(u) - 1
    row = np.round(v) - 1
    ok = np.isfinite(col) & np.isfinite(row) & (col >= 0) & (row >= 0) & (col < w) & (row < h)
    depth = np.full((h, w), np.inf)
    np.minimum.at(depth, (row[ok].astype(np.int64), col[ok].astype(np.int64)), d[ok])
    depth[~np.isfinite(depth) | (depth < 0)] = 0
    return depth.astype(np.float32)


def benchmark_depth_path(root: PathLike, folder: str, frame: int, cam: int = 2) -> Path:
    """Where the improved (depth-completion annotated) ground truth of one frame lives."""
    root = Path(root)
    rel = Path("proj_depth") / "groundtruth" / f"image_0{cam}" / f"{frame:010d}.png"
    primary = root / folder / rel
    if primary.is_file():
        return primary
    drive = folder.split("/")[-1]
    for sub in ("train", "val"):
        alt = root / sub / drive / rel
        if alt.is_file():
            return alt
    raise FileNotFoundError(f"improved ground truth not found: {primary} (nor under {root}/train|val/{drive})")


def read_benchmark_depth(path: PathLike) -> np.ndarray:
    """KITTI uint16 depth png -> H x W float32 metres (value / 256, 0 = invalid)."""
    import cv2

    d = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
    if d is None or d.dtype != np.uint16:
        raise ValueError(f"not a 16-bit KITTI depth png: {path}")
    return d.astype(np.float32) / 256.0


def export_gt_depths_kitti(root: PathLike, split_file: PathLike, out_npz: PathLike,
                           source: Optional[str] = None, depth_from: str = "velodyne_x") -> int:
    """Writes `out_npz` (np.savez_compressed, key `data`: object array of H x W float32 maps, one per
    split line, in order; load with allow_pickle=True) and returns the number of maps.

    source: "velodyne" (eigen: projected scans, `generate_depth_map`) or "proj_depth"
    (eigen_benchmark: the annotated pngs); default from the split folder's name.
    """
    root = check_root(root, "KITTI")
    items = load_items(split_file, parse_kitti_lines)
    if source is None:
        source = "proj_depth" if Path(split_file).parent.name == "eigen_benchmark" else "velodyne"
    if source not in ("velodyne", "proj_depth"):
        raise ValueError(f"source must be 'velodyne' or 'proj_depth', got {source!r}")
    maps = np.empty(len(items), dtype=object)
    for k, it in enumerate(items):
        cam = SIDE_TO_CAM[it.side]
        if source == "velodyne":
            velo = root / it.folder / "velodyne_points" / "data" / f"{it.frame:010d}.bin"
            if not velo.is_file():
                raise FileNotFoundError(f"velodyne scan not found: {velo}")
            maps[k] = generate_depth_map(root / it.date, velo, cam, depth_from)
        else:
            maps[k] = read_benchmark_depth(benchmark_depth_path(root, it.folder, it.frame, cam))
    from dsdepth.io import write_npz

    write_npz(out_npz, {"data": maps})  # atomic: a half-written file never passes for the ground truth
    return len(items)


def load_gt_depths(npz_path: PathLike) -> List[np.ndarray]:
    """The maps of a gt_depths.npz (ours or Monodepth2's) as a list of H x W float32 arrays."""
    p = Path(npz_path)
    if not p.is_file():
        raise FileNotFoundError(f"ground-truth file not found: {p}")
    data = np.load(str(p), allow_pickle=True, encoding="latin1")["data"]
    return [np.asarray(d, dtype=np.float32) for d in data]


# ----------------------------------------------------------------------------- data set

class KittiRawDataset(RealFramesDataset):
    """KITTI raw frames t-1, t, t+1 at the network size (default 640 x 192) with K/s.

    split: a split file path (e.g. `<splits_dir>/eigen_zhou/train_files.txt`) or its lines.
    img_ext: ".jpg" (Monodepth2's converted set) or ".png"; None picks whichever the first
    sample has. Lines whose drive folder is absent are dropped with one warning; none present
    raises FileNotFoundError naming the first expected folder.
    """

    def __init__(self, root: PathLike, split, height: int = 192, width: int = 640,
                 frame_ids: Sequence[int] = FRAME_IDS, is_train: bool = False,
                 img_ext: Optional[str] = None, num_scales: int = NUM_SCALES,
                 flip_p: Optional[float] = None, seed: Optional[int] = None):
        super().__init__(height, width, frame_ids, is_train, num_scales, flip_p, seed)
        self.root = check_root(root, "KITTI")
        items = load_items(split, parse_kitti_lines)
        present = {f for f in {it.folder for it in items} if (self.root / f).is_dir()}
        if not present:
            raise FileNotFoundError(f"no drive of the split found under {self.root} (first expected: {self.root / items[0].folder})")
        kept = [it for it in items if it.folder in present]
        if len(kept) < len(items):
            missing = sorted({it.folder for it in items} - present)
            warnings.warn(f"{len(items) - len(kept)} split lines dropped: {len(missing)} drive folder(s) "
                          f"missing under {self.root}, e.g. {missing[0]}", RuntimeWarning, stacklevel=2)
        self.items: List[KittiItem] = kept
        self.img_ext = img_ext or self._detect_ext()
        self._K_cache: Dict[Tuple[str, int], Optional[np.ndarray]] = {}

    def _detect_ext(self) -> str:
        it = self.items[0]
        for ext in (".jpg", ".png"):
            if self.image_path(it.folder, it.frame, it.side, ext).is_file():
                return ext
        return ".jpg"

    def __len__(self) -> int:
        return len(self.items)

    def image_path(self, folder: str, frame: int, side: str, ext: Optional[str] = None) -> Path:
        cam = SIDE_TO_CAM[side]
        return self.root / folder / f"image_0{cam}" / "data" / f"{frame:010d}{ext or self.img_ext}"

    def raw_intrinsics(self, date: str, cam: int) -> Optional[np.ndarray]:
        """K (pixels at the rectified image size) of a date, None if its calibration is absent."""
        key = (date, cam)
        if key not in self._K_cache:
            calib = self.root / date
            if (calib / "calib_cam_to_cam.txt").is_file():
                self._K_cache[key] = read_kitti_intrinsics(calib, cam)[0]
            else:
                self._warn_once(f"calib:{date}", f"no {calib / 'calib_cam_to_cam.txt'}: using Monodepth2's fixed KITTI intrinsics")
                self._K_cache[key] = None
        return self._K_cache[key]

    def _load(self, i: int):
        it = self.items[i]
        centre = read_rgb_or_skip(self.image_path(it.folder, it.frame, it.side))
        h0, w0 = centre.shape[:2]
        frames = {}
        for f in self.frame_ids:
            if f == 0:
                img = centre
            else:
                p = self.image_path(it.folder, it.frame + f, it.side)
                img = read_rgb_or_skip(p) if p.is_file() else centre  # documented rule: repeat centre
                if img.shape != centre.shape:
                    raise UnreadableSample(p, f"size {img.shape[1]}x{img.shape[0]} differs from the centre frame's")
            frames[f] = resize_rgb(img, self.width, self.height)
        K_raw = self.raw_intrinsics(it.date, SIDE_TO_CAM[it.side])
        if K_raw is None:
            # normalised -> pixels as Monodepth2 and the authors do (the parity test holds them to it)
            K = FIXED_K_NORMALISED * np.array([[self.width], [self.height], [1.0]], np.float32)
        else:
            K = resize_intrinsics(K_raw, self.width / w0, self.height / h0).astype(np.float32)
        return frames, K
