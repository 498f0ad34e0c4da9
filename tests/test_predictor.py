"""Predictor and `dsviz infer`: shapes at the input resolution, a known pose, one-line errors."""
import subprocess
import sys

import numpy as np
import pytest
import torch

from dsdepth.checkpoint import save_weights_folder
from dsdepth.config import get_preset
from dsdepth.model.model import DSDepth
from dsdepth.model.outputs import DIAGNOSTIC_FIELDS, Diagnostics
from dsdepth.predictor import Predictor


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    d = tmp_path_factory.mktemp("w") / "tiny"
    torch.manual_seed(0)
    save_weights_folder(DSDepth(get_preset("tiny").model), d, get_preset("tiny"))
    return d


@pytest.fixture(scope="module")
def predictor(weights):
    return Predictor.from_pretrained(weights)


def frames(w=200, h=80, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    return a, np.roll(a, 2, axis=1)


def test_predict_shapes_at_input_resolution(predictor):
    prev, cur = frames()
    p = predictor.predict(prev, cur)
    assert p.depth.shape == (80, 200) and p.mono_depth.shape == (80, 200)
    m = get_preset("tiny").model
    assert p.network_size == (m.width, m.height) and p.input_size == (200, 80)
    assert any("resized" in n for n in p.notes)
    assert p.diagnostics.cost_static.shape == (1, m.num_depth_bins, m.height // 4, m.width // 4)
    assert np.isfinite(p.depth).all() and (p.depth > 0).all()
    # the default K is the model's normalised one, scaled to the network resolution
    fx, fy, cx, cy = get_preset("tiny").model.default_intrinsics
    assert p.K[0, 0] == pytest.approx(fx * m.width) and p.K[1, 2] == pytest.approx(cy * m.height)
    assert p.diagnostics.gt_depth is None and p.diagnostics.cost_oracle is None  # no truth given, none made up


def test_known_pose_replaces_pose_net(predictor):
    prev, cur = frames()
    T = np.eye(4)
    T[0, 3] = -0.54
    p = predictor.predict(prev, cur, pose=T)
    assert np.allclose(p.diagnostics.pose[0].numpy(), T, atol=1e-6)
    q = predictor.predict(prev, cur)
    assert not np.allclose(q.diagnostics.pose[0].numpy(), T, atol=1e-3)


@pytest.mark.parametrize("bad, msg", [
    (lambda a, b: (a, b[:, :-10]), "differ in size"),
    (lambda a, b: (a[:40, :40], b[:40, :40]), "at least 64"),
    (lambda a, b: (None, b), "missing"),
    (lambda a, b: (a[:, :, :2], b), "H x W x 3"),
])
def test_bad_frames_one_line(predictor, bad, msg):
    prev, cur = bad(*frames())
    with pytest.raises(ValueError) as e:
        predictor.predict(prev, cur)
    assert msg in str(e.value) and "\n" not in str(e.value)


def test_grayscale_and_rgba_accepted(predictor):
    # a grayscale frame is the RGB frame with that value in all three channels; RGBA drops its alpha:
    # the same depth and the same frames inside the model (the untrained model's depth alone barely
    # depends on the previous frame, its source frame does)
    prev, cur = frames()
    gray = prev[..., 0]
    seen = lambda p: (p.depth, p.diagnostics.color_source.numpy(), p.diagnostics.color.numpy())
    rgb = seen(predictor.predict(prev, cur))
    as_rgb = seen(predictor.predict(np.repeat(gray[..., None], 3, 2), cur))
    for g in (gray, gray[..., None]):  # H x W and H x W x 1
        for a, b in zip(seen(predictor.predict(g, cur)), as_rgb):
            np.testing.assert_array_equal(a, b)
    assert np.abs(as_rgb[1] - rgb[1]).max() > 0.1  # the grey frame is a different input
    src = as_rgb[1][0]
    np.testing.assert_array_equal(src[0], src[1])
    np.testing.assert_array_equal(src[0], src[2])
    alpha = np.random.default_rng(1).integers(0, 255, prev.shape[:2] + (1,), dtype=np.uint8)
    for a, b in zip(seen(predictor.predict(np.dstack([prev, alpha]), np.dstack([cur, alpha]))), rgb):
        np.testing.assert_array_equal(a, b)


def test_nonsense_intrinsics(predictor):
    prev, cur = frames()
    for K, msg in ((np.diag([-5.0, 5.0, 1.0]), "positive"), (np.array([[100, 0, 1e5], [0, 100, 40], [0, 0, 1.0]]), "outside")):
        with pytest.raises(ValueError) as e:
            predictor.predict(prev, cur, K=K)
        assert msg in str(e.value)


def test_infer_cli_writes_every_diagnostic(weights, tmp_path):
    import cv2

    prev, cur = frames(256, 96)
    cv2.imwrite(str(tmp_path / "a.png"), prev)
    cv2.imwrite(str(tmp_path / "b.png"), cur)
    out = tmp_path / "p.npz"
    r = subprocess.run([sys.executable, "-m", "dsviz.cli", "infer", "--weights", str(weights), "--prev", str(tmp_path / "a.png"),
                        "--cur", str(tmp_path / "b.png"), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    z = np.load(out)
    # ground truth and the oracle volume (built from the true pose) exist only where the data has them
    missing = [f for f in DIAGNOSTIC_FIELDS if not f.startswith("gt_") and "oracle" not in f and f not in z]
    assert not missing
    assert z["depth_full"].shape == (96, 256)
    Diagnostics.from_numpy(z)  # readable back as the viewers' contract
    r = subprocess.run([sys.executable, "-m", "dsviz.cli", "infer", "--weights", str(weights), "--prev", str(tmp_path / "nope.png"),
                        "--cur", str(tmp_path / "b.png")], capture_output=True, text=True)
    assert r.returncode == 2 and "nope.png" in r.stderr and "Traceback" not in r.stderr


def test_ground_truth_reaches_the_diagnostics_at_the_network_size(predictor):
    """Known values through `ground_truth=`: each network pixel reads the given pixel on its ray (nearest,
    the pixel-centre rule), the flow is rescaled to network pixels, the true pose is kept and the model builds
    the oracle volume from it; a wrong shape or key is one line."""
    w, h = 200, 80
    W, H = predictor.network_size
    prev, cur = frames(w, h)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    gt = {"depth": 5.0 + xx / 10 + yy / 100, "dynamic_mask": xx > 150, "occlusion": (yy < 10).astype(np.uint8),
          "flow": np.stack([xx / 20, -yy / 40], -1), "pose": np.array([[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, -1.2],
                                                                      [0, 0, 0, 1.0]])}
    d = predictor.predict(prev, cur, ground_truth=gt).diagnostics
    # named here, not the predictor's helper: the pixel-centre rule, (x + 0.5) w / W - 0.5, rounded
    X = np.clip(np.round((np.arange(W) + 0.5) * w / W - 0.5).astype(int), 0, w - 1)
    Y = np.clip(np.round((np.arange(H) + 0.5) * h / H - 0.5).astype(int), 0, h - 1)
    gx, gy = np.meshgrid(X, Y)
    np.testing.assert_allclose(d.gt_depth[0, 0].numpy(), 5.0 + gx / 10 + gy / 100, rtol=1e-6)
    np.testing.assert_array_equal(d.gt_dynamic_mask[0, 0].numpy(), (gx > 150).astype(np.float32))
    np.testing.assert_array_equal(d.gt_occlusion[0, 0].numpy(), (gy < 10).astype(np.float32))
    np.testing.assert_allclose(d.gt_flow[0, 0].numpy(), gx / 20 * W / w, rtol=1e-6)
    np.testing.assert_allclose(d.gt_flow[0, 1].numpy(), -gy / 40 * H / h, rtol=1e-6)
    np.testing.assert_allclose(d.gt_pose[0].numpy(), gt["pose"], atol=1e-7)
    D = predictor.model.cfg.num_depth_bins
    assert d.cost_oracle.shape == (1, D, H // 4, W // 4) and d.lowest_cost_depth_oracle.shape == (1, H // 4, W // 4)
    plain = predictor.predict(prev, cur)
    np.testing.assert_array_equal(plain.depth, predictor.predict(prev, cur, ground_truth=gt).depth)  # describes only
    for bad, msg in (({"depth": np.ones((10, 10))}, "must be 80 x 200"), ({"flow": np.ones((h, w))}, "x 2"),
                     ({"deph": np.ones((h, w))}, "unknown ground-truth"), ({"pose": np.eye(3)}, "4x4")):
        with pytest.raises(ValueError) as e:
            predictor.predict(prev, cur, ground_truth=bad)
        assert msg in str(e.value) and "\n" not in str(e.value)
