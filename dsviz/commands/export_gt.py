"""`dsviz export-gt --data-path KITTI_RAW --splits-dir SPLITS [--split eigen|eigen_benchmark] [--out FILE]`:
writes the KITTI ground truth `gt_depths.npz` that `dsviz eval --data kitti` reads, where it looks for it
(`<splits-dir>/<split>/gt_depths.npz`) unless --out says otherwise."""
from __future__ import annotations

from pathlib import Path


def add_arguments(p):
    p.add_argument("--data-path", required=True, help="KITTI raw root (<date>/<drive>/velodyne_points, calib files)")
    p.add_argument("--splits-dir", required=True, help="folder holding eigen/ and eigen_benchmark/ test_files.txt")
    p.add_argument("--split", default="eigen", choices=["eigen", "eigen_benchmark"],
                   help="eigen: projected Velodyne scans; eigen_benchmark: the annotated depth pngs (default eigen)")
    p.add_argument("--out", help="output .npz (default <splits-dir>/<split>/gt_depths.npz, where dsviz eval reads it)")


def run(args) -> int:
    from dsdepth.data.kitti import export_gt_depths_kitti
    from dsdepth.data.splits import split_path

    split_file = split_path(args.splits_dir, args.split, "test")
    out = Path(args.out) if args.out else Path(args.splits_dir) / args.split / "gt_depths.npz"
    source = "proj_depth" if args.split == "eigen_benchmark" else "velodyne"
    n = export_gt_depths_kitti(args.data_path, split_file, out, source=source)
    print(f"wrote {n} ground-truth depth maps ({args.split}, from {source}) to {out}")
    return 0
