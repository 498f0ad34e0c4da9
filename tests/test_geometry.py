"""Pinhole geometry against hand-computed cases (dsdepth/model/geometry.py)."""
import math

import pytest
import torch

from dsdepth.model.geometry import (axis_angle_to_matrix, backproject, invert_pose, project, rigid_flow,
                              transformation_from_parameters, warp_by_flow)

# fx = fy = 100, principal point (50, 40)
K = torch.tensor([[[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]]])
INV_K = torch.inverse(K)


def pose(R=None, t=(0.0, 0.0, 0.0)):
    T = torch.eye(4).unsqueeze(0)
    if R is not None:
        T[0, :3, :3] = torch.as_tensor(R, dtype=torch.float32)
    T[0, :3, 3] = torch.tensor(t)
    return T


def test_backproject_project_identity_gives_pixel_grid_back():
    depth = torch.rand(2, 1, 6, 9) * 10 + 0.5
    pix = project(backproject(depth, INV_K.expand(2, 3, 3)), K.expand(2, 3, 3), torch.eye(4).expand(2, 4, 4))
    ys, xs = torch.meshgrid(torch.arange(6.0), torch.arange(9.0), indexing="ij")
    assert pix.shape == (2, 6, 9, 2)
    assert torch.allclose(pix[..., 0], xs.expand(2, 6, 9), atol=1e-4)
    assert torch.allclose(pix[..., 1], ys.expand(2, 6, 9), atol=1e-4)
    # pixel (x=60, y=40) at depth 5 sits at X = ((60 - 50) / 100 * 5, 0, 5) = (0.5, 0, 5)
    X = backproject(torch.full((1, 1, 80, 100), 5.0), INV_K)
    assert X[0, :, 40, 60].tolist() == pytest.approx([0.5, 0.0, 5.0], abs=1e-5)


def test_known_rigid_motion_rotation_about_y_and_translation():
    # R_y(90 deg) = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]], t = (0, 0, 2); X_src = R X + t.
    T = pose([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], (0, 0, 2))
    X = backproject(torch.full((1, 1, 80, 100), 5.0), INV_K)
    pix = project(X, K, T)
    # pixel (60, 40): X = (0.5, 0, 5) -> R X = (5, 0, -0.5) -> + t = (5, 0, 1.5)
    #   -> x = 100 * 5 / 1.5 + 50 = 383.333, y = 100 * 0 / 1.5 + 40 = 40
    assert pix[0, 40, 60].tolist() == pytest.approx([383.3333, 40.0], abs=1e-3)
    # pixel (50, 60): X = (0, 1, 5) -> R X = (5, 1, 0) -> + t = (5, 1, 2) -> (300, 90)
    assert pix[0, 60, 50].tolist() == pytest.approx([300.0, 90.0], abs=1e-3)
    # the same motion from the pose-net parameterisation
    T2 = transformation_from_parameters(torch.tensor([[0.0, math.pi / 2, 0.0]]), torch.tensor([[0.0, 0.0, 2.0]]))
    assert torch.allclose(T2, T, atol=1e-6)


def test_rigid_flow_fronto_parallel_plane_x_translation():
    Z, tx = 4.0, 0.2
    depth = torch.full((1, 1, 80, 100), Z)
    # the source camera sits tx to the right: X_src = X_cur - (tx, 0, 0) -> flow_x = -fx tx / Z = -5 px
    flow = rigid_flow(depth, K, pose(t=(-tx, 0, 0)))
    assert flow.shape == (1, 2, 80, 100)
    assert torch.allclose(flow[:, 0], torch.full((1, 80, 100), -100.0 * tx / Z), atol=1e-4)
    assert torch.allclose(flow[:, 1], torch.zeros(1, 80, 100), atol=1e-4)


