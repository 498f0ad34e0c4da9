"""The layout a Rerun recording of dsviz opens with, and the Markdown that explains it.

Entity tree (p = `s0`, `s1`, ... one per logged sample of the batch; leaf names are the
`Diagnostics` field names, so the Rerun, Viser and Gradio views read alike):

    world                                   ViewCoordinates RIGHT_HAND_Y_DOWN (static)
    world/{p}/camera                        Pinhole (K at H x W) at the origin: the current camera
    world/{p}/camera/color|depth|mono_depth|gt_depth|probes|consistency_mask|gt_dynamic_mask
    world/{p}/camera/probes/why             Markdown: why each probe pixel was picked
    world/{p}/source_camera                 Transform3D (pose^-1: source camera in the current frame) + Pinhole
    world/{p}/source_camera/color_source
    world/{p}/points/rgb|abs_rel            back-projected final depth, coloured by RGB / by AbsRel error
    {p}/volumes/{static,dynamic,fused}/     lowest_cost_depth_*, occlusion_*, cost_* (tensor), fusion_choice
    {p}/volumes/oracle/                     lowest_cost_depth_oracle, cost_oracle: the oracle volume (raw RGB,
                                            true motion), only where the data had the true pose (synthetic)
    {p}/warps/                              warped_static|dynamic, photometric_error_static|dynamic
    {p}/flows/{residual_flow,rigid_flow}    colour wheel image + /arrows
    world/{p}/true_source_camera            the source camera placed by the true pose (gt_pose), where known
    {p}/volumes/fused/fused_activation      the learned fused volume: learned activations, not a cost (tensor)
    {p}/curves/{moving,occluded,static}/    bar charts over depth: static|dynamic|fused[|oracle] (matching
                                            probability of each cost) + depth|mono_depth|gt_depth (thin marker bars)
    train/..., val/...                      scalars
    val/diag/<what>/<metric>/<region>       every diagnostic number of the validation (dsdepth.evaluation.diagnostic_metrics
                                            + volume_reliance, pooled over the validation batches)
    readme                                  this explanation
"""
from __future__ import annotations

from dsviz.products.metrics import VALIDATION_VIEWS
from dsviz.products.palette import (ALL_VOLUMES, FUSED_ACTIVATION_LABEL, ORACLE, PROBE_KINDS, VOLUME_COLOR_NAMES,
                                    VOLUME_LABELS, VOLUMES)

README = """\
# DS-Depth, live

Each tab **sample k** shows one training sample at the step under the time cursor
(drag the `step` timeline at the bottom to replay training).

**Top row** — the *current* frame (coloured dots: probe pixels of the curves), the *source* frame
it is matched against, the single-frame **teacher** depth and the **final** multi-frame depth
(hover for metres).

**The three volumes** — depth of the lowest matching cost of the **static** cost volume CV_S (camera
motion only), the **dynamic** one CV_D (camera motion + residual flow) and the **complementary** one
CV_com (Eq. 7: per pixel the volume that saw every hypothesis, else the min of both). On a moving
car the static volume picks a wrong depth; the dynamic one follows it; the fusion keeps the better.
All three are costs; the learned fused activations the decoder consumes are not, and appear only
as a tensor ("learned fused activations (not a cost)").

**Curves** — matching probability (softmax of -cost) over the depth bins (x: depth in metres, or
network units without a metric scale) at one pixel: on a *moving* object, in an *occluded* region
(the static volume's set O; where it is empty, the pixel with the most missing hypotheses) and on
*static* background; blue static, red dynamic, green complementary, side by side at each bin, and on
synthetic data the teal **oracle**: the same matching on raw RGB under the *true* motion (where the
oracle peaks at the truth and a learned volume does not, the model failed; where neither does, the
data could not be matched). Thin
bars mark the teacher (purple), final (black) and, where known, true (magenta) depth (Fig. 8b).
The dots on the current frame are those pixels; hover them for why each was picked.

**Bottom tabs** — fusion choice (blue static, red dynamic, grey min of both, Eq. 7), each
volume's *occluded* set O (red: not observed at every hypothesis), the consistency mask (orange: the
teacher supervises; green: the multi-frame depth is trusted), warped source views and their
photometric errors, residual and rigid flow (colour wheel + arrows), and the full cost volumes
(slice them along `depth_bin`).

**3-D** — the final depth back-projected and coloured by RGB, by AbsRel error (where ground truth
exists), and the two camera frusta (current at the origin, source placed by the predicted pose).

**Scalars** — every loss term, learning rate, adaptive depth-bin range, it/s, validation metrics; on
synthetic data also the validation's diagnostic numbers (`val/diag/<what>/<metric>/<region>`, e.g.
each volume's top-1 share on static-visible and moving pixels and the residual-flow end-point error).
"""


