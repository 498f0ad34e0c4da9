"""Writers of tiny data folders in the real KITTI / Cityscapes layouts (for tests).

KITTI fixture geometry (chosen so the projected ground truth is known by hand):
  image 96 x 32; P_rect_02 = [[50, 0, 47.3, 0], [0, 50, 15.2, 0], [0, 0, 1, 0]]; R_rect_00 = I;
  velodyne -> camera: R = [[0, -1, 0], [0, 0, -1], [1, 0, 0]] (cam x = -velo y, cam y = -velo z,
  cam z = velo x), T = (0.5, 0, 1.0). See KITTI_POINTS for each point's fate.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

KITTI_DATE = "2011_09_26"
KITTI_DRIVE = "2011_09_26_drive_0001_sync"
KITTI_SIZE = (96, 32)  # W, H
KITTI_F, KITTI_CX, KITTI_CY = 50.0, 47.3, 15.2
VELO_R = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=np.float64)
VELO_T = np.array([0.5, 0.0, 1.0])

# velodyne point -> expected (row, col, depth=velodyne x) or None when it must be dropped.
# A (9, -1, -0.25): cam (1.5, 0.25, 10): u = 50*0.15 + 47.3 = 54.8 -> round 55 - 1 = col 54;
#                   v = 50*0.025 + 15.2 = 16.45 -> round 16 - 1 = row 15; depth 9.
# D (19, -1.5, 0.5): cam (2, -0.5, 20): u = 52.3 -> col 51; v = 13.95 -> row 13; depth 19.
# E (39, -3.5, 1): cam (4, -1, 40): u = 52.3, v = 13.95 -> the same pixel as D, farther: dropped.
# B (-5, 0, 0): behind the car (velodyne x < 0): dropped.
# C (4, -10, 0): cam (10.5, 0, 5): u = 152.3 > 95: outside the image, dropped.
KITTI_POINTS = [
    ((9.0, -1.0, -0.25), (15, 54, 9.0)),
    ((19.0, -1.5, 0.5), (13, 51, 19.0)),
    ((39.0, -3.5, 1.0), None),
    ((-5.0, 0.0, 0.0), None),
    ((4.0, -10.0, 0.0), None),
]
# eigen_benchmark fixture: one annotated pixel, (row 5, col 7) = 3200 / 256 = 12.5 m.
BENCH_PIXEL = (5, 7, 3200)


def _imwrite(path: Path, rgb: np.ndarray):
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
        raise RuntimeError(f"could not write {path}")


def _mat(a) -> str:
    return " ".join(f"{v:.12e}" for v in np.asarray(a, dtype=np.float64).ravel())


def write_kitti(root: Path, n_frames: int = 5, corrupt=(), calib: bool = True, seed: int = 0) -> Path:
    """KITTI raw layout with one date, one drive, frames 0..n_frames-1 (random 96 x 32 jpgs in
    image_02 and image_03), calibration, one velodyne scan (frame 2) and one improved-gt png
    (frame 2). `corrupt`: frame indices whose image_02 jpg is replaced by garbage bytes."""
    rng = np.random.default_rng(seed)
    root = Path(root)
    drive = root / KITTI_DATE / KITTI_DRIVE
    w, h = KITTI_SIZE
    for cam in ("image_02", "image_03"):
        for i in range(n_frames):
            p = drive / cam / "data" / f"{i:010d}.jpg"
            _imwrite(p, rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    for i in corrupt:
        (drive / "image_02" / "data" / f"{i:010d}.jpg").write_bytes(b"this is not a jpeg")
    if calib:
        P2 = [[KITTI_F, 0, KITTI_CX, 0], [0, KITTI_F, KITTI_CY, 0], [0, 0, 1, 0]]
        P3 = [[KITTI_F, 0, KITTI_CX, -KITTI_F * 0.54], [0, KITTI_F, KITTI_CY, 0], [0, 0, 1, 0]]
        (root / KITTI_DATE / "calib_cam_to_cam.txt").write_text(
            "calib_time: 09-Jan-2012 13:57:47\ncorner_dist: 9.950000e-02\n"
            f"S_rect_02: {_mat([w, h])}\nR_rect_00: {_mat(np.eye(3))}\nP_rect_02: {_mat(P2)}\n"
            f"S_rect_03: {_mat([w, h])}\nR_rect_03: {_mat(np.eye(3))}\nP_rect_03: {_mat(P3)}\n")
        (root / KITTI_DATE / "calib_velo_to_cam.txt").write_text(
            f"calib_time: 15-Mar-2012 11:37:16\nR: {_mat(VELO_R)}\nT: {_mat(VELO_T)}\n"
            "delta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n")
    velo = drive / "velodyne_points" / "data" / f"{2:010d}.bin"
    velo.parent.mkdir(parents=True, exist_ok=True)
    pts = np.array([[*p, 0.5] for p, _ in KITTI_POINTS], dtype=np.float32)
    pts.tofile(str(velo))
    import cv2

    bench = np.zeros((h, w), dtype=np.uint16)
    bench[BENCH_PIXEL[0], BENCH_PIXEL[1]] = BENCH_PIXEL[2]
    bp = drive / "proj_depth" / "groundtruth" / "image_02" / f"{2:010d}.png"
    bp.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(bp), bench)
    return root


def kitti_line(frame: int, side: str = "l") -> str:
    return f"{KITTI_DATE}/{KITTI_DRIVE} {frame} {side}"


# ----------------------------------------------------------------------------- Cityscapes

CS_FRAME = (64, 24)  # one frame of a preprocessed triplet, W x H
CS_CAM = (40.0, 31.5, 40.0, 11.5)  # fx, cx, fy, cy in pixels of that frame
CS_COLORS = {-1: (200, 30, 30), 0: (30, 200, 30), 1: (30, 30, 200)}  # frame id -> RGB


def write_cityscapes_preprocessed(root: Path, names=("ulm_000000_000010", "ulm_000001_000020")) -> Path:
    """`<root>/ulm/<name>.jpg` triplets (frame -1 red, 0 green, 1 blue, each 64 x 24 with a little
    noise) and `<name>_cam.txt` in ManyDepth's comma format."""
    rng = np.random.default_rng(1)
    root = Path(root)
    w, h = CS_FRAME
    fx, cx, fy, cy = CS_CAM
    for name in names:
        parts = []
        for f in (-1, 0, 1):
            base = np.array(CS_COLORS[f], dtype=np.int16)[None, None]
            parts.append(np.clip(base + rng.integers(-10, 10, (h, w, 3)), 0, 255).astype(np.uint8))
        _imwrite(root / "ulm" / f"{name}.jpg", np.concatenate(parts, axis=1))
        (root / "ulm" / f"{name}_cam.txt").write_text(f"{fx},0.0,{cx},0.0,{fy},{cy},0.0,0.0,1.0")
    return root


