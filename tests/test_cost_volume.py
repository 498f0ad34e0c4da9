"""Cost volumes against scenes whose answer is known: an analytically rendered textured plane, a patch
that moves by a known offset, a hand-computed missing mask, each case of Eq. 7, and a plain
per-sample, per-bin reference implementation."""
import math

import pytest
import torch
import torch.nn.functional as F

from dsdepth.model.cost_volume import (EDGE, CostVolume, build_cost_volume, build_cost_volumes, depth_bins,
                                 fuse_cost_volumes, matching_probability)

H, W = 48, 160  # the paper's 1/4-resolution feature map
FX, FY = 0.58 * W, 1.92 * H


def K_of(h=H, w=W, b=1):
    return torch.tensor([[0.58 * w, 0.0, 0.5 * w], [0.0, 1.92 * h, 0.5 * h], [0.0, 0.0, 1.0]]).expand(b, 3, 3).clone()


def texture(X, Y):
    """Procedural RGB texture on the plane (metres): incommensurate sines, so no two nearby
    positions along a row look alike, and below ~1 rad/px at the depths used (bilinear sampling of a
    sharper texture biases L1 towards a neighbouring bin). X, Y: tensors -> 3 x ... in [0, 1]."""
    X, Y = 0.5 * X, 0.5 * Y
    chans = []
    for k, (a, b, c) in enumerate(((7.3, 2.1, 0.3), (5.1, -3.7, 1.1), (9.7, 4.3, 2.0))):
        v = 0.5 + 0.2 * torch.sin(a * X + b * Y + c) + 0.15 * torch.sin(2.9 * a * X - 1.7 * Y + k)
        v = v + 0.1 * torch.sin(1.3 * X * Y + 17.0 * X + 3 * k)
        chans.append(v)
    return torch.stack(chans, 0)


def render_plane(depth, cam_x=0.0, shift_px=(0.0, 0.0), region=None):
    """1 x 3 x H x W image of the fronto-parallel plane z = depth seen by a camera at (cam_x, 0, 0)
    (no rotation, intrinsics K_of()). Pixels inside `region` (x0, x1, y0, y1 in this image) show the
    plane content found `shift_px` further (a moving patch)."""
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    if region is not None:
        x0, x1, y0, y1 = region
        inside = (xs >= x0) & (xs <= x1) & (ys >= y0) & (ys <= y1)
        xs = torch.where(inside, xs - shift_px[0], xs)
        ys = torch.where(inside, ys - shift_px[1], ys)
    X = cam_x + (xs - 0.5 * W) / FX * depth
    Y = (ys - 0.5 * H) / FY * depth
    return texture(X, Y).float().unsqueeze(0)


def lateral_pose(baseline):
    """T_cur_to_src of a source camera at (baseline, 0, 0) in the current frame."""
    T = torch.eye(4).unsqueeze(0)
    T[0, 0, 3] = -baseline
    return T


BASELINE = 0.5
BINS = depth_bins(2.0, 40.0, 48, "inverse")


def plane_depth_between_bins(frac=0.3):
    """A depth 30 % of the way (in disparity) from bin 20 to bin 21: bin 20 is the nearest."""
    i = 20
    inv = (1 - frac) / BINS[i] + frac / BINS[i + 1]
    return float(1 / inv), i


@pytest.mark.parametrize("metric", ["photometric", "l1"])
def test_textured_plane_argmin_is_nearest_bin(metric):
    d, nearest = plane_depth_between_bins()
    cur = render_plane(d)
    src = render_plane(d, cam_x=BASELINE)
    cv = build_cost_volume(cur, src, lateral_pose(BASELINE), K_of(), BINS, metric=metric)
    arg = cv.cost.argmin(1)[0]
    interior = arg[4:-4, 30:-30]  # away from the border and from the columns the source cannot see
    frac = (interior == nearest).float().mean().item()
    assert frac >= 0.95, f"{metric}: only {frac:.1%} of interior pixels chose the nearest bin"
    assert cv.lowest_cost_depth(BINS)[0, 24, 80].item() == pytest.approx(BINS[nearest].item())


