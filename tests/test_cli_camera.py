"""The command line keeps the true camera: `infer` reads K.txt beside the frames and says which K it used,
identical frames warn, `synth --preset tiny` writes the preset's sensor windows, `eval` warns in one line
on another focal length; one --device default; `export-gt`; `demo-run` passes the Rerun flags on."""
import argparse

import numpy as np
from PIL import Image
import pytest

from dsviz.cli import build_parser, main
from dsviz.examples import EXAMPLES_DIR


def _subparsers():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


@pytest.fixture
def eager(monkeypatch):
    monkeypatch.setenv("DSVIZ_NO_COMPILE", "1")


def test_infer_reads_K_txt_beside_the_frames_and_says_so(tmp_path, capsys, eager):
    ex = EXAMPLES_DIR / "scene1"
    out = tmp_path / "p.npz"
    assert main(["infer", "--weights", "demo", "--prev", str(ex / "prev.png"), "--cur", str(ex / "cur.png"),
                 "--out", str(out)]) == 0
    text = capsys.readouterr().out
    K = np.loadtxt(ex / "K.txt")
    wh = "{}x{}".format(*Image.open(ex / "cur.png").size)
    assert f"intrinsics fx={K[0, 0]:.1f} fy={K[1, 1]:.1f} cx={K[0, 2]:.1f} cy={K[1, 2]:.1f} px ({wh}) from {ex / 'K.txt'}" in text
    with np.load(out) as z:  # the network ran on that K (same size: unchanged)
        np.testing.assert_allclose(z["K"][0], K, atol=1e-4)
    # --intrinsics wins; without either, the default is named as such
    frames = tmp_path / "f"
    frames.mkdir()
    for n in ("prev.png", "cur.png"):
        (frames / n).write_bytes((ex / n).read_bytes())
    assert main(["infer", "--prev", str(frames / "prev.png"), "--cur", str(frames / "cur.png"), "--out", str(out),
                 "--intrinsics", "700,700,100,40"]) == 0
    assert f"cx=100.0 cy=40.0 px ({wh}) from --intrinsics" in capsys.readouterr().out
    assert main(["infer", "--prev", str(frames / "prev.png"), "--cur", str(frames / "cur.png"), "--out", str(out)]) == 0
    assert "from the model's default (no --intrinsics, no K.txt beside --cur)" in capsys.readouterr().out
    (frames / "K.txt").write_text("not a matrix\n")
    assert main(["infer", "--prev", str(frames / "prev.png"), "--cur", str(frames / "cur.png"), "--out", str(out)]) == 2
    assert "K.txt: expected a 3x3 intrinsics matrix" in capsys.readouterr().err


def test_infer_warns_on_identical_frames(tmp_path, capsys, eager):
    ex = EXAMPLES_DIR / "scene0"
    assert main(["infer", "--prev", str(ex / "cur.png"), "--cur", str(ex / "cur.png"), "--out",
                 str(tmp_path / "p.npz")]) == 0
    assert "warning: no motion between the frames: the cost volumes see no parallax" in capsys.readouterr().out


def test_synth_tiny_writes_the_presets_camera(tmp_path, capsys):
    from dsdepth.config import get_preset
    from dsdepth.data.synthetic import SyntheticDataset

    cfg = get_preset("tiny")
    assert main(["synth", "--out", str(tmp_path / "s"), "--sequences", "1", "--frames", "3"]) == 0
    sensor = cfg.data.synthetic_sensor
    cam = f"windows of a {sensor[0]}x{sensor[1]} sensor (preset tiny)" if sensor else "whole field of view"
    assert cam in capsys.readouterr().out
    K = np.loadtxt(tmp_path / "s" / "00" / "K.txt")
    # the same path as the training data: the preset's first training sequence has this very K
    train = SyntheticDataset(split="train", num_sequences=1, frames_per_sequence=3, size=(cfg.model.width, cfg.model.height),
                             seed=cfg.data.seed, sensor=cfg.data.synthetic_sensor, cache_dir=False)
    np.testing.assert_allclose(K, train.sequences[0].K)
    fx0 = cfg.model.default_intrinsics[0] * cfg.model.width
    assert K[0, 0] == pytest.approx(fx0)  # the tiny model's own focal length
    assert main(["synth", "--out", str(tmp_path / "n"), "--preset", "none", "--size", "320x96", "--sequences", "1",
                 "--frames", "3"]) == 0
    assert np.loadtxt(tmp_path / "n" / "00" / "K.txt")[0, 0] == pytest.approx(0.58 * 320)  # --size, whole view


