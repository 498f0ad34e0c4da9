"""`dsviz train` killed with SIGKILL between checkpoints, then `--resume`d: it finishes, loses only the
steps since the last checkpoint, and a reader polling the run folder never sees a partial checkpoint."""
import os
import signal
import time

from dsdepth.training import run_dir as R
from tests.train_utils import TRAIN_MICRO, Poller, popen, synth_cache  # noqa: F401  (fixture)


def test_sigkill_then_resume_never_a_partial_checkpoint(tmp_path, synth_cache):
    run = tmp_path / "run"
    args = [*TRAIN_MICRO, "--synthetic-frames", "5", "--steps", "6", "--checkpoint-every", "1", "--out", run]
    with Poller(run) as poll:
        proc = popen(args, synth_cache)
        try:
            deadline = time.time() + 300
            while not (run / "weights_2").is_dir():  # kill once two checkpoints are down
                assert proc.poll() is None, proc.communicate()
                assert time.time() < deadline, "no second checkpoint within 300 s"
                time.sleep(0.01)
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(30)
        finally:
            if proc.poll() is None:
                proc.kill()
        killed_at = R.step_of(R.newest_checkpoint(run))
        assert 2 <= killed_at < 6
        res = popen(args + ["--resume"], synth_cache)
        out, err = res.communicate(timeout=600)
    assert res.returncode == 0, err
    assert "Traceback" not in err
    assert f"resuming from {run / f'weights_{killed_at}'} (step {killed_at}" in out
    assert poll.partial == [], poll.partial
    assert {"weights_1", "weights_2", "weights_6"} <= poll.seen
    steps = [r["step"] for r in R.read_jsonl(run / R.LOSSES)]
    assert steps == [1, 2, 3, 4, 5, 6]  # the steps after the checkpoint were re-run, logged once
    assert R.step_of(R.newest_checkpoint(run)) == 6 and (run / "last").resolve().name == "weights_6"
    assert len(R.checkpoints(run)) == 3  # keep_checkpoints of the tiny preset
    assert not [p for p in run.iterdir() if p.name.startswith(".") and "tmp" in p.name]


def test_a_run_copied_with_its_last_as_a_folder_goes_on_checkpointing(tmp_path):
    """run_dir.point_last over a `last` that is a folder (`cp -rL` of a run): training crashed at its next
    checkpoint (os.replace of a link over a folder). That folder is a checkpoint: kept as weights_<step>
    when no such folder exists, else dropped as the copy it is; `last` is then the link to the new one."""
    import torch

    def state_folder(path, step):
        path.mkdir()
        torch.save({"step": step}, path / "trainer_state.pth")

    run = tmp_path / "run"
    run.mkdir()
    state_folder(run / "last", 1000)  # the only copy of step 1000
    state_folder(run / "weights_1200", 1200)
    R.point_last(run, run / "weights_1200")
    assert (run / "last").is_symlink() and os.readlink(run / "last") == "weights_1200"
    assert torch.load(run / "weights_1000" / "trainer_state.pth")["step"] == 1000  # not lost
    # a copied folder beside its own checkpoint is a duplicate and goes
    (run / "last").unlink()
    state_folder(run / "last", 1200)
    state_folder(run / "weights_1400", 1400)
    R.point_last(run, run / "weights_1400")
    assert os.readlink(run / "last") == "weights_1400"
    assert sorted(p.name for p in run.iterdir()) == ["last", "weights_1000", "weights_1200", "weights_1400"]
    # a folder of weights without a trainer state is no checkpoint, and it is not deleted
    (run / "last").unlink()
    (run / "last").mkdir()
    (run / "last" / "depth.pth").write_bytes(b"weights")
    R.point_last(run, run / "weights_1400")
    assert os.readlink(run / "last") == "weights_1400" and (run / "last.copy" / "depth.pth").read_bytes() == b"weights"
