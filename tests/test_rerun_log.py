"""Rerun logging: a few tiny training steps saved to .rrd and read back (`rerun rrd print -vvv`),
`rerun rrd verify`, a sink where nothing listens, a full disk, a full queue."""
import logging
import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

os.environ["RERUN_TELEMETRY_ENABLED"] = "false"
import rerun as rr  # noqa: E402

from dsviz import products as P  # noqa: E402
from dsviz.rerun import args as RA  # noqa: E402
from dsviz.rerun import observer as RO  # noqa: E402
from dsviz.rerun import sinks as RS  # noqa: E402

RERUN = [sys.executable, "-m", "rerun"]  # the CLI of the installed rerun-sdk, wherever its script lives


def read_rrd(path):
    """entity path -> {'timelines': set, 'components': set, 'shapes': [shape tuples], 'rows': int}
    parsed from `rerun rrd print -vvv` (Rerun's own reader)."""
    txt = subprocess.run([*RERUN, "rrd", "print", "-vvv", str(path)], capture_output=True, text=True,
                         check=True, env=dict(os.environ, RERUN_TELEMETRY_ENABLED="false")).stdout
    out = {}
    for part in re.split(r"\n(?=Chunk\()", txt):
        m = re.match(r"Chunk\(\S+\) with (\d+) rows \([^)]*\) - (\S+)", part)
        if not m:
            continue
        e = out.setdefault(m.group(2), {"timelines": set(), "components": set(), "shapes": [], "rows": 0})
        e["rows"] += int(m.group(1))
        e["timelines"] |= set(re.findall(r"index_name: (\w+)", part))
        e["components"] |= set(re.findall(r"component: (\w+:\w+)", part))
        e["shapes"] += [tuple(int(v) for v in s.split(", ")) for s in re.findall(r"shape: \[([\d, ]+)\]", part)]
        e["shapes"] += [(int(h), int(w)) for w, h in re.findall(r"width: (\d+), height: (\d+)", part)]
    return out


def tiny_diagnostics(batch_size=2):
    """Diagnostics of a random-weight tiny model on real synthetic samples (with ground truth)."""
    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.model.model import DSDepth

    cfg = get_preset("tiny").model
    torch.manual_seed(0)
    ds = SyntheticDataset(num_sequences=1, frames_per_sequence=batch_size + 2, size=(cfg.width, cfg.height))
    batch = torch.utils.data.default_collate([ds[i] for i in range(batch_size)])
    with torch.no_grad():
        return DSDepth(cfg).eval()(batch, diagnostics=True).diagnostics


@pytest.fixture(scope="module")
def diag():
    return tiny_diagnostics()


def drive(obs, diag, steps=3, validation=None):
    """What the trainer does: wants_diagnostics -> forward -> on_step; one validation; close."""
    for step in range(1, steps + 1):
        out = SimpleNamespace(diagnostics=diag if obs.wants_diagnostics(step) else None)
        obs.on_step(step, {}, out, {"total": 1.0 / step, "photometric": 0.5},
                    dict(epoch=0, lr=1e-4, it_per_s=2.0, min_depth_bin=1.0, max_depth_bin=40.0, rank=0))
    obs.on_validation(steps, 0, {"abs_rel": 0.3, "a1": 0.5} if validation is None else validation)
    obs.close()


def rerun_warnings(caplog):
    return [r for r in caplog.records if r.name == "dsviz.rerun" and r.levelno >= logging.WARNING]


def _tiny_sizes():
    from dsdepth.config import get_preset

    m = get_preset("tiny").model
    return m.num_depth_bins, m.height // 4, m.width // 4, m.height, m.width


D, h, w, H, W = _tiny_sizes()  # the tiny preset's (the model tiny_diagnostics runs)