def test_moving_patch_static_wrong_dynamic_right():
    d, nearest = plane_depth_between_bins()
    disp = FX * BASELINE / d  # the static scene moves by -disp px in x from current to source
    offset = (3.0, 4.0)  # the patch moves by this much more (off the epipolar line)
    x0, x1, y0, y1 = 60, 90, 14, 34  # patch in the current frame
    cur = render_plane(d)
    # in the source the patch sits at its rigid place plus offset and shows the current frame's content
    src_region = (x0 - disp + offset[0], x1 - disp + offset[0], y0 + offset[1], y1 + offset[1])
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    src = render_plane(d, cam_x=BASELINE)
    moved = render_plane(d, cam_x=BASELINE, shift_px=offset, region=src_region)
    inside = (xs >= src_region[0]) & (xs <= src_region[1]) & (ys >= src_region[2]) & (ys <= src_region[3])
    src = torch.where(inside, moved, src)
    flow = torch.zeros(1, 2, H, W)
    flow[0, 0, y0:y1 + 1, x0:x1 + 1] = offset[0]
    flow[0, 1, y0:y1 + 1, x0:x1 + 1] = offset[1]
    T, K = lateral_pose(BASELINE), K_of()
    static, dynamic = build_cost_volumes(cur, src, T, K, BINS, [None, flow])
    patch = (slice(y0 + 3, y1 - 2), slice(x0 + 3, x1 - 2))  # SSIM windows fully inside the patch
    s_ok = (static.cost.argmin(1)[0][patch] == nearest).float().mean().item()
    d_ok = (dynamic.cost.argmin(1)[0][patch] == nearest).float().mean().item()
    assert s_ok <= 0.2, f"static volume matched the moving patch on {s_ok:.1%} of it"
    assert d_ok >= 0.95, f"dynamic volume matched the moving patch on only {d_ok:.1%} of it"
    # the static background keeps its depth in both
    bg = (slice(4, 12), slice(30, 130))
    assert (static.cost.argmin(1)[0][bg] == nearest).float().mean() >= 0.95


def test_missing_mask_is_out_of_source_plus_border():
    b, h, w = 2, 10, 14
    bins = torch.tensor([0.5, 1.0, 2.0, 3.5, 6.0, 12.0])
    K = K_of(h, w, b)
    T = torch.eye(4).repeat(b, 1, 1)
    a = 0.2  # sample 0: yaw, forward motion; sample 1: a big sideways and backwards step
    T[0, :3, :3] = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    T[0, :3, 3] = torch.tensor([0.1, 0.05, -0.8])
    T[1, :3, 3] = torch.tensor([0.7, -0.1, -2.5])  # hypotheses nearer than 2.5 m end up behind the source
    flow = torch.randn(b, 2, h, w, generator=torch.Generator().manual_seed(1)) * 3
    feats = torch.rand(b, 3, h, w)
    for res in (None, flow):
        cv = build_cost_volume(feats, feats, T, K, bins, residual_flow=res)
        expect = torch.zeros_like(cv.missing)
        for i in range(b):
            Kl, Tl = K[i].tolist(), T[i].tolist()
            fx, fy, cx, cy = Kl[0][0], Kl[1][1], Kl[0][2], Kl[1][2]
            for k, dep in enumerate(bins.tolist()):
                for y in range(h):
                    for x in range(w):
                        P = [(x - cx) / fx * dep, (y - cy) / fy * dep, dep]
                        Q = [sum(Tl[r][j] * P[j] for j in range(3)) + Tl[r][3] for r in range(3)]
                        if Q[2] <= 1e-3:
                            expect[i, k, y, x] = True
                            continue
                        u = fx * Q[0] / Q[2] + cx
                        v = fy * Q[1] / Q[2] + cy
                        if res is not None:
                            u, v = u + res[i, 0, y, x].item(), v + res[i, 1, y, x].item()
                        outside = not (EDGE <= u <= w - 1 - EDGE and EDGE <= v <= h - 1 - EDGE)
                        border = not (EDGE <= x < w - EDGE and EDGE <= y < h - EDGE)
                        expect[i, k, y, x] = outside or border
        assert torch.equal(cv.missing, expect)
        assert expect[1, 0].all() and not expect[1, -1].all()  # behind-the-camera rule was exercised
        # missing entries hold the pixel's max observed cost
        obs_max = cv.cost.masked_fill(cv.missing, -1).amax(1, keepdim=True)
        some = ~cv.missing.all(1, keepdim=True)
        assert torch.equal(torch.where(cv.missing & some, cv.cost, 0), torch.where(cv.missing & some, obs_max, 0))


