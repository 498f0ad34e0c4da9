"""`dsviz demo-run` (what `make demo` runs): one step from the shipped checkpoint, then the next commands."""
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
    # the checkpoint's own loss and last schedule go on where they differ from the preset's, with its values
    saved = json.loads((REPO / "assets" / "demo_weights" / "dsviz_config.json").read_text())
    line = r.stdout.splitlines()[0].split()
    for item in (line[i + 1] for i, a in enumerate(line) if a == "--set"):
        key, value = item.split("=", 1)
        part, name = key.split(".")
        assert part in ("loss", "train") and json.loads(value) == saved[part][name], item
    assert f"dsviz demo --weights {run / 'last'}" in r.stdout
    assert (run / "last" / "encoder.pth").is_file()

    # a second `make demo` continues its own checkpoint: no --weights, and the same flags pass --resume's check
    r = subprocess.run(dsviz_cmd("demo-run", "--steps", "2", "--no-rerun", "--threads", "1", "--num-workers", "0",
                                 "--out", run), cwd=REPO, env=env(synth_cache), capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "--weights" not in r.stdout.splitlines()[0] and "resuming from" in r.stdout, r.stdout[-2000:]
    assert "done: step 2" in r.stdout