def check_recording(path, steps, samples=2, gt=True, val=True, size=None, bins=None):
    """size: (W, H) of the logged samples, bins: the model's D (default: the tiny model's own)."""
    ents = read_rrd(path)
    D, h, w, H, W = _tiny_sizes()
    D = bins or D
    if size is not None:
        W, H = size
        h, w = H // 4, W // 4
    shapes = {
        "world/{p}/camera/depth": (H, W), "world/{p}/camera/mono_depth": (H, W),
        "{p}/volumes/static/lowest_cost_depth_static": (h, w), "{p}/volumes/dynamic/lowest_cost_depth_dynamic": (h, w),
        "{p}/volumes/fused/lowest_cost_depth_fused": (h, w), "{p}/volumes/static/occlusion_static": (h, w),
        "{p}/volumes/dynamic/occlusion_dynamic": (h, w), "{p}/volumes/fused/fusion_choice": (h, w),
        "world/{p}/camera/consistency_mask": (H, W),
        "{p}/volumes/static/cost_static": (D, h, w), "{p}/volumes/dynamic/cost_dynamic": (D, h, w),
        "{p}/volumes/fused/cost_fused": (D, h, w),
    }
    if gt:  # synthetic data: the truth, and the oracle volume (its true pose)
        shapes.update({"world/{p}/camera/gt_depth": (H, W), "world/{p}/camera/gt_dynamic_mask": (H, W),
                       "{p}/volumes/oracle/lowest_cost_depth_oracle": (h, w), "{p}/volumes/oracle/cost_oracle": (D, h, w)})
    present = ["world/{p}/camera/color", "world/{p}/source_camera/color_source", "{p}/warps/warped_static",
               "{p}/warps/warped_dynamic", "{p}/warps/photometric_error_static", "{p}/warps/photometric_error_dynamic",
               "{p}/flows/residual_flow", "{p}/flows/rigid_flow", "{p}/flows/residual_flow/arrows",
               "{p}/flows/rigid_flow/arrows", "world/{p}/points/rgb", "world/{p}/camera", "world/{p}/source_camera",
               "world/{p}/camera/probes"] + (["world/{p}/points/abs_rel"] if gt else [])
    for i in range(samples):
        p = f"s{i}"
        for tmpl, shape in shapes.items():
            e = ents.get("/" + tmpl.format(p=p))
            assert e is not None, f"{tmpl.format(p=p)} missing; have {sorted(ents)[:20]}..."
            assert shape in e["shapes"], f"{tmpl.format(p=p)}: shapes {set(e['shapes'])}, expected {shape}"
            assert {"step", "epoch"} <= e["timelines"], tmpl
        for tmpl in present:
            assert "/" + tmpl.format(p=p) in ents, f"{tmpl.format(p=p)} missing"
    assert "Tensor:data" in ents[f"/s0/volumes/static/cost_static"]["components"]
    assert "EncodedImage:blob" in ents["/world/s0/camera/color"]["components"]  # compressed
    assert "Pinhole:image_from_camera" in ents["/world/s0/camera"]["components"]
    assert "Transform3D:translation" in ents["/world/s0/source_camera"]["components"]
    assert "AnnotationContext:context" in ents["/s0/volumes/fused/fusion_choice"]["components"]
    assert "/world" in ents and "/readme" in ents
    for kind in P.PROBE_KINDS:  # matching curves: one bar chart per volume, every kind (markers: by value below)
        for v in P.VOLUMES + (("oracle",) if gt else ()):
            assert "BarChart:values" in ents[f"/s0/curves/{kind}/{v}"]["components"], (kind, v)
    for name in ("total", "photometric"):
        e = ents[f"/train/loss/{name}"]
        assert e["rows"] == steps and "step" in e["timelines"]
    for name in ("lr", "it_per_s", "depth_bins/min_depth_bin", "depth_bins/max_depth_bin"):
        assert f"/train/{name}" in ents
    assert ("/val/abs_rel" in ents) == val
    v = subprocess.run([*RERUN, "rrd", "verify", str(path)], capture_output=True, text=True)
    assert v.returncode == 0, v.stdout + v.stderr
    return ents


def test_observer_logs_every_diagnostic(tmp_path, diag, caplog):
    rrd = tmp_path / "x.rrd"
    args = SimpleNamespace(rerun_save=str(rrd), rerun_connect=None, rerun_spawn=False, log_rerun=False, log_every=1)
    obs = RA.observer_from_args(args, tmp_path, max_pending=8)  # keep every step (the fake trainer is fast)
    drive(obs, diag, steps=3)
    assert not rerun_warnings(caplog), [r.getMessage() for r in rerun_warnings(caplog)]
    assert obs.logged_steps == 3 and obs.dropped == 0
    ents = check_recording(rrd, steps=3)
    assert ents["/world/s0/camera/depth"]["rows"] == 3


