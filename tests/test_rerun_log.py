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

import pytest
import torch

os.environ["RERUN_TELEMETRY_ENABLED"] = "false"
import rerun as rr  # noqa: E402

from dsviz import rerun_log as RL  # noqa: E402

RERUN = str(Path(sys.executable).parent / "rerun")


def read_rrd(path):
    """entity path -> {'timelines': set, 'components': set, 'shapes': [shape tuples], 'rows': int}
    parsed from `rerun rrd print -vvv` (Rerun's own reader)."""
    txt = subprocess.run([RERUN, "rrd", "print", "-vvv", str(path)], capture_output=True, text=True,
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
    from dsdepth.model import DSDepth

    cfg = get_preset("tiny").model
    torch.manual_seed(0)
    ds = SyntheticDataset(num_sequences=1, frames_per_sequence=batch_size + 2, size=(cfg.width, cfg.height))
    batch = torch.utils.data.default_collate([ds[i] for i in range(batch_size)])
    with torch.no_grad():
        return DSDepth(cfg).eval()(batch, diagnostics=True).diagnostics


@pytest.fixture(scope="module")
def diag():
    return tiny_diagnostics()


def drive(obs, diag, steps=3):
    """What the trainer does: wants_diagnostics -> forward -> on_step; one validation; close."""
    for step in range(1, steps + 1):
        out = SimpleNamespace(diagnostics=diag if obs.wants_diagnostics(step) else None)
        obs.on_step(step, {}, out, {"total": 1.0 / step, "photometric": 0.5},
                    dict(epoch=0, lr=1e-4, it_per_s=2.0, min_depth_bin=1.0, max_depth_bin=40.0, rank=0))
    obs.on_validation(steps, 0, {"abs_rel": 0.3, "a1": 0.5})
    obs.close()


def rerun_warnings(caplog):
    return [r for r in caplog.records if r.name == "dsviz.rerun" and r.levelno >= logging.WARNING]


D, h, w, H, W = 32, 24, 64, 96, 256  # tiny preset


def check_recording(path, steps, samples=2, gt=True, val=True):
    ents = read_rrd(path)
    shapes = {
        "world/{p}/camera/depth": (H, W), "world/{p}/camera/mono_depth": (H, W),
        "{p}/volumes/static/lowest_cost_depth_static": (h, w), "{p}/volumes/dynamic/lowest_cost_depth_dynamic": (h, w),
        "{p}/volumes/fused/lowest_cost_depth_fused": (h, w), "{p}/volumes/static/occlusion_static": (h, w),
        "{p}/volumes/dynamic/occlusion_dynamic": (h, w), "{p}/volumes/fused/fusion_choice": (h, w),
        "world/{p}/camera/consistency_mask": (H, W),
        "{p}/volumes/static/cost_static": (D, h, w), "{p}/volumes/dynamic/cost_dynamic": (D, h, w),
        "{p}/volumes/fused/cost_fused": (D, h, w),
    }
    if gt:
        shapes.update({"world/{p}/camera/gt_depth": (H, W), "world/{p}/camera/gt_dynamic_mask": (H, W)})
    present = ["world/{p}/camera/color", "world/{p}/source_camera/color_source", "{p}/warps/warped_static",
               "{p}/warps/warped_dynamic", "{p}/warps/photometric_error_static", "{p}/warps/photometric_error_dynamic",
               "{p}/flows/residual_flow", "{p}/flows/rigid_flow", "{p}/flows/residual_flow/arrows",
               "{p}/flows/rigid_flow/arrows", "world/{p}/points/rgb", "world/{p}/camera", "world/{p}/source_camera",
               "world/{p}/camera/probes"] + (["world/{p}/points/abs_rel", "{p}/curves/moving/true_depth"] if gt else [])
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
    for kind in ("moving", "occluded", "static"):  # matching curves: one strip per volume (+ true depth)
        for v in ("static", "dynamic", "fused") + (("true_depth",) if gt else ()):
            assert "LineStrips2D:strips" in ents[f"/s0/curves/{kind}/{v}"]["components"], (kind, v)
    for name in ("total", "photometric"):
        e = ents[f"/train/loss/{name}"]
        assert e["rows"] == steps and "step" in e["timelines"]
    for name in ("lr", "it_per_s", "depth_bins/min_depth_bin", "depth_bins/max_depth_bin"):
        assert f"/train/{name}" in ents
    assert ("/val/abs_rel" in ents) == val
    v = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True)
    assert v.returncode == 0, v.stdout + v.stderr
    return ents


def test_observer_logs_every_diagnostic(tmp_path, diag, caplog):
    rrd = tmp_path / "x.rrd"
    args = SimpleNamespace(rerun_save=str(rrd), rerun_connect=None, rerun_spawn=False, log_rerun=False, log_every=1)
    obs = RL.RerunObserver.from_args(args, tmp_path, max_pending=8)  # keep every step (the fake trainer is fast)
    drive(obs, diag, steps=3)
    assert not rerun_warnings(caplog), [r.getMessage() for r in rerun_warnings(caplog)]
    assert obs.logged_steps == 3 and obs.dropped == 0
    ents = check_recording(rrd, steps=3)
    assert ents["/world/s0/camera/depth"]["rows"] == 3


def dsviz_train(tmp_path, *flags, steps=3):
    """A real `dsviz train` of the tiny preset, as small as it gets: batch 1, 5 frames, no validation."""
    cmd = [sys.executable, "-m", "dsviz.cli", "train", "--preset", "tiny", "--steps", str(steps), "--log-every", "1",
           "--batch-size", "1", "--synthetic-sequences", "1", "--synthetic-frames", "5",
           "--set", "data.synthetic_val_sequences=0", "--no-snapshots", "--no-progress", "--out", str(tmp_path / "run"),
           *flags]
    env = dict(os.environ, RERUN_TELEMETRY_ENABLED="false", OMP_NUM_THREADS="2")
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)


