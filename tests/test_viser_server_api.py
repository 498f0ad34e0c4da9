"""The Viser browser driven from Python (its server-side API): the scene holds the expected nodes,
layers and colour modes change what is drawn, a click returns the clicked pixel's curves, the
slider/accumulation toggle what is visible, exports work, live steps appear, bad input errs."""
import socket
import types

import numpy as np
import pytest

from dsviz import products as P
from dsviz.viser import clouds as C
from dsviz.viser.live import ViserObserver
from dsviz.viser.server import Browser, entries_from_snapshot
from tests.fixtures import distinct_diagnostics, expected_cells, fake_snapshot, known_curve, shown_numbers

ALL_VOLUMES = ("static", "dynamic", "fused", "oracle")  # named here, not taken from the palette


@pytest.fixture
def browser():
    b = Browser(port=0)
    yield b
    b.stop()


def nodes(b):
    return set(b.server.scene._handle_from_node_name)


def test_scene_holds_expected_nodes(browser):
    browser.add_snapshot(fake_snapshot(step=10))
    root = f"/entries/e{browser.entries[0].uid}"
    assert {root, f"{root}/camera", f"{root}/source_camera", f"{root}/depth"} <= nodes(browser)
    cloud = browser.nodes[browser.entries[0].uid]["clouds"]["final depth"][1]
    assert browser.drawn_points() == len(cloud["points"]) == 32 * 64
    # the source frustums sit where the poses say: X_src = T X_cur (predicted, and the true one)
    src = browser.server.scene._handle_from_node_name[f"{root}/source_camera"]
    np.testing.assert_allclose(src.position, (-0.1, 0, 0.5), atol=1e-6)
    true = browser.server.scene._handle_from_node_name[f"{root}/true_source_camera"]
    np.testing.assert_allclose(true.position, (-0.12, 0, 0.55), atol=1e-6)


def test_layers_and_colour_modes_change_what_is_drawn(browser):
    browser.add_snapshot(fake_snapshot())
    uid = browser.entries[0].uid
    handles = browser.server.scene._handle_from_node_name
    rgb = handles[f"/entries/e{uid}/depth"].colors.copy()
    browser.layers.boxes["teacher depth"].value = True
    browser.layers.boxes["lowest-cost complementary"].value = True
    assert {f"/entries/e{uid}/mono_depth", f"/entries/e{uid}/lowest_cost_depth_fused"} <= nodes(browser)
    assert browser.drawn_points() == 2 * 32 * 64 + 8 * 16  # the lowest-cost layer is at 1/4 resolution
    browser.layers.boxes["teacher depth"].value = False
    assert f"/entries/e{uid}/mono_depth" not in nodes(browser)
    for mode in ("AbsRel error", "fusion choice", "residual flow", "dynamic mask"):
        browser.style.color.value = mode
        now = browser.server.scene._handle_from_node_name[f"/entries/e{uid}/depth"].colors
        assert now.shape == rgb.shape and not np.array_equal(now, rgb), mode
    browser.style.max_depth.value = 7.0  # depth ramps 5..10 m along x: the cap drops the far part
    assert 0 < browser.drawn_points() < 32 * 64 + 8 * 16


def test_click_returns_the_clicked_pixels_curve(browser):
    browser.add_snapshot(fake_snapshot())
    d = browser.entries[0].samples[0]
    x, y = 41, 22
    z = float(d["depth"][y, x])
    K = d["K"]
    p = np.array([(x - K[0, 2]) / K[0, 0] * z, (y - K[1, 2]) / K[1, 1] * z, z])  # that pixel's 3-D point
    origin = np.array([0.3, -0.2, -2.0])
    c = browser.handle_click(origin, p - origin)
    assert c["pixel"] == (x, y) and c["layer"] == "final depth"
    i, j = y // 4, x // 4
    for v in P.VOLUMES:  # the fixture's closed-form curve of each volume at this cell
        np.testing.assert_allclose(c[v], known_curve(v, i, j), atol=1e-5)
    assert c["depth"] == pytest.approx(z) and c["gt_depth"] == pytest.approx(z * 1.05, rel=1e-4)
    assert "pixel (41, 22)" in browser.probe_panel.text.content and browser.probe_panel.plot.visible
    assert browser.handle_click(origin, -(p - origin)) is None  # pointing away: nothing picked


