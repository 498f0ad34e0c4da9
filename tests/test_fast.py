"""dsdepth.fast: the compiled chunk cost agrees with the eager volume; DSVIZ_NO_COMPILE and the
compile-failure fallback leave a working eager model."""
import time
import warnings

import pytest
import torch

from dsdepth import fast
from dsdepth.cost_volume import CostForm, build_cost_volumes, chunk_costs_hwc, depth_bins
from dsdepth.networks.matching_encoder import MatchingEncoder


def _inputs(b=2, c=4, h=12, w=20, d=8):
    g = torch.Generator().manual_seed(0)
    cur, src = torch.rand(b, c, h, w, generator=g), torch.rand(b, c, h, w, generator=g)
    K = torch.tensor([[0.58 * w, 0, 0.5 * w], [0, 1.92 * h, 0.5 * h], [0, 0, 1.0]]).expand(b, 3, 3)
    T = torch.eye(4).repeat(b, 1, 1)
    T[:, 0, 3], T[:, 2, 3] = -0.3, -0.2
    flow = torch.randn(b, 2, h, w, generator=g)
    return cur, src, T, K, depth_bins(1.0, 15.0, d), flow


@torch.no_grad()
def test_channels_last_chunk_cost_equals_eager_without_compiling():
    # the function fast.py compiles, run eagerly: same numbers as the grid_sample path
    cur, src, T, K, bins, flow = _inputs()
    forms = [CostForm(m) for m in ("photometric", "l1", "ssim")]
    forms.append(CostForm(ssim_scale=0.5, shared_l1=True, edge_mask="authors"))  # the authors' scoring
    for form in forms:
        ref = build_cost_volumes(cur, src, T, K, bins, [None, flow], form)
        got = build_cost_volumes(cur, src, T, K, bins, [None, flow], form, cost_fn=chunk_costs_hwc)
        for r, g in zip(ref, got):
            assert torch.equal(r.missing, g.missing)
            assert (r.cost - g.cost).abs().max() <= 2e-6, form


@pytest.mark.slow  # one inductor compile of a tiny shape: ~25-40 s on 2 busy cores
@torch.no_grad()
def test_compiled_equals_eager(monkeypatch):
    monkeypatch.delenv("DSVIZ_NO_COMPILE", raising=False)
    enc = MatchingEncoder(widths=(4, 8, 8, 8), num_depth_bins=8)
    assert fast.enable_fast_cost(enc)
    cur, src, T, K, bins, flow = _inputs()
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the fallback must not have been taken
        got = build_cost_volumes(cur, src, T, K, bins, [None, flow], cost_fn=enc.cost_fn)
    print(f"compile + first run: {time.perf_counter() - t:.1f} s")
    assert enc.cost_fn is not None
    ref = build_cost_volumes(cur, src, T, K, bins, [None, flow])
    for r, g in zip(ref, got):
        assert torch.equal(r.missing, g.missing)
        assert (r.cost - g.cost).abs().max() <= 2e-6


def test_no_compile_env_forces_eager(monkeypatch):
    monkeypatch.setenv("DSVIZ_NO_COMPILE", "1")
    enc = MatchingEncoder(widths=(4, 8, 8, 8), num_depth_bins=8)
    assert fast.enable_fast_cost(enc) is False
    assert enc.cost_fn is None
    assert fast.warm_up(enc, height=32, width=64) is False


@torch.no_grad()
def test_compile_failure_warns_once_and_falls_back(monkeypatch):
    monkeypatch.delenv("DSVIZ_NO_COMPILE", raising=False)
    enc = MatchingEncoder(widths=(4, 8, 8, 8), num_depth_bins=8)
    fast.enable_fast_cost(enc)

    def broken(*args):
        raise RuntimeError("no C++ compiler")

    enc.cost_fn.fn = broken
    cur, src, T, K, bins, flow = _inputs()
    with pytest.warns(RuntimeWarning, match="eager") as record:
        got = build_cost_volumes(cur, src, T, K, bins, [None, flow], cost_fn=enc.cost_fn)
    assert len(record) == 1 and enc.cost_fn is None
    ref = build_cost_volumes(cur, src, T, K, bins, [None, flow])
    assert all((r.cost - g.cost).abs().max() <= 2e-6 for r, g in zip(ref, got))


def test_training_keeps_the_eager_path():
    # a cost_fn is skipped when the current features need a gradient
    cur, src, T, K, bins, flow = _inputs()
    cur.requires_grad_()
    calls = []

    def spy(*args):
        calls.append(1)
        return chunk_costs_hwc(*args)

    vols = build_cost_volumes(cur, src, T, K, bins, [None, flow], cost_fn=spy)
    vols[0].cost.sum().backward()
    assert not calls and cur.grad is not None


def test_bad_model_is_named():
    with pytest.raises(ValueError, match="MatchingEncoder"):
        fast.enable_fast_cost(torch.nn.Linear(2, 2))
