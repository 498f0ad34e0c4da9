"""Inference API: two frames in, depth and every diagnostic out.

    p = Predictor.from_pretrained("demo")            # or an official/dsviz weights folder
    pred = p.predict(prev_rgb, cur_rgb)              # H x W x 3 uint8 arrays, any (equal) size
    pred.depth                                       # H x W metres/network units, input resolution
    pred.diagnostics                                 # Diagnostics at the network resolution (batch of 1)

Intrinsics K (3x3, pixels of the given images; a principal point outside them is valid, e.g. a window
of a larger sensor): None uses the model's documented default (`ModelConfig.default_intrinsics`,
normalised fx/W, fy/H, cx/W, cy/H; KITTI's for official weights). K follows the resize to the network
size by the pixel-centre rule (`dsdepth.model.geometry.resize_intrinsics`).
Prediction.warnings: e.g. identical or blank frames (`motion_warnings`: no parallax for the volumes).
pose: a known 4x4 T_cur_to_src (metres) replaces the pose net, e.g. a stereo baseline.
ground_truth: where the pair's truth is known (a synthetic example), a dict of any of
    "depth"         H x W metres, z-depth of the current frame, 0 = invalid
    "dynamic_mask"  H x W bool / 0-1: pixels of the current frame on a moving object
    "flow"          H x W x 2 pixels of the given frames: pixel u of cur sits at u + flow in prev
    "occlusion"     H x W bool / 0-1: pixels of cur not visible in prev
    "pose"          4 x 4 true T_cur_to_src (metres)
at the given frames' size H x W. They reach the batch (and so `Prediction.diagnostics`) at the network
size as gt_depth, gt_dynamic_mask, gt_occlusion (B x 1 x H' x W'), gt_flow (B x 2 x H' x W', pixels of the
network size) and gt_pose/-1; with the true pose the model also builds the oracle volume (cost_oracle).
Resizing is nearest, on the rays of the network's K: network pixel (x, y) reads the given pixel nearest
((x + 0.5) W / W' - 0.5, (y + 0.5) H / H' - 0.5), the point that K (resized by the pixel-centre rule)
casts its ray through; the flow is then scaled by (W'/W, H'/H). The truth only describes; it changes no prediction.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch
import torch.nn.functional as F

from dsdepth.checkpoint import DEMO_WEIGHTS, demo_weights, load_weights_folder  # noqa: F401 (public names)
from dsdepth.checkpoint import resolve_weights as _resolve_weights
from dsdepth.device import resolve_device
from dsdepth.model.geometry import resize_intrinsics
from dsdepth.model.outputs import Diagnostics

MIN_SIDE = 64


@dataclass
class Prediction:
    depth: np.ndarray                    # H x W, input resolution
    mono_depth: np.ndarray               # H x W, the single-frame teacher, input resolution
    diagnostics: Diagnostics             # network resolution, batch of 1
    K: np.ndarray                        # 3 x 3 at the network resolution
    input_size: tuple                    # (W, H) of the given frames
    network_size: tuple                  # (W, H) the model ran at
    notes: List[str] = field(default_factory=list)
    warnings: List[str] = field(default_factory=list)  # input the model cannot use well (`motion_warnings`)


def resolve_weights(path_or_name) -> Path:
    """'demo', a weights folder, or a run folder (its `last` checkpoint; see `checkpoint.resolve_weights`)."""
    return _resolve_weights(path_or_name, newest_without_last=False)


def validate_frame(img, name: str) -> np.ndarray:
    """H x W x 3 uint8 (grayscale and RGBA converted); raises ValueError with a one-line reason."""
    if img is None:
        raise ValueError(f"{name} frame is missing")
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, 2)
    if a.ndim != 3 or a.shape[2] not in (1, 3, 4):
        raise ValueError(f"{name} frame must be an H x W x 3 image, got shape {a.shape}")
    if a.shape[2] == 1:
        a = np.repeat(a, 3, 2)
    if a.shape[2] == 4:
        a = a[..., :3]
    if a.dtype != np.uint8:
        if np.issubdtype(a.dtype, np.floating) and a.size and a.max() <= 1.0:
            a = a * 255.0
        a = np.clip(a, 0, 255).astype(np.uint8)
    if min(a.shape[:2]) < MIN_SIDE:
        raise ValueError(f"{name} frame is {a.shape[1]}x{a.shape[0]}; frames must be at least {MIN_SIDE} px on each side")
    return a


# how far outside the frame a principal point may lie, in frame widths/heights: a window of a larger
# sensor (the synthetic examples, a crop) has its principal point where the sensor's is, often outside
PRINCIPAL_POINT_MARGIN = 10.0


def check_intrinsics(K: np.ndarray, w: int, h: int) -> np.ndarray:
    """3x3 (or 4x4) K in pixels of a w x h frame -> 3x3 float64 K; ValueError with one line unless it is
    finite with positive, plausible focal lengths and a principal point within PRINCIPAL_POINT_MARGIN
    frame sizes of the frame (outside the frame is valid: sensor windows and crops)."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (4, 4):
        K = K[:3, :3]
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"intrinsics must be a finite 3x3 matrix, got shape {K.shape}")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx <= 0 or fy <= 0:
        raise ValueError(f"intrinsics need positive focal lengths, got fx={fx:g}, fy={fy:g}")
    m = PRINCIPAL_POINT_MARGIN
    if not (-m * w <= cx <= (1 + m) * w and -m * h <= cy <= (1 + m) * h):
        raise ValueError(f"principal point ({cx:g}, {cy:g}) lies more than {m:g} frame sizes outside the "
                         f"{w}x{h} image: are the intrinsics for these frames?")
    if not (0.05 * w <= fx <= 20 * w):
        raise ValueError(f"focal length fx={fx:g} px is implausible for a {w} px wide image")
    return K