def test_slider_and_accumulation(browser):
    for s in range(3):
        browser.add_entry(C_entry(s), show=False)
    browser.style.accumulate.value = False
    browser.show(2)
    vis = lambda b: [n["frame"].visible for n in (b.nodes.get(e.uid) for e in b.entries) if n is not None]
    assert browser.playback.slider.value == 2 and browser.playback.slider.max == 2
    assert browser.drawn_points() == 32 * 64
    browser.style.accumulate.value = True
    assert browser.drawn_points() == 3 * 32 * 64 and all(vis(browser))
    browser.show(0)
    assert browser.drawn_points() == 32 * 64


def C_entry(step):
    T = np.eye(4)
    T[2, 3] = 1.0 * step
    return entries_from_snapshot(fake_snapshot(step=step, B=1), camera_to_world=T)


def test_exports_ply(browser, tmp_path):
    import open3d as o3d

    browser.add_snapshot(fake_snapshot())
    browser.export.folder.value = str(tmp_path)
    browser.export_ply_clicked(None)
    (ply,) = tmp_path.glob("*.ply")
    assert len(o3d.io.read_point_cloud(str(ply)).points) == browser.drawn_points()  # a reader not ours
    pts, cols = P.read_ply(ply)
    want_pts, want_cols = browser.visible_cloud()
    np.testing.assert_allclose(pts, want_pts, atol=1e-5)
    np.testing.assert_array_equal(cols, want_cols)


def test_live_observer_grows_the_slider(tmp_path):
    obs = ViserObserver.serve("127.0.0.1", 0, out_dir=tmp_path, every=2)
    try:
        for step in range(7):
            out = types.SimpleNamespace(diagnostics=distinct_diagnostics() if obs.wants_diagnostics(step) else None)
            obs.on_step(step, {}, out, {"loss": 0.1}, dict(epoch=0, lr=1e-4, it_per_s=3.0, rank=0))
            obs.flush()
            assert len(obs.browser.entries) == step // 2 + 1
            assert obs.browser.index == step // 2  # following the newest step
        obs.on_validation(6, 0, {"diag/static/top1/all": 0.5, "abs_rel": 0.2})
        obs.flush()
        assert "abs_rel 0.2" in obs.browser.playback.note.content and "diag" not in obs.browser.playback.note.content
        assert obs.browser.entries[-1].label == "step 6"
    finally:
        obs.close()


def test_voxel_downsampling_keeps_pixels():
    d = P.sample_of(distinct_diagnostics(B=1), 0)
    full = C.build_cloud(d, "final depth")
    down = C.build_cloud(d, "final depth", voxel=0.5)
    assert 0 < len(down["points"]) < len(full["points"]) / 4
    # each kept point's pixel back-projects near its voxel's mean
    K, (x, y) = d["K"], down["pixels"][0]
    z = d["depth"][y, x]
    assert np.linalg.norm(down["points"][0] - [(x - K[0, 2]) / K[0, 0] * z, (y - K[1, 2]) / K[1, 1] * z, z]) < 1.0


def test_chain_poses():
    T = np.eye(4)
    T[0, 3] = 1.0
    Cs = C.chain_poses([T, T])
    np.testing.assert_allclose(Cs[2][:3, 3], [2, 0, 0])


# ------------------------------------------------------------------------------------- bad input
@pytest.fixture
def cli(capsys):
    from dsviz.cli import main

    def call(*args):
        rc = main(["view", *args])
        return rc, capsys.readouterr().err.strip()
    return call


