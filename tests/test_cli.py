"""One command-line convention for every `dsviz` command: each flag documented, `--device` checked
in one place (one line, exit 2), `--weights demo` wherever a weights folder goes, `--resume` refusing
flags that would change the run, and `infer --fast` working."""
import argparse

import numpy as np
import pytest
import torch

from dsviz.cli import build_parser, main
from tests.train_utils import synth_cache  # noqa: F401  (fixture)

def _examples():
    from dsviz.examples import EXAMPLES_DIR

    return EXAMPLES_DIR / "scene0"


def _subparsers():
    p = build_parser()
    (sub,) = [a for a in p._actions if isinstance(a, argparse._SubParsersAction)]
    return sub.choices


def _one_error_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    return lines[0]


def _minimal_argv(name, sp):
    """The command with a placeholder for each required flag (the first of a required group)."""
    argv = [name]
    grouped = set()
    for g in sp._mutually_exclusive_groups:
        grouped.update(id(a) for a in g._group_actions)
        if g.required:
            argv += [g._group_actions[0].option_strings[0], "placeholder"]
    for a in sp._actions:
        if a.required and id(a) not in grouped and not a.option_strings:  # a positional: its first choice
            argv += [next(iter(a.choices)) if a.choices else "placeholder"]
        elif a.required and id(a) not in grouped:
            argv += [a.option_strings[0], "1" if a.type in (int, float) else "placeholder"]
    return argv


def test_every_command_and_flag_has_help():
    commands = _subparsers()
    assert {"train", "eval", "infer", "view", "demo", "synth", "demo-run"} <= set(commands)
    missing = [f"{name} {'/'.join(a.option_strings) or a.dest}" for name, sp in commands.items() for a in sp._actions
               if not isinstance(a, argparse._HelpAction) and not (a.help or "").strip()]
    assert missing == [], f"flags without help text: {missing}"


def _bad_devices():
    bad = ["cuda:99", "tpu"]  # never available / unknown on any machine
    if not torch.cuda.is_available():
        bad.append("cuda")
    return bad


