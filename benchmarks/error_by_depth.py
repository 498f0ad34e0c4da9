"""The whole-image error by true depth, per weights folder (synthetic test split): which distances a change helps.

Each image median-scaled as `dsviz eval` scores whole images, the pixels of all images pooled into bands of true
depth; per band its share of the pixels, AbsRel, its share of the summed AbsRel, RMSE (m) and its share of the
summed squared error (RMSE's), for the multi-frame net and the teacher. AbsRel weighs the near pixels, RMSE the
far ones: a change can move the two apart.

    .venv/bin/python benchmarks/error_by_depth.py --weights demo --weights runs/pipeline/ship-loss-nossim
"""
from __future__ import annotations

import numpy as np

BANDS = (0.0, 5.0, 10.0, 20.0, 40.0, 80.0)  # metres


def band_table(gts, preds, bands=BANDS) -> list:
    """[{"band": (lo, hi), "pixel_share", "abs_rel", "abs_rel_share", "rmse", "sq_share"}] over the bands
    lo <= gt < hi, each image median-scaled (outline_errors.scaled_errors)."""
    from outline_errors import scaled_errors

    g_all, e_all, sq_all = [], [], []
    for g, p in zip(gts, preds):
        valid, err, signed = scaled_errors(g, p)
        g_all.append(g[valid])
        e_all.append(err[valid])
        sq_all.append((signed[valid] * g[valid]) ** 2)
    g, e, sq = np.concatenate(g_all), np.concatenate(e_all), np.concatenate(sq_all)
    rows = []
    for lo, hi in zip(bands[:-1], bands[1:]):
        m = (g >= lo) & (g < hi)
        n = int(m.sum())
        rows.append({"band": (lo, hi), "pixel_share": n / g.size, "abs_rel": float(e[m].mean()) if n else 0.0,
                     "abs_rel_share": float(e[m].sum() / e.sum()), "rmse": float(np.sqrt(sq[m].mean())) if n else 0.0,
                     "sq_share": float(sq[m].sum() / sq.sum())})
    return rows


def main(argv=None):
    from weights_split import each_folder, parser, depths_on_test_split

    a = parser(__doc__, sequences=12, frames=8).parse_args(argv)
    for w, model, loader in each_folder(a, batch_size=4):
        gts, preds, mono = depths_on_test_split(model, loader)
        print(f"\n{w}: synthetic {a.split} split, {len(gts)} frames, per-image median scaling\n")
        print("| true depth (m) | pixels | multi-frame AbsRel (share) | RMSE m (share of sq.) | teacher AbsRel (share) | RMSE m (share) |")
        print("|---|---|---|---|---|---|")
        for r, t in zip(band_table(gts, preds), band_table(gts, mono)):
            lo, hi = r["band"]
            print(f"| {lo:g}-{hi:g} | {r['pixel_share']:.3f} | {r['abs_rel']:.3f} ({r['abs_rel_share']:.3f}) | "
                  f"{r['rmse']:.2f} ({r['sq_share']:.3f}) | {t['abs_rel']:.3f} ({t['abs_rel_share']:.3f}) | "
                  f"{t['rmse']:.2f} ({t['sq_share']:.3f}) |")


if __name__ == "__main__":
    main()
