"""The residual flow's error by the size of the true residual, per weights folder (synthetic test split).

On the moving pixels (`region_masks`' "moving", H x W) of each test frame, the flow net's residual flow
(`Diagnostics.residual_flow`, px) against the true residual (`true_residual_flow`: the true flow minus the
rigid flow of the true depth and motion), pooled into bands of the true residual's length: per band its share
of the moving pixels, the mean true length, the end-point error (EPE) and EPE / true length, the flow's mean
length, and its gain along the true direction (median of f . t / |t|^2: 1 = full length, 0 = no flow). The
same table is printed for the test split's first `--first` sequences (the 72-image split of `dsviz eval
--synthetic-sequences 12 --synthetic-frames 8`) and for the rest, so that a difference between the two reads
as more large motions or as a worse flow at the same motions. With `--per-sequence`, one row per sequence
with its teacher's error on the moving pixels (the flow net reads a source frame warped with the teacher's
depth, while the true residual is read against the true depth). With `--by-mover`, the same rows per kind of
moving object (`SceneSpec.mover_kinds`: lead car, oncoming car, crossing car, crossing pedestrian, walker),
read from the renderer's scene of each test frame, and split by the sign of the true residual's x (leftward /
rightward). With `--by-total`, per kind of moving object the same rows by the sense of the true residual against the
rigid flow of the true depth (adds to it: along > 0; opposes it) and by bands of the total flow's length (the
displacement between the two frames): a net that matches reads alike at a small total displacement either way.
With `--match-alone`, every table scores the flow net's block match (`model.flow_block_match`: its argmin's
displacement, in whole 4-px cells) in place of the net's flow: what the net's decoder and gates were given.

    .venv/bin/python benchmarks/flow_by_magnitude.py --weights demo [--test-sequences 36 --test-frames 8]
        [--per-sequence] [--by-mover] [--by-total] [--match-alone]
"""
from __future__ import annotations

from contextlib import contextmanager

import numpy as np

BANDS = (0.0, 2.0, 4.0, 8.0, 16.0, 32.0, float("inf"))  # px, the true residual's length
TOTAL_BANDS = (0.0, 8.0, 16.0, 32.0, 64.0, float("inf"))  # px, the total flow's length


def frame_movers(dataset, i: int):
    """H x W int of sample i of a rendered `SyntheticDataset`: per pixel the index in MOVER_KINDS of the object it
    shows, -1 on static objects and sky; None for data sets without the renderer's scenes (a batch list)."""
    from dsdepth.data.synthetic_scene import MOVER_KINDS

    index, sequences = getattr(dataset, "index", None), getattr(dataset, "sequences", None)
    if index is None or sequences is None or not hasattr(sequences[0], "spec"):
        return None
    s, t = index[i]
    lookup = {k: j for j, k in enumerate(MOVER_KINDS)}
    per_object = np.array([-1] + [lookup.get(k, -1) for k in sequences[s].spec.mover_kinds()])
    return per_object[sequences[s].frame(t)["obj_id"]]  # obj_id 0 = sky, else object index + 1


