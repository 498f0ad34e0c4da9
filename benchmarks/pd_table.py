"""Pyramid distillation that trains (does PD help, and in which form?): PD off, the paper's form, the authors'
form, at one budget.

    .venv/bin/python benchmarks/pd_table.py --base assets/demo_weights --steps 100 --out runs/pd_table

Each arm continues the same base checkpoint (`--base`: a run folder or weights folder of the `tiny`
preset) for `--steps` steps with the same data order, seed and schedule, differing
only in `loss.pyramid_distillation` / `loss.pd_form`. Then each is evaluated on the synthetic test
split (median scaling, the model's own frame size). Prints one table: median-scaled AbsRel
of the multi-frame depth and of its teacher, and the depth's std/mean (the mean over images of
std(depth) / mean(depth)) beside the teacher's and the ground truth's -- a flattened depth shows as a
small std/mean. Resumable: a finished arm is evaluated from its checkpoint, not retrained.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from dsdepth.checkpoint import config_from_folder, load_weights_folder  # noqa: E402
from dsdepth.data.synthetic import SyntheticDataset  # noqa: E402
from dsdepth.evaluation.evaluate import evaluate_model  # noqa: E402
from dsdepth.checkpoint import resolve_weights  # noqa: E402
from dsdepth.training.trainer import Trainer  # noqa: E402

ARMS = [("PD off", False, "paper"), ("paper's form (Eq. 10: weight 1, q 0.4, eps 0.1)", True, "paper"),
        ("authors' form (commented out: 0.001/scale, eps 0.01)", True, "authors")]


def std_over_mean(depths, gts) -> float:
    """Mean over images of std/mean of the depth on the pixels with ground truth (sky excluded)."""
    vals = []
    for d, g in zip(depths, gts):
        d = np.asarray(d, np.float64)[np.asarray(g) > 0]
        if d.size:
            vals.append(d.std() / d.mean())
    return float(np.mean(vals))


@torch.no_grad()
def predictions(model, ds):
    model.eval()
    out = {"multi": [], "teacher": [], "gt": []}
    for i in range(len(ds)):
        s = ds[i]
        b = {k: (v.unsqueeze(0) if torch.is_tensor(v) else v) for k, v in s.items()}
        o = model(b, source_frames=[-1])
        out["multi"].append(o.depth[0, 0].numpy())
        out["teacher"].append(o.mono_depth[0, 0].numpy())
        out["gt"].append(s["gt_depth"][0].numpy())
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", required=True, help="run folder or weights folder to continue (tiny)")
    ap.add_argument("--steps", type=int, default=300, help="steps per arm (default 300)")
    ap.add_argument("--out", default="runs/pd_table", help="folder for the arms' runs and pd_table.json")
    ap.add_argument("--test-sequences", type=int, default=4, help="synthetic test sequences (default 4)")
    ap.add_argument("--frames", type=int, default=8, help="frames per test sequence (default 8)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    base = resolve_weights(args.base, newest_without_last=True)
    out = Path(args.out)
    rows = {}
    for name, pd, form in ARMS:
        cfg = config_from_folder(base)
        cfg.loss.pyramid_distillation, cfg.loss.pd_form = pd, form
        cfg.train.steps = args.steps
        cfg.train.val_every = None
        cfg.data.synthetic_val_sequences = 0
        run = out / (("off" if not pd else form))
        tr = Trainer(cfg, run, weights=base, resume=True, log=lambda *a, **k: None)
        try:
            tr.fit()
        finally:
            tr.close()
        model, _ = load_weights_folder(run / "last")
        test = SyntheticDataset(split="test", num_sequences=args.test_sequences, frames_per_sequence=args.frames,
                                size=(cfg.model.width, cfg.model.height), seed=cfg.data.seed,
                                sensor=cfg.data.synthetic_sensor)
        res = evaluate_model(model, test, "synthetic")
        p = predictions(model, test)
        rows[name] = {"abs_rel_ms": res["multi"]["abs_rel"], "teacher_abs_rel_ms": res["teacher"]["abs_rel"],
                      "std_over_mean": std_over_mean(p["multi"], p["gt"]),
                      "teacher_std_over_mean": std_over_mean(p["teacher"], p["gt"]),
                      "gt_std_over_mean": std_over_mean(p["gt"], p["gt"])}
        print(f"{name}: {rows[name]}", flush=True)
    print(f"\nPyramid distillation, {args.steps} steps from {base} (tiny, synthetic test split, median scaling)\n")
    print("| PD | AbsRel (multi) | AbsRel (teacher) | depth std/mean | teacher std/mean | true std/mean |")
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['abs_rel_ms']:.3f} | {r['teacher_abs_rel_ms']:.3f} | {r['std_over_mean']:.3f} | "
              f"{r['teacher_std_over_mean']:.3f} | {r['gt_std_over_mean']:.3f} |")
    out.mkdir(parents=True, exist_ok=True)
    (out / "pd_table.json").write_text(json.dumps({"base": str(base), "steps": args.steps, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