def test_fusion_each_case_of_eq7():
    D = 4
    g = torch.Generator().manual_seed(0)
    s_cost, d_cost = torch.rand(1, D, 1, 4, generator=g), torch.rand(1, D, 1, 4, generator=g)
    s_miss = torch.zeros(1, D, 1, 4, dtype=torch.bool)
    d_miss = torch.zeros_like(s_miss)
    s_miss[0, 1, 0, 0] = True  # pixel 0: static occluded, dynamic visible -> dynamic (1)
    d_miss[0, 2, 0, 1] = True  # pixel 1: dynamic occluded, static visible -> static (0)
    # pixel 2: both visible -> min (2)
    s_miss[0, 0, 0, 3] = d_miss[0, 3, 0, 3] = True  # pixel 3: both occluded -> min (2)
    fused, choice = fuse_cost_volumes(CostVolume(s_cost, s_miss), CostVolume(d_cost, d_miss))
    assert choice[0, 0].tolist() == [1, 0, 2, 2]
    assert torch.equal(fused[..., 0], d_cost[..., 0])
    assert torch.equal(fused[..., 1], s_cost[..., 1])
    assert torch.equal(fused[..., 2:], torch.minimum(s_cost, d_cost)[..., 2:])
    assert not torch.equal(s_cost[..., 2:], d_cost[..., 2:])  # min really picked from both


# ----------------------------------------------------------------------------- reference loop
def _ref_ssim(x, y):
    """1 - SSIM (C x h x w -> h x w, mean over channels), 3 x 3 windows, reflection padding."""
    C1, C2 = 0.01 ** 2, 0.03 ** 2
    xp, yp = F.pad(x[None], (1, 1, 1, 1), mode="reflect"), F.pad(y[None], (1, 1, 1, 1), mode="reflect")
    pool = lambda t: F.avg_pool2d(t, 3, 1)  # noqa: E731
    mx, my = pool(xp), pool(yp)
    sx, sy, sxy = pool(xp * xp) - mx * mx, pool(yp * yp) - my * my, pool(xp * yp) - mx * my
    s = ((2 * mx * my + C1) * (2 * sxy + C2)) / ((mx * mx + my * my + C1) * (sx + sy + C2))
    return (1 - s).clamp(0, 2)[0].mean(0)


def reference_volume(cur, src, T, K, bins, flow, metric, alpha=0.4):
    b, c, h, w = cur.shape
    cost = torch.zeros(b, len(bins), h, w)
    missing = torch.zeros(b, len(bins), h, w, dtype=torch.bool)
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    for i in range(b):
        Kinv = torch.inverse(K[i])
        for k, dep in enumerate(bins.tolist()):
            P = (Kinv @ torch.stack([xs, ys, torch.ones_like(xs)]).reshape(3, -1)) * dep
            Q = K[i] @ (T[i, :3, :3] @ P + T[i, :3, 3:])
            z = Q[2].reshape(h, w)
            u = (Q[0].reshape(h, w) / z.clamp_min(1e-3))
            v = (Q[1].reshape(h, w) / z.clamp_min(1e-3))
            if flow is not None:
                u, v = u + flow[i, 0], v + flow[i, 1]
            grid = torch.stack([u / (w - 1) * 2 - 1, v / (h - 1) * 2 - 1], -1)[None]
            warped = F.grid_sample(src[i:i + 1], grid, align_corners=True)[0]
            l1 = (warped - cur[i]).abs().mean(0)
            dssim = _ref_ssim(warped, cur[i])
            cost[i, k] = {"l1": l1, "ssim": dssim, "photometric": alpha * dssim + (1 - alpha) * l1}[metric]
            missing[i, k] = (z <= 1e-3) | (u < 2) | (u > w - 3) | (v < 2) | (v > h - 3)
    missing[:, :, :EDGE] = missing[:, :, -EDGE:] = True
    missing[:, :, :, :EDGE] = missing[:, :, :, -EDGE:] = True
    mx = cost.masked_fill(missing, float("-inf")).amax(1, keepdim=True)
    mx = torch.where(torch.isinf(mx), torch.zeros_like(mx), mx)
    return torch.where(missing, mx, cost), missing


@pytest.mark.parametrize("metric", ["photometric", "l1", "ssim"])
def test_batched_equals_per_sample_per_bin_loop(metric):
    g = torch.Generator().manual_seed(0)
    b, c, h, w = 2, 5, 20, 36
    # per-pixel noise in [0, 1] (as RGB): large 3 x 3 variances, so float32 cancellation in
    # E[x^2] - E[x]^2 stays far below 1e-5 (over-smooth features reach ~1.5e-5 in either implementation)
    cur, src = torch.rand(b, c, h, w, generator=g), torch.rand(b, c, h, w, generator=g)
    K = K_of(h, w, b)
    T = torch.eye(4).repeat(b, 1, 1)
    T[0, :3, 3] = torch.tensor([0.3, 0.0, -0.4])
    a = 0.05
    T[1, :3, :3] = torch.tensor([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])
    T[1, :3, 3] = torch.tensor([-0.2, 0.05, 0.3])
    bins = depth_bins(1.0, 20.0, 16)
    flow = torch.randn(b, 2, h, w, generator=g)
    for res in (None, flow):
        got = build_cost_volume(cur, src, T, K, bins, residual_flow=res, metric=metric, chunk=5)
        ref_cost, ref_missing = reference_volume(cur, src, T, K, bins, res, metric)
        assert torch.equal(got.missing, ref_missing)
        inner = (slice(None), slice(None), slice(EDGE, -EDGE), slice(EDGE, -EDGE))
        err = (got.cost[inner] - ref_cost[inner]).abs().max().item()
        assert err <= 1e-5, f"{metric}, flow={res is not None}: max abs difference {err:.2e}"
        assert (~ref_missing[inner]).float().mean() > 0.5  # most entries were really compared


