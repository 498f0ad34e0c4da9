"""Point clouds for the Viser browser, as plain numpy (no server): which depth map a layer draws,
how a colour mode paints it, voxel down-sampling, camera placement along a sequence, and which
pixel a click ray hits. `dsviz/viser/server.py` composes these; every colour and point comes
from `dsviz.products`.

Frames: camera coordinates are OpenCV's (x right, y down, z forward, metres); `camera_to_world`
is a 4 x 4 matrix of the first camera's frame. Pixels are (x, y) at the network resolution H x W.
"""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from dsviz import products

# layer label -> Diagnostics field; the lowest-cost depths live at 1/4 resolution (h x w)
LAYERS = {
    "final depth": "depth",
    "teacher depth": "mono_depth",
    "lowest-cost static": "lowest_cost_depth_static",
    "lowest-cost dynamic": "lowest_cost_depth_dynamic",
    "lowest-cost complementary": "lowest_cost_depth_fused",
    "lowest-cost oracle": "lowest_cost_depth_oracle",  # where the data had the true pose (synthetic)
    "ground truth": "gt_depth",
}
COLOR_MODES = ("RGB", "depth", "AbsRel error", "residual flow", "occlusion static", "occlusion dynamic",
               "fusion choice", "dynamic mask")
SOURCE_COLOR = (150, 150, 150)  # the source camera's frustum (by the predicted pose)


def available_layers(d: Dict[str, np.ndarray]) -> List[str]:
    return [label for label, key in LAYERS.items() if key in d]


def layer_depth(d: Dict[str, np.ndarray], layer: str) -> Tuple[np.ndarray, np.ndarray, int]:
    """(depth h' x w', K 3x3 at that resolution, factor) where factor = H / h' (1 or 4)."""
    if layer not in LAYERS:
        raise ValueError(f"unknown layer {layer!r}; choose one of {', '.join(LAYERS)}")
    key = LAYERS[layer]
    if key not in d:
        raise ValueError(f"this snapshot has no {layer} ({key})")
    depth = np.asarray(d[key], np.float32)
    f = max(1, int(round(d["depth"].shape[0] / depth.shape[0])))
    return depth, products.intrinsics_at(d["K"], f, area=key == "lowest_cost_depth_oracle"), f  # the oracle: area cells


def layer_colors(d: Dict[str, np.ndarray], layer: str, mode: str, depth: np.ndarray) -> np.ndarray:
    """h' x w' x 3 uint8 colours of one layer's pixels for a colour mode, all from dsviz.products
    (ValueError if the mode needs data the snapshot lacks, e.g. ground truth)."""
    hw = depth.shape
    rgb = products.resize_nearest(products.rgb_u8(d["color"]), hw)
    if mode == "RGB":
        return rgb
    if mode == "depth":  # the products' rule: volumes' maps on the bins, depths on their percentile ranges
        key = LAYERS[layer]
        rng = products.bins_range(d["depth_bins"]) if key.startswith("lowest_cost_depth") else products.depth_ranges(d)[key]
        return products.colorize_depth(depth, rng)
    if mode == "AbsRel error":
        if "gt_depth" not in d:
            raise ValueError("AbsRel needs ground truth, which this snapshot lacks")
        return products.abs_rel_colors(products.abs_rel_error(depth, products.resize_nearest(d["gt_depth"], hw)))
    if mode == "residual flow":
        return products.resize_nearest(products.flow_colors(d["residual_flow"]), hw)
    if mode in ("occlusion static", "occlusion dynamic"):
        return products.overlay(rgb, d[f"occlusion_{mode.split()[1]}"], products.OCCLUSION_COLOR)
    if mode == "fusion choice":
        return products.resize_nearest(products.fusion_choice_colors(d["fusion_choice"]), hw)
    if mode == "dynamic mask":
        if "gt_dynamic_mask" not in d:
            raise ValueError("the dynamic mask is ground truth, which this snapshot lacks")
        return products.overlay(rgb, d["gt_dynamic_mask"] > 0.5, products.DYNAMIC_COLOR)
    raise ValueError(f"unknown colour mode {mode!r}; choose one of {', '.join(COLOR_MODES)}")


def voxel_downsample(points: np.ndarray, colors: np.ndarray, pixels: np.ndarray, voxel: float):
    """open3d voxel grid (tensor API, C++ throughout): one point per voxel with the members' mean
    position, colour and pixel (rounded), so a click on a voxel still maps back to the image."""
    if voxel <= 0 or len(points) == 0:
        return points, colors, pixels
    import open3d as o3d

    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(points, np.float32)))
    pc.point.colors = o3d.core.Tensor(colors.astype(np.float32))
    pc.point.pixels = o3d.core.Tensor(pixels.astype(np.float32))
    down = pc.voxel_down_sample(voxel)
    return (down.point.positions.numpy().astype(np.float32),
            np.clip(down.point.colors.numpy() + 0.5, 0, 255).astype(np.uint8),
            np.rint(down.point.pixels.numpy()).astype(np.int32))


def build_cloud(d: Dict[str, np.ndarray], layer: str, mode: str = "RGB", max_depth: Optional[float] = None,
                voxel: float = 0.0) -> Dict[str, np.ndarray]:
    """One layer of one sample -> points N x 3 (camera frame), colors N x 3 uint8, pixels N x 2
    (x, y at the network resolution)."""
    depth, K, f = layer_depth(d, layer)
    cloud = products.point_cloud(depth, K, layer_colors(d, layer, mode, depth), max_depth=max_depth)
    pts, cols, pix = voxel_downsample(cloud["points"], cloud["colors"], cloud["pixels"] * f, voxel)
    return {"points": pts, "colors": cols, "pixels": pix.astype(np.int32)}


# ------------------------------------------------------------------------------------------ poses
def chain_poses(T_cur_to_src: Sequence[np.ndarray]) -> List[np.ndarray]:
    """Camera-to-world of frames 0..N from the N relative poses of consecutive pairs: pair k maps
    frame k+1 into frame k (X_k = T @ X_{k+1}), so C_{k+1} = C_k @ T. World = frame 0's camera."""
    C = [np.eye(4)]
    for T in T_cur_to_src:
        C.append(C[-1] @ np.asarray(T, np.float64).reshape(4, 4))
    return C


def wxyz_position(T: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """4 x 4 rigid transform -> (quaternion wxyz, translation) for a viser scene node."""
    import viser.transforms as vtf

    T = np.asarray(T, np.float64)
    R = T[:3, :3]
    u, _, vt = np.linalg.svd(R)  # re-orthonormalise: predicted poses drift from SO(3) in float32
    R = u @ vt
    return vtf.SO3.from_matrix(R).wxyz, T[:3, 3].copy()


def pick_point(points_world: np.ndarray, origin, direction, max_angle: float = 0.02) -> Optional[int]:
    """Index of the point nearest to a click ray (smallest angle seen from the ray origin, points in
    front only), or None when nothing is within `max_angle` radians."""
    if len(points_world) == 0:
        return None
    o = np.asarray(origin, np.float64)
    dvec = np.asarray(direction, np.float64)
    dvec = dvec / max(np.linalg.norm(dvec), 1e-12)
    v = points_world.astype(np.float64) - o
    t = v @ dvec
    perp = np.linalg.norm(v - t[:, None] * dvec, axis=1)
    ang = np.where(t > 1e-6, perp / np.maximum(t, 1e-6), np.inf)
    i = int(np.argmin(ang))
    return i if ang[i] <= max_angle else None


def to_world(points: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
    C = np.asarray(camera_to_world, np.float64)
    return points @ C[:3, :3].T + C[:3, 3]