MICRO_SIZE = (64, 64)  # W, H of the micro model dsviz_train trains


def dsviz_train(tmp_path, *flags, steps=3):
    """A real `dsviz train`, as small as it gets: the tiny preset narrowed to the trainer tests' micro model
    (8 bins) at 64 x 64, batch 1, 5 frames, no validation. What is logged does not depend on the widths."""
    from tests.train_utils import MICRO_FLAGS

    cmd = [sys.executable, "-m", "dsviz.cli", "train", "--preset", "tiny", "--steps", str(steps), "--log-every", "1",
           "--batch-size", "1", "--synthetic-sequences", "1", "--synthetic-frames", "5", "--size", "64x64",
           "--set", "train.crop=null", "--set", "data.synthetic_sensor=null", *MICRO_FLAGS,
           "--set", "data.synthetic_val_sequences=0", "--no-snapshots", "--no-progress", "--out", str(tmp_path / "run"),
           *flags]
    env = dict(os.environ, RERUN_TELEMETRY_ENABLED="false", OMP_NUM_THREADS="2")
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)


def test_dsviz_train_rerun_save_reads_back(tmp_path):
    rrd = tmp_path / "X.rrd"
    # no matching augmentation: every step's sample is logged (an augmented one would not be)
    r = dsviz_train(tmp_path, "--rerun-save", str(rrd), "--set", "train.matching_augmentation=false")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "warning" not in (r.stdout + r.stderr).lower(), r.stderr[-2000:]
    ents = check_recording(rrd, steps=3, samples=1, val=False, size=MICRO_SIZE, bins=8)  # whole frames (crop=null)
    assert ents["/world/s0/camera/depth"]["rows"] == 3 and "/s1/volumes/fused/lowest_cost_depth_fused" not in ents


def test_dsviz_train_connect_nothing_listens(tmp_path):
    r = dsviz_train(tmp_path, "--rerun-connect", f"rerun+http://127.0.0.1:{free_port()}/proxy", steps=1)
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout + r.stderr
    assert out.lower().count("warning") == 1 and "nothing listens" in out, out[-2000:]
    assert "done: step 1" in r.stdout


def test_log_rerun_alone_saves_in_run_dir(tmp_path, capsys):
    args = SimpleNamespace(rerun_save=None, rerun_connect=None, rerun_spawn=False, log_rerun=True, log_every=7)
    assert RA.sink_from_args(args, tmp_path / "recording.rrd") == RS.Sink("save", str(tmp_path / "recording.rrd"))
    obs = RA.observer_from_args(args, tmp_path)
    assert obs.every == 7 and obs.wants_diagnostics(1) and obs.wants_diagnostics(14) and not obs.wants_diagnostics(8)
    obs.close()
    assert f"open it with: " in capsys.readouterr().out and (tmp_path / "recording.rrd").exists()
    none = SimpleNamespace(rerun_save=None, rerun_connect=None, rerun_spawn=False, log_rerun=False)
    assert RA.observer_from_args(none, tmp_path) is None


