"""`dsviz eval --weights DIR --data synthetic|kitti|cityscapes [--split ...] [--dynamic-only]`:
the paper's protocol, printed as the paper's table rows (and JSON with --json)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def add_arguments(p):
    from dsviz.commands import WEIGHTS_HELP, add_device_argument

    p.add_argument("--weights", required=True, help=WEIGHTS_HELP)
    p.add_argument("--data", default="synthetic", choices=["synthetic", "kitti", "cityscapes"],
                   help="test data (default synthetic: its test split, rendered on the fly)")
    p.add_argument("--data-path", help="data root (KITTI raw / Cityscapes / a `dsviz synth` folder), or one example "
                   "pair folder (assets/examples/<name>: the Gradio page's numbers for that pair)")
    p.add_argument("--splits-dir", help="folder holding eigen/, eigen_benchmark/, cityscapes/ split lists")
    p.add_argument("--split", choices=["eigen", "eigen_benchmark", "cityscapes", "synthetic"],
                   help="test split (default: eigen for kitti, cityscapes for cityscapes)")
    p.add_argument("--gt-path", help="ground truth file/folder (default: inside --splits-dir)")
    p.add_argument("--dynamic-only", action="store_true", help="evaluate only dynamic-object pixels (Table 7)")
    p.add_argument("--mask-dir", help="object masks for --dynamic-only on real data: <i:03d>.png|.npy in split order")
    p.add_argument("--no-median-scaling", action="store_true", help="report unscaled depth (metric models)")
    p.add_argument("--scale-from", choices=["region", "image"], default="region",
                   help="with --dynamic-only: the median scale of the object pixels themselves (default, as "
                        "ManyDepth's object evaluation) or of the whole image (are the objects at the right depth "
                        "in the scene)")
    p.add_argument("--batch-size", type=int, default=1, help="images per forward pass (default 1)")
    p.add_argument("--max-batches", type=int, help="evaluate only the first N batches (quick look)")
    p.add_argument("--synthetic-sequences", type=int, default=2, help="synthetic test sequences (default 2)")
    p.add_argument("--synthetic-frames", type=int, default=12, help="frames per synthetic test sequence (default 12)")
    p.add_argument("--synthetic-split", default="test", choices=["test", "val", "train"],
                   help="which synthetic scenes (default test). train: the first --synthetic-sequences of the "
                        "scenes the weights were trained on (their data.seed), to read the gap between training "
                        "and test scenes")
    p.add_argument("--score-size", metavar="WxH",
                   help="synthetic data: score against the same scenes' truth rendered at WxH (the predictions resized "
                        "as the protocol resizes them, bilinear in inverse depth), e.g. weights trained at 512x192 "
                        "read on the 256x96 truth that a 256x96 model is scored on; the diagnostics stay at the "
                        "model's size")
    add_device_argument(p)
    p.add_argument("--json", help="write every number to this JSON file")
    p.add_argument("--no-diagnostics", action="store_true",
                   help="skip the per-volume diagnostics table (synthetic data: accuracy of each cost volume, "
                        "the oracle volume, residual flow, occlusion masks, fusion choice, reliance on the volumes)")


def _load_masks(mask_dir, n):
    import cv2

    d = Path(mask_dir)
    if not d.is_dir():
        raise FileNotFoundError(f"--mask-dir {d} does not exist")
    masks = []
    for i in range(n):
        for ext in (".npy", ".png"):
            f = d / f"{i:03d}{ext}"
            if f.is_file():
                masks.append(np.load(f) if ext == ".npy" else (cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) > 127))
                break
        else:
            raise FileNotFoundError(f"--mask-dir {d}: no mask for image {i} ({i:03d}.png or .npy)")
    return masks


class _SampleField:
    """One H x W field (e.g. gt_depth) of each sample of a data set, rendered when read: the truth of the same
    scenes at another size, for `evaluate_model`'s gt_list and masks. Fields made with `also` share its last
    sample, so the depth and the mask of one frame render it once."""

    def __init__(self, ds, key: str, also: "_SampleField" = None):
        self.ds, self.key = ds, key
        self._last = also._last if also is not None else [None, None]  # [index, sample], shared

    def __len__(self):
        return len(self.ds)

    def __getitem__(self, i):
        if self._last[0] != i:
            self._last[:] = [i, self.ds[i]]
        return self._last[1][self.key][0].numpy()


def camera_mismatch(cfg, ds, tolerance: float = 0.02):
    """One line when the data's focal lengths differ from the camera the weights were trained with
    (`model.default_intrinsics`, normalised: the training data's fx/W, fy/H), else None. Only the focal
    lengths count: a window of a larger sensor (the tiny preset's data) moves the principal point but keeps
    the parallax per metre, which is what the cost volumes and the depth scale depend on."""
    if len(ds) == 0:
        return None
    s = ds[0]
    if "K/0" not in s or "color/0" not in s:
        return None
    K = np.asarray(s["K/0"], np.float64)
    h, w = s["color/0"].shape[-2:]
    fx0, fy0 = cfg.model.default_intrinsics[0] * w, cfg.model.default_intrinsics[1] * h
    fx, fy = K[0, 0], K[1, 1]
    if abs(fx / fx0 - 1) <= tolerance and abs(fy / fy0 - 1) <= tolerance:
        return None
    return (f"warning: the data's intrinsics (fx={fx:.1f}, fy={fy:.1f} px at {w}x{h}) differ from the camera the "
            f"weights were trained with (fx={fx0:.1f}, fy={fy0:.1f} px): depths and the cost volumes' parallax "
            f"scale with the focal length (`dsviz synth --preset tiny` writes the tiny preset's camera)")


def run(args) -> int:
    from dsdepth.checkpoint import load_weights_folder
    from dsdepth.evaluation.evaluate import eval_dataset, evaluate_model, format_table, load_ground_truth
    from dsdepth.predictor import resolve_weights

    model, cfg = load_weights_folder(resolve_weights(args.weights), device=args.device)
    from dsdepth.model.compiled import prepare_inference
    prepare_inference(model)  # compiled cost volume (DSVIZ_NO_COMPILE=1: eager), channels-last weights
    split = args.split or {"synthetic": "synthetic", "kitti": "eigen", "cityscapes": "cityscapes"}[args.data]
    gt_list = masks = None
    from dsviz.examples import ExampleDataset, is_example_folder

    score_size = None
    if args.score_size:
        from dsdepth.data.synthetic import parse_size

        if split != "synthetic" or args.data_path:  # a folder's frames exist at one size only
            raise ValueError("--score-size renders the synthetic test scenes at another size; "
                             f"{args.data_path or split} has its own ground truth")
        score_size = parse_size(args.score_size, "--score-size")

    if split == "synthetic" and args.data_path and args.synthetic_split != "test":
        raise ValueError(f"--synthetic-split {args.synthetic_split} picks rendered scenes; --data-path "
                         f"{args.data_path} holds its own (leave one of them out)")
    if split == "synthetic" and args.data_path and is_example_folder(args.data_path):
        ds = ExampleDataset(args.data_path, (cfg.model.width, cfg.model.height))  # one pair, as the page runs it
    elif split == "synthetic":
        from dsdepth.data.synthetic import SyntheticDataset

        scenes = dict(root=args.data_path, split=args.synthetic_split, num_sequences=args.synthetic_sequences,
                      frames_per_sequence=args.synthetic_frames, seed=cfg.data.seed, sensor=cfg.data.synthetic_sensor)
        ds = SyntheticDataset(size=(cfg.model.width, cfg.model.height), **scenes)
        if score_size:
            truth = SyntheticDataset(size=score_size, **scenes)
            gt_list = _SampleField(truth, "gt_depth")
            masks = _SampleField(truth, "gt_dynamic_mask", also=gt_list) if args.dynamic_only else None
    else:
        if not args.data_path or not args.splits_dir:
            raise ValueError(f"--split {split} needs --data-path and --splits-dir")
        ds = eval_dataset(split, args.data_path, args.splits_dir, cfg.model.height, cfg.model.width)
        gt_list = load_ground_truth(split, args.splits_dir, args.gt_path)
        if args.dynamic_only:
            if not args.mask_dir:
                raise ValueError("--dynamic-only on real data needs --mask-dir (object masks per test image)")
            masks = _load_masks(args.mask_dir, len(ds))
    mismatch = camera_mismatch(cfg, ds)
    if mismatch:
        print(mismatch, flush=True)
    res = evaluate_model(model, ds, split, gt_list=gt_list, masks=masks, dynamic_only=args.dynamic_only,
                         median_scaling=not args.no_median_scaling, scale_from=args.scale_from,
                         batch_size=args.batch_size, device=args.device,
                         max_batches=args.max_batches, diagnostics=split == "synthetic" and not args.no_diagnostics)
    region = "dynamic regions" if args.dynamic_only else "whole image"
    size = f"{cfg.model.width}x{cfg.model.height}" + (f" on {score_size[0]}x{score_size[1]}" if score_size else "")
    rows = {f"DS-Depth ({cfg.model.fusion}, 2 frames)": dict(res["multi"], extra=[size]),
            "single-frame teacher": dict(res["teacher"], extra=[size])}
    scenes = f" ({args.synthetic_split} scenes)" if split == "synthetic" and args.synthetic_split != "test" else ""
    print(f"{split}{scenes}, {region}, {res['multi']['n_images']} images"
          + (", median scaling" if not args.no_median_scaling else "")
          + (" of the whole image" if args.dynamic_only and args.scale_from == "image" and not args.no_median_scaling else ""))
    print(format_table(rows, ["WxH"]))
    print(f"consistency error (teacher vs lowest-cost depth, Fig. 8a): {res['consistency_error']:.3f}")
    e = res.get("edges")
    if e and e["multi"]["edges"] and e["multi"]["elsewhere"]:
        part = lambda k, who: f"{e[who][k]['abs_rel']:.3f}" if who in e and e[who][k] else "-"
        print(f"AbsRel at the depth outlines (valid pixels within {e['radius']} px of a true-depth jump over "
              f"{e['jump'] - 1:.0%}, {e['pixel_share']:.1%} of them): {part('edges', 'multi')} (teacher "
              f"{part('edges', 'teacher')}); elsewhere {part('elsewhere', 'multi')} ({part('elsewhere', 'teacher')})")
    h = res.get("abs_rel_histogram")
    if h:
        c = np.asarray(h["counts"], float)
        print("per-pixel AbsRel histogram (Fig. 6), % per 0.05 bin: " + " ".join(f"{v:.1f}" for v in 100 * c / c.sum()))
    print(f"parameters {res['parameters'] / 1e6:.2f} M, inference {res['seconds_per_batch']:.3f} s/batch "
          f"(batch {args.batch_size}, {args.device}) (Table 6)")
    if split == "synthetic":
        from dsdepth.evaluation.pose_errors import format_pose_errors, pose_errors

        res["pose"] = pose_errors(model, ds, args.batch_size, args.device, max_batches=args.max_batches)
        print(format_pose_errors(res["pose"]))
    if res.get("diagnostics"):
        from dsdepth.evaluation.diagnostic_metrics import format_table as diag_table, to_jsonable

        print("\ndiagnostics (per cost volume and region, against the synthetic ground truth):")
        print(diag_table(res["diagnostics"]))
        res["diagnostics"] = to_jsonable(res["diagnostics"])
    elif not args.no_diagnostics:
        print("diagnostics: not available -- this data set carries no ground-truth flow, pose and occlusion "
              "(the per-volume numbers need the synthetic data)")
    if args.json:
        res["region"] = {"dynamic_only": args.dynamic_only, "median_scaling": not args.no_median_scaling,
                         "scale_from": args.scale_from if args.dynamic_only else "image"}
        res["scored_at"] = list(score_size or (cfg.model.width, cfg.model.height))
        Path(args.json).write_text(json.dumps(res, indent=2, allow_nan=False))
        print(f"wrote {args.json}")
    return 0