CS_RAW = (64, 32)  # raw test image W x H (top 24 rows kept)
CS_RAW_CAM = (45.0, 31.0, 46.0, 14.0)  # fx, u0, fy, v0 in raw pixels


def write_cityscapes_raw(root: Path, name: str = "ulm_000000_000019", with_next: bool = False) -> Path:
    """Raw Cityscapes test layout for one frame: leftImg8bit (t), leftImg8bit_sequence (t-2 and, with
    with_next, t+2), camera json. Rows 24..31 (the 'bonnet') are white, the rest dark; frame t-2
    has value 60, t 120, t+2 180 in the top part (png, exact)."""
    from dsdepth.data.cityscapes import offset_frame_name

    root = Path(root)
    city = name.split("_")[0]
    w, h = CS_RAW

    def img(v):
        a = np.full((h, w, 3), v, dtype=np.uint8)
        a[h * 3 // 4:] = 255
        return a

    _imwrite(root / "leftImg8bit" / "test" / city / f"{name}_leftImg8bit.png", img(120))
    seq = root / "leftImg8bit_sequence" / "test" / city
    _imwrite(seq / f"{offset_frame_name(name, -2)}_leftImg8bit.png", img(60))
    if with_next:
        _imwrite(seq / f"{offset_frame_name(name, 2)}_leftImg8bit.png", img(180))
    fx, u0, fy, v0 = CS_RAW_CAM
    cam = root / "camera_trainvaltest" / "camera" / "test" / city / f"{name}_camera.json"
    cam.parent.mkdir(parents=True, exist_ok=True)
    cam.write_text(json.dumps({"intrinsic": {"fx": fx, "fy": fy, "u0": u0, "v0": v0}}))
    return root