def test_busy_port_is_a_one_line_error(cli, tmp_path):
    from dsviz.snapshots import SnapshotObserver

    obs = SnapshotObserver(tmp_path, every=1, background=False)
    obs.on_step(0, {}, types.SimpleNamespace(diagnostics=distinct_diagnostics()), {}, {"rank": 0})
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ValueError, match=f"port {port} on 127.0.0.1 is busy"):
            Browser(port=port)
        rc, err = cli("--run", str(tmp_path), "--port", str(port))
        assert rc == 2 and f"port {port} on 127.0.0.1 is busy" in err and len(err.splitlines()) == 1


def test_cli_bad_inputs(cli, tmp_path):
    import cv2

    rc, err = cli("--run", str(tmp_path), "--port", "0")
    assert rc == 2 and "no snapshots" in err and len(err.splitlines()) == 1
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "a.png"), np.zeros((96, 256, 3), np.uint8))
    rc, err = cli("--frames", str(frames), "--weights", "demo", "--port", "0")
    assert rc == 2 and "at least 2 frames" in err and len(err.splitlines()) == 1
    cv2.imwrite(str(frames / "b.png"), np.zeros((90, 256, 3), np.uint8))
    rc, err = cli("--frames", str(frames), "--weights", "demo", "--port", "0")
    assert rc == 2 and "differ in size" in err and "b.png is 256x90" in err and len(err.splitlines()) == 1


def test_view_frames_folder_chains_predicted_poses(tmp_path):
    import cv2
    import torch

    from dsdepth.checkpoint import save_weights_folder
    from dsdepth.config import get_preset
    from dsdepth.model.model import DSDepth
    from dsviz.commands.view import open_browser
    from tests.conftest import make_batch, model_config

    cfg = get_preset("tiny")
    cfg.model = model_config("tiny", height=64, width=128)
    torch.manual_seed(0)
    save_weights_folder(DSDepth(cfg.model), tmp_path / "w", cfg)
    frames = tmp_path / "frames"
    frames.mkdir()
    imgs = make_batch(cfg.model, 1, frames=(-1, 0, 1), aug=False)
    for k, f in enumerate((-1, 0, 1)):
        cv2.imwrite(str(frames / f"{k:03d}.png"), (imgs[f"color/{f}"][0].permute(1, 2, 0).numpy() * 255).astype(np.uint8))
    np.savetxt(frames / "K.txt", [[74.0, 0, 64], [0, 123, 32], [0, 0, 1]])
    args = frame_folder_args(frames, tmp_path / "w")
    b, th = open_browser(args)
    try:
        th.join(timeout=120)
        assert [e.label for e in b.entries] == ["000.png", "001.png", "002.png"]
        T1, T2 = (b.entries[k].samples[0]["pose"].astype(np.float64) for k in (1, 2))
        np.testing.assert_allclose(b.entries[2].camera_to_world[0], T1 @ T2, atol=1e-5)
        np.testing.assert_allclose(b.entries[0].samples[0]["K"], [[74, 0, 64], [0, 123, 32], [0, 0, 1]], atol=1e-4)
        b.style.accumulate.value = True
        b.show(2)
        assert b.drawn_points() == 3 * 64 * 128 and b.playback.slider.max == 2
    finally:
        b.stop()


@pytest.mark.slow  # three real training steps: seconds on an idle CPU, minutes on a shared one
def test_training_with_viser_shows_each_logging_step(tmp_path):
    """A few `tiny` steps through the real Trainer: after each logging step the browser has one more."""
    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.training.trainer import Trainer

    cfg = get_preset("tiny")
    cfg.model.height, cfg.model.width = 64, 128
    cfg.train.steps, cfg.train.batch_size, cfg.train.checkpoint_every, cfg.train.val_every = 3, 1, 0, None
    train = SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(128, 64))
    viser = ViserObserver.serve("127.0.0.1", 0, out_dir=tmp_path, every=2)
    seen = []

    class Probe:  # runs after the viser observer: what a client would find after that step
        def on_step(self, step, batch, outputs, losses, info):
            viser.flush()
            seen.append((step, len(viser.browser.entries), viser.browser.entries[-1].label if viser.browser.entries else None))

    browser = viser.browser
    Trainer(cfg, tmp_path, observers=[viser, Probe()], datasets=(train, None), log=lambda *a: None).fit()
    assert seen == [(1, 0, None), (2, 1, "step 2"), (3, 1, "step 2")]
    assert f"/entries/e{browser.entries[-1].uid}/depth" in nodes(browser)


