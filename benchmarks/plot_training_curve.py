"""Learning curves of a run: validation AbsRel of the multi-frame depth and of its teacher over steps
(median-scaled and unscaled), and the static volume's and the oracle's top-1 on static visible pixels.

    .venv/bin/python benchmarks/plot_training_curve.py runs/tiny_ship --out docs/training_curve.png

Reads RUN/validation.jsonl (written at each validation by `dsviz train`); several runs may be given
(one colour each, e.g. the rows of an ablation); with --chain they are the stages of one checkpoint, each
started from the one before, and are drawn end to end (a run's steps offset by the steps of those before it).

    .venv/bin/python benchmarks/plot_training_curve.py --chain runs/pipeline/ship-256-{teach,final,final-decay}
"""
import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def load(run):
    rows = [json.loads(line) for line in (Path(run) / "validation.jsonl").read_text().splitlines() if line.strip()]
    return [r["step"] for r in rows], [r["metrics"] for r in rows]


def last_step(run) -> int:
    """The run's last training step (losses.jsonl; its last validation where that file is missing)."""
    losses = Path(run) / "losses.jsonl"
    if losses.is_file():
        lines = [line for line in losses.read_text().splitlines() if line.strip()]
        if lines:
            return json.loads(lines[-1])["step"]
    return load(run)[0][-1]


def chained(runs) -> list:
    """Each run's step offset when drawn end to end: the sum of the last steps of the runs before it."""
    offsets, total = [], 0
    for run in runs:
        offsets.append(total)
        total += last_step(run)
    return offsets


def series(ms, key):
    return [m.get(key) if m.get(key) is not None else float("nan") for m in ms]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="run folders")
    ap.add_argument("--out", default="docs/training_curve.png", help="PNG to write")
    ap.add_argument("--labels", help="comma-separated labels, one per run (default: folder names)")
    ap.add_argument("--chain", action="store_true", help="the runs are successive stages: draw them end to end")
    args = ap.parse_args(argv)
    labels = args.labels.split(",") if args.labels else [Path(r).name for r in args.runs]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4 + 0.35 * len(args.runs)), dpi=110)
    offsets = chained(args.runs) if args.chain else [0] * len(args.runs)
    for i, (run, lab, offset) in enumerate(zip(args.runs, labels, offsets)):
        steps, ms = load(run)
        steps = [offset + s for s in steps]
        if offset:
            for ax in (a, b):
                ax.axvline(offset, color="0.7", lw=0.8)
        c = f"C{i}"
        a.plot(steps, series(ms, "abs_rel_ms"), c, lw=2, label=f"{lab}: multi-frame (median-scaled)")
        a.plot(steps, series(ms, "teacher_abs_rel_ms"), c, ls="--", label=f"{lab}: teacher (median-scaled)")
        a.plot(steps, series(ms, "abs_rel"), c, ls=":", label=f"{lab}: multi-frame (unscaled)")
        b.plot(steps, series(ms, "diag/static/top1/static_visible"), c, lw=2, label=f"{lab}: static volume")
        b.plot(steps, series(ms, "diag/oracle/top1/static_visible"), c, ls="--", label=f"{lab}: oracle volume")
    xlabel = "step (the stages end to end)" if args.chain else "step"
    a.set(xlabel=xlabel, ylabel="AbsRel (validation)", title="depth error")
    b.set(xlabel=xlabel, ylabel="share of pixels", title="true bin = lowest cost (static visible pixels)")
    for ax in (a, b):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)  # below: never over a curve
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