def read_K_file(path, w: int, h: int) -> np.ndarray:
    """A K.txt (3x3 in pixels of w x h frames, as `dsviz synth` and the examples write it) -> checked K;
    ValueError naming the file."""
    try:
        K = np.loadtxt(path).reshape(3, 3)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: expected a 3x3 intrinsics matrix ({str(e).splitlines()[0]})")
    try:
        return check_intrinsics(K, w, h)
    except ValueError as e:
        raise ValueError(f"{path}: {e}")


NO_MOTION = "no motion between the frames: the cost volumes see no parallax"


def motion_warnings(prev: np.ndarray, cur: np.ndarray) -> List[str]:
    """[NO_MOTION (and why)] for two frames that are identical or blank (black, one flat colour), else [].
    H x W x 3 uint8 each."""
    a, b = prev.astype(np.int16), cur.astype(np.int16)
    if a.shape == b.shape and np.abs(a - b).max(initial=0) <= 1:
        return [f"{NO_MOTION} (the two frames are identical)"]
    if a.std() < 1.0 or b.std() < 1.0:
        which = "both frames are" if a.std() < 1.0 and b.std() < 1.0 else "a frame is"
        return [f"{NO_MOTION} ({which} blank: one flat colour)"]
    return []


def intrinsics_from_string(s: str, w: int, h: int) -> np.ndarray:
    try:
        fx, fy, cx, cy = (float(v) for v in s.split(","))
    except ValueError:
        raise ValueError(f"--intrinsics must be fx,fy,cx,cy in pixels, got {s!r}")
    return check_intrinsics(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]), w, h)


GROUND_TRUTH_KEYS = ("depth", "dynamic_mask", "flow", "occlusion", "pose")