def test_resumed_run_continues_one_recording(tmp_path, diag):
    """A resumed run writes recording.part2.rrd under the first session's recording id, so Rerun
    merges both parts into one timeline (checked with `rerun rrd merge`, Rerun's own merge)."""
    args = SimpleNamespace(rerun_save=None, rerun_connect=None, rerun_spawn=False, log_rerun=True, log_every=1)
    first = RA.observer_from_args(args, tmp_path, max_pending=8, announce=False)
    drive(first, diag, steps=2)
    second = RA.observer_from_args(args, tmp_path, max_pending=8, announce=False)
    assert Path(second.sink.target) == tmp_path / "recording.part2.rrd"
    assert second.recording_id == first.recording_id
    for step in (3, 4):  # the resumed session continues the step timeline
        out = SimpleNamespace(diagnostics=diag if second.wants_diagnostics(step) else None)
        second.on_step(step, {}, out, {"total": 0.1, "photometric": 0.05}, dict(epoch=0, rank=0))
    second.close()
    parts = sorted(tmp_path.glob("recording*.rrd"))
    assert [p.name for p in parts] == ["recording.part2.rrd", "recording.rrd"]
    ids = set()
    for p in parts:
        txt = subprocess.run([*RERUN, "rrd", "print", "-vvv", str(p)], capture_output=True, text=True, check=True,
                             env=dict(os.environ, RERUN_TELEMETRY_ENABLED="false")).stdout
        ids |= set(re.findall(r'StoreId\(\s*Recording,\s*"dsviz",\s*"([^"]+)"', txt))
    assert ids == {first.recording_id}
    merged = tmp_path / "merged.rrd"
    with open(merged, "wb") as f:
        subprocess.run([*RERUN, "rrd", "merge", *map(str, parts)], stdout=f, check=True,
                       env=dict(os.environ, RERUN_TELEMETRY_ENABLED="false"))
    ents = read_rrd(merged)
    assert ents["/train/loss/total"]["rows"] == 4
    assert ents["/world/s0/camera/depth"]["rows"] == 4


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_where_nothing_listens_warns_once(diag, caplog):
    obs = RO.RerunObserver(RS.Sink("connect", RS.normalise_url(f"127.0.0.1:{free_port()}")), every=1)
    t0 = time.perf_counter()
    drive(obs, diag, steps=3)
    assert time.perf_counter() - t0 < 20
    warns = rerun_warnings(caplog)
    assert len(warns) == 1 and "nothing listens" in warns[0].getMessage(), [r.getMessage() for r in warns]
    assert not obs.enabled and not obs.wants_diagnostics(10)


def test_full_disk_turns_logging_off(tmp_path, diag, caplog, monkeypatch):
    obs = RO.RerunObserver(RS.Sink("save", str(tmp_path / "d.rrd")), every=1, announce=False)
    real = RO.shutil.disk_usage
    monkeypatch.setattr(RO.shutil, "disk_usage", lambda p: real(p)._replace(free=1 << 20))
    drive(obs, diag, steps=3)
    warns = rerun_warnings(caplog)
    assert len(warns) == 1 and "MB left" in warns[0].getMessage()
    assert obs.logged_steps == 0 and not obs.enabled


def test_full_queue_drops_the_oldest(tmp_path, diag, monkeypatch):
    gate = threading.Event()
    real_open = RO.open_recording
    monkeypatch.setattr(RO, "open_recording", lambda *a, **k: (gate.wait(30), real_open(*a, **k))[1])
    obs = RO.RerunObserver(RS.Sink("save", str(tmp_path / "q.rrd")), every=1, max_pending=2, announce=False)
    t0 = time.perf_counter()
    for step in range(1, 6):  # the worker is stuck: diagnostics pile up
        obs.on_step(step, {}, SimpleNamespace(diagnostics=diag), {"total": 1.0}, dict(epoch=0, lr=1e-4, rank=0))
    assert time.perf_counter() - t0 < 1.0  # the training thread never waits
    assert obs.dropped == 3
    gate.set()
    obs.close()
    assert obs.logged_steps == 2
    ents = read_rrd(tmp_path / "q.rrd")
    assert ents["/train/loss/total"]["rows"] == 5 and ents["/world/s0/camera/depth"]["rows"] == 2


def test_log_prediction_frame_timeline(tmp_path, diag):
    pred = SimpleNamespace(diagnostics=P.head(diag, 1))
    args = SimpleNamespace(rerun_save=None, rerun_connect=None, rerun_spawn=False, log_rerun=True,
                           out=str(tmp_path / "pred.npz"))
    path = RO.log_prediction(pred, RA.prediction_sink(args))
    assert path == tmp_path / "prediction.rrd"
    ents = read_rrd(path)
    e = ents["/world/s0/camera/depth"]
    assert "frame" in e["timelines"] and "step" not in e["timelines"] and (H, W) in e["shapes"]
    assert "/s1/volumes/fused/lowest_cost_depth_fused" not in ents


# ------------------------------------------------------------------------------ shown = products, by value
from tests.fixtures import distinct_diagnostics, known_curve  # noqa: E402
from tests.rrd_values import last, read_values  # noqa: E402

ALL_VOLUMES = ("static", "dynamic", "fused", "oracle")  # named here, not taken from the palette


