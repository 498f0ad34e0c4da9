"""`dsviz demo-run` (what `make demo` runs): one step from the shipped checkpoint, then the next commands; a run
of another start (an older shipped checkpoint, --from-scratch switched) is set aside, not resumed."""
import json
import subprocess

from tests.train_utils import REPO, dsviz_cmd, env, synth_cache  # noqa: F401  (fixture)


def test_demo_run_continues_the_shipped_checkpoint(tmp_path, synth_cache):
    run = tmp_path / "demo"
    r = subprocess.run(dsviz_cmd("demo-run", "--steps", "1", "--no-rerun", "--threads", "1", "--num-workers", "0",
                                 "--out", run), cwd=REPO, env=env(synth_cache), capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "--weights demo" in r.stdout  # `dsviz train --weights demo`, the shipped checkpoint by name
    assert "starting from the weights in" in r.stdout and "demo_weights" in r.stdout, r.stdout[-2000:]
    assert "done: step 1" in r.stdout
    # the checkpoint's own loss, last schedule and size go on where they differ from the preset's, with its values
    saved = json.loads((REPO / "assets" / "demo_weights" / "dsviz_config.json").read_text())
    line = r.stdout.splitlines()[0].split()
    for item in (line[i + 1] for i, a in enumerate(line) if a == "--set"):
        key, value = item.split("=", 1)
        part, name = key.split(".")
        assert part in ("loss", "train", "model") and json.loads(value) == saved[part][name], item
    from dsdepth.config import get_preset
    from dsviz.commands.demo_run import CARRIED_MODEL

    tiny = get_preset("tiny").model
    for k in CARRIED_MODEL:  # a checkpoint of another size than the preset's trains at its own (the shipped one)
        assert (saved["model"][k] == getattr(tiny, k)) != (f"model.{k}={saved['model'][k]}" in line), k
    assert f"dsviz demo --weights {run / 'last'}" in r.stdout
    assert (run / "last" / "encoder.pth").is_file()

    # a second `make demo` continues its own checkpoint: no --weights, and the same flags pass --resume's check
    r = subprocess.run(dsviz_cmd("demo-run", "--steps", "2", "--no-rerun", "--threads", "1", "--num-workers", "0",
                                 "--out", run), cwd=REPO, env=env(synth_cache), capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "--weights" not in r.stdout.splitlines()[0] and "resuming from" in r.stdout, r.stdout[-2000:]
    assert "done: step 2" in r.stdout

    # a demo run of another start is not resumed as if it were the shipped model's: moved aside (kept), and afresh
    r = subprocess.run(dsviz_cmd("demo-run", "--steps", "1", "--no-rerun", "--threads", "1", "--num-workers", "0",
                                 "--from-scratch", "--out", run), cwd=REPO, env=env(synth_cache), capture_output=True,
                       text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    old = tmp_path / "demo.old-2"
    assert f"moved it to {old}" in r.stdout and (old / "weights_2" / "encoder.pth").is_file(), r.stdout[-2000:]
    assert "resuming from" not in r.stdout and "done: step 1" in r.stdout
    assert json.loads((run / "demo_start.json").read_text()) == {"start": "scratch"}


def test_a_demo_run_resumes_only_its_own_start(tmp_path):
    """set_aside_other_start: the same start resumes; another, or a run without a record, is moved aside."""
    from dsviz.commands.demo_run import set_aside_other_start, start_id

    shipped = start_id(False)
    assert shipped.startswith("demo:") and shipped == start_id(False) and start_id(True) == "scratch"
    run = tmp_path / "demo"
    assert set_aside_other_start(run, shipped) is None  # nothing there yet: recorded for the run to come
    (run / "weights_50").mkdir()
    (run / "weights_50" / "encoder.pth").write_bytes(b"x")
    (run / "weights_50" / "trainer_state.pth").write_bytes(b"s")  # what makes it a checkpoint
    assert set_aside_other_start(run, shipped) is None and (run / "weights_50").is_dir()  # its own start: resume
    (run / "demo_start.json").write_text(json.dumps({"start": "demo:0123456789abcdef"}))  # an older shipped one
    moved = set_aside_other_start(run, shipped)
    assert moved == tmp_path / "demo.old-50" and (moved / "weights_50" / "encoder.pth").read_bytes() == b"x"
    assert not (run / "weights_50").exists() and json.loads((run / "demo_start.json").read_text())["start"] == shipped
    (run / "weights_10").mkdir()
    (run / "weights_10" / "trainer_state.pth").write_bytes(b"s")
    (run / "demo_start.json").unlink()  # a run from before the record: not known to be the shipped model's
    assert set_aside_other_start(run, shipped) == tmp_path / "demo.old-10"
