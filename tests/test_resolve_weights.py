"""One `resolve_weights` for every caller: which folder a 'demo' / weights / run folder argument loads."""
import os

from dsdepth.checkpoint import STATE_FILE, demo_weights, resolve_weights
from dsdepth.predictor import resolve_weights as predictor_resolve_weights


def _run(tmp_path, steps, complete=True):
    run = tmp_path / "run"
    for s in steps:
        (run / f"weights_{s}").mkdir(parents=True)
        if complete:
            (run / f"weights_{s}" / STATE_FILE).write_bytes(b"")
    return run


def test_run_folder_without_last_falls_back_to_newest_only_when_asked(tmp_path):
    run = _run(tmp_path, (3, 12, 5))
    (run / "weights_20").mkdir()  # no trainer state: incomplete, never chosen
    assert resolve_weights(run, newest_without_last=True) == run / "weights_12"
    assert resolve_weights(run, newest_without_last=False) == run
    assert predictor_resolve_weights(run) == run  # inference: only what the run declared newest


def test_last_link_wins_for_both_callers(tmp_path):
    run = _run(tmp_path, (3, 12))
    os.symlink("weights_3", run / "last")
    for newest in (True, False):
        assert resolve_weights(run, newest_without_last=newest) == run / "last"
    weights = run / "weights_12"
    (weights / "encoder.pth").write_bytes(b"")  # a weights folder is itself, never its neighbours
    assert resolve_weights(weights, newest_without_last=True) == weights
    assert resolve_weights("demo", newest_without_last=False) == demo_weights()
