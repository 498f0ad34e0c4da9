"""The paper's ablation (Tables 2 and 5) on the embedded synthetic data, at one fixed budget.

Each row is trained from the same seed, with the same data, steps and schedule (the `tiny` preset),
then evaluated on the synthetic *test* split on whole images and on the ground-truth dynamic
regions only (median scaling, as for monocular models). Prints one Markdown table in the paper's
format and writes every number to a JSON file.

    .venv/bin/python benchmarks/ablation_synthetic.py --steps 400 --out runs/ablation

Rows: static only (the ManyDepth baseline), dynamic only, complementary, concatenate,
both (fusion module), + APM loss, + PD loss (the full DS-Depth), and the single-frame teacher
(of the static-only run; the teacher's training does not depend on the multi-frame variant).
Runs are resumable: a finished row is evaluated again from its checkpoint, not retrained.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")

import torch  # noqa: E402

from dsdepth.checkpoint import load_weights_folder  # noqa: E402
from dsdepth.config import get_preset  # noqa: E402
from dsdepth.data.synthetic import SyntheticDataset  # noqa: E402
from dsdepth.evaluate import evaluate_model, format_table  # noqa: E402
from dsdepth.train import Trainer  # noqa: E402

ROWS = [  # name, fusion, apm, pyramid distillation
    ("static only (ManyDepth baseline)", "static", False, False),
    ("dynamic only", "dynamic", False, False),
    ("complementary", "complementary", False, False),
    ("concatenate", "concatenate", False, False),
    ("both (fusion module)", "both", False, False),
    ("both + APM", "both", True, False),
    ("both + APM + PD (DS-Depth)", "both", True, True),
]


def config_for(fusion, apm, pd, args):
    cfg = get_preset("tiny")
    cfg.model.fusion = fusion
    cfg.model.use_flow_net = fusion != "static"
    cfg.loss.apm, cfg.loss.pyramid_distillation = apm, pd
    cfg.train.steps = args.steps
    cfg.train.seed = args.seed
    cfg.train.checkpoint_every = max(args.steps // 2, 1)
    cfg.train.batch_size = args.batch_size
    cfg.data.synthetic_sequences, cfg.data.synthetic_frames = args.sequences, args.frames
    cfg.data.synthetic_val_sequences = 1
    cfg.train.val_batches = 2
    return cfg


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--batch-size", type=int, default=4)
    ap.add_argument("--sequences", type=int, default=8, help="synthetic training sequences")
    ap.add_argument("--frames", type=int, default=16, help="frames per sequence")
    ap.add_argument("--test-sequences", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="runs/ablation")
    ap.add_argument("--rows", default="all", help="comma-separated row indices (0-based) or 'all'")
    args = ap.parse_args()
    torch.set_num_threads(max(torch.get_num_threads(), 1))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = ROWS if args.rows == "all" else [ROWS[int(i)] for i in args.rows.split(",")]
    size = (256, 96)
    test = SyntheticDataset(split="test", num_sequences=args.test_sequences, frames_per_sequence=args.frames,
                            size=size, seed=args.seed)
    results, whole, dynamic = {}, {}, {}
    t_all = time.perf_counter()
    for name, fusion, apm, pd in rows:
        run_dir = out / fusion / (("apm" if apm else "noapm") + ("_pd" if pd else ""))
        cfg = config_for(fusion, apm, pd, args)
        t0 = time.perf_counter()
        tr = Trainer(cfg, run_dir, resume=True, log=lambda *a, **k: None)
        try:
            tr.fit()
        finally:
            tr.close()
        train_s = time.perf_counter() - t0
        model, _ = load_weights_folder(run_dir / "last")
        r_all = evaluate_model(model, test, "synthetic", teacher=True)
        r_dyn = evaluate_model(model, test, "synthetic", dynamic_only=True, teacher=True)
        results[name] = {"fusion": fusion, "apm": apm, "pd": pd, "train_seconds": train_s,
                         "whole": r_all, "dynamic": r_dyn}
        whole[name], dynamic[name] = r_all["multi"], r_dyn["multi"]
        if fusion == "static":
            whole["single-frame teacher"], dynamic["single-frame teacher"] = r_all["teacher"], r_dyn["teacher"]
        print(f"{name}: AbsRel whole {r_all['multi']['abs_rel']:.3f}, dynamic {r_dyn['multi']['abs_rel']:.3f} "
              f"(train {train_s:.0f} s)", flush=True)
        (out / "ablation.json").write_text(json.dumps(results, indent=2, default=float))
    total = time.perf_counter() - t_all
    print(f"\nSynthetic test split ({args.test_sequences} sequences x {args.frames} frames, {size[0]}x{size[1]}), "
          f"tiny preset, {args.steps} steps x batch {args.batch_size}, seed {args.seed}; {total / 60:.1f} min in all\n")
    print("Whole image:\n")
    print(format_table(whole))
    print("\nDynamic regions only (ground-truth moving-object masks):\n")
    print(format_table(dynamic))
    base, full = "static only (ManyDepth baseline)", "both + APM + PD (DS-Depth)"
    if base in dynamic and full in dynamic:
        b, f = dynamic[base]["abs_rel"], dynamic[full]["abs_rel"]
        print(f"\nDynamic-region AbsRel: DS-Depth {f:.3f} vs static-only {b:.3f}: {100 * (b - f) / b:+.1f}% "
              f"(claim to check: >= 15% lower)")


if __name__ == "__main__":
    main()
