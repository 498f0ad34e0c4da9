"""3-D products: back-projection (one function), point clouds, and PLY files (open3d's reader and writer).

Convention (docs/DESIGN.md): pixel (x, y) sits at intrinsic coordinates (x, y); points are in the
camera frame, x right, y down, z forward, in the depth's units (metres where the data is metric).
"""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np

from .maps import resize_nearest


def intrinsics_at(K: np.ndarray, factor: int, area: bool = False) -> np.ndarray:
    """3 x 3 K at H x W -> K of an H/factor x W/factor grid (`resize_intrinsics`). The learned volumes'
    grid is the strided encoder's, a subsampling (pixel x of it sits at f*x: fx, fy, cx, cy divide by f);
    area=True for the oracle's grid, area means of f x f cells (the pixel-centre rule)."""
    from dsdepth.model.geometry import resize_intrinsics

    K = np.asarray(K, np.float64).reshape(-1, 3)[:3]
    return resize_intrinsics(K, 1.0 / float(factor), subsample=not area)


def backproject(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """H x W depth, 3 x 3 K at that resolution -> H x W x 3 camera-frame points
    (`dsdepth.model.geometry.backproject`, the model's own)."""
    import torch

    from dsdepth.model.geometry import backproject as bp

    d = np.asarray(depth, np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be H x W, got shape {d.shape}")
    inv_K = torch.from_numpy(np.linalg.inv(np.asarray(K, np.float64).reshape(-1, 3)[:3]).astype(np.float32))
    pts = bp(torch.from_numpy(np.ascontiguousarray(d))[None, None], inv_K[None])
    return pts[0].permute(1, 2, 0).numpy()


def point_cloud(depth: np.ndarray, K: np.ndarray, colors: np.ndarray, max_depth: Optional[float] = None,
                mask: Optional[np.ndarray] = None, stride: int = 1) -> Dict[str, np.ndarray]:
    """A depth map's valid pixels (> 0, finite, <= max_depth, in mask, every stride-th row/column)
    -> points N x 3 float32 (camera frame), colors N x 3 uint8 (from H x W x 3 `colors`, resized
    nearest), pixels N x 2 int32 (x, y) so a picked point maps back to its pixel."""
    d = np.asarray(depth, np.float32)
    pts = backproject(d, K)
    keep = np.isfinite(d) & (d > 0)
    if max_depth is not None:
        keep &= d <= max_depth
    if mask is not None:
        keep &= resize_nearest(np.asarray(mask).astype(bool), d.shape)
    if stride > 1:
        grid = np.zeros_like(keep)
        grid[::stride, ::stride] = True
        keep &= grid
    ys, xs = np.nonzero(keep)
    cols = resize_nearest(np.asarray(colors), d.shape)
    return {"points": pts[ys, xs].astype(np.float32), "colors": cols[ys, xs].astype(np.uint8),
            "pixels": np.stack([xs, ys], 1).astype(np.int32)}


def pixel_point(depth: np.ndarray, K: np.ndarray, x: int, y: int) -> np.ndarray:
    """The camera-frame 3-D point of pixel (x, y) of an H x W depth map (K at that resolution)."""
    return backproject(depth, K)[int(y), int(x)]


def write_ply(path, points: np.ndarray, colors: np.ndarray,
              comment: str = "dsviz: x right, y down, z forward (camera frame), depth units") -> Path:
    """N x 3 points + N x 3 uint8 colours -> binary little-endian .ply (float32 xyz, uchar rgb), written by
    open3d; `comment` (the frame and units) replaces open3d's own header comment. ValueError for N = 0
    (open3d writes no empty cloud)."""
    import open3d as o3d

    pts = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
    cols = np.ascontiguousarray(np.asarray(colors, np.uint8).reshape(-1, 3))
    if len(pts) != len(cols):
        raise ValueError(f"{len(pts)} points but {len(cols)} colours")
    if len(pts) == 0:
        raise ValueError("the point cloud is empty: no valid depth to write")
    if "\n" in comment:
        raise ValueError("a PLY comment is one line")
    cloud = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts))
    cloud.point.colors = o3d.core.Tensor(cols)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.t.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"could not write {path}")
    raw = path.read_bytes()
    head = raw.index(b"end_header\n")
    path.write_bytes(raw[:head].replace(b"comment Created by Open3D", f"comment {comment}".encode("ascii"), 1)
                     + raw[head:])
    return path


def read_ply(path) -> Tuple[np.ndarray, np.ndarray]:
    """A .ply point cloud -> points N x 3 float32, colors N x 3 uint8 (open3d's reader)."""
    import open3d as o3d

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no PLY file at {path}")
    cloud = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in cloud.point or "colors" not in cloud.point:
        raise ValueError(f"{path}: not a coloured point cloud")
    return cloud.point.positions.numpy().astype(np.float32), cloud.point.colors.numpy().astype(np.uint8)