def test_view_one_infer_npz(tmp_path):
    from dsviz.commands.infer import save_prediction
    from dsviz.commands.view import open_browser

    d = distinct_diagnostics(B=1)
    pred = types.SimpleNamespace(diagnostics=d, depth=d.depth[0, 0].numpy(), mono_depth=d.mono_depth[0, 0].numpy(),
                                 input_size=(64, 32))
    path = save_prediction(tmp_path / "pair.npz", pred)
    args = types.SimpleNamespace(run=str(path), frames=None, host="127.0.0.1", port=0, max_depth=80.0, no_watch=False)
    b, th = open_browser(args)
    try:
        assert th is None and [e.label for e in b.entries] == ["pair"] and b.drawn_points() == 32 * 64
    finally:
        b.stop()


# ------------------------------------------------------------------------------ shown = products, by value
# layer label -> the Diagnostics field it must draw and that field's resolution factor, named here
# independently of the browser's own table
LAYER_FIELDS = {"final depth": ("depth", 1), "teacher depth": ("mono_depth", 1),
                "lowest-cost static": ("lowest_cost_depth_static", 4),
                "lowest-cost dynamic": ("lowest_cost_depth_dynamic", 4),
                "lowest-cost complementary": ("lowest_cost_depth_fused", 4),
                "lowest-cost oracle": ("lowest_cost_depth_oracle", 4), "ground truth": ("gt_depth", 1)}


def expected_colors(s, mode, depth):
    """What a colour mode must paint a layer of depth `depth` with, from the right fields."""
    hw = depth.shape
    rgb = P.resize_nearest(P.rgb_u8(s["color"]), hw)
    return {
        "RGB": lambda: rgb,
        "occlusion static": lambda: P.overlay(rgb, s["occlusion_static"], P.OCCLUSION_COLOR),
        "occlusion dynamic": lambda: P.overlay(rgb, s["occlusion_dynamic"], P.OCCLUSION_COLOR),
        "fusion choice": lambda: P.resize_nearest(P.fusion_choice_colors(s["fusion_choice"]), hw),
        "residual flow": lambda: P.resize_nearest(P.flow_colors(s["residual_flow"]), hw),
        "dynamic mask": lambda: P.overlay(rgb, s["gt_dynamic_mask"] > 0.5, P.DYNAMIC_COLOR),
        "AbsRel error": lambda: P.abs_rel_colors(P.abs_rel_error(depth, P.resize_nearest(s["gt_depth"], hw))),
    }[mode]()


def test_layers_draw_the_products_of_their_own_field(browser):
    browser.add_snapshot(fake_snapshot())
    for label in LAYER_FIELDS:
        browser.layers.boxes[label].value = True
    e = browser.entries[0]
    for b in range(2):
        browser.set_sample(b)
        s = P.sample_of(distinct_diagnostics(), b)
        clouds = browser.nodes[e.uid]["clouds"]
        assert set(clouds) == set(LAYER_FIELDS)
        for label, (field, f) in LAYER_FIELDS.items():
            want = P.point_cloud(s[field], P.intrinsics_at(s["K"], f, area=field == "lowest_cost_depth_oracle"),
                                 P.resize_nearest(P.rgb_u8(s["color"]), s[field].shape))
            handle, cloud = clouds[label]
            np.testing.assert_allclose(cloud["points"], want["points"], atol=1e-5, err_msg=label)
            np.testing.assert_allclose(handle.points, want["points"], rtol=2e-3, atol=1e-3, err_msg=label)  # float16
            np.testing.assert_array_equal(handle.colors, want["colors"], err_msg=label)
            np.testing.assert_array_equal(cloud["pixels"], want["pixels"] * f, err_msg=label)


