"""The products layer itself, against values known independently of it: the fixture's closed-form
matching curves, its argmins, the one depth range rule, torchvision's flow colours, the PLY
round trip, one probe pixel per kind, that the learned fused activations never become a curve, the
oracle volume as a fourth curve and map only where the data had the true pose, and the diagnostic
numbers' table against `dsdepth.evaluation.diagnostic_metrics` of the right sample."""
import numpy as np
import pytest
import torch

from dsviz import products as P
from tests.fixtures import (SHOWN, best_bin, distinct_diagnostics, expected_cells, known_curve, markdown_cells,
                            shown_numbers)

ALL = ("static", "dynamic", "fused", "oracle")  # named here, not taken from the palette


@pytest.fixture(scope="module")
def samples():
    return P.samples_of(distinct_diagnostics())


def test_sample_of_shapes_and_per_sample_values(samples):
    d = distinct_diagnostics()
    for b, s in enumerate(samples):
        assert s["depth"].shape == (32, 64) and s["cost_static"].shape == (8, 8, 16) and s["K"].shape == (3, 3)
        assert s["color"].shape == (3, 32, 64) and s["occlusion_static"].shape == (8, 16) and s["gt_pose"].shape == (4, 4)
        np.testing.assert_array_equal(s["depth"], d.depth[b, 0].numpy())
        np.testing.assert_array_equal(s["fusion_choice"], d.fusion_choice[b].numpy())
        np.testing.assert_array_equal(s["depth_bins"], d.depth_bins.numpy())
    half = distinct_diagnostics()
    half.cost_static = half.cost_static.to(torch.bfloat16)  # AMP: numpy has no bfloat16
    assert P.sample_of(half, 0)["cost_static"].dtype == np.float32
    with pytest.raises(ValueError, match="outside the batch of 2"):
        P.sample_of(d, 2)