@pytest.mark.parametrize("device", _bad_devices())
def test_bad_device_is_one_line_in_every_command(device, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing may be written anywhere before the check
    with_device = {name: sp for name, sp in _subparsers().items()
                   if any("--device" in a.option_strings for a in sp._actions)}
    assert {"train", "eval", "infer", "view", "demo", "demo-run"} <= set(with_device)
    for name, sp in with_device.items():
        argv = _minimal_argv(name, sp) + ["--device", device]
        assert main(argv) == 2, argv
        line = _one_error_line(capsys.readouterr().err)
        assert line.startswith(f"dsviz {name}: error: --device") and device in line, line
    assert list(tmp_path.iterdir()) == []


def test_device_names():
    from dsdepth.device import resolve_device

    assert resolve_device("cpu") == "cpu" and resolve_device(" CPU ") == "cpu"
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    for bad in ("", "gpu", "cuda:x", "xla"):
        with pytest.raises(ValueError, match="--device"):
            resolve_device(bad)


def test_weights_demo_everywhere_a_weights_folder_goes():
    from dsdepth.checkpoint import resolve_weights as checkpoint_resolve_weights
    from dsdepth.predictor import demo_weights, resolve_weights

    for name, sp in _subparsers().items():
        for a in sp._actions:
            if "--weights" in a.option_strings:
                assert "'demo'" in a.help, (name, a.help)
    assert resolve_weights("demo") == checkpoint_resolve_weights("demo", newest_without_last=True) == demo_weights()


def test_demo_weights_missing_is_one_line(monkeypatch, tmp_path, capsys):
    from dsdepth import checkpoint

    monkeypatch.setattr(checkpoint, "DEMO_WEIGHTS", tmp_path / "gone")
    ex = _examples()
    assert main(["infer", "--prev", str(ex / "prev.png"), "--cur", str(ex / "cur.png"), "--out",
                 str(tmp_path / "p.npz")]) == 2
    assert "demo checkpoint is not in" in _one_error_line(capsys.readouterr().err)
    # demo-run refuses instead of training from random weights
    assert main(["demo-run", "--steps", "1", "--no-rerun", "--out", str(tmp_path / "demo")]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "demo checkpoint is not in" in line and "--from-scratch" in line
    assert not (tmp_path / "demo").exists()


def test_eval_takes_weights_demo(capsys, synth_cache):
    assert main(["eval", "--weights", "demo", "--data", "synthetic", "--synthetic-sequences", "1",
                 "--synthetic-frames", "3", "--max-batches", "1"]) == 0
    out = capsys.readouterr().out
    assert "synthetic, whole image, 1 images" in out and "DS-Depth" in out


def test_eval_moving_objects_under_their_own_or_the_image_scale(capsys, synth_cache, tmp_path):
    """--dynamic-only scales the object pixels on their own (ManyDepth's object evaluation); with
    --scale-from image by the whole image's ratio, which the JSON records and the header names."""
    import json

    res = {}
    for scale in ("region", "image"):
        out = tmp_path / f"{scale}.json"
        assert main(["eval", "--weights", "demo", "--synthetic-sequences", "1", "--synthetic-frames", "3",
                     "--max-batches", "1", "--no-diagnostics", "--dynamic-only", "--scale-from", scale,
                     "--json", str(out)]) == 0
        res[scale] = json.loads(out.read_text())
    text = capsys.readouterr().out
    assert "dynamic regions, 1 images, median scaling of the whole image" in text
    assert res["image"]["region"] == {"dynamic_only": True, "median_scaling": True, "scale_from": "image"}
    assert res["region"]["region"]["scale_from"] == "region"
    assert res["region"]["multi"]["ratio_median"] != res["image"]["multi"]["ratio_median"]
    assert res["region"]["multi"]["abs_rel"] != res["image"]["multi"]["abs_rel"]


def test_eval_synthetic_split_reads_the_training_scenes(capsys, synth_cache, tmp_path):
    """--synthetic-split train scores the scenes the weights were trained on (not the test ones): the
    gap between the two is the overfitting a user reads off."""
    import json

    from dsdepth.data.synthetic import SyntheticDataset

    res = {}
    for split in ("train", "test"):
        out = tmp_path / f"{split}.json"
        assert main(["eval", "--weights", "demo", "--synthetic-sequences", "1", "--synthetic-frames", "3",
                     "--max-batches", "1", "--no-diagnostics", "--synthetic-split", split, "--json", str(out)]) == 0
        res[split] = json.loads(out.read_text())["multi"]
    text = capsys.readouterr().out
    assert "synthetic (train scenes), whole image, 1 images" in text
    assert "synthetic, whole image, 1 images" in text
    assert res["train"]["abs_rel"] != res["test"]["abs_rel"]
    # the train scene is the trainer's first sequence: same seed rule, different from the test's
    tr = SyntheticDataset(split="train", num_sequences=1, frames_per_sequence=3)
    te = SyntheticDataset(split="test", num_sequences=1, frames_per_sequence=3)
    assert not torch.equal(torch.as_tensor(tr[0]["color/0"]), torch.as_tensor(te[0]["color/0"]))


def test_eval_score_size_reads_the_same_scenes_rendered_at_another_size(capsys, synth_cache, tmp_path):
    """--score-size scores the predictions against the same test scenes' truth rendered at WxH: at the model's
    own size it is the plain evaluation exactly; at the other of 256x96 and 512x192 the numbers move a little (the
    same scenes, not other ones: far closer than two scenes are), the outlines' pixel share goes as 1 / width,
    and a bad use is one line."""
    import json

    from dsviz.examples import shipped_model_size

    own = shipped_model_size()
    other = (256, 96) if own != (256, 96) else (512, 192)
    o, b = (f"{w}x{h}" for w, h in (own, other))
    res = {}
    for name, extra in (("plain", []), ("own", ["--score-size", o]), ("big", ["--score-size", b]),
                        ("big-moving", ["--score-size", b, "--dynamic-only"]), ("moving", ["--dynamic-only"])):
        out = tmp_path / f"{name}.json"
        assert main(["eval", "--weights", "demo", "--synthetic-sequences", "1", "--synthetic-frames", "3",
                     "--max-batches", "1", "--no-diagnostics", "--json", str(out)] + extra) == 0
        res[name] = json.loads(out.read_text())
    text = capsys.readouterr().out
    assert f"| {o} on {b} |" in text
    assert res["own"]["multi"] == res["plain"]["multi"] and res["own"]["scored_at"] == list(own)
    assert res["big"]["scored_at"] == list(other)
    for x, y in (("big", "plain"), ("big-moving", "moving")):
        assert res[x]["multi"]["abs_rel"] != res[y]["multi"]["abs_rel"]
        assert abs(res[x]["multi"]["abs_rel"] - res[y]["multi"]["abs_rel"]) < 0.1 * res[y]["multi"]["abs_rel"]
    share = res["big"]["edges"]["pixel_share"] / res["plain"]["edges"]["pixel_share"]
    ratio = own[0] / other[0]  # the outlines are a few pixels wide at every size: their share goes as 1 / width
    assert 0.8 * ratio < share < 1.2 * ratio, share
    assert main(["eval", "--weights", "demo", "--data", "kitti", "--score-size", "512x192"]) != 0
    line = _one_error_line(capsys.readouterr().err)
    assert "--score-size" in line and "own ground truth" in line
    assert main(["eval", "--weights", "demo", "--score-size", "500x7"]) != 0
    assert "--score-size 500x7" in _one_error_line(capsys.readouterr().err)


def test_eval_synthetic_split_refuses_a_data_folder(capsys, tmp_path):
    assert main(["eval", "--weights", "demo", "--data-path", str(tmp_path), "--synthetic-split", "train"]) != 0
    line = _one_error_line(capsys.readouterr().err)
    assert "--synthetic-split train" in line and "--data-path" in line


# ---------------------------------------------------------------- --resume

def _saved_run(tmp_path, checkpoint=True):
    from dsdepth.config import get_preset

    run = tmp_path / "run"
    run.mkdir()
    cfg = get_preset("tiny")
    cfg.train.steps, cfg.train.checkpoint_every = 10, 50
    cfg.loss.pyramid_distillation = False
    (run / "config.json").write_text(cfg.to_json())
    if checkpoint:
        (run / "weights_5").mkdir()
        (run / "weights_5" / "trainer_state.pth").write_bytes(b"")
    return run, cfg


def _build(run, *flags):
    from dsviz.commands.train import build_config

    args = build_parser().parse_args(["train", "--out", str(run), "--resume", *flags])
    return build_config(args, run)


@pytest.mark.parametrize("flags, named", [
    (["--lr", "0.5"], "--lr 0.5"),
    (["--batch-size", "7"], "--batch-size 7"),
    (["--set", "loss.apm=false"], "--set loss.apm=false"),
    (["--set", "loss.apm=true", "--set", "loss.apm=false"], "--set loss.apm=false"),  # the later one counts
    (["--preset", "paper-kitti"], "--preset paper-kitti"),
    (["--size", "128x64"], "--size 128x64"),
    (["--fusion", "static"], "--fusion static"),
    (["--data", "kitti"], "--data kitti"),
    (["--seed", "3"], "--seed 3"),
    (["--pretrained"], "--pretrained"),
    (["--checkpoint-every", "7"], "--checkpoint-every 7"),
    (["--weights", "demo"], "--weights demo"),
])
def test_resume_refuses_a_flag_that_changes_the_run(flags, named, tmp_path, capsys):
    run, _ = _saved_run(tmp_path)
    assert main(["train", "--out", str(run), "--resume", *flags]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert line.startswith("dsviz train: error: --resume: ") and named in line, line
    assert sorted(p.name for p in run.iterdir()) == ["config.json", "weights_5"]


def test_resume_accepts_flags_equal_to_the_saved_config(tmp_path):
    run, saved = _saved_run(tmp_path)
    # a --set overridden by a later one of the same key (as the pipeline's arms add theirs) is not compared
    cfg = _build(run, "--preset", "tiny", "--data", "synthetic", "--size", "256x96", "--checkpoint-every", "50",
                 "--set", "loss.pyramid_distillation=true", "--set", "loss.pyramid_distillation=false",
                 "--set", "train.steps=10", "--lr", "3e-4",
                 "--steps", "20", "--num-workers", "2", "--device", "cpu", "--threads", "1")
    assert cfg.train.steps == 20 and cfg.train.num_workers == 2  # what may change
    cfg.train.steps, cfg.train.num_workers = saved.train.steps, saved.train.num_workers
    assert cfg == saved


def test_resume_without_a_checkpoint_is_a_fresh_start_with_weights(tmp_path):
    run, saved = _saved_run(tmp_path, checkpoint=False)
    assert _build(run, "--weights", "demo") == saved  # nothing to continue yet: --weights starts the run


# ---------------------------------------------------------------- infer --fast

def test_infer_fast_is_the_default_warm_up(tmp_path, capsys, monkeypatch):
    # --fast is kept for old scripts and changes nothing: with or without it infer warms the model up once,
    # before its prediction, and writes the same depth -- the demo model's depth of the example pair
    # (eager here; the compiled path itself: tests/test_fast.py)
    from dsdepth.data.transforms import load_rgb
    from dsdepth.model import compiled
    from dsdepth.predictor import Predictor

    monkeypatch.setenv("DSVIZ_NO_COMPILE", "1")
    ex = _examples()
    calls, warm_up, predict = [], compiled.warm_up, Predictor.predict
    monkeypatch.setattr(compiled, "warm_up", lambda model, *a, **k: calls.append("warm_up") or warm_up(model, *a, **k))
    monkeypatch.setattr(Predictor, "predict", lambda self, *a, **k: calls.append("predict") or predict(self, *a, **k))
    depths = []
    for flags in ([], ["--fast"]):
        calls.clear()
        out = tmp_path / f"p{len(flags)}.npz"
        assert main(["infer", *flags, "--prev", str(ex / "prev.png"), "--cur", str(ex / "cur.png"),
                     "--out", str(out)]) == 0
        assert calls == ["warm_up", "predict"], flags
        assert "fast: eager cost volumes (DSVIZ_NO_COMPILE is set)" in capsys.readouterr().out
        with np.load(out) as z:
            depths.append(z["depth_full"])
    np.testing.assert_array_equal(depths[0], depths[1])
    want = predict(Predictor.from_pretrained("demo", compile=False), load_rgb(ex / "prev.png"), load_rgb(ex / "cur.png"))
    assert depths[0].shape == load_rgb(ex / "cur.png").shape[:2]  # the example's own size
    np.testing.assert_allclose(depths[0], want.depth, rtol=1e-5)