@pytest.fixture(scope="module")
def distinct(tmp_path_factory):
    """The all-fields-different fixture's two samples through the training observer, read back."""
    diag = distinct_diagnostics()
    path = tmp_path_factory.mktemp("rrd") / "distinct.rrd"
    obs = RO.RerunObserver(RS.Sink("save", str(path)), every=1, num_samples=2, announce=False, max_pending=8)
    drive(obs, diag, steps=1)
    return diag, read_values(path)


def assert_shows(img, right, *wrong, tol=10.0):
    """A JPEG-decoded image is the `right` product (mean |diff| < tol) and nearer to it than to any
    product of another field."""
    d = lambda a: float(np.abs(img.astype(np.float32) - a.astype(np.float32)).mean())
    assert img.shape == right.shape, (img.shape, right.shape)
    assert d(right) < tol, d(right)
    for w in wrong:
        assert d(right) < d(w), (d(right), d(w))


def test_recording_values_are_the_products_of_the_right_fields(distinct):
    diag, vals = distinct
    for b in range(2):
        s, p = P.sample_of(diag, b), f"s{b}"
        cam = f"/world/{p}/camera"
        shared = P.depth_range(s["depth"], s["mono_depth"])
        rng = {"depth": shared, "mono_depth": shared, "gt_depth": P.depth_range(s["gt_depth"])}
        for k in ("depth", "mono_depth", "gt_depth"):  # raw metres, float16
            np.testing.assert_allclose(last(vals, f"{cam}/{k}", "DepthImage:buffer").astype(np.float32), s[k],
                                       rtol=1e-3, err_msg=k)
            np.testing.assert_allclose(last(vals, f"{cam}/{k}", "DepthImage:depth_range")[0], rng[k], rtol=1e-6)
        for v in ("static", "dynamic", "fused", "oracle"):  # the fixture has the true pose: the oracle too
            vol = f"/{p}/volumes/{v}"
            np.testing.assert_array_equal(last(vals, f"{vol}/lowest_cost_depth_{v}", "DepthImage:buffer"),
                                          s[f"lowest_cost_depth_{v}"], err_msg=v)
            np.testing.assert_allclose(last(vals, f"{vol}/lowest_cost_depth_{v}", "DepthImage:depth_range")[0],
                                       P.bins_range(s["depth_bins"]))
            np.testing.assert_allclose(np.asarray(last(vals, f"{vol}/cost_{v}", "Tensor:data"), np.float32),
                                       s[f"cost_{v}"], atol=1e-3, err_msg=v)
        act = np.asarray(last(vals, f"/{p}/volumes/fused/fused_activation", "Tensor:data"), np.float32)
        np.testing.assert_allclose(act, s["fused_activation"], atol=2e-3)
        assert np.abs(act - s["cost_fused"]).max() > 0.1  # the learned activations are not the cost
        for v in ("static", "dynamic"):
            np.testing.assert_array_equal(last(vals, f"/{p}/volumes/{v}/occlusion_{v}", "SegmentationImage:buffer"),
                                          s[f"occlusion_{v}"].astype(np.uint8), err_msg=v)
        np.testing.assert_array_equal(last(vals, f"/{p}/volumes/fused/fusion_choice", "SegmentationImage:buffer"),
                                      s["fusion_choice"])
        np.testing.assert_array_equal(last(vals, f"{cam}/consistency_mask", "SegmentationImage:buffer"),
                                      s["consistency_mask"].astype(np.uint8))
        np.testing.assert_array_equal(last(vals, f"{cam}/gt_dynamic_mask", "SegmentationImage:buffer"),
                                      (s["gt_dynamic_mask"] > 0.5).astype(np.uint8))
        im = P.images(s)
        blob = lambda e: last(vals, e, "EncodedImage:blob")
        assert_shows(blob(f"{cam}/color"), im["color"], im["color_source"], im["warped_static"], im["warped_dynamic"])
        assert_shows(blob(f"/world/{p}/source_camera/color_source"), im["color_source"], im["color"])
        assert_shows(blob(f"/{p}/warps/warped_static"), im["warped_static"], im["warped_dynamic"], im["color"])
        assert_shows(blob(f"/{p}/warps/warped_dynamic"), im["warped_dynamic"], im["warped_static"], im["color"])
        for a, o in (("static", "dynamic"), ("dynamic", "static")):
            assert_shows(blob(f"/{p}/warps/photometric_error_{a}"), im[f"photometric_error_{a}"],
                         im[f"photometric_error_{o}"])
        for a, o in (("residual_flow", "rigid_flow"), ("rigid_flow", "residual_flow")):
            assert_shows(blob(f"/{p}/flows/{a}"), im[a], im[o])
        # cameras: the source placed by the predicted pose, the true one by gt_pose (X_src = T X_cur)
        for name, key in (("source_camera", "pose"), ("true_source_camera", "gt_pose")):
            np.testing.assert_allclose(last(vals, f"/world/{p}/{name}", "Transform3D:translation")[0],
                                       np.linalg.inv(s[key])[:3, 3], atol=1e-6, err_msg=name)
        # the final depth's cloud: the products' back-projection, coloured by the frame
        stride = 1
        pc = P.point_cloud(s["depth"], s["K"], im["color"], stride=stride)
        np.testing.assert_allclose(last(vals, f"/world/{p}/points/rgb", "Points3D:positions"), pc["points"], atol=1e-5)
        np.testing.assert_array_equal(last(vals, f"/world/{p}/points/rgb", "Points3D:colors")[:, :3], pc["colors"])
        pe = P.point_cloud(s["depth"], s["K"], P.abs_rel_colors(P.abs_rel_error(s["depth"], s["gt_depth"])),
                           mask=s["gt_depth"] > 0)
        np.testing.assert_array_equal(last(vals, f"/world/{p}/points/abs_rel", "Points3D:colors")[:, :3], pe["colors"])


