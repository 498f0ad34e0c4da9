"""Parity with the authors' released inference, stage by stage.

Golden outputs: tests/data/parity_authors_eval.npz. How they were made (2026-12-15, nothing of their
code is in this repo):
  1. `python tests/parity_weights.py /tmp/parity/weights` (seeded random weights in the official layout,
     paper-kitti architecture at 256x96, bins 2-30 m).
  2. The authors' repository (github xingy038/DS-Depth, HEAD a3e876c) copied to /tmp/authors. A driver
     outside this repo imported their `dsdepth.model.networks` and `dsdepth.layers` and ran the body of their
     `evaluate_depth.py` inference loop for one sample (batch 1, frames [0, -1], not eval_teacher),
     with three run-time patches: `.cuda()` made a no-op (CPU), torchvision's `resnet18(pretrained)`
     given `weights=None`, and the residual flow resized to this input's 1/4 grid ([24, 64]; their
     script hard-codes KITTI's [48, 160]). Weights were loaded exactly as their script loads them.
  3. Inputs: two 256x96 frames of seeded multi-scale noise (the previous one zoomed by 0.97 and shifted
     3 px), K = KITTI's normalised intrinsics (Monodepth2) at 256x96; both stored in the file.
  4. Saved: pose, teacher disparity, the flow net's 12-channel input, its residual flows, both cost
     volumes and their missing masks (from their `match_features`), the lowest-cost depth and
     confidence mask, the input of `reduce_conv` (layer-1 features + fused volume), the post-matching
     features, the encoder's layer-1 features and the final disparity and depth.

`Predictor.predict` on that folder (loaded as an official folder: the authors-kitti switches) must
compute the same: every float stage to 1e-4 of its largest magnitude, the depth to 1e-3 relative per
pixel, masks equal, and the lowest-cost depth equal except at argmin near-ties (<= 0.5% of pixels,
one bin off).
"""
from pathlib import Path

import numpy as np
import pytest

from dsdepth.predictor import Predictor
from tests.parity_weights import write_parity_folder

GOLDEN = Path(__file__).parent / "data" / "parity_authors_eval.npz"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    g = dict(np.load(GOLDEN))
    folder = write_parity_folder(tmp_path_factory.mktemp("parity") / "weights")
    p = Predictor.from_pretrained(folder)
    m, cap = p.model, {}
    m.flow.register_forward_pre_hook(lambda mod, i: cap.__setitem__("flow_input", i[0][0].numpy()))
    m.encoder.reduce_conv.register_forward_pre_hook(lambda mod, i: cap.__setitem__("reduce_conv_input", i[0][0].numpy()))
    m.encoder.layer2.register_forward_pre_hook(lambda mod, i: cap.__setitem__("post_matching", i[0][0].numpy()))
    m.mono_depth.register_forward_hook(lambda mod, i, o: cap.__setitem__("mono_disp", o[0][0, 0].numpy()))
    m.encoder.layer1.register_forward_hook(  # the current frame's pass comes first
        lambda mod, i, o: None if "features_1" in cap else cap.__setitem__("features_1", o[0].numpy()))
    m.depth.register_forward_hook(lambda mod, i, o: cap.__setitem__("disp", o[0][0, 0].numpy()))
    pred = p.predict(g["prev"], g["cur"], K=g["K"])
    return g, pred, cap, p


def stage_error(a, b) -> float:
    """max |a - b| over the stage's largest magnitude."""
    return float(np.abs(np.asarray(a) - b).max() / max(np.abs(b).max(), 1e-12))


def test_official_folder_runs_the_authors_switches(run):
    g, pred, _, p = run
    m = p.model.cfg  # no dsviz config in the folder: it loads as an official one, with the authors' forms
    assert p.config.preset == "official" and m.flow_input == "authors_eval" and m.fusion_form == "authors"
    assert pred.network_size == (g["cur"].shape[1], g["cur"].shape[0]) and not pred.notes


def test_every_stage_matches_the_authors(run):
    g, pred, cap, _ = run
    d = pred.diagnostics
    H, W = g["cur"].shape[:2]
    res_px = g["residual_flow_normalised"] * np.array([(W - 1) / 2, (H - 1) / 2], np.float32)[:, None, None]
    stages = {
        "pose": (d.pose[0].numpy(), g["pose"]),
        "teacher disparity": (cap["mono_disp"], g["mono_disp"]),
        "flow-net input": (cap["flow_input"], g["flow_input"]),
        "residual flow (px)": (d.residual_flow[0].numpy(), res_px),
        "layer-1 features": (cap["features_1"], g["features_1"]),
        "static volume": (d.cost_static[0].numpy(), g["cost_static"]),
        "dynamic volume": (d.cost_dynamic[0].numpy(), g["cost_dynamic"]),
        "decoder input (reduce_conv)": (cap["reduce_conv_input"], g["reduce_conv_input"]),
        "post-matching features": (cap["post_matching"], g["post_matching"]),
        "final disparity": (cap["disp"], g["disp"]),
    }
    errors = {k: stage_error(a, b) for k, (a, b) in stages.items()}
    for k, (a, b) in stages.items():  # -s shows them
        print(f"\n{k:28s} max abs {np.abs(np.asarray(a) - b).max():.1e}  / max magnitude {errors[k]:.1e}", end="")
    bad = {k: v for k, v in errors.items() if not v <= 1e-4}
    assert not bad, f"stages off the authors' values (max abs / max magnitude): {bad}"
    np.testing.assert_array_equal(d.missing_static[0].numpy(), g["missing_static"])
    np.testing.assert_array_equal(d.missing_dynamic[0].numpy(), g["missing_dynamic"])
    assert 0.05 < g["missing_static"].mean() < 0.95  # the masks have both values to compare


def test_final_depth_matches_the_authors(run):
    g, pred, _, _ = run
    rel = np.abs(pred.depth - g["depth"]) / g["depth"]
    print(f"\nfinal depth: max relative error {rel.max():.1e}")
    assert rel.max() <= 1e-3, rel.max()
    assert g["depth"].std() / g["depth"].mean() > 0.05  # a depth map with structure, not a constant


def test_lowest_cost_depth_and_confidence_match_the_authors(run):
    g, pred, _, _ = run
    d = pred.diagnostics
    ours, theirs = d.lowest_cost_depth_fused[0].numpy(), g["lowest_cost_depth"]
    bins = g["bins"]
    step = bins[1] - bins[0]
    off = np.abs(ours - theirs) > 1e-4
    assert off.mean() <= 0.005 and (np.abs(ours - theirs)[off] <= step * 1.001).all()
    # the confidence mask (observed at every hypothesis by either volume) is the fusion's
    conf = ~(d.occlusion_static[0].numpy() & d.occlusion_dynamic[0].numpy())
    np.testing.assert_array_equal(conf, g["confidence"])
