"""What the pose net's motion costs the static volume: its δ<1.25 under the pose net's motion, under the
true one, and under motions that take one part from each.

For a weights folder, on the synthetic test split of `dsviz eval --synthetic-sequences 12
--synthetic-frames 8` (the `tiny` camera), δ<1.25 and top-1 of the static volume's lowest-cost depth on
static visible pixels (`dsdepth.evaluation.diagnostic_metrics`, pooled), with the raw-RGB oracle (true
motion) on the same pixels. The model runs once per motion (`pose/-1` given, so the pose net is not used):

- `own`: the pose net's T_cur_to_src (what inference uses);
- `true`: the renderer's;
- `true direction, own length`: the true rotation and translation direction, the pose net's |t|;
- `own direction, true length`: the pose net's rotation and direction, the true |t|;
- `own rotation, true translation`.

Unscaled by default (the target reads so for a metric model); `--median` scales each run by its final
depth's median ratio, as `dsviz eval` does by default.

    .venv/bin/python benchmarks/pose_volume.py --weights demo            # ~6 min on one core
"""
import torch

MOTIONS = ("own", "true", "true direction, own length", "own direction, true length",
           "own rotation, true translation")
COLUMNS = (("static/a1/static_visible", "static δ<1.25"), ("static/top1/static_visible", "static top-1"),
           ("oracle/a1/static_visible", "RGB oracle δ<1.25"), ("dynamic/a1/moving", "dynamic δ<1.25, moving"))


def hybrid_poses(own, true):
    """{motion name: B x 4 x 4 T_cur_to_src} for `MOTIONS`, from the pose net's and the true T (B x 4 x 4)."""
    t_own, t_true = own[:, :3, 3], true[:, :3, 3]
    n_own, n_true = t_own.norm(dim=1, keepdim=True), t_true.norm(dim=1, keepdim=True)
    true_dir = true.clone()
    true_dir[:, :3, 3] = t_true / n_true.clamp_min(1e-9) * n_own
    own_dir = own.clone()
    own_dir[:, :3, 3] = t_own / n_own.clamp_min(1e-9) * n_true
    own_rot = own.clone()
    own_rot[:, :3, 3] = t_true
    return dict(zip(MOTIONS, (own, true, true_dir, own_dir, own_rot)))


@torch.no_grad()
def score(model, batches, scaling: str = "none") -> dict:
    """{motion: pooled diagnostic_metrics of the model run under that motion} over `batches`."""
    from dsdepth.evaluation.diagnostic_metrics import aggregate, diagnostic_metrics

    model.eval()
    per = {m: [] for m in MOTIONS}
    for batch in batches:
        base = {k: v for k, v in batch.items() if k != "pose/-1"}
        own = model.predict_pose(base["color/0"], base["color/-1"], -1)
        for name, T in hybrid_poses(own, batch["gt_pose/-1"].to(own)).items():
            d = model({**base, "pose/-1": T}, diagnostics=True, source_frames=[-1]).diagnostics
            per[name].append(diagnostic_metrics(d, scaling=scaling, oracle=name == "true"))
    return {m: aggregate(v) for m, v in per.items()}


def table(res) -> str:
    rows = ["| motion | " + " | ".join(c for _, c in COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    for m in MOTIONS:
        rows.append(f"| {m} | " + " | ".join(f"{res[m][k]:.3f}" if k in res[m] else "" for k, _ in COLUMNS) + " |")
    return "\n".join(rows)


def main(argv=None):
    from weights_split import each_folder, parser

    ap = parser(__doc__, sequences=12, frames=8)
    ap.add_argument("--median", action="store_true", help="median-scale each run (default: unscaled)")
    a = ap.parse_args(argv)
    scaling = "median" if a.median else "none"
    for w, model, loader in each_folder(a, batch_size=1):
        print(f"\n{w}: synthetic test split, {a.test_sequences} x {a.test_frames} frames, {scaling} scaling\n")
        print(table(score(model, loader, scaling)))


if __name__ == "__main__":
    main()
