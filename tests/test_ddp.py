"""`dsviz train` under torchrun with 2 CPU processes (gloo): the replicas end with identical parameters
and rank 0 alone writes, one folder per checkpoint step."""
import subprocess
import sys

from dsdepth.training import run_dir as R
from tests.train_utils import REPO, TRAIN_MICRO, Poller, env, synth_cache  # noqa: F401  (fixture)


def test_torchrun_two_cpu_processes(tmp_path, synth_cache):
    run, hashes = tmp_path / "run", tmp_path / "hashes"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "tests.train_utils", str(hashes), *TRAIN_MICRO, "--synthetic-frames", "6", "--steps", "3", "--checkpoint-every", "1",
           "--out", str(run)]
    with Poller(run) as poll:
        res = subprocess.run(cmd, cwd=REPO, env=env(synth_cache),
                             capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "x 2 processes" in res.stdout and res.stdout.count("training tiny") == 1  # rank 0 alone speaks
    h0, h1 = (hashes / "rank0.sha256").read_text(), (hashes / "rank1.sha256").read_text()
    assert h0 == h1 and len(h0.strip()) == 64
    # 4 samples / 2 ranks = 2 steps per epoch: checkpoints at steps 1, 2 (epoch end) and 3 (the end)
    assert [p.name for p in R.checkpoints(run)] == ["weights_1", "weights_2", "weights_3"]
    assert poll.partial == []
    assert all(len(v) == 1 for v in poll.inodes.values()), poll.inodes  # never written twice
    assert [r["step"] for r in R.read_jsonl(run / R.LOSSES)] == [1, 2, 3]
    st = R.checkpoints(run)[-1] / "trainer_state.pth"
    import torch
    state = torch.load(st, weights_only=True)
    assert state["world_size"] == 2 and len(state["rng"]) == 2