def test_shared_volumes_equal_separate_calls():
    g = torch.Generator().manual_seed(3)
    cur, src = torch.rand(2, 4, 12, 20, generator=g), torch.rand(2, 4, 12, 20, generator=g)
    T, K, bins = lateral_pose(0.3).repeat(2, 1, 1), K_of(12, 20, 2), depth_bins(1, 10, 8)
    flow = torch.randn(2, 2, 12, 20, generator=g)
    s, d = build_cost_volumes(cur, src, T, K, bins, [None, flow])
    assert torch.equal(s.cost, build_cost_volume(cur, src, T, K, bins).cost)
    assert torch.equal(d.cost, build_cost_volume(cur, src, T, K, bins, residual_flow=flow).cost)


@pytest.mark.parametrize("recompute", [True, False])
def test_gradient_equals_reference_loop(recompute, monkeypatch):
    # large volumes recompute each chunk in backward (checkpointing), small ones keep the chunk
    # intermediates: either way the gradient must be the plain one
    import dsdepth.model.cost_volume as cv
    monkeypatch.setattr(cv, "RECOMPUTE_ABOVE", 0 if recompute else 2 ** 40)
    g = torch.Generator().manual_seed(4)
    cur = torch.rand(2, 4, 12, 20, generator=g).requires_grad_()
    src = torch.rand(2, 4, 12, 20, generator=g)
    T, K, bins = lateral_pose(0.3).repeat(2, 1, 1), K_of(12, 20, 2), depth_bins(1, 10, 8)
    T[:, 1, 3], T[:, 2, 3] = 0.02, -0.1  # no hypothesis exactly on the 2-px line (a pure sideways step puts rows there)
    weights = torch.rand(2, 8, 12, 20, generator=g)
    (build_cost_volume(cur, src, T, K, bins, chunk=3).cost * weights).sum().backward()
    got, cur.grad = cur.grad, None
    (reference_volume(cur, src, T, K, bins, None, "photometric")[0] * weights).sum().backward()
    assert got.abs().sum() > 0
    assert (got - cur.grad).abs().max() <= 1e-5


def test_depth_bins_and_matching_probability():
    lin = depth_bins(0.5, 20.0, 9)
    assert lin[0].item() == pytest.approx(0.5) and lin[-1].item() == pytest.approx(20.0)
    assert torch.allclose(lin.diff(), torch.full((8,), 19.5 / 8))
    inv = depth_bins(0.5, 20.0, 9, "inverse")
    assert inv[0].item() == pytest.approx(0.5) and inv[-1].item() == pytest.approx(20.0)
    assert torch.allclose((1 / inv).diff(), torch.full((8,), (1 / 20 - 1 / 0.5) / 8))
    with pytest.raises(ValueError, match="min_depth"):
        depth_bins(5.0, 1.0, 4)
    geo = depth_bins(0.5, 20.0, 9, "log")
    assert geo[0].item() == pytest.approx(0.5) and geo[-1].item() == pytest.approx(20.0)
    assert torch.allclose(geo[1:] / geo[:-1], torch.full((8,), 40.0 ** (1 / 8)))
    with pytest.raises(ValueError, match="spacing"):
        depth_bins(1.0, 5.0, 4, "cubic")
    cost = torch.rand(2, 9, 5, 6) * 3
    p = matching_probability(cost)
    assert torch.allclose(p.sum(1), torch.ones(2, 5, 6), atol=1e-6)
    assert torch.equal(p.argmax(1), cost.argmin(1))


def test_bad_input_names_the_problem():
    f = torch.rand(1, 3, 10, 12)
    T, K, bins = lateral_pose(0.1), K_of(10, 12), depth_bins(1, 5, 4)
    with pytest.raises(ValueError, match="metric"):
        build_cost_volume(f, f, T, K, bins, metric="ncc")
    with pytest.raises(ValueError, match="src_feats"):
        build_cost_volume(f, f[:, :2], T, K, bins)
    with pytest.raises(ValueError, match="residual_flow"):
        build_cost_volume(f, f, T, K, bins, residual_flow=torch.zeros(1, 2, 5, 6))
