"""Pinhole geometry: SE(3) from axis-angle, back-projection, projection, rigid flow, warping.

Convention (docs/DESIGN.md): tensors B x C x H x W; pixel (x, y) = integer column, row, sitting at
intrinsic coordinates (x, y) -- its ray is K^-1 [x, y, 1]^T, as `grid_sample(align_corners=True)`
samples it. Camera frame x right, y down, z forward. `T_cur_to_src` (B x 4 x 4) maps a point in the
current camera frame to the source frame: X_src = T @ X_cur. Flows are pixels, current -> source.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

Tensor = torch.Tensor


def _check(t: Tensor, ndim: int, name: str, shape_doc: str, channels: int = None):
    """Boundary check: ndim dims and, if given, `channels` in dim 1 (catches B x H x W x C layouts)."""
    if not isinstance(t, torch.Tensor) or t.dim() != ndim or (channels is not None and t.shape[1] != channels):
        got = tuple(t.shape) if isinstance(t, torch.Tensor) else type(t).__name__
        raise ValueError(f"{name} must be {shape_doc}, got {got}")


def as_3x3(K: Tensor) -> Tensor:
    """B x 3 x 3 or B x 4 x 4 (or 3x3 / 4x4) intrinsics -> B x 3 x 3."""
    if K.dim() == 2:
        K = K.unsqueeze(0)
    if K.shape[-2:] not in ((3, 3), (4, 4)):
        raise ValueError(f"intrinsics must be B x 3 x 3 or B x 4 x 4, got {tuple(K.shape)}")
    return K[:, :3, :3]


def axis_angle_to_matrix(axisangle: Tensor) -> Tensor:
    """Rodrigues' formula. axisangle: B x 3 (radians, axis * angle) -> B x 3 x 3 rotation."""
    axisangle = axisangle.reshape(-1, 3)
    angle = axisangle.norm(dim=1, keepdim=True)
    axis = axisangle / angle.clamp_min(1e-7)
    x, y, z = axis.unbind(1)
    zero = torch.zeros_like(x)
    # skew-symmetric cross-product matrix of the unit axis
    Kx = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], 1).reshape(-1, 3, 3)
    s = torch.sin(angle)[..., None]
    c = (1 - torch.cos(angle))[..., None]
    eye = torch.eye(3, dtype=axisangle.dtype, device=axisangle.device).expand_as(Kx)
    return eye + s * Kx + c * (Kx @ Kx)


def transformation_from_parameters(axisangle: Tensor, translation: Tensor, invert: bool = False) -> Tensor:
    """Pose-net output -> B x 4 x 4. axisangle, translation: B x 3 (or B x 1 x 3), metres.

    M = [R | t]; with `invert`, M^-1 = [R^T | -R^T t] (Monodepth2's convention for the frame that
    precedes the current one)."""
    R = axis_angle_to_matrix(axisangle)
    t = translation.reshape(-1, 3, 1)
    if invert:
        R = R.transpose(1, 2)
        t = -R @ t
    M = torch.zeros(R.shape[0], 4, 4, dtype=R.dtype, device=R.device)
    M[:, :3, :3] = R
    M[:, :3, 3:] = t
    M[:, 3, 3] = 1
    return M


def invert_pose(T: Tensor) -> Tensor:
    """Inverse of rigid B x 4 x 4 transforms."""
    R = T[:, :3, :3].transpose(1, 2)
    t = -R @ T[:, :3, 3:]
    out = torch.zeros_like(T)
    out[:, :3, :3] = R
    out[:, :3, 3:] = t
    out[:, 3, 3] = 1
    return out


def pixel_grid(h: int, w: int, device=None, dtype=torch.float32) -> Tensor:
    """2 x h x w grid of integer pixel coordinates (x, y)."""
    ys, xs = torch.meshgrid(torch.arange(h, device=device, dtype=dtype),
                            torch.arange(w, device=device, dtype=dtype), indexing="ij")
    return torch.stack([xs, ys], 0)