def test_dsviz_train_rerun_save_reads_back(tmp_path):
    rrd = tmp_path / "X.rrd"
    r = dsviz_train(tmp_path, "--rerun-save", str(rrd))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "warning" not in (r.stdout + r.stderr).lower(), r.stderr[-2000:]
    ents = check_recording(rrd, steps=3, samples=1, val=False)
    assert ents["/world/s0/camera/depth"]["rows"] == 3 and "/s1/volumes/fused/lowest_cost_depth_fused" not in ents


def test_dsviz_train_connect_nothing_listens(tmp_path):
    r = dsviz_train(tmp_path, "--rerun-connect", f"rerun+http://127.0.0.1:{free_port()}/proxy", steps=1)
    assert r.returncode == 0, r.stderr[-2000:]
    out = r.stdout + r.stderr
    assert out.lower().count("warning") == 1 and "nothing listens" in out, out[-2000:]
    assert "done: step 1" in r.stdout


def test_log_rerun_alone_saves_in_run_dir(tmp_path, capsys):
    args = SimpleNamespace(rerun_save=None, rerun_connect=None, rerun_spawn=False, log_rerun=True, log_every=7)
    assert RL.sink_from_args(args, tmp_path / "recording.rrd") == RL.Sink("save", str(tmp_path / "recording.rrd"))
    obs = RL.RerunObserver.from_args(args, tmp_path)
    assert obs.every == 7 and obs.wants_diagnostics(1) and obs.wants_diagnostics(14) and not obs.wants_diagnostics(8)
    obs.close()
    assert f"open it with: " in capsys.readouterr().out and (tmp_path / "recording.rrd").exists()
    none = SimpleNamespace(rerun_save=None, rerun_connect=None, rerun_spawn=False, log_rerun=False)
    assert RL.RerunObserver.from_args(none, tmp_path) is None


def test_resumed_run_continues_one_recording(tmp_path, diag):
    """A resumed run writes recording.part2.rrd under the first session's recording id, so Rerun
    merges both parts into one timeline (checked with `rerun rrd merge`, Rerun's own merge)."""
    args = SimpleNamespace(rerun_save=None, rerun_connect=None, rerun_spawn=False, log_rerun=True, log_every=1)
    first = RL.RerunObserver.from_args(args, tmp_path, max_pending=8, announce=False)
    drive(first, diag, steps=2)
    second = RL.RerunObserver.from_args(args, tmp_path, max_pending=8, announce=False)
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
        txt = subprocess.run([RERUN, "rrd", "print", "-vvv", str(p)], capture_output=True, text=True, check=True,
                             env=dict(os.environ, RERUN_TELEMETRY_ENABLED="false")).stdout
        ids |= set(re.findall(r'StoreId\(\s*Recording,\s*"dsviz",\s*"([^"]+)"', txt))
    assert ids == {first.recording_id}
    merged = tmp_path / "merged.rrd"
    with open(merged, "wb") as f:
        subprocess.run([RERUN, "rrd", "merge", *map(str, parts)], stdout=f, check=True,
                       env=dict(os.environ, RERUN_TELEMETRY_ENABLED="false"))
    ents = read_rrd(merged)
    assert ents["/train/loss/total"]["rows"] == 4
    assert ents["/world/s0/camera/depth"]["rows"] == 4


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_where_nothing_listens_warns_once(diag, caplog):
    obs = RL.RerunObserver(RL.Sink("connect", RL.normalise_url(f"127.0.0.1:{free_port()}")), every=1)
    t0 = time.perf_counter()
    drive(obs, diag, steps=3)
    assert time.perf_counter() - t0 < 20
    warns = rerun_warnings(caplog)
    assert len(warns) == 1 and "nothing listens" in warns[0].getMessage(), [r.getMessage() for r in warns]
    assert not obs.enabled and not obs.wants_diagnostics(10)


def test_full_disk_turns_logging_off(tmp_path, diag, caplog, monkeypatch):
    obs = RL.RerunObserver(RL.Sink("save", str(tmp_path / "d.rrd")), every=1, announce=False)
    real = RL.shutil.disk_usage
    monkeypatch.setattr(RL.shutil, "disk_usage", lambda p: real(p)._replace(free=1 << 20))
    drive(obs, diag, steps=3)
    warns = rerun_warnings(caplog)
    assert len(warns) == 1 and "MB left" in warns[0].getMessage()
    assert obs.logged_steps == 0 and not obs.enabled


def test_full_queue_drops_the_oldest(tmp_path, diag, monkeypatch):
    gate = threading.Event()
    real_open = RL.open_recording
    monkeypatch.setattr(RL, "open_recording", lambda *a, **k: (gate.wait(30), real_open(*a, **k))[1])
    obs = RL.RerunObserver(RL.Sink("save", str(tmp_path / "q.rrd")), every=1, max_pending=2, announce=False)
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
    pred = SimpleNamespace(diagnostics=RL.first_samples(diag, 1))
    args = SimpleNamespace(rerun_save=None, rerun_connect=None, rerun_spawn=False, log_rerun=True,
                           out=str(tmp_path / "pred.npz"))
    path = RL.log_prediction(pred, args)
    assert path == tmp_path / "prediction.rrd"
    ents = read_rrd(path)
    e = ents["/world/s0/camera/depth"]
    assert "frame" in e["timelines"] and "step" not in e["timelines"] and (H, W) in e["shapes"]
    assert "/s1/volumes/fused/lowest_cost_depth_fused" not in ents