def test_rigid_flow_fronto_parallel_plane_z_translation_is_radial():
    Z, tz = 4.0, 1.0
    depth = torch.full((1, 1, 80, 100), Z)
    flow = rigid_flow(depth, K, pose(t=(0, 0, tz)))
    # X_src = (X, Y, Z + tz): u' - c = (u - c) Z / (Z + tz) -> flow = -(u - c) tz / (Z + tz) = -(u - c) / 5
    ys, xs = torch.meshgrid(torch.arange(80.0), torch.arange(100.0), indexing="ij")
    assert torch.allclose(flow[0, 0], -(xs - 50) * tz / (Z + tz), atol=1e-4)
    assert torch.allclose(flow[0, 1], -(ys - 40) * tz / (Z + tz), atol=1e-4)
    assert flow[0, :, 40, 50].abs().max() < 1e-4  # the principal point does not move
    assert flow[0, 0, 40, 0].item() == pytest.approx(10.0, abs=1e-4)  # (0 - 50) * -1/5


def test_transformation_invert_gives_the_inverse():
    g = torch.Generator().manual_seed(1)
    aa, t = torch.randn(3, 3, generator=g), torch.randn(3, 3, generator=g)
    M = transformation_from_parameters(aa, t)
    Minv = transformation_from_parameters(aa, t, invert=True)
    eye = torch.eye(4).expand(3, 4, 4)
    assert torch.allclose(Minv @ M, eye, atol=1e-5)
    assert torch.allclose(M @ Minv, eye, atol=1e-5)
    assert torch.allclose(invert_pose(M), Minv, atol=1e-5)
    assert torch.allclose(Minv[:, 3], torch.tensor([0.0, 0, 0, 1]).expand(3, 4))
    # B x 1 x 3 inputs (the pose decoder's layout) give the same
    assert torch.allclose(transformation_from_parameters(aa[:, None], t[:, None], invert=True), Minv)


def test_axis_angle_to_matrix_orthonormal_and_90_degrees_about_z():
    g = torch.Generator().manual_seed(2)
    R = axis_angle_to_matrix(torch.randn(8, 3, generator=g))
    assert torch.allclose(R @ R.transpose(1, 2), torch.eye(3).expand(8, 3, 3), atol=1e-5)
    assert torch.allclose(torch.linalg.det(R), torch.ones(8), atol=1e-5)
    # 90 deg about z maps x -> y, y -> -x: [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    Rz = axis_angle_to_matrix(torch.tensor([[0.0, 0.0, math.pi / 2]]))[0]
    assert torch.allclose(Rz, torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]), atol=1e-6)
    # zero rotation is exactly the identity (no NaN from the 0/0 axis)
    assert torch.equal(axis_angle_to_matrix(torch.zeros(1, 3))[0], torch.eye(3))


def test_warp_by_flow_integer_flow_shifts_exactly():
    src = torch.arange(2 * 7 * 9, dtype=torch.float32).reshape(1, 2, 7, 9)
    flow = torch.zeros(1, 2, 7, 9)
    flow[:, 0], flow[:, 1] = 2.0, 1.0  # out(x, y) = src(x + 2, y + 1)
    out = warp_by_flow(src, flow)
    assert torch.allclose(out[:, :, :-1, :-2], src[:, :, 1:, 2:], atol=1e-4)
    # "border" padding repeats the last column/row beyond the image
    assert torch.allclose(out[:, :, -1, :-2], src[:, :, -1, 2:], atol=1e-4)
    assert torch.allclose(out[:, :, 0, -1], src[:, :, 1, -1], atol=1e-4)
    # zero flow is the identity
    assert torch.allclose(warp_by_flow(src, torch.zeros(1, 2, 7, 9)), src, atol=1e-4)


@pytest.mark.parametrize("call, shape", [
    (lambda: backproject(torch.ones(1, 4, 5), INV_K), "(1, 4, 5)"),
    (lambda: backproject(torch.ones(1, 3, 4, 5), INV_K), "(1, 3, 4, 5)"),
    (lambda: project(torch.ones(1, 4, 5, 3), K), "(1, 4, 5, 3)"),
    (lambda: warp_by_flow(torch.ones(1, 3, 4, 5), torch.zeros(1, 4, 5, 2)), "(1, 4, 5, 2)"),
    (lambda: rigid_flow(torch.ones(1, 1, 4, 5), torch.eye(2)[None], torch.eye(4)[None]), "(1, 2, 2)"),
])
def test_shape_errors_name_the_shape(call, shape):
    with pytest.raises(ValueError, match=r"must be .*got " + shape.replace("(", r"\(").replace(")", r"\)")):
        call()
