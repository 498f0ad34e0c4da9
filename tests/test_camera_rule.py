"""One camera rule: K follows a bilinear/area resize by the pixel-centre rule (c + 0.5) s - 0.5 and a
subsampling by c s (`dsdepth.model.geometry.resize_intrinsics`); a principal point outside the frame is
valid; the oracle volume of one scene rendered at two sizes finds the same depths."""
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dsdepth.model.geometry import resize_intrinsics
from dsdepth.predictor import check_intrinsics, motion_warnings, read_K_file

K = np.array([[100.0, 0.0, 50.0], [0.0, 90.0, 40.0], [0.0, 0.0, 1.0]])


def test_resize_intrinsics_values():
    # 1/4: f * 0.25; c' = (c + 0.5) * 0.25 - 0.5 (hand-computed: 50.5 / 4 - 0.5 = 12.125, 40.5 / 4 - 0.5 = 9.625); subsample: c * 0.25
    np.testing.assert_allclose(resize_intrinsics(K, 0.25), [[25, 0, 12.125], [0, 22.5, 9.625], [0, 0, 1]])
    np.testing.assert_allclose(resize_intrinsics(K, 0.25, subsample=True), [[25, 0, 12.5], [0, 22.5, 10], [0, 0, 1]])
    # sx, sy apart; a 4x4 keeps its shape and its last row/column; a torch batch stays a torch batch
    np.testing.assert_allclose(resize_intrinsics(K, 2.0, 0.5)[:2], [[200, 0, 100.5], [0, 45, 19.75]])
    K4 = np.eye(4)
    K4[:3, :3] = K
    out4 = resize_intrinsics(K4, 0.5)
    assert out4.shape == (4, 4) and out4[3, 3] == 1 and out4[0, 3] == 0
    np.testing.assert_allclose(out4[:3, :3], resize_intrinsics(K, 0.5))
    Kt = torch.tensor(np.stack([K, 2 * K])).float()
    Kt[1, 2, 2] = 1
    out = resize_intrinsics(Kt, 0.5)
    assert isinstance(out, torch.Tensor) and out.shape == (2, 3, 3)
    assert out[1, 0, 2].item() == pytest.approx((100 + 0.5) * 0.5 - 0.5)
    assert Kt[0, 0, 2].item() == 50  # the input is not modified
    np.testing.assert_allclose(resize_intrinsics(resize_intrinsics(K, 0.25), 4.0), K, atol=1e-12)  # round trip


def _blob(w, h, x, y, sigma):
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    return np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma ** 2))


def _centroid(img):
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]].astype(np.float64)
    return (img * xx).sum() / img.sum(), (img * yy).sum() / img.sum()


@pytest.mark.parametrize("mode", ["area", "bilinear"])
def test_the_resized_K_projects_where_the_resized_image_shows_the_point(mode):
    """A 3-D point drawn as a blob at its projection in a 320 x 240 frame: after an area (or antialiased
    bilinear) resize to 80 x 60, the blob's centroid is where the resized K projects the point, to 0.02 px.
    Plain c * s misses it by 0.375 px."""
    X = np.array([0.7, -0.4, 5.0])
    u = K @ X / X[2]
    img = torch.from_numpy(_blob(320, 240, u[0], u[1], 6.0))[None, None]
    small = (F.interpolate(img, size=(60, 80), mode="area") if mode == "area" else
             F.interpolate(img, size=(60, 80), mode="bilinear", align_corners=False, antialias=True))[0, 0].numpy()
    cx, cy = _centroid(small)
    for Ks, tol in ((resize_intrinsics(K, 0.25), 0.02), (resize_intrinsics(K, 0.25, subsample=True), None)):
        p = Ks @ X / X[2]
        err = np.hypot(p[0] - cx, p[1] - cy)
        if tol:
            assert err < tol
        else:
            assert err > 0.3  # the subsampling rule is wrong for a resize: the test can tell the two apart