def test_recording_curves_are_each_volumes_matching_probability(distinct):
    """Every probe kind has a curve (no empty view), each bar chart holds its own volume's
    probability -- the products' value and the fixture's closed form -- over the depth bins, and
    the markers sit at the pixel's final, teacher and true depth."""
    diag, vals = distinct
    from dsviz.rerun.entities import bin_spacing

    for b in range(2):
        s, p = P.sample_of(diag, b), f"s{b}"
        probes = P.probe_pixels(s)
        assert [k for k, *_ in probes] == list(P.PROBE_KINDS)
        np.testing.assert_array_equal(last(vals, f"/world/{p}/camera/probes", "Points2D:positions"),
                                      [(x, y) for _, x, y, _ in probes])
        bins, sp = s["depth_bins"], bin_spacing(s["depth_bins"])
        for kind, x, y, _ in probes:
            c, (j, i) = P.matching_curves(s, x, y), P.cell_of(s, x, y)
            root = f"/{p}/curves/{kind}"
            for v, offset in zip(ALL_VOLUMES, (-0.3, -0.1, 0.1, 0.3)):  # four bars side by side at each bin
                got = last(vals, f"{root}/{v}", "BarChart:values")
                np.testing.assert_allclose(got, c[v], atol=1e-6, err_msg=(kind, v))
                np.testing.assert_allclose(got, known_curve(v, i, j, b), atol=1e-5, err_msg=(kind, v))
                np.testing.assert_allclose(last(vals, f"{root}/{v}", "BarChart:abscissa") - offset * sp, bins,
                                           atol=1e-4)
                assert tuple(last(vals, f"{root}/{v}", "BarChart:color")[0, :3]) == P.VOLUME_COLORS[v]
            half_bin = 0.5 * (bins.max() - bins.min()) / (len(bins) - 1)
            for k in ("depth", "mono_depth", "gt_depth"):
                want = c[k]
                if want is None or not bins.min() - half_bin <= want <= bins.max() + half_bin:
                    assert f"{root}/{k}" not in vals or not any("BarChart:values" in r for r in vals[f"{root}/{k}"])
                    continue
                np.testing.assert_allclose(last(vals, f"{root}/{k}", "BarChart:abscissa"), [want], rtol=1e-6,
                                           err_msg=(kind, k))
                assert tuple(last(vals, f"{root}/{k}", "BarChart:color")[0, :3]) == P.MARKS[k][1]


