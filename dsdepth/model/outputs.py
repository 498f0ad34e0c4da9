"""What a forward pass returns: `Outputs` (what the losses need) and `Diagnostics` (what viewers show).

Diagnostics is the one contract every viewer shares (Rerun entity paths, Viser layers, Gradio outputs
use these field names). All tensors are detached; h, w = H/4, W/4 (the matching resolution).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Dict, Optional

import torch

Tensor = torch.Tensor


@dataclass
class Diagnostics:
    """Everything a person wants to see inside DS-Depth, for one batch.

    | field | shape | meaning |
    | `depth_bins` | D | hypothesised depths (network units / metres) |
    | `cost_static`, `cost_dynamic` | B x D x h x w | CV_S, CV_D (Eq. 11, 12), lower = better match |
    | `cost_fused` | B x D x h x w | CV_com, the non-learned complementary volume (Eq. 7): a cost |
    | `fused_activation` | B x D x h x w or None | the learned fused volume the decoder consumed (CV_cat or
      CV_f = CV_com + CV_cat, Eq. 16): learned activations, *not a cost*; None without a learned branch |
    | `missing_static`, `missing_dynamic` | B x D x h x w bool | hypothesis unobserved |
    | `occlusion_static`, `occlusion_dynamic` | B x h x w bool | not observed at every hypothesis (set O) |
    | `fusion_choice` | B x h x w uint8 | 0 static kept, 1 dynamic kept, 2 min of both (Eq. 7) |
    | `lowest_cost_depth_static/_dynamic/_fused` | B x h x w | argmin depth of each cost volume |
    | `residual_flow`, `rigid_flow` | B x 2 x H x W | pixels, current -> source |
    | `consistency_mask` | B x H x W bool | True where the multi-frame depth is trusted |
    | `mono_depth`, `depth` | B x 1 x H x W | teacher and final depth |
    | `warped_static`, `warped_dynamic` | B x 3 x H x W | source synthesised into the current view |
    | `photometric_error_static/_dynamic` | B x 1 x H x W | reprojection error of each |
    | `pose` | B x 4 x 4 | T_cur_to_src used for the cost volume |
    | `K` | B x 3 x 3 | intrinsics at H x W |
    | `color`, `color_source` | B x 3 x H x W | current and source frame, [0, 1] |
    Ground truth, where the batch has it (synthetic): `gt_depth` B x 1 x H x W (0 = invalid),
    `gt_dynamic_mask` B x 1 x H x W, `gt_flow` B x 2 x H x W, `gt_occlusion` B x 1 x H x W,
    `gt_pose` B x 4 x 4 (the true T_cur_to_src); and from them `cost_oracle` B x D x h x w (the oracle
    volume: raw RGB under the true motion on the model's bins and grid, `dsdepth.model.oracle`; the true
    translation divided by the sample's median depth ratio gt/depth, so a model without a metric scale
    is tested in its own units) and `lowest_cost_depth_oracle` B x h x w (its argmin depth).
    """

    depth_bins: Tensor
    cost_static: Tensor
    cost_dynamic: Tensor
    cost_fused: Tensor
    missing_static: Tensor
    missing_dynamic: Tensor
    occlusion_static: Tensor
    occlusion_dynamic: Tensor
    fusion_choice: Tensor
    lowest_cost_depth_static: Tensor
    lowest_cost_depth_dynamic: Tensor
    lowest_cost_depth_fused: Tensor
    residual_flow: Tensor
    rigid_flow: Tensor
    consistency_mask: Tensor
    mono_depth: Tensor
    depth: Tensor
    warped_static: Tensor
    warped_dynamic: Tensor
    photometric_error_static: Tensor
    photometric_error_dynamic: Tensor
    pose: Tensor
    K: Tensor
    color: Tensor
    color_source: Tensor
    fused_activation: Optional[Tensor] = None
    gt_depth: Optional[Tensor] = None
    gt_dynamic_mask: Optional[Tensor] = None
    gt_flow: Optional[Tensor] = None
    gt_occlusion: Optional[Tensor] = None
    gt_pose: Optional[Tensor] = None
    cost_oracle: Optional[Tensor] = None
    lowest_cost_depth_oracle: Optional[Tensor] = None

    def to(self, device) -> "Diagnostics":
        kw = {f.name: (getattr(self, f.name).to(device) if getattr(self, f.name) is not None else None)
              for f in fields(self)}
        return Diagnostics(**kw)

    def sample(self, i: int) -> "Diagnostics":
        """The i-th sample of the batch, batch dim kept (size 1). `depth_bins` is shared."""
        kw = {}
        for f in fields(self):
            v = getattr(self, f.name)
            kw[f.name] = v if (v is None or f.name == "depth_bins") else v[i:i + 1]
        return Diagnostics(**kw)

    @property
    def batch_size(self) -> int:
        return int(self.depth.shape[0])

    def as_numpy(self) -> Dict[str, "object"]:
        """Field name -> numpy array (CPU), None fields left out. Used for .npz snapshots."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is not None:
                out[f.name] = v.detach().cpu().numpy()
        return out

    @classmethod
    def from_numpy(cls, arrays) -> "Diagnostics":
        """Inverse of `as_numpy` (e.g. from `np.load(...)`)."""
        names = {f.name for f in fields(cls)}
        kw = {k: torch.from_numpy(arrays[k]) for k in arrays if k in names}
        return cls(**kw)


DIAGNOSTIC_FIELDS = tuple(f.name for f in fields(Diagnostics))


@dataclass
class Outputs:
    """What the losses and the trainer need from one forward pass.

    Keys of the dicts are scale indices s (resolution H / 2**s).
    - `disp[s]`, `mono_disp[s]`: B x 1 x H/2^s x W/2^s sigmoid disparity of the multi-frame / teacher net
    - `depth`, `mono_depth`: B x 1 x H x W depth at scale 0 (from disp via `disp_to_depth`)
    - `residual_flow[f][s]`: B x 2 x H/2^s x W/2^s, pixels at that scale, for source frame f
    - `poses[f]`: B x 4 x 4 T_cur_to_src for source frame f (-1, +1), the one every warp used
    - `pose_net[f]`: the pose net's own estimate where the warps used the true pose instead
      (`train.warp_pose="ground_truth"`), else None
    - `lowest_cost_depth`: B x 1 x h x w argmin depth of the fused volume
    - `confidence`: B x 1 x h x w float, 1 where the fused volume observed every hypothesis
    - `consistency_mask`: B x 1 x H x W float, 1 where the multi-frame depth is trusted
    - `augmentation_mask`: B x 1 x 1 x 1 float, 1 where matching augmentation removed the sample
      from the multi-frame reprojection loss
    - `min_depth_bin`, `max_depth_bin`: teacher depth range seen this step (for the adaptive-bin EMA)
    """

    disp: Dict[int, Tensor]
    depth: Tensor
    mono_disp: Dict[int, Tensor]
    mono_depth: Tensor
    residual_flow: Dict[int, Dict[int, Tensor]]
    poses: Dict[int, Tensor]
    pose_net: Optional[Dict[int, Tensor]] = None
    lowest_cost_depth: Optional[Tensor] = None
    consistency_mask: Optional[Tensor] = None
    confidence: Optional[Tensor] = None
    augmentation_mask: Optional[Tensor] = None
    min_depth_bin: Optional[Tensor] = None
    max_depth_bin: Optional[Tensor] = None
    diagnostics: Optional[Diagnostics] = None
    extras: Dict[str, Tensor] = field(default_factory=dict)