def test_eval_warns_when_the_focal_length_differs(tmp_path, capsys, eager):
    import json

    from dsdepth.data.synthetic import write_sequences
    from dsdepth.predictor import DEMO_WEIGHTS

    # 256x96 windows of a 1280x384 sensor: fx = 742.4 px, not the demo model's
    write_sequences(tmp_path / "n", sequences=1, frames=3, size=(256, 96), sensor=(1280, 384), log=lambda *a: None)
    fx_model = json.loads((DEMO_WEIGHTS / "dsviz_config.json").read_text())["model"]["default_intrinsics"][0] * 256
    assert abs(fx_model - 742.4) > 0.02 * 742.4
    assert main(["eval", "--weights", "demo", "--data", "synthetic", "--data-path", str(tmp_path / "n"),
                 "--no-diagnostics", "--max-batches", "1"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "differ from the camera" in ln]
    assert len(lines) == 1 and "fx=742.4" in lines[0] and f"fx={fx_model:.1f}" in lines[0], lines


def test_one_device_default_in_every_command():
    defaults = {name: next(a.default for a in sp._actions if "--device" in a.option_strings)
                for name, sp in _subparsers().items() if any("--device" in a.option_strings for a in sp._actions)}
    assert {"train", "eval", "infer", "view", "demo", "demo-run"} <= set(defaults)
    assert set(defaults.values()) == {"auto"}, defaults


def test_export_gt_writes_where_eval_reads(tmp_path, capsys):
    from dsdepth.evaluation.evaluate import load_ground_truth
    from tests import real_fixtures as F

    root = F.write_kitti(tmp_path)
    splits = tmp_path / "splits"
    (splits / "eigen").mkdir(parents=True)
    (splits / "eigen" / "test_files.txt").write_text(F.kitti_line(2) + "\n")
    assert main(["export-gt", "--data-path", str(root), "--splits-dir", str(splits)]) == 0
    assert f"wrote 1 ground-truth depth maps (eigen, from velodyne) to {splits / 'eigen' / 'gt_depths.npz'}" \
        in capsys.readouterr().out
    gt = load_ground_truth("eigen", splits)
    assert gt[0][15, 54] == 9.0 and gt[0][13, 51] == 19.0  # the fixture's two scan points (test_kitti)
    assert main(["export-gt", "--data-path", str(tmp_path / "nope"), "--splits-dir", str(splits)]) == 2
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize("flags, expected", [([], ["--log-rerun"]), (["--rerun-spawn"], ["--rerun-spawn"]),
                                             (["--rerun-connect", "rerun+http://127.0.0.1:9/proxy"],
                                              ["--rerun-connect", "rerun+http://127.0.0.1:9/proxy"])])
def test_demo_run_passes_the_rerun_flags_on(flags, expected, tmp_path, monkeypatch):
    from dsviz.commands import train

    seen = {}

    def fake_run(args):
        seen.update(vars(args))
        return 1  # stop before the "next" lines

    monkeypatch.setattr(train, "run", fake_run)
    assert main(["demo-run", "--out", str(tmp_path / "d"), "--steps", "1"] + flags) == 1
    assert seen["log_rerun"] == (expected == ["--log-rerun"])
    assert seen["rerun_spawn"] == ("--rerun-spawn" in expected)
    assert seen["rerun_connect"] == (expected[1] if expected[0] == "--rerun-connect" else None)


def test_demo_run_continues_the_checkpoints_own_last_stage(tmp_path, monkeypatch):
    """demo-run from the shipped checkpoint takes the rate and the freezes of the checkpoint's config (its last
    stage) and its loss, where they differ from the preset's; --from-scratch takes the preset's schedule."""
    import json
    from dataclasses import asdict

    import dsdepth.predictor
    from dsdepth.config import get_preset
    from dsviz.commands import train

    cfg = get_preset("tiny")
    saved = {"loss": dict(asdict(cfg.loss), consistency_weight=0.5),
             "train": dict(asdict(cfg.train), lr=1e-4, freeze_pose_net=True, freeze_flow_net=True, steps=2400)}
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "dsviz_config.json").write_text(json.dumps(saved))
    monkeypatch.setattr(dsdepth.predictor, "demo_weights", lambda: tmp_path / "w")
    seen = {}
    monkeypatch.setattr(train, "run", lambda args: seen.update(vars(args)) or 1)
    assert main(["demo-run", "--out", str(tmp_path / "d"), "--steps", "1", "--no-rerun"]) == 1
    assert sorted(seen["overrides"]) == ["loss.consistency_weight=0.5", "train.freeze_flow_net=true",
                                    "train.freeze_pose_net=true", "train.lr=0.0001"]  # not its steps
    assert seen["steps"] == 1
    seen.clear()
    assert main(["demo-run", "--out", str(tmp_path / "s"), "--steps", "1", "--no-rerun", "--from-scratch"]) == 1
    assert not seen["overrides"]


def test_view_frames_reads_K_txt_with_the_principal_point_outside(tmp_path):
    """`dsviz view --frames` (scan_frames) takes the folder's K.txt, a sensor window's cx = -112 included."""
    from dsviz.viser.frames import scan_frames

    ex = EXAMPLES_DIR / "scene2"
    (tmp_path / "000000.png").write_bytes((ex / "prev.png").read_bytes())
    (tmp_path / "000001.png").write_bytes((ex / "cur.png").read_bytes())
    K = np.loadtxt(ex / "K.txt")
    K[0, 2] = -112.0  # a window of a wider sensor, left of the principal point
    np.savetxt(tmp_path / "K.txt", K)
    ff = scan_frames(tmp_path)
    np.testing.assert_allclose(ff.K, K)
    assert ff.K[0, 2] == -112 and ff.K_source == str(tmp_path / "K.txt")
