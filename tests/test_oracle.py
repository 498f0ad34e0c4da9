"""The oracle cost volume (raw RGB, true motion) and its scores: the synthetic frames are textured
enough that it matches (benchmarks/oracle_volume.py has the full table), and it cannot match a
source frame whose pixels were shuffled."""
import pytest
import torch

from dsdepth.model.cost_volume import CostVolume, depth_bins
from dsdepth.data.synthetic import SyntheticDataset
from dsdepth.model.oracle import oracle_cost_volume, oracle_scores, truth_on_grid

BINS = depth_bins(1.0, 80.0, 96)
GRID = (96, 320)  # 640x192 frames at 1/2: the benchmark's oracle reaches δ<1.25 ~0.83 here


@pytest.fixture(scope="module")
def pair():
    """Two fresh 640x192 test-split scenes (one target frame each) batched: cur, src, T, K, depth, valid."""
    ds = SyntheticDataset(split="test", num_sequences=2, frames_per_sequence=3, size=(640, 192), seed=3,
                          cache_dir=False)
    s = [ds[i] for i in range(len(ds))]
    st = lambda k: torch.stack([x[k] for x in s])
    valid = (st("gt_depth") > 0) & (st("gt_dynamic_mask") < 0.5) & (st("gt_occlusion") < 0.5)
    return st("color/0"), st("color/-1"), st("gt_pose/-1"), st("K/0"), st("gt_depth"), valid


def _scores(cur, src, T, K, depth, valid):
    vol = oracle_cost_volume(cur, src, T, K, BINS, GRID)
    return oracle_scores(vol, BINS, *truth_on_grid(depth, valid, GRID))


def test_oracle_matches_textured_frames_and_not_shuffled_ones(pair):
    cur, src, T, K, depth, valid = pair
    good = _scores(cur, src, T, K, depth, valid)
    g = torch.Generator().manual_seed(0)
    b, c, h, w = src.shape
    perm = torch.randperm(h * w, generator=g)
    shuffled = src.flatten(2)[:, :, perm].view(b, c, h, w)
    bad = _scores(cur, shuffled, T, K, depth, valid)
    print(f"textured: {good}\nshuffled source: {bad}")
    assert good["n"] > 0.3 * GRID[0] * GRID[1] * b  # most of the frame is static and visible
    # measured: textured 0.81 / 0.31; the v2 renderer's mostly flat surfaces gave 0.65 / 0.51 here
    assert good["delta"] >= 0.7 and good["absrel"] < 0.4
    assert good["within2"] > 0.45
    assert bad["delta"] < 0.45 and bad["delta"] < good["delta"] - 0.25
    # the wrong motion (the camera standing still) must not match as well as the true one
    still = _scores(cur, src, torch.eye(4).expand_as(T), K, depth, valid)
    assert still["delta"] < good["delta"] - 0.2


def test_truth_on_grid_keeps_only_whole_valid_boxes():
    """4 x 4 -> 2 x 2 (stride 2): grid pixel (x, y) is the 3 x 3 box around input pixel (2x, 2y), clipped."""
    depth = torch.arange(1, 17, dtype=torch.float32).view(1, 1, 4, 4)
    valid = torch.ones(1, 1, 4, 4, dtype=torch.bool)
    valid[0, 0, 0, 0] = False
    d, ok = truth_on_grid(depth, valid, (2, 2))
    assert ok.tolist() == [[[False, True], [True, True]]]
    assert d[0, 1, 1] == pytest.approx((6 + 7 + 8 + 10 + 11 + 12 + 14 + 15 + 16) / 9) and d[0, 0, 0] == 0
    assert d[0, 0, 1] == pytest.approx((2 + 3 + 4 + 6 + 7 + 8) / 6)
    with pytest.raises(ValueError, match="B x 1 x H x W"):
        truth_on_grid(depth[0], valid[0], (2, 2))


def test_the_oracle_grid_is_the_models_grid(monkeypatch):
    """Grid pixel x is input pixel 4x (the strided encoder's grid, where the model's volume K = K/2 puts
    the ray and where diagnostic_metrics reads the truth): a lone bright input pixel at 7 lands in grid
    pixel 2 (box 6..10), not in 1 as an area resize (cell 4..7) would put it; and the oracle's volume is
    built with the model's K/2 (subsampling rule), not the area rule's principal point."""
    from dsdepth.data.transforms import intrinsics_pyramid
    import dsdepth.model.oracle as O

    img = torch.zeros(1, 1, 8, 16)
    img[0, 0, 4, 7] = 1.0
    g = O.resize_to_grid(img, (2, 4))
    assert g[0, 0, 1].argmax() == 2 and g[0, 0, 1, 1] == 0 and g[0, 0, 0].max() == 0
    seen = {}
    monkeypatch.setattr(O, "build_cost_volume", lambda cur, src, T, K, bins, **kw: seen.setdefault("K", K))
    K = torch.tensor([[[200.0, 0, 130.0], [0, 190.0, 47.0], [0, 0, 1]]])
    O.oracle_cost_volume(torch.rand(1, 3, 96, 256), torch.rand(1, 3, 96, 256), torch.eye(4)[None], K, BINS, (24, 64))
    torch.testing.assert_close(seen["K"][0], intrinsics_pyramid(K[0].numpy())["K/2"][:3, :3])


def test_oracle_scores_count_bins():
    bins = torch.tensor([2.0, 4.0, 6.0, 8.0, 10.0])
    depth = torch.tensor([[[4.1, 8.0, 30.0]]])  # the last lies outside the bins: not scored
    valid = torch.ones(1, 1, 3, dtype=torch.bool)
    cost = torch.ones(1, 5, 1, 3)
    cost[0, 1, 0, 0] = 0  # pixel 0: argmin 4 m = its true bin
    cost[0, 0, 0, 1] = 0  # pixel 1: argmin 2 m, 3 bins below its true 8 m
    missing = torch.zeros(1, 5, 1, 3, dtype=torch.bool)
    sc = oracle_scores(CostVolume(cost, missing), bins, depth, valid)
    assert sc["n"] == 2 and sc["top1"] == 0.5 and sc["within2"] == 0.5 and sc["delta"] == 0.5
    assert sc["absrel"] == pytest.approx((0.1 / 4.1 + 6 / 8) / 2)
    missing[0, 1, 0, 0] = True  # pixel 0's true bin not observed: left out, unless observed="all" ...
    assert oracle_scores(CostVolume(cost, missing), bins, depth, valid)["n"] == 1
    assert oracle_scores(CostVolume(cost, missing), bins, depth, valid, observed="all")["n"] == 1
    missing[0, 4, 0, 1] = True  # ... which also drops a pixel missing at any other bin
    assert oracle_scores(CostVolume(cost, missing), bins, depth, valid, observed="all")["n"] == 0
    assert oracle_scores(CostVolume(cost, missing), bins, depth, valid)["n"] == 1