def flow_pixels(model, loader):
    """Per moving pixel of every test frame: (true residual length px, its x component px, its component along the
    rigid flow of the true depth and motion px, the true (total) flow's length px, EPE px, flow length px, gain along the
    true direction, the teacher depth's signed relative error (unscaled), the teacher residual's length px (the
    true flow minus the rigid flow of the teacher's depth under the volumes' motion: the misalignment left in the
    source frame the flow net reads), frame index, mover kind (index in MOVER_KINDS; -1 where the loader's data
    set has no rendered scenes)), numpy arrays pooled in the loader's order."""
    import torch

    from dsdepth.evaluation.diagnostic_metrics import region_masks, true_residual_flow
    from dsdepth.model.geometry import as_3x3, residual_of_rigid

    cols = {k: [] for k in ("true", "true_x", "along", "total", "epe", "length", "gain", "teacher_rel",
                            "teacher_residual", "frame", "mover")}
    frame = 0
    model.eval()
    with torch.no_grad():
        for batch in loader:
            d = model(batch, diagnostics=True, source_frames=[-1]).diagnostics
            regions = region_masks(d.gt_depth.float(), d.gt_dynamic_mask, d.gt_occlusion)
            target = true_residual_flow(d, regions["all"])
            flow = d.residual_flow.float()
            rigid = d.gt_flow.float() - target  # the rigid flow of the true depth and motion
            seen = residual_of_rigid(d.gt_flow.float(), d.mono_depth.float(), regions["all"].unsqueeze(1),
                                     as_3x3(d.K).float(), d.pose.float())
            for i in range(flow.shape[0]):
                m = regions["moving"][i]
                t, f = target[i][:, m], flow[i][:, m]  # 2 x N px
                tn = t.norm(dim=0)
                cols["true"].append(tn.numpy())
                cols["true_x"].append(t[0].numpy())
                r = rigid[i][:, m]
                cols["along"].append(((t * r).sum(0) / r.norm(dim=0).clamp_min(1e-6)).numpy())
                cols["total"].append(d.gt_flow[i].float()[:, m].norm(dim=0).numpy())
                cols["epe"].append((f - t).norm(dim=0).numpy())
                cols["length"].append(f.norm(dim=0).numpy())
                cols["gain"].append(((f * t).sum(0) / tn.clamp_min(1e-6) ** 2).numpy())
                g = d.gt_depth[i, 0][m].float()  # the flow net's input is warped with the teacher's depth
                cols["teacher_rel"].append(((d.mono_depth[i, 0][m].float() - g) / g).numpy())
                cols["teacher_residual"].append(seen[i][:, m].norm(dim=0).numpy())
                cols["frame"].append(np.full(tn.shape, frame))
                kinds = frame_movers(getattr(loader, "dataset", None), frame)
                cols["mover"].append(kinds[m.numpy()] if kinds is not None else np.full(tn.shape, -1))
                frame += 1
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}