def test_matching_curves_are_each_costs_own_softmax(samples):
    for b, s in enumerate(samples):
        for x, y in ((0, 0), (13, 9), (63, 31), (40, 20)):
            c = P.matching_curves(s, x, y)
            j, i = c["cell"]
            assert (j, i) == (x // 4, y // 4)
            assert c["volumes"] == ALL  # the fixture has the true pose: the oracle is the fourth
            for v in ALL:
                np.testing.assert_allclose(c[v], known_curve(v, i, j, b), atol=1e-6, err_msg=(b, x, y, v))
                assert int(np.argmax(c[v])) == best_bin(v, i, j, b)
                assert c[f"lowest_cost_depth_{v}"] == s["depth_bins"][best_bin(v, i, j, b)]
            # the learned activations are carried raw, never turned into probabilities
            np.testing.assert_array_equal(c["fused_activation"], s["fused_activation"][:, i, j])
            assert not np.allclose(c["fused"], P.probabilities(s["fused_activation"][:, i, j]))
            assert c["depth"] == s["depth"][y, x] and c["mono_depth"] == s["mono_depth"][y, x]
    with pytest.raises(ValueError, match="outside the 64x32 image"):
        P.matching_curves(samples[0], 64, 0)


def test_ground_truth_marker_only_where_valid(samples):
    s = samples[0]
    assert P.matching_curves(s, 2, 2)["gt_depth"] is None  # the fixture's invalid patch
    assert P.matching_curves(s, 30, 20)["gt_depth"] == pytest.approx(1.05 * s["depth"][20, 30])
    keys = [k for k, *_ in P.marks(P.matching_curves(s, 2, 2))]
    assert keys == ["mono_depth", "depth"]


def test_one_depth_range_rule(samples):
    """Final and teacher share the 1st-99th percentile of both; the truth has its own (metres, while
    a self-supervised model may answer in network units); the volumes' maps span the bins."""
    s = samples[0]
    lo, hi = np.percentile(np.concatenate([s["depth"].ravel(), s["mono_depth"].ravel()]), [1, 99])
    glo, ghi = np.percentile(s["gt_depth"][s["gt_depth"] > 0], [1, 99])
    r = P.depth_ranges(s)
    assert r["depth"] == r["mono_depth"] == pytest.approx((lo, hi)) and r["gt_depth"] == pytest.approx((glo, ghi))
    img = P.images(s)
    np.testing.assert_array_equal(img["depth"], P.colorize_depth(s["depth"], (lo, hi)))
    np.testing.assert_array_equal(img["mono_depth"], P.colorize_depth(s["mono_depth"], (lo, hi)))
    np.testing.assert_array_equal(img["gt_depth"], P.colorize_depth(s["gt_depth"], (glo, ghi)))
    assert (img["gt_depth"][:4, :8] == 0).all()  # invalid truth is black
    np.testing.assert_array_equal(img["lowest_cost_depth_dynamic"],
                                  P.colorize_depth(s["lowest_cost_depth_dynamic"], (2.0, 16.0)))


def test_a_marker_off_the_bins_is_named_not_drawn(samples):
    s = dict(samples[0])
    s["gt_depth"] = s["gt_depth"] * 10  # the truth in other units than the bins (2 .. 16)
    c = P.matching_curves(s, 30, 20)
    (gt,) = [x for x in P.chart_series(c) if x["key"] == "gt_depth"]
    assert not gt["inside"] and "off the bins" in gt["label"]
    fig = P.curve_figure(c)
    assert tuple(fig.layout.xaxis.range) == pytest.approx((1.0, 17.0))  # the axis stays on the bins


def test_flow_colours_are_torchvisions_wheel(samples):
    from torchvision.utils import flow_to_image

    s = samples[1]
    want = flow_to_image(torch.from_numpy(s["residual_flow"])).permute(1, 2, 0).numpy()
    np.testing.assert_array_equal(P.images(s)["residual_flow"], want)
    assert not np.array_equal(P.images(s)["residual_flow"], P.images(s)["rigid_flow"])
    with pytest.raises(ValueError, match="2 x H x W"):
        P.flow_colors(np.zeros((3, 4, 4)))


def test_masks_are_tinted_on_the_frame(samples):
    s = samples[0]
    frame = P.rgb_u8(s["color"])
    occ = P.resize_nearest(s["occlusion_static"], (32, 64))
    img = P.images(s)["occlusion_static"]
    np.testing.assert_array_equal(img[~occ], frame[~occ])
    assert (img[occ] != frame[occ]).any(1).all()
    red = np.asarray(P.OCCLUSION_COLOR, np.float32)
    assert np.abs(img[occ].astype(np.float32) - red).mean() < np.abs(frame[occ].astype(np.float32) - red).mean()
    fc = P.images(s)["fusion_choice"]
    for k, (_, rgb) in P.FUSION_LEGEND.items():
        assert (fc[s["fusion_choice"] == k] == rgb).all()


def test_backprojection_and_ply_round_trip(samples, tmp_path):
    s = samples[0]
    pts = P.backproject(s["depth"], s["K"])
    K = s["K"]
    y, x = 5, 17
    z = s["depth"][y, x]
    np.testing.assert_allclose(pts[y, x], [(x - K[0, 2]) / K[0, 0] * z, (y - K[1, 2]) / K[1, 1] * z, z], rtol=1e-6)
    np.testing.assert_allclose(P.pixel_point(s["depth"], K, x, y), pts[y, x])
    pc = P.point_cloud(s["gt_depth"], K, P.rgb_u8(s["color"]))
    assert len(pc["points"]) == 32 * 64 - 4 * 8  # the invalid patch is left out
    path = P.write_ply(tmp_path / "c.ply", pc["points"], pc["colors"])
    got_p, got_c = P.read_ply(path)
    np.testing.assert_array_equal(got_p, pc["points"])
    np.testing.assert_array_equal(got_c, pc["colors"])
    import open3d as o3d  # a reader that is not ours

    np.testing.assert_allclose(np.asarray(o3d.io.read_point_cloud(str(path)).points), pc["points"], atol=1e-6)


def test_one_probe_per_kind_even_without_set_o(samples):
    s = dict(samples[0])
    probes = P.probe_pixels(s)
    assert [k for k, *_ in probes] == list(P.PROBE_KINDS)
    kind, x, y, why = probes[1]
    assert s["occlusion_static"][y // 4, x // 4] and "set O" in why
    s["occlusion_static"] = np.zeros_like(s["occlusion_static"])  # no occluded pixel at all
    probes = P.probe_pixels(s)
    assert [k for k, *_ in probes] == list(P.PROBE_KINDS) and "most missing" in probes[1][3]
    kind, x, y, why = probes[0]
    assert s["gt_dynamic_mask"][y, x] > 0.5  # moving: on the true moving object


def test_chart_series_and_figure_share_the_palette(samples):
    s = samples[0]
    c = P.matching_curves(s, 30, 20)
    series = P.chart_series(c)
    assert [x["key"] for x in series] == ["static", "dynamic", "fused", "oracle", "mono_depth", "depth", "gt_depth"]
    fig = P.figure_series(P.curve_figure(c))
    for x in series:
        name = x["label"]
        assert name in fig
        if x["kind"] == "curve":
            np.testing.assert_allclose(fig[name]["y"], c[x["key"]], rtol=1e-6)
    assert "complementary" in P.VOLUME_LABELS["fused"]
    assert P.curve_figure(c).layout.xaxis.title.text == P.DEPTH_AXIS


def test_oracle_is_a_fourth_volume_only_with_the_true_pose():
    """With the true pose: its own curve (the fixture's closed form, its own argmin), its own map on the
    bins' range, its own colour and label. Without: no curve, no map, no legend entry (no empty views)."""
    s = P.sample_of(distinct_diagnostics(), 1)
    img = P.images(s)
    np.testing.assert_array_equal(img["lowest_cost_depth_oracle"],
                                  P.colorize_depth(s["lowest_cost_depth_oracle"], (2.0, 16.0)))
    assert not np.array_equal(img["lowest_cost_depth_oracle"], img["lowest_cost_depth_static"])
    c = P.matching_curves(s, 22, 13)
    np.testing.assert_allclose(c["oracle"], known_curve("oracle", 3, 5, 1), atol=1e-6)
    assert int(np.argmax(c["oracle"])) == best_bin("oracle", 3, 5, 1) != best_bin("static", 3, 5, 1)
    assert c["lowest_cost_depth_oracle"] == s["depth_bins"][best_bin("oracle", 3, 5, 1)]
    (o,) = [x for x in P.chart_series(c) if x["key"] == "oracle"]
    assert o["label"] == "oracle (RGB, true motion)" and o["color"] not in [P.VOLUME_COLORS[v] for v in P.VOLUMES]
    np.testing.assert_allclose(P.figure_series(P.curve_figure(c))[o["label"]]["y"], c["oracle"], rtol=1e-6)
    assert P.y_max(c) == pytest.approx(1.08 * max(float(np.max(c[v])) for v in ALL))

    bare = P.sample_of(distinct_diagnostics(gt=False), 0)
    assert P.volumes_of(bare) == ("static", "dynamic", "fused") and "cost_oracle" not in bare
    c = P.matching_curves(bare, 22, 13)
    assert "oracle" not in c and [x["key"] for x in P.chart_series(c) if x["kind"] == "curve"] == list(ALL[:3])
    assert "oracle (RGB, true motion)" not in P.figure_series(P.curve_figure(c))
    assert "lowest_cost_depth_oracle" not in P.images(bare)


def test_metrics_of_each_sample_are_diagnostic_metrics_of_that_sample():
    from dsdepth.evaluation.diagnostic_metrics import GT_FIELDS, REGIONS as DM_REGIONS, diagnostic_metrics

    assert P.metrics.REGIONS == DM_REGIONS and P.metrics.GT_FIELDS == GT_FIELDS
    d = distinct_diagnostics()
    tables = []
    for b in range(2):
        want = diagnostic_metrics(d.sample(b))
        got = P.sample_metrics(d, b)
        assert got.keys() == want.keys()
        np.testing.assert_allclose([got[k] for k in want], [want[k] for k in want], equal_nan=True)
        shown = markdown_cells(P.metrics_markdown(got))
        assert len(shown) == len(SHOWN)
        numbers = shown_numbers(P.metrics_markdown(got))
        for key, cells in expected_cells(want).items():
            assert numbers[key] == cells, (b, key)
        tables.append(shown)
        assert f"x{want['scale/ratio']:.3g}" in P.metrics_markdown(got).splitlines()[0]
    assert tables[0] != tables[1]  # the samples' numbers differ: a viewer that shows the wrong one fails
    assert "oracle (RGB, true motion): top-1" in tables[0]


def test_no_metrics_without_ground_truth():
    d = distinct_diagnostics(gt=False)
    assert P.sample_metrics(d, 0) is None
    assert P.missing_ground_truth(d).startswith("no ground truth")
    assert P.metrics_markdown(None, "no ground truth for an uploaded pair") == "_no ground truth for an uploaded pair_"
    half = distinct_diagnostics()
    half.gt_flow = None
    assert P.sample_metrics(half, 0) is None and "gt_flow missing" in P.missing_ground_truth(half)
    assert P.missing_ground_truth(distinct_diagnostics()) is None
