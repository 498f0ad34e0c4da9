"""Where the whole-image error sits around the depth outlines, per weights folder (synthetic test split).

Each image median-scaled as `dsviz eval` scores whole images (protocol synthetic), the errors pooled over the
pixels of all images, for the multi-frame net and the teacher:
  - within r px of an outline (`metrics.depth_edge_mask`, a jump of more than 25% in the true depth, r = 1, 2):
    the pixels' share, their share of the summed per-pixel AbsRel, AbsRel there, and AbsRel of the rest;
  - the two sides of an outline: a pixel whose neighbour above (below, left, right) is more than 25% farther is on
    an object's rim (foreground); one whose neighbour is more than 25% nearer is on the background. AbsRel and
    the mean signed relative error (pred - gt) / gt: positive = too far, the background bled into the rim;
  - a reference for the outline numbers: the truth itself with every pixel's depth replaced by the farthest true
    depth within 1 px (a 1-px bleed of the background into every object, exact elsewhere), scored the same way.

    .venv/bin/python benchmarks/outline_errors.py --weights demo --test-sequences 12 --test-frames 8
"""
from __future__ import annotations

import numpy as np

FAR = 80.0  # the sky, as depth_edge_mask reads it
SIDES = {"above": (-1, 0), "below": (1, 0), "left": (0, -1), "right": (0, 1)}


def scaled_errors(gt: np.ndarray, pred: np.ndarray):
    """(valid mask, AbsRel map, signed relative error map) of one H x W prediction under its median ratio
    (metres; pred clamped to the protocol's caps after scaling, as `evaluate_depths`)."""
    from dsdepth.evaluation.metrics import MAX_DEPTH, MIN_DEPTH, cap_depth, median_scale

    valid = (gt > MIN_DEPTH) & (gt < MAX_DEPTH)
    p = cap_depth(pred * median_scale(gt[valid], pred[valid])[1])
    g = np.where(valid, gt, 1.0)
    return valid, np.abs(p - g) / g, (p - g) / g


def neighbour(a: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """a shifted so that out[y, x] = a[y + dy, x + dx] (edge pixels repeat)."""
    p = np.pad(a, 1, mode="edge")
    h, w = a.shape
    return p[1 + dy:1 + dy + h, 1 + dx:1 + dx + w]


def far_bleed(gt: np.ndarray, r: int = 1) -> np.ndarray:
    """The truth with each pixel's depth the farthest within r px (sky = FAR): a background bled r px into objects."""
    f = np.where(gt > 0, gt, FAR)
    out = f.copy()
    p = np.pad(f, r, mode="edge")
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            np.maximum(out, p[r + dy:r + dy + f.shape[0], r + dx:r + dx + f.shape[1]], out=out)
    return np.minimum(out, FAR)


def outline_table(gts, preds, jump: float = 1.25) -> dict:
    """The numbers above for one set of H x W predictions (lists of arrays, metres)."""
    from dsdepth.evaluation.metrics import depth_edge_mask

    acc = {}

    def add(key, err, signed, mask):
        a = acc.setdefault(key, [0.0, 0.0, 0])
        a[0] += float(err[mask].sum())
        a[1] += float(signed[mask].sum())
        a[2] += int(mask.sum())

    total = [0.0, 0]
    for g, p in zip(gts, preds):
        valid, err, signed = scaled_errors(g, p)
        total[0] += float(err[valid].sum())
        total[1] += int(valid.sum())
        for r in (1, 2):
            e = depth_edge_mask(g, radius=r, jump=jump)
            add(f"within {r} px", err, signed, e)
            add(f"beyond {r} px", err, signed, valid & ~e)
        filled = np.where(valid, g, FAR)
        for side, (dy, dx) in SIDES.items():
            n = neighbour(filled, dy, dx)
            add(f"rim, farther {side}", err, signed, valid & (n > jump * filled))
            add(f"background, nearer {side}", err, signed, valid & (filled > jump * n))
    out = {"pixels": total[1], "abs_rel": total[0] / total[1]}
    for key, (s, sg, n) in acc.items():
        out[key] = {"pixel_share": n / total[1], "error_share": s / total[0] if total[0] else 0.0, "abs_rel": s / max(n, 1),
                    "signed": sg / max(n, 1)}
    return out


def print_table(rows: dict) -> None:
    names = list(rows)
    print("| pixels | " + " | ".join(f"{n}: share of pixels / of error, AbsRel, signed" for n in names) + " |")
    print("|---|" + "---|" * len(names))
    print("| all | " + " | ".join(f"1.000 / 1.000, {rows[n]['abs_rel']:.3f}" for n in names) + " |")
    for key in (k for k in rows[names[0]] if isinstance(rows[names[0]][k], dict)):
        if rows[names[0]][key]["pixel_share"] == 0:  # e.g. an object's bottom rim: the scenes' objects stand on the ground
            continue
        cells = [rows[n][key] for n in names]
        print(f"| {key} | " + " | ".join(f"{c['pixel_share']:.3f} / {c['error_share']:.3f}, {c['abs_rel']:.3f}, "
                                         f"{c['signed']:+.3f}" for c in cells) + " |")


def main(argv=None):
    from weights_split import each_folder, parser, depths_on_test_split

    a = parser(__doc__, sequences=12, frames=8).parse_args(argv)
    for w, model, loader in each_folder(a, batch_size=4):
        gts, preds, mono = depths_on_test_split(model, loader)
        print(f"\n{w}: synthetic test split, {len(gts)} frames, per-image median scaling\n")
        print_table({"multi-frame": outline_table(gts, preds), "teacher": outline_table(gts, mono),
                     "truth, 1-px bleed": outline_table(gts, [far_bleed(g) for g in gts])})


if __name__ == "__main__":
    main()