@contextmanager
def match_alone(model):
    """Within the block, the model's flow net returns its block match's displacement (normalised units, nearest-
    upsampled to each head's size, H/2^s x W/2^s rounded up) instead of its flow; SystemExit for a flow net
    without a match."""
    import torch.nn.functional as F

    net = getattr(model, "flow", None)
    if net is None or getattr(net, "bm", None) is None:
        raise SystemExit("--match-alone: this flow net has no block match (model.flow_block_match is 0)")

    def forward(x):
        d, _ = net.bm(x)
        H, W = x.shape[2:]
        return {s: net.scale * F.interpolate(d, size=(-(-H // 2 ** s), -(-W // 2 ** s)), mode="nearest")
                for s in range(4)}

    net.forward = forward
    try:
        yield
    finally:
        del net.forward


def band_rows(px, bands=BANDS) -> list:
    """[{"band", "share", "true", "epe", "epe_ratio", "length", "gain"}] over lo <= |true| < hi."""
    rows = []
    n_all = max(px["true"].size, 1)
    for lo, hi in zip(bands[:-1], bands[1:]):
        m = (px["true"] >= lo) & (px["true"] < hi)
        rows.append(summary(px, m, (lo, hi), n_all))
    return rows


def summary(px, m, band, n_all) -> dict:
    """One row over the pixels of mask m: share of n_all, mean true length, EPE, EPE / mean true length, mean
    flow length, median gain (zeros where m selects nothing)."""
    n = int(m.sum())
    if n == 0:
        return {"band": band, "share": 0.0, "true": 0.0, "epe": 0.0, "epe_ratio": 0.0, "length": 0.0, "gain": 0.0}
    true, epe = float(px["true"][m].mean()), float(px["epe"][m].mean())
    return {"band": band, "share": n / n_all, "true": true, "epe": epe, "epe_ratio": epe / max(true, 1e-12),
            "length": float(px["length"][m].mean()), "gain": float(np.median(px["gain"][m]))}


def by_total(px) -> None:
    """Prints per mover kind the rows of `summary` by the residual's sense against the rigid flow and TOTAL_BANDS."""
    from dsdepth.data.synthetic_scene import MOVER_KINDS

    print("\n| moving object | residual against the rigid flow | total flow (px) | share of the kind | true length | "
          "total length | EPE / true | gain (median) |")
    print("|---|---|---|---|---|---|---|---|")
    for j, kind in enumerate(MOVER_KINDS):
        mk = px["mover"] == j
        for sense, ms in (("adds", px["along"] > 0), ("opposes", px["along"] <= 0)):
            for lo, hi in zip(TOTAL_BANDS[:-1], TOTAL_BANDS[1:]):
                m = mk & ms & (px["total"] >= lo) & (px["total"] < hi)
                if m.any():
                    r = summary(px, m, None, int(mk.sum()))
                    print(f"| {kind} | {sense} | {lo:g}-{hi:g} | {r['share']:.3f} | {r['true']:.2f} | "
                          f"{float(px['total'][m].mean()):.2f} | {r['epe_ratio']:.1%} | {r['gain']:.2f} |")


def main(argv=None):
    from weights_split import each_folder, parser

    ap = parser(__doc__, sequences=36, frames=8)
    ap.add_argument("--first", type=int, default=12, help="sequences of the first part (default 12: the 72 images)")
    ap.add_argument("--per-sequence", action="store_true", help="also one row per test sequence")
    ap.add_argument("--by-mover", action="store_true", help="also one row per kind of moving object")
    ap.add_argument("--by-total", action="store_true",
                    help="also per kind of moving object, rows by the residual's sense against the rigid flow and the total flow")
    ap.add_argument("--match-alone", action="store_true",
                    help="score the flow net's block match (its displacement alone) in place of the net's flow")
    a = ap.parse_args(argv)
    for w, model, loader in each_folder(a, batch_size=4):
        if a.match_alone:
            with match_alone(model):
                px = flow_pixels(model, loader)
            w = f"{w} (its block match alone)"
        else:
            px = flow_pixels(model, loader)
        per_seq = len(loader.dataset) // a.test_sequences  # frames scored per sequence, in sequence order
        first = px["frame"] < a.first * per_seq
        print(f"\n{w}: synthetic {a.split} split, {len(loader.dataset)} frames, {px['true'].size} moving pixels")
        for part, m in (("all", np.ones(first.shape, bool)), (f"the first {a.first} sequences", first),
                        ("the rest", ~first)):
            sub = {k: v[m] for k, v in px.items()}
            print(f"\n{part}: {int(m.sum())} moving pixels\n")
            print("| true residual (px) | moving pixels | true length | EPE (px) | EPE / true | flow length | gain (median) |")
            print("|---|---|---|---|---|---|---|")
            n = max(sub["true"].size, 1)
            rows = [("{:g}-{:g}".format(*r["band"]), r) for r in band_rows(sub)]
            for name, r in rows + [("all", summary(sub, np.ones(sub["true"].size, bool), None, n))]:
                print(f"| {name} | {r['share']:.3f} | {r['true']:.2f} | {r['epe']:.2f} | {r['epe_ratio']:.1%} | "
                      f"{r['length']:.2f} | {r['gain']:.2f} |")
        if a.by_mover:
            from dsdepth.data.synthetic_scene import MOVER_KINDS

            print("\n| moving object | part | moving pixels | true length | EPE (px) | EPE / true | flow length | "
                  "gain (median) |")
            print("|---|---|---|---|---|---|---|---|")
            for j, kind in enumerate(MOVER_KINDS):
                # the true residual's sideways sense too: the streets have a handedness (oncoming traffic
                # on the left, residual x > 0), which a flow net can learn as a prior instead of matching
                for part, m in (("all", np.ones(first.shape, bool)), (f"first {a.first}", first), ("rest", ~first),
                                ("residual x < 0", px["true_x"] < 0), ("residual x > 0", px["true_x"] > 0)):
                    r = summary(px, m & (px["mover"] == j), None, int(m.sum()))
                    print(f"| {kind} | {part} | {r['share']:.3f} | {r['true']:.2f} | {r['epe']:.2f} | "
                          f"{r['epe_ratio']:.1%} | {r['length']:.2f} | {r['gain']:.2f} |")
        if a.by_total:
            by_total(px)
        if a.per_sequence:
            seq = px["frame"] // per_seq
            print("\n| sequence | moving pixels | true length | EPE (px) | EPE / true | flow length | gain (median) | "
                  "teacher AbsRel, unscaled (signed mean) | teacher residual |")
            print("|---|---|---|---|---|---|---|---|---|")
            for i in range(a.test_sequences):
                m = seq == i
                r = summary(px, m, None, px["true"].size)
                t = px["teacher_rel"][m]
                print(f"| {i} | {int(m.sum())} | {r['true']:.2f} | {r['epe']:.2f} | {r['epe_ratio']:.1%} | "
                      f"{r['length']:.2f} | {r['gain']:.2f} | {np.abs(t).mean() if t.size else 0:.3f} "
                      f"({t.mean() if t.size else 0:+.3f}) | {px['teacher_residual'][m].mean() if t.size else 0:.2f} |")


if __name__ == "__main__":
    main()