def test_blueprint_views_show_only_their_own_entity(distinct):
    """Each view's query resolves to entities of the recording (no 'No data available'), and the
    2-D views of one field pull in that field alone (not, say, the lowest-cost depth under set O)."""
    import rerun.blueprint as rrb

    from dsviz.rerun.blueprint import sample_tab

    _, vals = distinct
    ents = set(vals)
    views = views_of(sample_tab("s0", "sample 0", has_gt=True, fused_activation=True))
    for view in views:
        origin = "/" + str(view.origin).strip("/")
        exprs = [view.contents] if isinstance(view.contents, str) else list(view.contents)
        for e in exprs:
            e = e.replace("$origin", origin)
            if e.endswith("/**"):
                assert any(x == e[:-3] or x.startswith(e[:-2]) for x in ents), (view.name, e)
            else:
                assert e in ents, (view.name, e)
        if isinstance(view, rrb.Spatial2DView) and not isinstance(view.contents, str):
            leaves = [e.split("/")[-1] for e in exprs]
            for field in ("occlusion_static", "occlusion_dynamic", "lowest_cost_depth_static",
                          "lowest_cost_depth_dynamic", "lowest_cost_depth_fused", "fusion_choice", "depth",
                          "mono_depth"):
                if field in leaves:
                    assert leaves == [field], (view.name, leaves)


# ------------------------------------------------------------------------------ validation: the diagnostic numbers
def validation_metrics():
    """What `dsdepth.training.validation.validate` hands the observers on synthetic data: the headline numbers and
    every diagnostic number under `diag/` (here diagnostic_metrics of the fixture, both samples pooled)."""
    from dsdepth.evaluation.diagnostic_metrics import diagnostic_metrics

    diag = diagnostic_metrics(distinct_diagnostics())
    assert any(v != v for v in diag.values())  # some region is empty (NaN): it must be skipped, not logged
    return {"loss": 0.25, "abs_rel": 0.3, **{f"diag/{k}": v for k, v in diag.items()}}


@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    metrics = validation_metrics()
    path = tmp_path_factory.mktemp("rrd") / "val.rrd"
    obs = RO.RerunObserver(RS.Sink("save", str(path)), every=1, num_samples=1, announce=False, max_pending=8)
    drive(obs, distinct_diagnostics(B=1), steps=2, validation=metrics)
    return metrics, read_values(path), path


def test_validation_logs_every_diagnostic_number_under_one_tree(validated):
    metrics, vals, path = validated
    logged = {e for e in vals if e.startswith("/val/diag/") and any("Scalars:scalars" in r for r in vals[e])}
    want = {f"/val/{k}" for k, v in metrics.items() if k.startswith("diag/") and np.isfinite(v)}
    assert logged == want and len(want) > 150
    for k, v in metrics.items():
        e = f"/val/{k}"
        if not np.isfinite(v):
            assert e not in logged, k
            continue
        rows = [r for r in vals[e] if "Scalars:scalars" in r]
        assert len(rows) == 1 and rows[0]["step"] == 2, (k, rows)
        assert rows[0]["Scalars:scalars"] == [pytest.approx(v, rel=1e-12)], k
    assert not any(e.startswith("/validation") or e.startswith("/diag") for e in vals)  # one tree only
    assert path.stat().st_size < 2e6  # a validation's ~180 numbers cost next to nothing