def test_colour_modes_paint_the_products_of_their_own_field(browser):
    browser.add_snapshot(fake_snapshot())
    browser.layers.boxes["lowest-cost dynamic"].value = True
    uid = browser.entries[0].uid
    s = P.sample_of(distinct_diagnostics(), 0)
    for mode in ("occlusion static", "occlusion dynamic", "fusion choice", "residual flow", "dynamic mask",
                 "AbsRel error"):
        browser.style.color.value = mode
        for label in ("final depth", "lowest-cost dynamic"):
            field, f = LAYER_FIELDS[label]
            handle, cloud = browser.nodes[uid]["clouds"][label]
            x, y = (cloud["pixels"] // f).T
            want = expected_colors(s, mode, s[field])[y, x]
            np.testing.assert_array_equal(handle.colors, want, err_msg=(mode, label))
    browser.style.color.value = "depth"  # depths on the shared percentile range, lowest-cost ones on the bins
    h_final, c_final = browser.nodes[uid]["clouds"]["final depth"]
    want = P.colorize_depth(s["depth"], P.depth_range(s["depth"], s["mono_depth"]))
    x, y = c_final["pixels"].T
    np.testing.assert_array_equal(h_final.colors, want[y, x])
    h_low, c_low = browser.nodes[uid]["clouds"]["lowest-cost dynamic"]
    want = P.colorize_depth(s["lowest_cost_depth_dynamic"], P.bins_range(s["depth_bins"]))
    x, y = (c_low["pixels"] // 4).T
    np.testing.assert_array_equal(h_low.colors, want[y, x])


def test_curve_panel_plots_each_volumes_matching_probability(browser):
    browser.add_snapshot(fake_snapshot())
    for b, (x, y) in ((0, (41, 22)), (1, (7, 30))):
        browser.set_sample(b)
        s = P.sample_of(distinct_diagnostics(), b)
        c = browser.probe(0, x, y)
        j, i = P.cell_of(s, x, y)
        series = P.figure_series(browser.probe_panel.plot.figure)
        for v in ALL_VOLUMES:
            got = series[P.VOLUME_LABELS[v]]
            np.testing.assert_allclose(got["x"], s["depth_bins"], rtol=1e-6)
            np.testing.assert_allclose(got["y"], known_curve(v, i, j, b), atol=1e-5, err_msg=v)
        for k in ("depth", "mono_depth", "gt_depth"):
            want = c[k]
            name = next((n for n in series if n.startswith(P.MARKS[k][0] + " ")), None)
            if want is None:
                assert name is None, k
            else:
                np.testing.assert_allclose(series[name]["x"], [s[k][y, x]] * 2 if k != "gt_depth" else
                                           [P.resize_nearest(s["gt_depth"], s["depth"].shape)[y, x]] * 2, rtol=1e-6)
        for v in ALL_VOLUMES:
            assert f"{s[f'lowest_cost_depth_{v}'][i, j]:.2f}" in browser.probe_panel.text.content


def test_metrics_panel_shows_each_frames_diagnostic_numbers(browser):
    """Per entry and sample: the panel's table is diagnostic_metrics of THAT sample, by value."""
    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics

    browser.add_snapshot(fake_snapshot(step=1))
    browser.add_snapshot(fake_snapshot(step=2, gt=False))  # e.g. KITTI: no ground truth
    d = distinct_diagnostics()
    browser.show(0)
    seen = []
    for b in range(2):
        browser.set_sample(b)
        text = browser.metrics_panel.text.content
        want = expected_cells(diagnostic_metrics(d.sample(b)), regions=("all", "static_visible", "moving"))
        got = shown_numbers(text)
        assert got == want, b
        seen.append(got)
    assert seen[0] != seen[1]
    browser.show(1)
    assert browser.metrics_panel.text.content.startswith("_no ground truth")
    assert browser.layers.boxes["lowest-cost oracle"].disabled  # the shown entry has none
    browser.show(0)
    assert not browser.layers.boxes["lowest-cost oracle"].disabled
    browser.show(0)
    assert shown_numbers(browser.metrics_panel.text.content) == seen[1]  # sample 1 still selected


def test_without_ground_truth_no_oracle_layer_curve_or_numbers():
    b = Browser(port=0)
    try:
        b.add_snapshot(fake_snapshot(gt=False))
        assert b.layers.boxes["lowest-cost oracle"].disabled and b.layers.boxes["ground truth"].disabled
        c = b.probe(0, 41, 22)
        assert c["volumes"] == ALL_VOLUMES[:3]
        assert "oracle (RGB, true motion)" not in P.figure_series(b.probe_panel.plot.figure)
        assert "oracle" not in b.probe_panel.text.content
        assert b.metrics_panel.text.content == "_no ground truth (no true depth, motion, flow or occlusion)_"
    finally:
        b.stop()


def test_synth_folder_frames_carry_their_truth(tmp_path):
    """A `dsviz synth` folder: each pair's truth goes through the predictor, so the panel shows
    diagnostic_metrics of that pair (by value, recomputed here from the folder's files) and frame 0's
    reversed pair says which truth it lacks."""
    import cv2
    import torch

    from dsdepth.checkpoint import save_weights_folder
    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import write_sequences
    from dsdepth.data.transforms import load_rgb
    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics
    from dsdepth.model.model import DSDepth
    from dsdepth.predictor import Predictor
    from dsviz.commands.view import open_browser
    from tests.conftest import model_config

    cfg = get_preset("tiny")
    cfg.model = model_config("tiny", height=64, width=128)
    torch.manual_seed(0)
    save_weights_folder(DSDepth(cfg.model), tmp_path / "w", cfg)
    write_sequences(tmp_path / "synth", sequences=1, frames=3, size=(128, 64), seed=5, log=lambda *a: None)
    seq = tmp_path / "synth" / "00"
    args = frame_folder_args(seq, tmp_path / "w")
    b, th = open_browser(args)
    try:
        th.join(timeout=180)
        assert len(b.entries) == 3
        P_ = np.loadtxt(seq / "poses.txt").reshape(-1, 3, 4)
        c2w = [np.vstack([p, [0, 0, 0, 1]]) for p in P_]
        read = lambda sub, t, ext: (np.load(seq / sub / f"{t:06d}.npy") if ext == "npy" else
                                    cv2.imread(str(seq / sub / f"{t:06d}.png"), cv2.IMREAD_GRAYSCALE) > 127)
        t = 2
        gt = {"depth": read("depth", t, "npy"), "dynamic_mask": read("dynamic_mask", t, "png"),
              "flow": read("flow", t, "npy"), "occlusion": read("occlusion", t, "png"),
              "pose": np.linalg.inv(c2w[t - 1]) @ c2w[t]}
        pred = Predictor.from_pretrained(tmp_path / "w").predict(load_rgb(seq / "image" / f"{t - 1:06d}.png"),
                                                                  load_rgb(seq / "image" / f"{t:06d}.png"),
                                                                  K=np.loadtxt(seq / "K.txt"), ground_truth=gt)
        want = expected_cells(diagnostic_metrics(pred.diagnostics), regions=("all", "static_visible", "moving"))
        b.show(t)
        assert shown_numbers(b.metrics_panel.text.content) == want
        assert "cost_oracle" in b.entries[t].samples[0] and not b.layers.boxes["lowest-cost oracle"].disabled
        b.show(0)
        assert b.metrics_panel.text.content == "_no ground truth (gt_flow, gt_occlusion missing)_"
    finally:
        b.stop()


def frame_folder_args(frames, weights):
    """`dsviz view --frames FRAMES --weights WEIGHTS` on loopback, any port, no watching."""
    return types.SimpleNamespace(run=None, frames=str(frames), weights=str(weights), intrinsics=None,
                                 poses="predicted", max_frames=None, host="127.0.0.1", port=0, device="cpu",
                                 max_depth=80.0, no_watch=True)