def _frames(p: str, cam: str):
    """Current and source frames, teacher and final depth."""
    import rerun.blueprint as rrb

    return rrb.Grid(
        rrb.Spatial2DView(origin=cam, contents=["$origin/color", "$origin/probes"], name="current frame"),
        rrb.Spatial2DView(origin=f"world/{p}/source_camera", contents=["$origin/color_source"], name="source frame"),
        rrb.Spatial2DView(origin=cam, contents=["$origin/mono_depth"], name="teacher depth (mono_depth)"),
        rrb.Spatial2DView(origin=cam, contents=["$origin/depth"], name="final depth"),
        grid_columns=2, name="frames and depth",
    )


def _volumes(p: str, vols):
    """Each volume's lowest-cost depth, side by side."""
    import rerun.blueprint as rrb

    return rrb.Horizontal(
        *[rrb.Spatial2DView(origin=f"{p}/volumes/{v}", contents=[f"$origin/lowest_cost_depth_{v}"],
                            name=f"lowest-cost depth, {VOLUME_LABELS[v]}") for v in vols],
        name="the cost volumes",
    )


def _curves(p: str, cam: str, vols):
    """The matching-probability bar charts of the probe pixels and why each was picked."""
    import rerun.blueprint as rrb

    colours = ", ".join(f"{VOLUME_COLOR_NAMES[v]} {v if v != 'fused' else 'complementary'}" for v in vols)
    return rrb.Vertical(
        *[rrb.BarChartView(origin=f"{p}/curves/{kind}", name=f"matching probability over depth: {kind} pixel "
                                                              f"({colours})",
                           plot_legend=rrb.PlotLegend(visible=True))
          for kind in PROBE_KINDS],
        rrb.TextDocumentView(origin=f"{cam}/probes/why", name="why these pixels"),
        row_shares=[1, 1, 1, 0.45], name="matching curves",
    )


def _fusion_and_masks(p: str, cam: str, has_gt: bool):
    import rerun.blueprint as rrb

    return rrb.Grid(
        rrb.Spatial2DView(origin=f"{p}/volumes/fused", contents=["$origin/fusion_choice"], name="fusion choice"),
        rrb.Spatial2DView(origin=cam, contents=["$origin/color", "$origin/consistency_mask"],
                          name="consistency mask (green: multi-frame trusted, orange: teacher supervises)"),
        *([rrb.Spatial2DView(origin=cam, contents=["$origin/color", "$origin/gt_dynamic_mask"],
                             name="true moving objects")] if has_gt else []),
        *[rrb.Spatial2DView(origin=f"{p}/volumes/{v}", contents=[f"$origin/occlusion_{v}"],
                            name=f"occluded set O, {v} volume (red)") for v in ("static", "dynamic")],
        grid_columns=3, name="fusion and masks",
    )


def _warps_and_flows(p: str):
    """(warped views and their errors, residual and rigid flow)."""
    import rerun.blueprint as rrb

    warps = rrb.Grid(
        rrb.Spatial2DView(origin=f"{p}/warps/warped_static", name="warped static"),
        rrb.Spatial2DView(origin=f"{p}/warps/warped_dynamic", name="warped dynamic"),
        rrb.Spatial2DView(origin=f"{p}/warps/photometric_error_static", name="photometric error static"),
        rrb.Spatial2DView(origin=f"{p}/warps/photometric_error_dynamic", name="photometric error dynamic"),
        grid_columns=2, name="warps and errors",
    )
    flows = rrb.Horizontal(
        rrb.Spatial2DView(origin=f"{p}/flows/residual_flow", name="residual flow"),
        rrb.Spatial2DView(origin=f"{p}/flows/rigid_flow", name="rigid flow"),
        name="flows",
    )
    return warps, flows


def _volume_slices(p: str, vols, fused_activation: bool):
    """The full cost volumes (and the learned fused activations) as tensors sliced along depth_bin."""
    import rerun.blueprint as rrb

    return rrb.Horizontal(
        *[rrb.TensorView(origin=f"{p}/volumes/{v}/cost_{v}", name=f"cost_{v}: {VOLUME_LABELS[v]}",
                         # dims: 0 depth_bin (slider), 1 height, 2 width
                         slice_selection=rrb.TensorSliceSelection(width=2, height=1, slider=[0]),
                         scalar_mapping=rrb.TensorScalarMapping(colormap="viridis"))
          for v in vols],
        *([rrb.TensorView(origin=f"{p}/volumes/fused/fused_activation", name=FUSED_ACTIVATION_LABEL,
                          slice_selection=rrb.TensorSliceSelection(width=2, height=1, slider=[0]),
                          scalar_mapping=rrb.TensorScalarMapping(colormap="viridis"))] if fused_activation else []),
        name="cost volume slices",
    )