def test_validation_views_plot_their_own_series(validated):
    """The scalars tab's diagnostic views resolve to logged series, each named and coloured as the
    palette's volume (top-1 of static, dynamic, complementary, oracle) or the flow's region."""
    import rerun.blueprint as rrb

    from dsviz.rerun.blueprint import scalars_tab

    metrics, vals, _ = validated
    views = [v for h in scalars_tab(has_gt=True).contents if isinstance(h, rrb.Container) for v in h.contents]
    diag_views = [v for v in views if str(v.origin).strip("/") == "val/diag"]
    assert [v.name for v in diag_views] == ["top-1 on static visible pixels (validation)",
                                            "top-1 on moving pixels (validation)",
                                            "residual-flow end-point error, px (validation)"]
    expected = [[f"{v}/top1/static_visible" for v in ALL_VOLUMES], [f"{v}/top1/moving" for v in ALL_VOLUMES],
                ["residual_flow/epe/moving", "residual_flow/epe/static_visible"]]
    names = {"static": "static (CV_S)", "dynamic": "dynamic (CV_D)", "fused": "complementary (CV_com, Eq. 7)",
             "oracle": "oracle (RGB, true motion)"}
    for view, keys in zip(diag_views, expected):
        assert [c.replace("$origin/", "") for c in view.contents] == keys
        for k in keys:
            e = f"/val/diag/{k}"
            style = last(vals, e, "SeriesLines:names")
            v = k.split("/")[0]
            assert style == [names.get(v, "moving pixels" if k.endswith("moving") else "static visible pixels")], k
            if v in P.VOLUME_COLORS:
                assert tuple(last(vals, e, "SeriesLines:colors")[0, :3]) == P.VOLUME_COLORS[v]
            if np.isfinite(metrics[f"diag/{k}"]):
                assert last(vals, e, "Scalars:scalars") == [pytest.approx(metrics[f"diag/{k}"])]
    main = next(v for v in views if v.name == "validation metrics")
    assert list(main.contents) == ["$origin/**", "- $origin/diag/**"]  # the headline chart is not drowned
    assert not any(str(v.origin).startswith("val/diag") for h in scalars_tab(has_gt=False).contents
                   if isinstance(h, rrb.Container) for v in h.contents)


def test_no_oracle_without_the_true_pose(tmp_path):
    """Data without ground truth (an upload, KITTI): no oracle entity, bar or view -- nothing empty."""
    import rerun.blueprint as rrb

    from dsviz.rerun.blueprint import default_blueprint

    d = distinct_diagnostics(B=1, gt=False)
    path = RO.log_prediction(SimpleNamespace(diagnostics=d), RS.Sink("save", str(tmp_path / "p.rrd")))
    vals = read_values(path)
    assert not [e for e in vals if "/volumes/oracle" in e]
    for kind in P.PROBE_KINDS:
        assert not any("BarChart:values" in r for r in vals.get(f"/s0/curves/{kind}/oracle", []))
        assert "BarChart:values" in vals[f"/s0/curves/{kind}/fused"][-1]
    from dsviz.rerun.blueprint import sample_tab

    views = views_of(sample_tab("s0", "sample 0", has_gt=False, oracle=False))
    said = [" ".join([str(v.origin), str(v.name), *([v.contents] if isinstance(v.contents, str) else v.contents)])
            for v in views]
    assert not [t for t in said if "oracle" in t] and any("lowest_cost_depth_fused" in t for t in said)
    assert any("oracle" in " ".join(map(str, v.contents)) for v in views_of(sample_tab("s0", "s", has_gt=True))
               if not isinstance(v.contents, str))
    default_blueprint(1, has_gt=False, training=False, oracle=False)  # builds


def views_of(container):
    import rerun.blueprint as rrb

    out = []

    def walk(x):
        if isinstance(x, rrb.Container):
            for c in x.contents:
                walk(c)
        else:
            out.append(x)

    walk(container)
    return out


def test_training_logs_only_samples_matching_augmentation_left_alone(tmp_path):
    """Sample 0 augmented (its volume matched the current frame against itself): slot s0 shows
    sample 1, slot s1 sample 2; a batch with every sample augmented logs no diagnostics."""
    diag = distinct_diagnostics(B=3)
    path = tmp_path / "aug.rrd"
    obs = RO.RerunObserver(RS.Sink("save", str(path)), every=1, num_samples=2, announce=False, max_pending=8)
    mask = lambda *m: torch.tensor(m, dtype=torch.float32).view(-1, 1, 1, 1)
    obs.on_step(1, {}, SimpleNamespace(diagnostics=diag, augmentation_mask=mask(1, 0, 0)), {"total": 1.0},
                dict(epoch=0, rank=0))
    obs.on_step(2, {}, SimpleNamespace(diagnostics=diag, augmentation_mask=mask(1, 1, 1)), {"total": 1.0},
                dict(epoch=0, rank=0))
    obs.close()
    vals = read_values(path)
    for slot, b in ((0, 1), (1, 2)):
        rows = vals[f"/world/s{slot}/camera/depth"]
        assert [r["step"] for r in rows] == [1]
        np.testing.assert_allclose(rows[-1]["DepthImage:buffer"].astype(np.float32), P.sample_of(diag, b)["depth"],
                                   rtol=1e-3)
