"""One palette and one set of labels and units for every viewer (Rerun, Viser, Gradio).

Colours are RGB uint8 triples. Labels are keyed by `Diagnostics` field names, so a person who
learns one viewer reads the others.
"""
from __future__ import annotations

VOLUMES = ("static", "dynamic", "fused")  # the model's three cost volumes: in every Diagnostics
# the oracle volume (`Diagnostics.cost_oracle`: raw RGB under the true motion, on the model's bins and grid)
# exists only where the data had the true pose (synthetic); `products.volumes_of(s)` says which a sample has
ORACLE = "oracle"
ALL_VOLUMES = VOLUMES + (ORACLE,)

# the matching curves and the lowest-cost depths come from costs only: CV_S, CV_D, CV_com (Eq. 7), the oracle's
VOLUME_LABELS = {"static": "static (CV_S)", "dynamic": "dynamic (CV_D)", "fused": "complementary (CV_com, Eq. 7)",
                 "oracle": "oracle (RGB, true motion)"}
VOLUME_COLORS = {"static": (66, 135, 245), "dynamic": (245, 93, 66), "fused": (60, 180, 75), "oracle": (0, 160, 170)}
VOLUME_COLOR_NAMES = {"static": "blue", "dynamic": "red", "fused": "green", "oracle": "teal"}
FUSED_ACTIVATION_LABEL = "learned fused activations (not a cost)"

# fusion_choice values (dsdepth.model.cost_volume.CHOICE_*) -> (label, RGB): Eq. 7's three cases, and the
# authors' form's sum where exactly one volume observes the pixel at every hypothesis
FUSION_LEGEND = {0: ("static", VOLUME_COLORS["static"]), 1: ("dynamic", VOLUME_COLORS["dynamic"]),
                 2: ("min of both", (140, 140, 140)), 3: ("sum of both (authors' form)", (120, 60, 160))}

OCCLUSION_COLOR = (230, 25, 75)      # the occluded set O of a volume
DYNAMIC_COLOR = (255, 200, 0)        # true moving objects (gt_dynamic_mask)
UNTRUSTED_COLOR = (255, 140, 0)      # consistency_mask False: the teacher supervises there
TRUSTED_COLOR = (60, 180, 75)        # consistency_mask True
NO_DATA_COLOR = (90, 90, 90)         # e.g. AbsRel where there is no ground truth
OVERLAY_ALPHA = 0.6

# vertical markers of the matching-curve chart: Diagnostics field -> (label, RGB, dashed)
MARKS = {"mono_depth": ("teacher", (150, 60, 200), True), "depth": ("final", (20, 20, 20), False),
         "gt_depth": ("true", (220, 0, 220), False)}
PROBE_KINDS = ("moving", "occluded", "static")
PROBE_COLORS = {"moving": (245, 93, 66), "occluded": (230, 200, 30), "static": (66, 135, 245)}

DEPTH_CMAP = "turbo"                 # depth maps: linear in depth over DEPTH_PERCENTILES (Rerun's DepthImage too)
DEPTH_PERCENTILES = (1.0, 99.0)      # the one depth colour range: of the valid pixels (final + teacher together)
ERROR_CMAP = "inferno"               # photometric errors: 0 .. 99th percentile of both errors
ERROR_PERCENTILE = 99.0
ABS_REL_MAX = 0.3                    # AbsRel colour scale 0 .. 0.3

# where a view needs ground truth that the data lacks (an upload, real data): said, never left blank
NO_GROUND_TRUTH = "no ground truth"
NO_GROUND_TRUTH_UPLOAD = "no ground truth for an uploaded pair (only the shipped examples carry their truth)"

DEPTH_UNIT = "m"
DEPTH_AXIS = "depth (network units: metres for a metric model)"
PROBABILITY_AXIS = "matching probability"

LABELS = {
    "color": "current frame (t)",
    "color_source": "source frame (t-1)",
    "depth": "final depth (multi-frame)",
    "mono_depth": "teacher depth (single frame)",
    "gt_depth": "true depth",
    "lowest_cost_depth_static": "lowest-cost depth: static volume (colours span the depth bins)",
    "lowest_cost_depth_dynamic": "lowest-cost depth: dynamic volume",
    "lowest_cost_depth_fused": "lowest-cost depth: complementary volume (Eq. 7)",
    "lowest_cost_depth_oracle": "lowest-cost depth: oracle volume (RGB, true motion)",
    "cost_static": "cost volume: static (CV_S)",
    "cost_dynamic": "cost volume: dynamic (CV_D)",
    "cost_fused": "cost volume: complementary (CV_com, Eq. 7)",
    "cost_oracle": "cost volume: oracle (RGB, true motion)",
    "fused_activation": FUSED_ACTIVATION_LABEL,
    "residual_flow": "residual flow (colour wheel: hue = direction, saturation = magnitude)",
    "rigid_flow": "rigid flow (colour wheel)",
    "consistency_mask": "consistency mask (orange: multi-frame depth not trusted)",
    "occlusion_static": "occluded set O of the static volume (red)",
    "occlusion_dynamic": "occluded set O of the dynamic volume (red)",
    "fusion_choice": "fusion choice (Eq. 7)",
    "warped_static": "source warped: static (rigid)",
    "warped_dynamic": "source warped: dynamic (+ residual flow)",
    "photometric_error_static": "photometric error: static",
    "photometric_error_dynamic": "photometric error: dynamic",
    "gt_dynamic_mask": "true moving objects (yellow)",
}