def backproject(depth: Tensor, inv_K: Tensor) -> Tensor:
    """depth B x 1 x H x W (z along the optical axis), inv_K B x 3 x 3 (or 4x4) -> points B x 3 x H x W.

    >>> K = torch.tensor([[[2., 0, 1], [0, 2, 1], [0, 0, 1]]])
    >>> backproject(torch.full((1, 1, 3, 3), 4.), torch.inverse(K))[0, :, 0, 0].tolist()
    [-2.0, -2.0, 4.0]
    """
    _check(depth, 4, "depth", "B x 1 x H x W", 1)
    b, _, h, w = depth.shape
    rays = pixel_rays(as_3x3(inv_K).to(depth.dtype), h, w)
    return (rays * depth.reshape(b, 1, h * w)).reshape(b, 3, h, w)


def pixel_rays(inv_K: Tensor, h: int, w: int) -> Tensor:
    """inv_K B x 3 x 3 -> B x 3 x (h w): K^-1 [x, y, 1]^T of every pixel (row-major), the point at
    unit z-depth on its ray."""
    grid = pixel_grid(h, w, inv_K.device, inv_K.dtype)
    pix = torch.cat([grid, torch.ones_like(grid[:1])], 0).reshape(1, 3, h * w)
    return inv_K @ pix


def project(points: Tensor, K: Tensor, T: Tensor = None, eps: float = 1e-7) -> Tensor:
    """points B x 3 x H x W in the current frame -> pixel coordinates B x H x W x 2 (x, y) in the
    camera T (B x 4 x 4, X_src = T @ X; None = identity) with intrinsics K (B x 3 x 3 or 4x4).
    Points at or behind the camera get z clamped to eps (far outside the image)."""
    _check(points, 4, "points", "B x 3 x H x W", 3)
    b, _, h, w = points.shape
    K = as_3x3(K).to(points.dtype)
    X = points.reshape(b, 3, h * w)
    if T is not None:
        X = T[:, :3, :3].to(points.dtype) @ X + T[:, :3, 3:].to(points.dtype)
    p = K @ X
    z = p[:, 2:3].clamp_min(eps)
    xy = p[:, :2] / z
    return xy.reshape(b, 2, h, w).permute(0, 2, 3, 1)


def rigid_flow(depth: Tensor, K: Tensor, T: Tensor) -> Tensor:
    """Flow (B x 2 x H x W, pixels) of each current pixel to where the static scene puts it in the
    source camera: proj(K, T, backproject(u, depth)) - u."""
    pix = project(backproject(depth, torch.inverse(as_3x3(K))), K, T)
    grid = pixel_grid(depth.shape[2], depth.shape[3], depth.device, depth.dtype)
    return pix.permute(0, 3, 1, 2) - grid.unsqueeze(0)


def residual_of_rigid(flow: Tensor, depth: Tensor, valid: Tensor, K: Tensor, T: Tensor) -> Tensor:
    """What is left of a flow (B x 2 x H x W, pixels) once the static scene's motion is removed: flow minus
    the rigid flow of depth (B x 1 x H x W) under T. valid (B x 1 x H x W bool): where depth is a depth;
    elsewhere depth is read as 1 and the result is meaningless (callers zero or skip it)."""
    return flow - rigid_flow(torch.where(valid, depth, torch.ones_like(depth)), K, T)


def pixels_to_grid(pix: Tensor, h: int, w: int) -> Tensor:
    """Pixel coordinates (..., 2) in an h x w image -> grid_sample's [-1, 1] (align_corners=True)."""
    scale = pix.new_tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)])
    return pix * scale - 1.0


def normalised_to_pixels(flow: Tensor, h: int = None, w: int = None) -> Tensor:
    """A flow in grid_sample's normalised units (B x 2 x H' x W'; x over (w - 1) / 2, y over (h - 1) / 2)
    -> pixels of an h x w image (default: the flow's own size). The residual-flow net predicts this
    unit, resolution-free, as the authors' FlowNet does (its output is added to normalised grids)."""
    h = flow.shape[2] if h is None else h
    w = flow.shape[3] if w is None else w
    return flow * flow.new_tensor([(w - 1) / 2.0, (h - 1) / 2.0]).view(1, 2, 1, 1)


