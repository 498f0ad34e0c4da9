"""The paper's ablation (Tables 2 and 5) on the embedded synthetic data, each row trained to convergence.

Each (row, seed) is the `tiny` preset with the row's fusion / APM / PD switches and `train.seed`, trained
with the preset's own schedule and early stopping (validation every 250 steps; it stops once
`abs_rel_ms` has not improved for `train.early_stop_patience` validations, and `RUN/best` holds the
weights of the best one). The best weights are then evaluated on the synthetic *test* split (the
preset's camera and frame size, median scaling) on whole images and on the ground-truth moving
objects, with the per-volume numbers of `dsdepth.evaluation.diagnostic_metrics`. Rows with several seeds print
mean ± std. Runs are resumable: a finished run is evaluated again from its `best`, not retrained.

    .venv/bin/python benchmarks/ablation_synthetic.py --rows 0,6 --seeds 0 --out runs/ablation
    .venv/bin/python benchmarks/ablation_synthetic.py --rows 0,6 --seeds 0 --out runs/ablation --plot docs/ablation.png
    .venv/bin/python benchmarks/ablation_synthetic.py --rows all --seeds 0 --weights runs/pipeline/pre-flow \
        --weights runs/pipeline/pre-pose --out runs/ablation     # the tiny preset starts from its pretraining

Rows (indices for --rows): 0 static only (the ManyDepth baseline), 1 dynamic only, 2 complementary,
3 concatenate, 4 both (fusion module), 5 + APM, 6 + PD (the full DS-Depth, the preset itself).
`--eval-only` trains nothing and evaluates each run's best weights so far (a run that has not
converged is marked with the step it reached); `--run ROW:SEED=DIR` names one run's folder.
`--reuse-full RUN` counts an existing `dsviz train --preset tiny` run folder as row 6, seed 0 (the same
config: the shipped checkpoint's run). `--pipeline DIR` takes every run from a
`benchmarks/pipeline_synthetic.py` queue's folder (row 0 = DIR/static[-sN], 6 = DIR/full[-sN],
1-5 = DIR/rowR[-sN]; that queue trains them, so use it with `--eval-only`):

    .venv/bin/python benchmarks/ablation_synthetic.py --pipeline runs/pipeline --rows all --seeds 0,1,2 \
        --eval-only --out runs/ablation --plot docs/ablation.png   # a row without a seed's run is skipped

`--ship` with `--pipeline` reads the rows from the queue's ablation on the shipped recipe instead
(0 = DIR/ship-static4[-sN], 6 = DIR/ship-final4[-sN]: the shipped checkpoint's last stage per seed, with
both volumes and with the static one only; 1-5 = DIR/ship-rowR[-sN]); `--ship final2` reads
session 15's at consistency 0.005 (0 = DIR/ship-static[-sN], 6 = DIR/ship-final2[-sN]); `--ship final8` the
shipped checkpoint's own chain, its last three stages per seed and row (0 = DIR/ship-static8[-sN],
6 = DIR/ship-final8[-sN], 1-5 = DIR/ship-rowR-8[-sN]); `--ship final8-apma` the same with rows 5 and 6 trained
with the APM in the authors' form (5 = DIR/ship-row5-8-apma, 6 = DIR/ship-final8-apma[-sN]):

    .venv/bin/python benchmarks/ablation_synthetic.py --pipeline runs/s15 --ship --rows all --seeds 0,1,2 --eval-only
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(1, str(Path(__file__).resolve().parent))  # pipeline_synthetic: the queue's folder names
os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from dsdepth.checkpoint import load_weights_folder  # noqa: E402
from dsdepth.config import get_preset  # noqa: E402
from dsdepth.data.synthetic import SyntheticDataset, parse_size  # noqa: E402
from dsdepth.evaluation.evaluate import evaluate_model  # noqa: E402
from dsdepth.training.trainer import Trainer  # noqa: E402
from pipeline_synthetic import SHIP_CHAIN_RECIPES, SHIP_RECIPES, job_name, ship_job_name  # noqa: E402

ROWS = [  # name, fusion, apm, pyramid distillation
    ("static only (ManyDepth baseline)", "static", False, False),
    ("dynamic only", "dynamic", False, False),
    ("complementary", "complementary", False, False),
    ("concatenate", "concatenate", False, False),
    ("both (fusion module)", "both", False, False),
    ("both + APM", "both", True, False),
    ("both + APM + PD (DS-Depth)", "both", True, True),
]
# (label, key in the evaluation's numbers): the paper's metrics, then the per-volume ones
COLUMNS = [("AbsRel", "whole/abs_rel"), ("δ<1.25", "whole/a1"), ("AbsRel moving", "dynamic/abs_rel"),
           ("δ<1.25 moving", "dynamic/a1"), ("teacher AbsRel moving", "dynamic/teacher_abs_rel"),
           ("AbsRel moving, the image's scale", "dynamic_image/abs_rel"),
           ("static δ (static visible)", "diag/static/a1/static_visible"),
           ("static δ (moving)", "diag/static/a1/moving"),
           ("dynamic δ (moving)", "diag/dynamic/a1/moving"),
           ("fused δ (moving)", "diag/fused/a1/moving"),
           ("residual-flow EPE moving (px)", "diag/residual_flow/epe/moving"),
           ("zero-motion change", "diag/zero_motion/change/all"),  # mean |d - d(no motion)| / d: the net reads its volumes
           ("best step", "best_step")]


def config_for(fusion, apm, pd, seed):
    cfg = get_preset("tiny")
    cfg.model.fusion = fusion
    cfg.model.use_flow_net = fusion != "static"
    cfg.loss.apm, cfg.loss.pyramid_distillation = apm, pd
    cfg.train.seed = seed
    return cfg


def best_step(run: Path, metric: str) -> tuple:
    """(step of the best validation, its value, last validated step, the curve) from validation.jsonl."""
    rows = [json.loads(l) for l in (run / "validation.jsonl").read_text().splitlines() if l.strip()]
    curve = [(r["step"], r["metrics"].get(metric), r["metrics"].get("teacher_" + metric)) for r in rows]
    best = min((c for c in curve if c[1] is not None), key=lambda c: c[1])
    return best[0], best[1], curve[-1][0], curve


EVAL_SCORES = 2  # what _evaluate scores: a cache of another version is scored again (2: + the image's scale)
DEFAULT_SPLIT = (6, 12)  # test sequences x frames of `--test-sequences`, `--test-frames`


def cache_name(key: dict) -> str:
    split = (key["sequences"], key["frames"])
    return "ablation_eval.json" if split == DEFAULT_SPLIT else f"ablation_eval_{split[0]}x{split[1]}.json"


def evaluate(run: Path, test, key: dict) -> dict:
    """The test numbers of a run's best (else last) weights. Cached in RUN/ablation_eval.json (another
    test split: RUN/ablation_eval_<sequences>x<frames>.json, so one split's scores do not replace
    another's) under `key` (the test split) and the time the weights were written, so a queue's runs
    are scored once."""
    folder = run / "best" if (run / "best").exists() else run / "last"
    key = dict(key, weights=folder.name, written=(folder / "depth.pth").stat().st_mtime,
               scores=EVAL_SCORES)
    cache = run / cache_name(key)
    if cache.is_file():
        saved = json.loads(cache.read_text())
        if saved.get("key") == key:
            return saved["eval"]
    out = _evaluate(folder, test)
    tmp = cache.with_suffix(".tmp")
    tmp.write_text(json.dumps({"key": key, "eval": out}, default=float))
    tmp.replace(cache)
    return out


def _evaluate(folder: Path, test) -> dict:
    model, _ = load_weights_folder(folder)
    # the moving pixels under their own median ratio (their shape) and under the whole image's (is the
    # object at the right distance too), from the same predictions
    r_all = evaluate_model(model, test, "synthetic", teacher=True, diagnostics=True, dynamic_scales=("region", "image"))
    r_dyn, r_img = r_all["dynamic"]["region"], r_all["dynamic"]["image"]
    out = {f"whole/{k}": v for k, v in r_all["multi"].items()}
    out.update({f"dynamic/{k}": v for k, v in r_dyn["multi"].items()})
    out.update({f"whole/teacher_{k}": v for k, v in r_all["teacher"].items()})
    out.update({f"dynamic/teacher_{k}": v for k, v in r_dyn["teacher"].items()})
    out.update({f"dynamic_image/{k}": v for k, v in r_img["multi"].items()})
    out.update({f"dynamic_image/teacher_{k}": v for k, v in r_img["teacher"].items()})
    out.update({f"diag/{k}": v for k, v in r_all.get("diagnostics", {}).items()})
    return out


def mean_std(vals) -> str:
    v = np.asarray([x for x in vals if x is not None and np.isfinite(x)], np.float64)
    if not v.size:
        return "--"
    return f"{v.mean():.3f}" if v.size == 1 else f"{v.mean():.3f} ± {v.std(ddof=1):.3f}"


def plot(results: dict, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.2))
    names = list(results)
    for i, name in enumerate(names):
        for seed, r in results[name].items():
            s = [c[0] for c in r["curve"]]
            a.plot(s, [c[1] for c in r["curve"]], color=f"C{i}", alpha=0.9, label=f"{name}" if seed == min(results[name]) else None)
    a.set_xlabel("step"), a.set_ylabel("validation AbsRel (median-scaled)"), a.set_title("learning curves (multi-frame)")
    a.legend(fontsize=8), a.grid(alpha=0.3)
    # the moving objects under their own median ratio (solid: their shape) and, where scored, under the whole
    # image's (hatched: their distance too)
    kinds = [("dynamic/abs_rel", "own scale", None)]
    if all("dynamic_image/abs_rel" in r["eval"] for by in results.values() for r in by.values()):
        kinds.append(("dynamic_image/abs_rel", "the image's scale", "//"))
    width = 0.8 / len(kinds)
    for j, (key, what, hatch) in enumerate(kinds):
        for i, name in enumerate(names):
            v = [r["eval"][key] for r in results[name].values()]
            x = i + (j - (len(kinds) - 1) / 2) * width
            b.bar(x, np.mean(v), width, color=f"C{i}", alpha=0.7, hatch=hatch, edgecolor="k" if hatch else None,
                  label=what if i == 0 else None)
            b.scatter([x] * len(v), v, color="k", s=12, zorder=3)
            if len(v) > 1:
                b.errorbar(x, np.mean(v), yerr=np.std(v, ddof=1), color="k", capsize=4)
    label = lambda n: n.replace(" (", "\n(").replace(" only", "\nonly").replace(" + ", "\n+ ")
    b.set_xticks(range(len(names)), [label(n) for n in names], fontsize=7)
    if len(kinds) > 1:
        b.legend(fontsize=8)
    b.set_ylabel("test AbsRel on moving objects"), b.set_title("dynamic regions (dots: seeds)"), b.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", default="0,6", help="comma-separated row indices (0-based) or 'all' (default 0,6)")
    ap.add_argument("--seeds", default="0", help="comma-separated train.seed values (default 0)")
    ap.add_argument("--out", default="runs/ablation")
    ap.add_argument("--test-sequences", type=int, default=DEFAULT_SPLIT[0], help="synthetic test sequences (default 6)")
    ap.add_argument("--test-frames", type=int, default=DEFAULT_SPLIT[1], help="frames per test sequence (default 12)")
    ap.add_argument("--size", help="WxH of the test frames: the runs' own size (default: the preset's 256x96; "
                                   "a pipeline_synthetic.py --size queue's runs are scored at that size)")
    ap.add_argument("--reuse-full", help="a finished `dsviz train --preset tiny` run folder to count as row 6, seed 0")
    ap.add_argument("--plot", help="PNG of the learning curves and the moving-object AbsRel per row")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--weights", action="append", metavar="DIR",
                    help="every row starts from these (the tiny preset expects its pretraining: --weights "
                         "PIPELINE/pre-flow --weights PIPELINE/pre-pose, see benchmarks/pipeline_synthetic.py)")
    ap.add_argument("--eval-only", action="store_true",
                    help="train nothing: evaluate each run's best weights so far (an unfinished run is marked)")
    ap.add_argument("--pipeline", metavar="DIR", help="runs from a pipeline_synthetic.py folder (see above)")
    ap.add_argument("--ship", nargs="?", const="final4", choices=tuple(SHIP_RECIPES) + tuple(SHIP_CHAIN_RECIPES),
                    help="with --pipeline: the rows from its ablation on the shipped recipe's last stage, "
                         "final4 (the default: ship-static4 / ship-rowR / ship-final4), final2, final8 (the "
                         "shipped chain's last three stages: ship-static8 / ship-rowR-8 / ship-final8) or "
                         "final8-apma (rows 5 and 6 with the authors' APM; see above)")
    ap.add_argument("--run", action="append", default=[], metavar="ROW:SEED=DIR",
                    help="the run folder of one (row index, seed) instead of OUT/..., e.g. 6:0=runs/ship")
    args = ap.parse_args()
    if args.pipeline and not args.eval_only:  # its queue trains those runs, with its own commands and seeds
        ap.error("--pipeline evaluates a pipeline_synthetic.py queue's runs: add --eval-only (the queue trains them)")
    rows = ROWS if args.rows == "all" else [ROWS[int(i)] for i in args.rows.split(",")]
    if args.ship and not args.pipeline:
        ap.error("--ship reads the rows of a --pipeline folder's ablation on the shipped recipe: give --pipeline")
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in args.seeds.split(",")]
    preset = get_preset("tiny")
    if args.size:
        preset.model.width, preset.model.height = parse_size(args.size)
    test = SyntheticDataset(split="test", num_sequences=args.test_sequences, frames_per_sequence=args.test_frames,
                            size=(preset.model.width, preset.model.height), seed=preset.data.seed,
                            sensor=preset.data.synthetic_sensor)
    test_key = dict(split="test", sequences=args.test_sequences, frames=args.test_frames, seed=preset.data.seed,
                    size=[preset.model.width, preset.model.height])
    results: dict = {}
    for name, fusion, apm, pd in rows:
        results[name] = {}
        for seed in seeds:
            run = out / fusion / (("apm" if apm else "noapm") + ("_pd" if pd else "")) / f"seed{seed}"
            if args.reuse_full and (fusion, apm, pd) == ("both", True, True) and seed == 0:
                run = Path(args.reuse_full)
            if args.pipeline:
                row = next(i for i, r in enumerate(ROWS) if r[0] == name)
                run = Path(args.pipeline) / (ship_job_name(row, seed, args.ship) if args.ship else job_name(row, seed))
            for spec in args.run:
                key, folder = spec.split("=", 1)
                r, sd = (int(v) for v in key.split(":"))
                if ROWS[r][0] == name and sd == seed:
                    run = Path(folder)
            if (args.pipeline or args.eval_only) and not (run / "validation.jsonl").is_file():
                print(f"{name}, seed {seed}: no run in {run}, skipped", flush=True)  # nothing trained there yet
                continue
            cfg = config_for(fusion, apm, pd, seed)
            t0 = time.perf_counter()
            if args.eval_only:  # whatever the run has reached; a run that is not finished says so
                state = run / "last" / "trainer_state.pth"
                st = torch.load(state, map_location="cpu", weights_only=False) if state.exists() else {}
                stopped = (st.get("early_stop") or {}).get("stopped")
                steps = json.loads((run / "config.json").read_text())["train"].get("steps") if (
                    run / "config.json").is_file() else None
                ended = (run / "done.json").is_file() or (steps is not None and st.get("step", 0) >= steps)  # whole schedule
                note = "" if stopped else (" (schedule's end)" if ended else
                                           f" (not early-stopped: at step {st.get('step', 0)})")
            else:
                tr = Trainer(cfg, run, resume=True, weights=args.weights, log=lambda *a, **k: None)
                try:
                    summary = tr.fit()
                finally:
                    tr.close()
                note = "" if summary.get("converged") else " (schedule ended before it converged)"
            bs, bv, last, curve = best_step(run, cfg.train.early_stop_metric)
            ev = evaluate(run, test, test_key)
            ev["best_step"] = f"{bs}{note}"
            results[name][seed] = {"run": str(run), "best_step": ev["best_step"], "best_val": bv, "last_step": last,
                                   "note": note,
                                   "curve": curve, "eval": ev, "seconds": time.perf_counter() - t0}
            print(f"{name}, seed {seed}: best validation {bv:.3f} at step {bs} (validated to {last}); test AbsRel "
                  f"{ev['whole/abs_rel']:.3f}, moving {ev['dynamic/abs_rel']:.3f}", flush=True)
            (out / "ablation.json").write_text(json.dumps(results, indent=2, default=float))
    results = {name: by_seed for name, by_seed in results.items() if by_seed}
    print(f"\nSynthetic test split ({args.test_sequences} sequences x {args.test_frames} frames, "
          f"{preset.model.width}x{preset.model.height}), tiny preset to convergence, seeds {seeds}; "
          "median scaling; best validation weights\n")
    print("| row | " + " | ".join(c for c, _ in COLUMNS) + " |")
    print("|---|" + "---|" * len(COLUMNS))
    no_dynamic = {"diag/dynamic/a1/moving", "diag/fused/a1/moving"}  # a static-only model reports its one volume there
    for name, by_seed in results.items():
        static_only = next(r for r in ROWS if r[0] == name)[1] == "static"
        cells = ["(none)" if static_only and k in no_dynamic else
                 mean_std([r["eval"].get(k) for r in by_seed.values()]) if k != "best_step"
                 else ", ".join(str(r["best_step"]) for r in by_seed.values()) for _, k in COLUMNS]
        print(f"| {name} ({len(by_seed)} seed{'s' if len(by_seed) > 1 else ''}) | " + " | ".join(cells) + " |")
    base, full = ROWS[0][0], ROWS[6][0]
    if base in results and full in results:
        b = np.mean([r["eval"]["dynamic/abs_rel"] for r in results[base].values()])
        f = np.mean([r["eval"]["dynamic/abs_rel"] for r in results[full].values()])
        d = 100 * (b - f) / b
        print(f"\nMoving-object AbsRel: DS-Depth {f:.3f} vs static-only {b:.3f}: {abs(d):.1f}% "
              f"{'lower' if d >= 0 else 'higher'}, {f / b:.2f}x (claim to check: >= 15% lower)")
        b, f = (np.mean([r["eval"].get("dynamic_image/abs_rel", np.nan) for r in results[n].values()]) for n in (base, full))
        print(f"Under the image's scale: DS-Depth {f:.3f} vs static-only {b:.3f}, {f / b:.2f}x")
    if args.plot:
        plot(results, Path(args.plot))
        print(f"plot: {args.plot}")


if __name__ == "__main__":
    main()
