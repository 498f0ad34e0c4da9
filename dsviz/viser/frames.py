"""A folder of frames -> browser entries: consecutive pairs through the Predictor, cameras chained
by the predicted poses (or placed by a `dsviz synth` folder's true ones).

Folder layouts: images (*.png, *.jpg, *.jpeg) in name order, or a `dsviz synth` sequence folder
(`image/%06d.png`, `depth/`, `dynamic_mask/`, `flow/`, `occlusion/`, `poses.txt`, `K.txt`) whose ground
truth joins the diagnostics through `Predictor.predict(ground_truth=...)` (so the oracle volume and the
diagnostic numbers appear; frame 0's reversed pair has no flow or occlusion truth). Intrinsics: `--intrinsics fx,fy,cx,cy`, else `K.txt` in the folder, else the model's
default. Frame 0 has no previous frame: its depth comes from the pair (frame 1 -> frame 0).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, List, Optional, Tuple

import numpy as np

IMAGE_EXTS = (".png", ".jpg", ".jpeg")


@dataclass
class FrameFolder:
    paths: List[Path]
    size: Tuple[int, int]                       # (W, H)
    K: Optional[np.ndarray]                     # 3x3 at (W, H), None = the model's default
    K_source: str
    gt_root: Optional[Path] = None              # a dsviz synth sequence folder
    gt_poses: Optional[List[np.ndarray]] = None  # camera-to-world, frame 0 = identity


def read_size(path: Path) -> Tuple[int, int]:
    """(W, H) of an image from its header (PIL reads no pixels); ValueError when it is no image."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            return img.size
    except (OSError, UnidentifiedImageError) as e:
        raise ValueError(f"cannot read image {path} (missing or corrupt: {e})") from None


def scan_frames(folder, intrinsics: Optional[str] = None, max_frames: Optional[int] = None) -> FrameFolder:
    """Checks a frames folder (one-line errors) without running any model."""
    from dsdepth.predictor import check_intrinsics, intrinsics_from_string

    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"frames folder {folder} does not exist")
    img_dir = folder / "image" if (folder / "image").is_dir() else folder
    paths = sorted(p for p in img_dir.iterdir() if p.suffix.lower() in IMAGE_EXTS)
    if max_frames:
        paths = paths[:max_frames]
    if len(paths) < 2:
        raise ValueError(f"{img_dir} holds {len(paths)} image(s); a sequence needs at least 2 frames")
    sizes = [read_size(p) for p in paths]
    for p, s in zip(paths, sizes):
        if s != sizes[0]:
            raise ValueError(f"frames differ in size: {paths[0].name} is {sizes[0][0]}x{sizes[0][1]}, "
                             f"{p.name} is {s[0]}x{s[1]}")
    w, h = sizes[0]
    if intrinsics:
        K, src = intrinsics_from_string(intrinsics, w, h), "--intrinsics"
    elif (folder / "K.txt").is_file():
        try:
            K = np.loadtxt(folder / "K.txt").reshape(3, 3)
        except ValueError as e:
            raise ValueError(f"{folder / 'K.txt'}: expected a 3x3 matrix ({e})")
        K, src = check_intrinsics(K, w, h), str(folder / "K.txt")
    else:
        K, src = None, "the model's default (pass --intrinsics fx,fy,cx,cy)"
    ff = FrameFolder(paths, (w, h), K, src)
    if img_dir != folder and (folder / "poses.txt").is_file():
        rows = np.loadtxt(folder / "poses.txt", ndmin=2)
        if len(rows) >= len(paths):
            poses = [np.vstack([p.reshape(3, 4), [0, 0, 0, 1]]) for p in rows[:len(paths)]]
            inv0 = np.linalg.inv(poses[0])
            ff.gt_root, ff.gt_poses = folder, [inv0 @ p for p in poses]
    return ff


def folder_ground_truth(ff: FrameFolder, t: int) -> Optional[dict]:
    """The truth of frame t's pair in a synth folder, as `Predictor.predict(ground_truth=...)` takes it:
    depth and moving mask of frame t, the true pose of the pair; flow and occlusion (to frame t-1) only
    for t >= 1 (frame 0 is paired with frame 1 the other way round). None outside a synth folder."""
    import cv2

    if ff.gt_root is None:
        return None
    root, stem = ff.gt_root, ff.paths[t].stem
    gt = {}
    if (root / "depth" / f"{stem}.npy").is_file():
        gt["depth"] = np.load(root / "depth" / f"{stem}.npy").astype(np.float32)
    reads = [("dynamic_mask", "dynamic_mask")] + ([("occlusion", "occlusion")] if t >= 1 else [])
    for key, sub in reads:
        p = root / sub / f"{stem}.png"
        if p.is_file():
            gt[key] = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) > 127
    if t >= 1 and (root / "flow" / f"{stem}.npy").is_file():
        gt["flow"] = np.load(root / "flow" / f"{stem}.npy").astype(np.float32)
    src = t - 1 if t >= 1 else 1
    gt["pose"] = np.linalg.inv(ff.gt_poses[src]) @ ff.gt_poses[t]  # T_cur_to_src (X_src = T X_cur)
    return gt


def predict_sequence(predictor, ff: FrameFolder, use_gt_poses: bool = False) -> Iterator[tuple]:
    """Yields (Snapshot, camera_to_world) per frame, in order, as the predictions finish."""
    from dsdepth.data.transforms import load_rgb
    from dsviz.snapshots import Snapshot

    cam_to_world = np.eye(4)
    prev = None
    for t, path in enumerate(ff.paths):
        cur = load_rgb(path)
        gt = folder_ground_truth(ff, t)
        if t == 0:
            pred = predictor.predict(load_rgb(ff.paths[1]), cur, K=ff.K, ground_truth=gt)
        else:
            pred = predictor.predict(prev, cur, K=ff.K, ground_truth=gt)
            # X_{t-1} = T X_t: camera-to-world C_t = C_{t-1} T
            cam_to_world = cam_to_world @ pred.diagnostics.pose[0].numpy().astype(np.float64)
        diag = pred.diagnostics
        place = ff.gt_poses[t] if (use_gt_poses and ff.gt_poses) else cam_to_world
        yield Snapshot(diagnostics=diag, step=t, label=path.name), place
        prev = cur
