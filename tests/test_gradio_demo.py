"""The Gradio page through gradio_client against the launched app: an example pair returns every
output at the right size, with its ground truth (the oracle volume, the diagnostic numbers of the
pair by value), each bad input returns its message and the next good request still works, a click
gives the curve, an upload says it has no ground truth, and every file lives in the app's temporary
folder."""
import os
import socket
from pathlib import Path

import numpy as np
import pytest

import gradio  # noqa: F401,E402  (hard/dev dependencies: an import error fails, never skips)
import gradio_client  # noqa: E402
from PIL import Image  # noqa: E402

from dsviz import products as P  # noqa: E402
from dsviz.gradio import io  # noqa: E402
from tests.fixtures import distinct_diagnostics, expected_cells, known_curve, shown_numbers  # noqa: E402

EX = io.EXAMPLES_DIR / "scene0"
EX_WH = Image.open(EX / "cur.png").size  # (W, H): the shipped checkpoint's size (test_examples_carry_...)
MODEL_VOLUMES = ("static", "dynamic", "fused")  # named here, not taken from the palette
ORACLE_LABEL = "oracle (RGB, true motion)"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    import torch

    from dsdepth.checkpoint import save_weights_folder
    from dsdepth.config import get_preset
    from dsdepth.model.model import DSDepth
    from dsviz.gradio.page import DemoApp

    threads = torch.get_num_threads()
    torch.manual_seed(0)
    cfg = get_preset("tiny")
    cfg.model.pretrained = False
    weights = save_weights_folder(DSDepth(cfg.model), tmp_path_factory.mktemp("w") / "tiny", cfg)
    app = DemoApp(str(weights), threads=1, warm_up=1)
    app.build()
    port = free_port()
    app.launch(port=port, prevent_thread_lock=True, quiet=True)
    client = gradio_client.Client(f"http://127.0.0.1:{port}/", verbose=False, download_files=False)
    yield app, client
    root = app.workspace.root
    app.close()
    torch.set_num_threads(threads)
    assert not root.exists(), "the app's temporary folder outlived close()"


def K_fields():
    K = np.loadtxt(EX / "K.txt")
    return [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]


def run(client, prev, cur, K=(None,) * 4, t=(None,) * 3):
    f = gradio_client.handle_file
    return client.predict(f(str(prev)) if prev else None, f(str(cur)) if cur else None, *K, *t, api_name="/run")


def as_dict(result):
    from dsviz.gradio.page import OUTPUT_KEYS

    assert len(result) == len(OUTPUT_KEYS) + 2  # + the x, y fields of the default probe
    return dict(zip(OUTPUT_KEYS, result))


def path_of(v) -> Path:
    if isinstance(v, dict) and v.get("__type__") == "update":  # a component returned with visible=...
        v = v["value"]
    return Path(v["path"] if isinstance(v, dict) else v)


def plot_series(v):
    """A gr.Plot output as the client gets it ({"type": "plotly", "plot": JSON}) -> trace name -> x, y."""
    import json

    assert isinstance(v, dict) and v.get("type") == "plotly", v
    return P.figure_series(json.loads(v["plot"]))


def size_of(v):
    with Image.open(path_of(v)) as im:
        return im.size


def update_of(v):
    """(value, label) of a slot returned as a component update (the oracle's)."""
    assert isinstance(v, dict) and v.get("__type__") == "update", v
    return v.get("value"), v.get("label")