def _nearest_on_rays(a: np.ndarray, size_in, size_net) -> np.ndarray:
    """H x W (x C) at size_in = (W, H) -> H' x W' (x C) at size_net = (W', H'): network pixel (x, y)
    reads the given pixel nearest ((x + 0.5) W / W' - 0.5, (y + 0.5) H / H' - 0.5), the point the
    network's K (`resize_intrinsics`, pixel-centre rule) casts its ray through."""
    (w, h), (W, H) = size_in, size_net

    def src(n_out, n_in):
        return np.clip(np.round((np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5).astype(int), 0, n_in - 1)

    ys, xs = src(H, h), src(W, w)
    return a[ys][:, xs]


def ground_truth_batch(gt, size_in, size_net) -> dict:
    """The truth of one pair (module docstring: keys, shapes, units at size_in = (W, H) of the given
    frames) -> batch entries at size_net (W', H'), batch of 1, float32 CPU tensors. ValueError with one
    line for an unknown key or a wrong shape."""
    (w, h), (W, H) = size_in, size_net
    unknown = set(gt) - set(GROUND_TRUTH_KEYS)
    if unknown:
        raise ValueError(f"unknown ground-truth entries {sorted(unknown)}; expected some of {list(GROUND_TRUTH_KEYS)}")
    out = {}
    for key, name in (("depth", "gt_depth"), ("dynamic_mask", "gt_dynamic_mask"), ("occlusion", "gt_occlusion")):
        if gt.get(key) is None:
            continue
        a = np.asarray(gt[key])
        if a.shape != (h, w):
            raise ValueError(f"ground-truth {key} must be {h} x {w} (the frames' size), got {a.shape}")
        a = a.astype(np.float32) if key == "depth" else (a > 0.5).astype(np.float32)
        out[name] = torch.from_numpy(np.ascontiguousarray(_nearest_on_rays(a, size_in, size_net)))[None, None]
    if gt.get("flow") is not None:
        f = np.asarray(gt["flow"], np.float32)
        if f.shape != (h, w, 2):
            raise ValueError(f"ground-truth flow must be {h} x {w} x 2 (pixels), got {f.shape}")
        f = _nearest_on_rays(f, size_in, size_net) * np.array([W / w, H / h], np.float32)
        out["gt_flow"] = torch.from_numpy(np.ascontiguousarray(f.transpose(2, 0, 1)))[None]
    if gt.get("pose") is not None:
        T = np.asarray(gt["pose"], np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"the true pose must be a finite 4x4 T_cur_to_src matrix, got shape {T.shape}")
        out["gt_pose/-1"] = torch.from_numpy(T).float()[None]
    return out


def pair_batch(prev_rgb, cur_rgb, K, size_net, pose=None, ground_truth=None, device="cpu"):
    """Two frames (H x W x 3, any equal size) and their K (3x3, pixels of those frames) -> the model's batch
    of 1 at size_net = (W', H'): color/0, color/-1 (bilinear, antialiased), K/0..K/3 (`resize_intrinsics`:
    the pixel-centre rule to W' x H', then subsampled by 2**s), pose/-1 if given, the truth
    (`ground_truth_batch`) if given. Returns (batch, K at W' x H', (W, H), notes). The Predictor and
    `dsviz eval` on an example folder build their batches here, so both see the same input."""
    prev = validate_frame(prev_rgb, "previous")
    cur = validate_frame(cur_rgb, "current")
    if prev.shape != cur.shape:
        raise ValueError(f"the two frames differ in size: previous {prev.shape[1]}x{prev.shape[0]}, "
                         f"current {cur.shape[1]}x{cur.shape[0]}")
    h, w = cur.shape[:2]
    K = check_intrinsics(K, w, h)
    W, H = size_net
    notes = []
    if (w, h) != (W, H):
        notes.append(f"frames resized from {w}x{h} to the model's {W}x{H}")
    Kn = resize_intrinsics(K, W / w, H / h)  # a bilinear (antialiased) resize: the pixel-centre rule

    def prep(a):
        t = torch.from_numpy(a).permute(2, 0, 1).float().div(255).unsqueeze(0).to(device)
        return F.interpolate(t, size=(H, W), mode="bilinear", align_corners=False, antialias=True) if (w, h) != (W, H) else t

    batch = {"color/0": prep(cur), "color/-1": prep(prev)}
    for s in range(4):  # the strided encoder/decoder grids: subsampling
        Ks = resize_intrinsics(Kn, 1.0 / 2 ** s, subsample=True)
        batch[f"K/{s}"] = torch.from_numpy(Ks).float().unsqueeze(0).to(device)
    if pose is not None:
        T = np.asarray(pose, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"a known pose must be a finite 4x4 T_cur_to_src matrix, got shape {T.shape}")
        batch["pose/-1"] = torch.from_numpy(T).float().unsqueeze(0).to(device)
    if ground_truth:
        batch.update({k: v.to(device) for k, v in ground_truth_batch(ground_truth, (w, h), (W, H)).items()})
    return batch, Kn, (w, h), notes


class Predictor:
    """compile: the compiled cost volume (`dsdepth.model.compiled.prepare_inference`; None = on unless
    DSVIZ_NO_COMPILE=1). The first `predict` at a new size compiles (or loads inductor's disk cache);
    `warm_up()` does that ahead of time."""

    def __init__(self, model, config, device="cpu", compile: Optional[bool] = None):
        self.model = model.to(device).eval()
        self.config = config
        self.device = torch.device(device)
        from dsdepth.model import compiled as fast

        self.compiled = fast.prepare_inference(self.model) if compile is not False else False
        if compile is False:
            fast.disable_fast_cost(self.model)

    @classmethod
    def from_pretrained(cls, path_or_name="demo", device="cpu", compile: Optional[bool] = None) -> "Predictor":
        """path_or_name: 'demo', a weights folder or a run folder; device: see dsdepth.device (auto too);
        compile: see the class."""
        device = resolve_device(device)
        model, cfg = load_weights_folder(resolve_weights(path_or_name), device=device)
        return cls(model, cfg, device, compile)

    def warm_up(self) -> bool:
        """One prediction on random frames at the network size, so that compiling happens now (~1 min
        on a 2-core CPU the first time, seconds from inductor's cache). True if the compiled path is on."""
        W, H = self.network_size
        g = np.random.default_rng(0)
        frames = [g.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(2)]
        self.predict(*frames)
        return self.model.encoder.cost_fn is not None

    @property
    def network_size(self):
        return self.model.cfg.width, self.model.cfg.height

    def default_K(self, w: int, h: int) -> np.ndarray:
        """The model's default K for w x h frames: the normalised `default_intrinsics` times the network size
        (what the weights were trained with, as Monodepth2 and the authors build K), carried to w x h by the
        pixel-centre rule, so that resizing the frames to the network brings back exactly that K."""
        fx, fy, cx, cy = self.model.cfg.default_intrinsics
        W, H = self.network_size
        Kn = np.array([[fx * W, 0, cx * W], [0, fy * H, cy * H], [0, 0, 1]], dtype=np.float64)
        return resize_intrinsics(Kn, w / W, h / H)

    def make_batch(self, prev_rgb, cur_rgb, K=None, pose=None, ground_truth=None):
        """`pair_batch` at this model's size and device, K None = `default_K`."""
        cur = validate_frame(cur_rgb, "current")
        K = self.default_K(cur.shape[1], cur.shape[0]) if K is None else K
        return pair_batch(prev_rgb, cur, K, self.network_size, pose, ground_truth, self.device)

    @torch.no_grad()
    def predict(self, prev_rgb, cur_rgb, K=None, pose=None, ground_truth=None) -> Prediction:
        """See the module docstring; ground_truth (optional) only fills the Diagnostics' truth fields."""
        batch, Kn, (w, h), notes = self.make_batch(prev_rgb, cur_rgb, K, pose, ground_truth)
        warnings = motion_warnings(validate_frame(prev_rgb, "previous"), validate_frame(cur_rgb, "current"))
        out = self.model(batch, diagnostics=True, source_frames=[-1])
        d = out.diagnostics.to("cpu")

        def full(t):
            return F.interpolate(t, size=(h, w), mode="bilinear", align_corners=False)[0, 0].numpy()

        return Prediction(full(d.depth), full(d.mono_depth), d, Kn, (w, h), self.network_size, notes, warnings)