def sample(src: Tensor, pix: Tensor, padding_mode: str = "border") -> Tensor:
    """Bilinearly samples src (B x C x h x w) at pixel coordinates pix (B x H' x W' x 2)."""
    h, w = src.shape[-2:]
    return F.grid_sample(src, pixels_to_grid(pix, h, w), mode="bilinear",
                         padding_mode=padding_mode, align_corners=True)


def warp_by_flow(src: Tensor, flow: Tensor, padding_mode: str = "border") -> Tensor:
    """Synthesises the current view from src (B x C x H x W): out(u) = src(u + flow(u)),
    flow B x 2 x H x W in pixels (current -> source)."""
    _check(flow, 4, "flow", "B x 2 x H x W", 2)
    grid = pixel_grid(flow.shape[2], flow.shape[3], flow.device, flow.dtype).unsqueeze(0)
    return sample(src, (grid + flow).permute(0, 2, 3, 1), padding_mode)


def warp_by_flow_w_normalised(src: Tensor, flow: Tensor) -> Tensor:
    """As `warp_by_flow`, with the authors' evaluation normalisation: grid = (u + flow) * 2 / w - 1
    (not 2 / (w - 1)), border padding, align_corners=True -- so pixel x is read at x (w - 1) / w.
    Used only where the authors' flow-net input layout asks for it (their layers.flow_warp)."""
    _check(flow, 4, "flow", "B x 2 x H x W", 2)
    h, w = flow.shape[2:]
    grid = pixel_grid(h, w, flow.device, flow.dtype).unsqueeze(0) + flow
    grid = grid * flow.new_tensor([2.0 / w, 2.0 / h]).view(1, 2, 1, 1) - 1.0
    return F.grid_sample(src, grid.permute(0, 2, 3, 1), mode="bilinear", padding_mode="border", align_corners=True)


def warp_by_depth(src: Tensor, depth: Tensor, K: Tensor, T: Tensor, residual_flow: Tensor = None,
                  padding_mode: str = "border") -> Tensor:
    """View synthesis (Eq. 2, and Eq. 13 with residual_flow): samples src at
    proj(K, T, backproject(u, depth)) (+ residual_flow(u)). Returns B x C x H x W."""
    flow = rigid_flow(depth, K, T)
    if residual_flow is not None:
        flow = flow + residual_flow
    return warp_by_flow(src, flow, padding_mode)


def resize_intrinsics(K, sx: float, sy: float = None, subsample: bool = False):
    """K (3 x 3, 4 x 4 or B x 3 x 3 / B x 4 x 4; torch tensor or numpy array, returned as given) for an
    image resized by (sx, sy) = (new W / old W, new H / old H). The one rule for every resize of K.

    Pixel (x, y) sits at intrinsic coordinates (x, y) (docs/DESIGN.md). A bilinear or area resize maps
    the *pixel edges* [0, W] onto [0, sW], so pixel centre x goes to (x + 0.5) s - 0.5: fx, fy scale by
    s and the principal point becomes (c + 0.5) s - 0.5. Subsampling (keeping every k-th pixel, a strided
    convolution's grid: pixel x' of the coarse image is pixel x'/s of the fine one) maps x to x s, so
    `subsample=True` gives c s. A principal point outside the image stays valid either way."""
    sy = sx if sy is None else sy
    K = K.clone() if isinstance(K, torch.Tensor) else np.array(K, dtype=np.result_type(np.asarray(K).dtype, np.float32))
    K[..., 0, :3] *= sx
    K[..., 1, :3] *= sy
    if not subsample:  # the principal point's row entries sit in column 2; homogeneous row 2 keeps its 1
        K[..., 0, 2] += 0.5 * sx - 0.5
        K[..., 1, 2] += 0.5 * sy - 0.5
    return K
