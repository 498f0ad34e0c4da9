"""benchmarks/flow_by_magnitude.py: the moving pixels' residual-flow error, by the true residual's length."""
from dataclasses import replace

import numpy as np
import torch

from tests.benchmark_scripts import load_benchmark
from tests.conftest import model_config, moving_block_batch
from dsdepth.model.model import DSDepth


def test_the_true_residual_scores_zero_error_and_full_gain_and_a_net_does_not():
    fm = load_benchmark("flow_by_magnitude")
    torch.manual_seed(0)
    cfg = model_config("tiny", height=64, width=64)
    batch = moving_block_batch(cfg)  # a 32x32 block moving (3, -1.5) px beyond the camera
    net = DSDepth(cfg).eval()
    oracle = DSDepth(replace(cfg, oracle_residual_flow=True)).eval()
    oracle.load_state_dict(net.state_dict())

    px = fm.flow_pixels(oracle, [batch])
    assert px["true"].size == 32 * 32  # the block's pixels, the moving region
    np.testing.assert_allclose(px["true"], np.hypot(3.0, 1.5), rtol=1e-4)
    np.testing.assert_allclose(px["true_x"], 3.0, rtol=1e-4)  # its sideways sense, for the by-mover rows
    assert px["epe"].max() < 1e-3 and np.allclose(px["gain"], 1.0, atol=1e-3)
    with torch.no_grad():
        mono = oracle(batch, diagnostics=True).diagnostics.mono_depth[0, 0, 16:48, 16:48].reshape(-1).numpy()
    np.testing.assert_allclose(px["teacher_rel"], (mono - 10.0) / 10.0, rtol=1e-5)  # the fixture's truth: 10 m
    # the misalignment the flow net reads: the true flow minus the rigid flow of the teacher's depth under the
    # motion the volumes used (not the true depth, not the true pose)
    from dsdepth.model.geometry import as_3x3, rigid_flow

    with torch.no_grad():
        d = oracle(batch, diagnostics=True).diagnostics
        seen = d.gt_flow - rigid_flow(d.mono_depth, as_3x3(d.K), d.pose)
    np.testing.assert_allclose(px["teacher_residual"], seen[0][:, 16:48, 16:48].norm(dim=0).reshape(-1).numpy(),
                               rtol=1e-4, atol=1e-4)
    assert not np.allclose(px["teacher_residual"], px["true"], atol=1e-2)  # the teacher is not the truth
    # the by-total rows' columns: the total flow's length and the residual's component along the true rigid flow
    rig = rigid_flow(d.gt_depth, as_3x3(d.K), d.gt_pose)[0][:, 16:48, 16:48].reshape(2, -1).numpy()
    np.testing.assert_allclose(px["total"], d.gt_flow[0][:, 16:48, 16:48].norm(dim=0).reshape(-1).numpy(), rtol=1e-5)
    res = np.array([3.0, -1.5])[:, None]
    np.testing.assert_allclose(px["along"], (res * rig).sum(0) / np.linalg.norm(rig, axis=0), rtol=1e-3, atol=1e-4)
    assert not np.allclose(px["total"], px["true"], atol=1e-2)  # the camera moves too: total != residual
    rows = fm.band_rows(px)
    assert [r["share"] for r in rows] == [0.0, 1.0, 0.0, 0.0, 0.0, 0.0]  # 3.35 px lies in the 2-4 band
    assert rows[1]["epe_ratio"] < 1e-3

    got = fm.flow_pixels(net, [batch])  # a random flow net: its own flow, not the truth
    assert got["epe"].mean() > 0.1
    assert abs(fm.band_rows(got)[1]["epe"] - got["epe"].mean()) < 1e-6


def test_frame_movers_cover_exactly_the_moving_pixels():
    """frame_movers of a rendered test frame: a mover kind on the dynamic mask's pixels, -1 elsewhere; and the
    crossing car of that scene is where the renderer draws it (its object id's pixels)."""
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.data.synthetic_scene import MOVER_KINDS

    fm = load_benchmark("flow_by_magnitude")
    ds = SyntheticDataset(split="test", num_sequences=3, frames_per_sequence=8, size=(128, 48), cache_dir=False)
    found = set()
    for i in range(len(ds)):
        kinds = fm.frame_movers(ds, i)
        s, t = ds.index[i]
        seq, frame = ds.sequences[s], ds.sequences[s].frame(t)
        np.testing.assert_array_equal(kinds >= 0, seq.dynamic_mask(frame["obj_id"]))
        names = seq.spec.mover_kinds()
        for o in np.unique(frame["obj_id"][kinds >= 0]):
            assert (kinds[frame["obj_id"] == o] == MOVER_KINDS.index(names[o - 1])).all()
            found.add(names[o - 1])
    assert "crossing car" in found and "oncoming car" in found  # test sequences 0-2 show both
    assert fm.frame_movers([None], 0) is None  # a list of batches has no scenes


def test_match_alone_scores_the_block_match_then_gives_the_net_back():
    """--match-alone: the scored flow is the flow net's block match (CELL px per cell of its argmin, on the very
    input the net read), not the net's; outside the block the net's own flow again; no match, a clear exit."""
    import pytest

    from dsdepth.model.networks.block_match import CELL, block_match

    fm = load_benchmark("flow_by_magnitude")
    torch.manual_seed(0)
    cfg = replace(model_config("tiny", height=64, width=64), flow_block_match=2)
    batch = moving_block_batch(cfg)
    model = DSDepth(cfg).eval()
    seen = []
    model.flow.register_forward_pre_hook(lambda m, args: seen.append(args[0]))
    net_px = fm.flow_pixels(model, [batch])
    with fm.match_alone(model):
        px = fm.flow_pixels(model, [batch])
    x = seen[-1]  # the input scored last; its cells' displacements:
    d, _ = block_match(*(torch.nn.functional.avg_pool2d(x[:, c:c + 3], CELL) for c in (3, 6)), 2)
    want = (CELL * torch.nn.functional.interpolate(d, size=(64, 64), mode="nearest"))[0][:, 16:48, 16:48]
    np.testing.assert_allclose(px["length"], want.norm(dim=0).reshape(-1).numpy(), rtol=1e-4, atol=1e-4)
    assert want.abs().max() > 0 and not np.allclose(px["length"], net_px["length"], atol=1e-3)
    np.testing.assert_allclose(fm.flow_pixels(model, [batch])["length"], net_px["length"], rtol=1e-6)
    with pytest.raises(SystemExit, match="no block match"):
        with fm.match_alone(DSDepth(model_config("tiny", height=64, width=64)).eval()):
            pass
