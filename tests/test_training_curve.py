"""benchmarks/plot_training_curve.py: --chain draws a checkpoint's successive stages end to end, each offset by
the training steps of the stages before it (not by their last validation)."""
import json
from pathlib import Path

from tests.benchmark_scripts import load_benchmark


def _run(folder: Path, val_steps, last_step=None) -> Path:
    folder.mkdir()
    metrics = {"abs_rel_ms": 0.2, "teacher_abs_rel_ms": 0.21, "abs_rel": 0.19,
               "diag/static/top1/static_visible": 0.3, "diag/oracle/top1/static_visible": 0.31}
    (folder / "validation.jsonl").write_text("".join(json.dumps({"step": s, "metrics": metrics}) + "\n" for s in val_steps))
    if last_step is not None:
        (folder / "losses.jsonl").write_text("".join(json.dumps({"step": s}) + "\n" for s in range(10, last_step + 1, 10)))
    return folder


def test_chain_offsets_are_the_training_steps_before(tmp_path):
    plot = load_benchmark("plot_training_curve")
    teach = _run(tmp_path / "teach", [250, 500, 750], last_step=1000)  # its last validation before its last step
    final = _run(tmp_path / "final", [300, 600], last_step=600)
    decay = _run(tmp_path / "decay", [100, 200])  # no losses.jsonl: its last validation
    assert plot.chained([teach, final, decay]) == [0, 1000, 1600]
    assert plot.last_step(decay) == 200
    out = tmp_path / "curve.png"
    plot.main(["--chain", str(teach), str(final), str(decay), "--out", str(out)])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