def test_principal_point_outside_the_frame_is_valid():
    # a 256 px window of a 1280 px sensor left of its principal point: cx = -112
    Kw = np.array([[742.4, 0, -112.0], [0, 742.4, 32.0], [0, 0, 1]])
    np.testing.assert_array_equal(check_intrinsics(Kw, 256, 96), Kw)
    right = Kw.copy()
    right[0, 2] = 512.0  # beyond the right edge (scene1-like windows) too
    np.testing.assert_array_equal(check_intrinsics(right, 256, 96), right)
    for bad, msg in ((np.diag([0.0, 742.4, 1.0]), "positive focal"), (np.full((3, 3), np.nan), "finite"),
                     (np.array([[742.4, 0, 1e6], [0, 742.4, 32], [0, 0, 1]]), "frame sizes outside")):
        with pytest.raises(ValueError, match=msg):
            check_intrinsics(bad, 256, 96)


def test_K_file_errors_name_the_file(tmp_path):
    p = tmp_path / "K.txt"
    p.write_text("1 2 3\n")
    with pytest.raises(ValueError, match="K.txt: expected a 3x3"):
        read_K_file(p, 256, 96)
    np.savetxt(p, [[742.4, 0, 264], [0, 742.4, 48], [0, 0, 1]])
    assert read_K_file(p, 256, 96)[0, 2] == 264


def test_no_motion_warning():
    g = np.random.default_rng(0).integers(0, 255, (96, 256, 3), dtype=np.uint8)
    assert motion_warnings(g, g) == ["no motion between the frames: the cost volumes see no parallax (the two frames are identical)"]
    black = np.zeros_like(g)
    assert motion_warnings(black, black)[0].startswith("no motion between the frames: the cost volumes see no parallax")
    assert "blank" in motion_warnings(black, g)[0]
    assert motion_warnings(g, np.roll(g, 3, axis=1)) == []


def test_oracle_lowest_cost_depth_agrees_across_render_sizes():
    """One synthetic scene rendered at 256 x 96 and at 512 x 192 (each with its own K), its oracle volume
    on the same 64 x 24 grid (area resize by 4 and by 8, K by `resize_intrinsics`): where the truth is
    static, visible and in the bins' range, both lowest-cost depths sit near the true depth's bin and
    agree with each other. (Measured: 0.50 / 0.51 of the cells within one bin of the truth, 0.64 within
    one bin of each other; with K scaled 2x too far both fall to 0.01 of the truth.) Half a pixel of
    principal point barely moves this oracle under forward motion: `test_the_resized_K_projects_...`
    pins the rule itself."""
    from dsdepth.data.synthetic import SequenceRenderer, relative_pose, sequence_seed
    from dsdepth.model.cost_volume import depth_bins
    from dsdepth.model.oracle import oracle_cost_volume, truth_on_grid

    bins = depth_bins(1.0, 80.0, 32).float()
    grid = (24, 64)
    lowest, valid, true_bin = [], [], []
    for size in ((256, 96), (512, 192)):
        seq = SequenceRenderer(sequence_seed(12, "test", 0), size, 6, cache_dir=None)
        cur, prev = seq.frame(5), seq.frame(4)
        t = lambda a: torch.from_numpy(np.ascontiguousarray(a)).permute(2, 0, 1).float().div(255)[None]
        T = torch.from_numpy(relative_pose(seq.pose(5), seq.pose(4))).float()[None]
        v = oracle_cost_volume(t(cur["rgb"]), t(prev["rgb"]), T, torch.from_numpy(seq.K).float()[None], bins, grid)
        lowest.append(v.cost.argmin(1)[0])
        ok = (cur["depth"] > bins[0].item()) & (cur["depth"] < bins[-1].item())
        ok &= ~seq.dynamic_mask(cur["obj_id"]) & ~cur["occlusion"]
        d, okg = truth_on_grid(torch.from_numpy(cur["depth"].astype(np.float32))[None, None],
                               torch.from_numpy(ok)[None, None], grid)
        valid.append(okg[0] & ~v.occlusion[0])
        true_bin.append((d[0][..., None] - bins).abs().argmin(-1))
    both = valid[0] & valid[1]
    assert both.sum() > 500
    near = lambda a, b: ((a - b).abs() <= 1)[both].float().mean().item()
    truth = [near(lowest[i], true_bin[i]) for i in range(2)]
    agree = near(lowest[0], lowest[1])
    print(f"oracle argmin within 1 bin: of the truth {truth[0]:.3f} (256x96), {truth[1]:.3f} (512x192); "
          f"of each other {agree:.3f}, {int(both.sum())} cells")
    assert min(truth) > 0.4 and abs(truth[0] - truth[1]) < 0.1 and agree > 0.55