def _three_d(p: str, has_gt: bool):
    """The back-projected depth coloured by RGB and by AbsRel, and the depth image in 3-D."""
    import rerun.blueprint as rrb

    return rrb.Tabs(
        rrb.Spatial3DView(origin="world", name="3-D: depth coloured by RGB",
                          contents=[f"$origin/{p}/points/rgb", f"$origin/{p}/camera", f"$origin/{p}/camera/color",
                                    f"$origin/{p}/source_camera", f"$origin/{p}/source_camera/color_source",
                                    f"$origin/{p}/true_source_camera"]),
        *([rrb.Spatial3DView(origin="world", name="3-D: AbsRel error",
                             contents=[f"$origin/{p}/points/abs_rel", f"$origin/{p}/camera", f"$origin/{p}/source_camera"])]
          if has_gt else []),
        rrb.Spatial3DView(origin="world", name="3-D: depth image back-projected",
                          contents=[f"$origin/{p}/camera", f"$origin/{p}/camera/depth", f"$origin/{p}/source_camera"]),
        name="3-D",
    )


def sample_tab(p: str, name: str, has_gt: bool = True, fused_activation: bool = True, oracle: bool = None):
    """The tab for one sample (entity prefix p). oracle: whether the data has the oracle volume (default:
    with ground truth, which on synthetic data includes the true pose)."""
    import rerun.blueprint as rrb

    oracle = has_gt if oracle is None else oracle
    vols = ALL_VOLUMES if oracle else VOLUMES
    cam = f"world/{p}/camera"
    details = rrb.Tabs(_fusion_and_masks(p, cam, has_gt), *_warps_and_flows(p),
                       _volume_slices(p, vols, fused_activation), name="details")
    left = rrb.Vertical(_frames(p, cam), _volumes(p, vols), details, row_shares=[1.6, 0.8, 1.4])
    right = rrb.Vertical(_three_d(p, has_gt), _curves(p, cam, vols), row_shares=[1, 1.2])
    return rrb.Horizontal(left, right, column_shares=[1.5, 1], name=name)


def validation_views():
    """The validation's diagnostic numbers over training (`products.VALIDATION_VIEWS`): a few series
    of the `val/diag` tree each (every number is in the recording; these are the ones to watch)."""
    import rerun.blueprint as rrb

    return [rrb.TimeSeriesView(origin="val/diag", contents=[f"$origin/{key}" for key, _, _ in series], name=title,
                               plot_legend=rrb.PlotLegend(visible=True))
            for title, series in VALIDATION_VIEWS.items()]


def scalars_tab(has_gt: bool = True):
    """Losses, validation metrics (the `val/diag` tree apart: with ground truth it has its own views),
    depth-bin range, learning rate, it/s."""
    import rerun.blueprint as rrb

    return rrb.Vertical(
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="train/loss", name="losses"),
            rrb.TimeSeriesView(origin="val", contents=["$origin/**", "- $origin/diag/**"], name="validation metrics"),
        ),
        *([rrb.Horizontal(*validation_views(), name="diagnostics at validation")] if has_gt else []),
        rrb.Horizontal(
            rrb.TimeSeriesView(origin="train/depth_bins", name="adaptive depth-bin range"),
            rrb.TimeSeriesView(origin="train", contents=["$origin/lr"], name="learning rate"),
            rrb.TimeSeriesView(origin="train", contents=["$origin/it_per_s"], name="it/s"),
        ),
        name="scalars",
    )


def default_blueprint(num_samples: int = 2, has_gt: bool = True, training: bool = True,
                      fused_activation: bool = True, oracle: bool = None):
    """Tabs: one per sample, then the scalars (training only), then the readme. fused_activation:
    whether the model has a learned fused volume to show (a tensor view); oracle: whether the data has
    the oracle volume (default: has_gt)."""
    import rerun.blueprint as rrb

    tabs = [sample_tab(f"s{i}", f"sample {i}", has_gt, fused_activation, oracle) for i in range(max(1, num_samples))]
    if training:
        tabs.append(scalars_tab(has_gt))
    tabs.append(rrb.TextDocumentView(origin="readme", name="what am I looking at?"))
    return rrb.Blueprint(
        rrb.Tabs(*tabs, active_tab=0),
        rrb.TimePanel(timeline="step" if training else "frame", state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        collapse_panels=False,
    )
