"""networks/block_match.py: the flow net's block match of its two aligned images, and its gated path."""
import torch

from dsdepth.model.networks.block_match import CELL, BlockMatchFeatures, block_match
from dsdepth.model.networks.flow_net import ResidualFlowNet, grow_flow_net

CONV, UP = (8, 16, 24, 32, 48, 48, 48), (48, 48, 32, 24, 16, 8, 8)


def test_block_match_finds_a_shift_with_zero_cost_and_both_signs():
    torch.manual_seed(0)
    a = torch.rand(2, 3, 40, 60)
    for sy, sx in ((2, -3), (-1, 4), (0, 0)):
        b = torch.roll(a, shifts=(-sy, -sx), dims=(2, 3))  # b(p) = a(p + s): a(p) = b(p - s)
        d, cost = block_match(a, b, 4)
        inner = (slice(None), slice(None), slice(8, -8), slice(8, -8))  # away from the roll's wrapped border
        assert torch.equal(d[:, 0][inner[:1] + inner[2:]], torch.full_like(d[:, 0][inner[:1] + inner[2:]], -sx))
        assert torch.equal(d[:, 1][inner[:1] + inner[2:]], torch.full_like(d[:, 1][inner[:1] + inner[2:]], -sy))
        assert float(cost[inner].max()) == 0.0
    far = torch.roll(a, shifts=(0, 7), dims=(2, 3))  # beyond the radius: no zero-cost match
    assert float(block_match(a, far, 4)[1][inner].min()) > 0


def test_the_features_give_the_displacement_in_the_heads_units_split_by_sign():
    torch.manual_seed(1)
    H, W = 48, 96
    x = torch.rand(1, 12, H, W)
    shift = 2  # cells
    x[:, 6:9] = torch.roll(x[:, 3:6], shifts=shift * CELL, dims=3)   # warped(p + 2 cells) = cur(p)
    disp, feats = BlockMatchFeatures(3, 0.1)(x)
    want = shift * CELL * 2.0 / (W - 1) / 0.1  # normalised units over the output scale
    mid = (slice(None), slice(3, -3), slice(4, -4))
    torch.testing.assert_close(disp[0, 0][mid[1:]], torch.full_like(disp[0, 0][mid[1:]], want))
    assert float(disp[0, 1][mid[1:]].abs().max()) == 0
    torch.testing.assert_close(feats[0, 0][mid[1:]], disp[0, 0][mid[1:]])  # relu(x)
    assert float(feats[0, 1][mid[1:]].abs().max()) == 0  # relu(-x)
    assert float(feats[0, 4][mid[1:]].max()) == 0  # the cost: an exact match


def test_an_open_gate_adds_the_match_to_the_flow_and_a_closed_one_keeps_the_donor():
    torch.manual_seed(2)
    src, dst = ResidualFlowNet(CONV, UP, 0.1), ResidualFlowNet(CONV, UP, 0.1, block_match=3)
    grow_flow_net(src, dst)
    x = torch.rand(2, 12, 64, 128)
    x[:, 6:9] = torch.roll(x[:, 3:6], shifts=2 * CELL, dims=3)
    with torch.no_grad():
        a, b = src(x), dst(x)
        assert all(torch.equal(a[s], b[s]) for s in a)
        for lvl in (1, 2, 3, 4):
            getattr(dst, f"gate{lvl}").bias.fill_(1.0)
        c = dst(x)
    want = 2 * CELL * 2.0 / (128 - 1)  # normalised units: the flow the match says
    for s in c:  # the gate adds the match at every scale, on top of the donor's flow
        got = (c[s] - a[s])[:, 0, c[s].shape[2] // 4: -c[s].shape[2] // 4, c[s].shape[3] // 4: -c[s].shape[3] // 4]
        torch.testing.assert_close(got, torch.full_like(got, want), rtol=1e-4, atol=1e-5)


def test_the_evidence_is_what_the_match_gains_over_no_motion():
    """BlockMatchFeatures(evidence=True): a 6th feature, 10 x (the cost at displacement 0 - the match's cost): the
    SAD of the unshifted pair where the images moved (the match itself costs 0), and 0 where they are aligned."""
    import torch.nn.functional as F

    from dsdepth.model.networks.block_match import WINDOW

    torch.manual_seed(3)
    H, W = 48, 96
    x = torch.rand(1, 12, H, W)
    x[:, 6:9] = torch.roll(x[:, 3:6], shifts=2 * CELL, dims=3)
    disp, feats = BlockMatchFeatures(3, 0.1, evidence=True)(x)
    assert feats.shape[1] == BlockMatchFeatures.FEATURES + 1
    torch.testing.assert_close(feats[:, :5], BlockMatchFeatures(3, 0.1)(x)[1])  # the decoder's five as before
    a, b = F.avg_pool2d(x[:, 3:6], CELL), F.avg_pool2d(x[:, 6:9], CELL)
    still = F.avg_pool2d((a - b).abs().mean(1, keepdim=True), WINDOW, 1, WINDOW // 2, count_include_pad=False)
    mid = (slice(None), slice(None), slice(3, -3), slice(4, -4))
    torch.testing.assert_close(feats[:, 5:][mid], 10.0 * still[mid])
    assert float(feats[:, 5:][mid].min()) > 0.5
    x[:, 6:9] = x[:, 3:6]  # aligned: no gain
    assert float(BlockMatchFeatures(3, 0.1, evidence=True)(x)[1][:, 5].abs().max()) == 0.0