def check_good(app, result, wh=EX_WH, truth=False):
    """Every output at its size; with truth (a shipped example): the oracle's map and curve, and the
    diagnostic numbers equal to diagnostic_metrics of the Diagnostics the page wrote (its .npz);
    truth="depth" (an example's current frame after another frame): the true depth alone."""
    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics
    from dsdepth.model.outputs import Diagnostics

    out = as_dict(result)
    W, H = app.predictor.network_size
    for k in ("depth", "mono_depth", "probe"):
        assert size_of(out[k]) == wh, k
    for k in ("lowest_cost_depth_static", "lowest_cost_depth_dynamic", "lowest_cost_depth_fused", "residual_flow",
              "consistency_mask", "occlusion_static", "occlusion_dynamic", "fusion_choice", "warped_static",
              "warped_dynamic", "photometric_error_static", "photometric_error_dynamic"):
        assert size_of(out[k]) == (W, H), k
    series = plot_series(out["curve"])
    assert {P.VOLUME_LABELS[v] for v in MODEL_VOLUMES} <= set(series)
    assert (ORACLE_LABEL in series) == (truth is True)
    value, label = update_of(out["lowest_cost_depth_oracle"])
    z = np.load(path_of(out["npz"]))
    if truth == "depth":
        assert value is None and label.endswith("no ground truth (gt_dynamic_mask, gt_flow, gt_occlusion, gt_pose "
                                                "missing)") and "gt_pose missing" in out["metrics"]
        assert "gt_depth" in z.files and "cost_oracle" not in z.files
    elif truth:
        assert size_of(value) == (W, H) and "no ground truth" not in label
        assert z["cost_oracle"].shape == z["cost_static"].shape
        want = diagnostic_metrics(Diagnostics.from_numpy(z))
        assert shown_numbers(out["metrics"]) == expected_cells(want)
    else:
        assert value is None and "no ground truth for an uploaded pair" in label
        assert "_no ground truth for an uploaded pair" in out["metrics"] and "|" not in out["metrics"]
        assert "cost_oracle" not in z.files and "gt_depth" not in z.files
    assert z["cost_static"].shape[1:] == (app.predictor.model.cfg.num_depth_bins, H // 4, W // 4)
    assert z["depth_full"].shape == wh[::-1]
    assert path_of(out["cloud_glb"]).read_bytes()[:4] == b"glTF"
    assert path_of(out["ply"]).read_bytes().startswith(b"ply\nformat binary_little_endian")
    root = str(app.workspace.root)
    for k in ("depth", "cloud_glb", "npz", "ply"):  # nothing outside the app's temporary folder
        assert str(path_of(out[k])).startswith(root), (k, out[k])
    return out


def check_recording(app, client, out):
    """The .rrd the page writes on demand (rerun-sdk is a hard dependency: never skipped) holds this
    request's prediction: the depths and the oracle's lowest-cost depth of the page's own .npz."""
    from dsdepth.model.outputs import Diagnostics
    from dsviz.rerun.observer import log_prediction
    from tests.rrd_values import last, read_values

    assert app.log_rerun is log_prediction  # the page found Rerun; a None here is the silent skip
    rrd = path_of(client.predict(api_name="/rrd"))
    assert str(rrd).startswith(str(app.workspace.root))
    s = P.sample_of(Diagnostics.from_numpy(np.load(path_of(out["npz"]))), 0)
    vals = read_values(rrd)
    cam = "/world/s0/camera"
    for k in ("depth", "mono_depth", "gt_depth"):  # float16 in the recording
        np.testing.assert_allclose(last(vals, f"{cam}/{k}", "DepthImage:buffer").astype(np.float32), s[k],
                                   rtol=1e-3, err_msg=k)
    np.testing.assert_array_equal(last(vals, "/s0/volumes/oracle/lowest_cost_depth_oracle", "DepthImage:buffer"),
                                  s["lowest_cost_depth_oracle"])


def expect_error(client, match, *args, **kw):
    """The page's gr.Error for bad input, as gradio_client raises it: an AppError with the one-line message."""
    with pytest.raises(gradio_client.exceptions.AppError) as e:
        run(client, *args, **kw)
    assert match in str(e.value) and "Traceback" not in str(e.value), str(e.value)


def test_example_pair_every_output_and_click(served):
    app, client = served
    out = check_good(app, run(client, EX / "prev.png", EX / "cur.png", K_fields()), truth=True)
    assert "ground truth known (example: depth, dynamic_mask, flow, occlusion, pose)" in out["status"]
    assert "pose net" in out["status"]
    curve, probe = client.predict(100, 50, api_name="/curve")
    assert set(P.VOLUME_LABELS.values()) <= set(plot_series(curve)) and size_of(probe) == EX_WH
    with pytest.raises(gradio_client.exceptions.AppError, match="outside"):
        client.predict(5000, 1, api_name="/curve")
    check_recording(app, client, out)
    # known motion instead of the pose net
    out = check_good(app, run(client, EX / "prev.png", EX / "cur.png", K_fields(), (0.0, 0.0, 1.16)), truth=True)
    assert "given translation" in out["status"]
    other = io.EXAMPLES_DIR / "scene1" / "prev.png"  # the example's current frame after another frame: depth only
    out = as_dict(run(client, other, EX / "cur.png", K_fields()))
    assert "ground truth known (example: depth)" in out["status"] and "gt_flow" in out["metrics"]
    assert ORACLE_LABEL not in plot_series(out["curve"]) and "gt_pose" in update_of(out["lowest_cost_depth_oracle"])[1]


def test_bad_inputs_answer_and_server_keeps_serving(served, tmp_path):
    app, client = served
    rgb = np.asarray(Image.open(EX / "cur.png"))
    txt = tmp_path / "notes.png"
    txt.write_text("this is not an image")
    broken = tmp_path / "broken.png"
    broken.write_bytes((EX / "cur.png").read_bytes()[:3000])
    small = tmp_path / "small.png"
    Image.fromarray(rgb[:40, :60]).save(small)
    other = tmp_path / "other.png"
    Image.fromarray(rgb[:64, :128]).save(other)
    expect_error(client, "not an image", txt, EX / "cur.png")
    expect_error(client, "corrupt or truncated", EX / "prev.png", broken)
    expect_error(client, "at least 64 px", small, small)
    expect_error(client, "differ in size", EX / "prev.png", other)
    expect_error(client, "previous frame is missing", None, EX / "cur.png")
    expect_error(client, "both frames are missing", None, None)
    expect_error(client, "positive focal", EX / "prev.png", EX / "cur.png", (-5, 300, 320, 96))
    expect_error(client, f"outside the {EX_WH[0]}x{EX_WH[1]}", EX / "prev.png", EX / "cur.png",
                 (371, 371, 1e5, 96))  # beyond the bound
    expect_error(client, "all four", EX / "prev.png", EX / "cur.png", (371, None, None, None))
    expect_error(client, "translation is zero", EX / "prev.png", EX / "cur.png", t=(0, 0, 0))
    big = tmp_path / "big.png"
    big.write_bytes(os.urandom(11 * 1024 * 1024))  # over the upload limit: refused before our code runs
    # gradio_client checks the launch's max_file_size (10 MiB) before it uploads anything
    with pytest.raises(ValueError, match=f"big.png exceeds the maximum file size of {10 * 1024 * 1024} bytes"):
        run(client, big, EX / "cur.png")
    check_good(app, run(client, EX / "prev.png", EX / "cur.png"), truth=True)  # still serving


def test_conversions_warn_and_large_frames_are_downscaled(served, tmp_path):
    app, client = served
    rgb = np.asarray(Image.open(EX / "cur.png"))
    gray, rgba = tmp_path / "gray.png", tmp_path / "rgba.png"
    Image.fromarray(rgb).convert("L").save(gray)
    Image.fromarray(rgb).convert("RGBA").save(rgba)
    out = check_good(app, run(client, gray, rgba), truth="depth")  # the RGBA frame is the example's, once converted
    assert "previous frame is grayscale" in out["status"] and "current frame has an alpha channel" in out["status"]
    prev_big, cur_big = tmp_path / "pb.png", tmp_path / "cb.png"
    for src, dst in ((EX / "prev.png", prev_big), (EX / "cur.png", cur_big)):
        Image.open(src).resize((1600, 480)).save(dst)
    out = check_good(app, run(client, prev_big, cur_big), wh=(1280, 384))
    assert "downscaled from 1600x480 to 1280x384" in out["status"]


def test_parsers_without_a_server():
    assert io.parse_intrinsics(None, "", None, float("nan"), 640, 192) is None
    K = io.parse_intrinsics(300, 300, 320, 96, 640, 192)
    assert K[0, 0] == 300 and K[1, 2] == 96
    with pytest.raises(ValueError, match="numbers"):
        io.parse_intrinsics("a", 1, 1, 1, 640, 192)
    T = io.parse_translation(0.54, None, None)
    assert T[0, 3] == 0.54 and T[2, 3] == 0 and np.allclose(T[:3, :3], np.eye(3))
    assert io.parse_translation(None, None, None) is None
    with pytest.raises(ValueError, match="implausible"):
        io.parse_translation(1e4, 0, 0)
    with pytest.raises(ValueError, match="missing"):
        io.read_image(None, io.CUR)


# ------------------------------------------------------------------------------ shown = products, by value
def fake_prediction(size=(128, 64)):
    """A Prediction of the all-fields-different fixture (network 64 x 32), frames of `size`."""
    import cv2

    from dsdepth.predictor import Prediction

    d = distinct_diagnostics(B=1)
    w, h = size
    full = lambda a: cv2.resize(a[0, 0].numpy(), (w, h), interpolation=cv2.INTER_NEAREST)
    return Prediction(full(d.depth), full(d.mono_depth), d, d.K[0].numpy(), (w, h), (64, 32), [])


def expected_images(s, pred):
    """Every image slot of the page, from the RIGHT field of the fixture (named here, not taken
    from the page's own table)."""
    H, W = s["depth"].shape
    up = lambda a: P.resize_nearest(a, (H, W))
    frame = P.rgb_u8(s["color"])
    rng = P.depth_range(s["depth"], s["mono_depth"])
    erng = P.error_range(s["photometric_error_static"], s["photometric_error_dynamic"])
    out = {"depth": P.colorize_depth(pred.depth, rng), "mono_depth": P.colorize_depth(pred.mono_depth, rng),
           "residual_flow": P.flow_colors(s["residual_flow"]),
           "consistency_mask": P.consistency_colors(frame, s["consistency_mask"]),
           "fusion_choice": up(P.fusion_choice_colors(s["fusion_choice"]))}
    for v in MODEL_VOLUMES + (("oracle",) if "cost_oracle" in s else ()):
        out[f"lowest_cost_depth_{v}"] = up(P.colorize_depth(s[f"lowest_cost_depth_{v}"], P.bins_range(s["depth_bins"])))
    for v in ("static", "dynamic"):
        out[f"occlusion_{v}"] = P.overlay(frame, s[f"occlusion_{v}"], P.OCCLUSION_COLOR)
        out[f"warped_{v}"] = P.rgb_u8(s[f"warped_{v}"])
        out[f"photometric_error_{v}"] = P.colorize_scalar(s[f"photometric_error_{v}"], erng)
    return out


def check_curves(series, s, x, y):
    """The plotted curves at network pixel (x, y) are each volume's own matching probability."""
    j, i = P.cell_of(s, x, y)
    assert (ORACLE_LABEL in series) == ("cost_oracle" in s)
    for v in MODEL_VOLUMES + (("oracle",) if "cost_oracle" in s else ()):
        got = series[P.VOLUME_LABELS[v]]
        np.testing.assert_allclose(got["x"], s["depth_bins"], rtol=1e-6)
        np.testing.assert_allclose(got["y"], known_curve(v, i, j), atol=1e-5, err_msg=v)
    for k in ("depth", "mono_depth"):
        name = next(n for n in series if n.startswith(P.MARKS[k][0] + " "))
        np.testing.assert_allclose(series[name]["x"], [s[k][y, x]] * 2, rtol=1e-6)


@pytest.fixture
def fake_pred(served, monkeypatch):
    """The fixture's prediction, with its ground truth, as if the frames were a shipped example."""
    app, client = served
    pred = fake_prediction()
    monkeypatch.setattr(app.predictor, "predict", lambda *a, **k: pred)
    monkeypatch.setattr(app.gt_index, "lookup", lambda prev, cur: {"depth": np.ones(cur.shape[:2], np.float32)})
    return app, client, pred


@pytest.fixture
def fake_upload(served, monkeypatch):
    """The fixture's prediction of an upload: no ground truth, so no oracle volume."""
    app, client = served
    pred = fake_prediction()
    pred.diagnostics = distinct_diagnostics(B=1, gt=False)
    monkeypatch.setattr(app.predictor, "predict", lambda *a, **k: pred)
    return app, client, pred


def test_analyse_shows_the_products_of_the_right_fields(fake_pred):
    app, _, pred = fake_pred
    frame = np.random.default_rng(0).integers(0, 255, (64, 128, 3), dtype=np.uint8)
    r = app.analyse(frame, frame)
    s = P.sample_of(pred.diagnostics, 0)
    want = expected_images(s, pred)
    for k, img in want.items():
        np.testing.assert_array_equal(r["images"][k], img, err_msg=k)
    x, y = r["probe_xy"]  # frame pixels: twice the network's here
    check_curves(P.figure_series(r["curve"]), s, x // 2, y // 2)
    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics

    assert shown_numbers(r["metrics_md"]) == expected_cells(diagnostic_metrics(pred.diagnostics))
    pts, cols = P.read_ply(r["files"]["ply"])
    cap = float(np.percentile(s["depth"], 97))
    pc = P.point_cloud(pred.depth, app.predictor.default_K(128, 64), frame, max_depth=cap)
    np.testing.assert_allclose(pts, pc["points"], atol=1e-5)
    np.testing.assert_array_equal(cols, pc["colors"])


def run_and_check_images(client, pred, tmp_path, seed):
    """Runs the page on a random frame pair through gradio_client and checks every PNG slot by value
    (lossless) against the products of the right field; returns (outputs by slot, x, y, sample 0)."""
    frame = tmp_path / "frame.png"
    Image.fromarray(np.random.default_rng(seed).integers(0, 255, (64, 128, 3), dtype=np.uint8)).save(frame)
    result = run(client, frame, frame)
    out, (x, y) = as_dict(result), result[-2:]
    s = P.sample_of(pred.diagnostics, 0)
    for k, img in expected_images(s, pred).items():
        np.testing.assert_array_equal(np.asarray(Image.open(path_of(out[k])).convert("RGB")), img, err_msg=k)
    return out, x, y, s


def test_page_serves_the_products_of_the_right_fields(fake_pred, tmp_path):
    """The same through the server and gradio_client: every PNG slot by value (lossless), the
    curve plot's data, and a click's curve."""
    app, client, pred = fake_pred
    out, x, y, s = run_and_check_images(client, pred, tmp_path, seed=0)
    check_curves(plot_series(out["curve"]), s, int(x) // 2, int(y) // 2)
    curve, _ = client.predict(90, 40, api_name="/curve")
    check_curves(plot_series(curve), s, 45, 20)
    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics

    assert shown_numbers(out["metrics"]) == expected_cells(diagnostic_metrics(pred.diagnostics))


def test_upload_without_truth_says_so_in_every_slot_that_needs_it(fake_upload, tmp_path):
    """No oracle map (an empty slot whose label says why), no oracle curve, and one line instead of the
    table -- never a blank; every other slot as with truth."""
    app, client, pred = fake_upload
    out, x, y, s = run_and_check_images(client, pred, tmp_path, seed=1)
    value, label = update_of(out["lowest_cost_depth_oracle"])
    assert value is None and label.endswith("no ground truth for an uploaded pair (only the shipped examples carry "
                                            "their truth)")
    assert out["metrics"].splitlines()[-1] == "_no ground truth for an uploaded pair (only the shipped examples " \
                                              "carry their truth)_"
    check_curves(plot_series(out["curve"]), s, int(x) // 2, int(y) // 2)
    frame = np.asarray(Image.open(tmp_path / "frame.png"))  # the pair the helper uploaded
    r = app.analyse(frame, frame)
    assert r["metrics"] is None and "lowest_cost_depth_oracle" not in r["images"]


def test_examples_carry_their_full_ground_truth(tmp_path):
    """The shipped examples hold every truth file at the shipped checkpoint's size, are what `write_shipped_examples`
    writes now (so they follow the checkpoint: its size, the renderer), and `write_example_pair` writes what the
    renderer gives for that frame (read back through the page's own loader)."""
    from dsdepth.data.synthetic import EXAMPLE_FILES, SequenceRenderer, relative_pose, sequence_seed, write_example_pair
    from dsviz.examples import EXAMPLES_DIR, shipped_model_size, write_shipped_examples

    names = [e["name"] for e in io.list_examples()]
    assert names == ["scene0", "scene1", "scene2"]
    w, h = shipped_model_size()
    for e in io.list_examples():
        gt = io.load_ground_truth(e["dir"])
        assert sorted(gt) == ["depth", "dynamic_mask", "flow", "occlusion", "pose"], e["name"]
        assert gt["depth"].shape == gt["dynamic_mask"].shape == gt["occlusion"].shape == (h, w)
        assert gt["flow"].shape == (h, w, 2) and gt["dynamic_mask"].any() and (gt["depth"] > 0).any()
    for d in write_shipped_examples(tmp_path, log=lambda *a: None):
        for f in EXAMPLE_FILES:
            assert (d / f).read_bytes() == (EXAMPLES_DIR / d.name / f).read_bytes(), f"{d.name}/{f}"
    write_example_pair(tmp_path / "ex", seed=4, size=(128, 64), frame=2, sensor=(256, 128))
    gt = io.load_ground_truth(tmp_path / "ex")
    seq = SequenceRenderer(sequence_seed(4, "test", 0), (128, 64), 3, sensor=(256, 128))
    fr = seq.frame(2)
    np.testing.assert_allclose(gt["depth"], fr["depth"], rtol=1e-3)
    np.testing.assert_allclose(gt["flow"], fr["flow"], rtol=1e-3, atol=1e-3)
    np.testing.assert_array_equal(gt["occlusion"], fr["occlusion"])
    np.testing.assert_array_equal(gt["dynamic_mask"], seq.dynamic_mask(fr["obj_id"]))
    np.testing.assert_allclose(gt["pose"], relative_pose(seq.pose(2), seq.pose(1)), atol=1e-8)
    np.testing.assert_allclose(np.loadtxt(tmp_path / "ex" / "K.txt"), seq.K, atol=1e-6)
