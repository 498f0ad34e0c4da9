"""The Gradio page through gradio_client against the launched app: an example pair returns every
output at the right size, each bad input returns its message and the next good request still
works, a click gives the curve, and every file lives in the app's temporary folder."""
import os
import socket
from pathlib import Path

import numpy as np
import pytest

import gradio  # noqa: F401,E402  (hard/dev dependencies: an import error fails, never skips)
import gradio_client  # noqa: E402
from PIL import Image  # noqa: E402

from dsviz import gradio_io as io  # noqa: E402

EX = io.EXAMPLES_DIR / "scene0"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    import torch

    from dsdepth.checkpoint import save_weights_folder
    from dsdepth.config import get_preset
    from dsdepth.model import DSDepth
    from dsviz.gradio_demo import DemoApp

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
    from dsviz.gradio_demo import OUTPUT_KEYS

    assert len(result) == len(OUTPUT_KEYS) + 2  # + the x, y fields of the default probe
    return dict(zip(OUTPUT_KEYS, result))


def path_of(v) -> Path:
    if isinstance(v, dict) and v.get("__type__") == "update":  # a component returned with visible=...
        v = v["value"]
    return Path(v["path"] if isinstance(v, dict) else v)


def size_of(v):
    with Image.open(path_of(v)) as im:
        return im.size


def check_good(app, result, wh=(640, 192)):
    out = as_dict(result)
    W, H = app.predictor.network_size
    for k in ("depth", "mono_depth", "probe"):
        assert size_of(out[k]) == wh, k
    for k in ("lowest_cost_depth_static", "lowest_cost_depth_dynamic", "lowest_cost_depth_fused", "residual_flow",
              "consistency_mask", "occlusion_static", "occlusion_dynamic", "fusion_choice", "warped_static",
              "warped_dynamic", "photometric_error_static", "photometric_error_dynamic"):
        assert size_of(out[k]) == (W, H), k
    assert size_of(out["curve"]) == (720, 320)
    z = np.load(path_of(out["npz"]))
    assert z["cost_static"].shape[1:] == (app.predictor.model.cfg.num_depth_bins, H // 4, W // 4)
    assert z["depth_full"].shape == wh[::-1]
    assert path_of(out["cloud_glb"]).read_bytes()[:4] == b"glTF"
    assert path_of(out["ply"]).read_bytes().startswith(b"ply\nformat binary_little_endian")
    root = str(app.workspace.root)
    for k in ("depth", "cloud_glb", "npz", "ply", "curve"):  # nothing outside the app's temporary folder
        assert str(path_of(out[k])).startswith(root), (k, out[k])
    return out


def expect_error(client, match, *args, **kw):
    with pytest.raises(Exception) as e:
        run(client, *args, **kw)
    assert match in str(e.value), str(e.value)


def test_example_pair_every_output_and_click(served):
    app, client = served
    out = check_good(app, run(client, EX / "prev.png", EX / "cur.png", K_fields()))
    assert "true depth known" in out["status"] and "pose net" in out["status"]
    curve, probe = client.predict(100, 150, api_name="/curve")
    assert size_of(curve) == (720, 320) and size_of(probe) == (640, 192)
    with pytest.raises(Exception, match="outside"):
        client.predict(5000, 1, api_name="/curve")
    if app.log_rerun is not None:
        assert path_of(client.predict(api_name="/rrd")).stat().st_size > 1000
    # known motion instead of the pose net
    out = check_good(app, run(client, EX / "prev.png", EX / "cur.png", K_fields(), (0.0, 0.0, 1.16)))
    assert "given translation" in out["status"]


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
    Image.fromarray(rgb[:128, :320]).save(other)
    expect_error(client, "not an image", txt, EX / "cur.png")
    expect_error(client, "corrupt or truncated", EX / "prev.png", broken)
    expect_error(client, "at least 64 px", small, small)
    expect_error(client, "differ in size", EX / "prev.png", other)
    expect_error(client, "previous frame is missing", None, EX / "cur.png")
    expect_error(client, "both frames are missing", None, None)
    expect_error(client, "positive focal", EX / "prev.png", EX / "cur.png", (-5, 300, 320, 96))
    expect_error(client, "outside the 640x192", EX / "prev.png", EX / "cur.png", (371, 371, 900, 96))
    expect_error(client, "all four", EX / "prev.png", EX / "cur.png", (371, None, None, None))
    expect_error(client, "translation is zero", EX / "prev.png", EX / "cur.png", t=(0, 0, 0))
    big = tmp_path / "big.png"
    big.write_bytes(os.urandom(11 * 1024 * 1024))  # over the upload limit: refused before our code runs
    with pytest.raises(Exception):
        run(client, big, EX / "cur.png")
    check_good(app, run(client, EX / "prev.png", EX / "cur.png"))  # still serving


def test_conversions_warn_and_large_frames_are_downscaled(served, tmp_path):
    app, client = served
    rgb = np.asarray(Image.open(EX / "cur.png"))
    gray, rgba = tmp_path / "gray.png", tmp_path / "rgba.png"
    Image.fromarray(rgb).convert("L").save(gray)
    Image.fromarray(rgb).convert("RGBA").save(rgba)
    out = check_good(app, run(client, gray, rgba))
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
