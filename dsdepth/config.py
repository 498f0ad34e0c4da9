"""Dataclass configs and presets. A run's `config.json` is `asdict(Config)`.

Presets:
  tiny              narrow networks on synthetic data: 256x96 windows of a 1280x384 camera, metric;
                    trains on a laptop CPU
  paper-kitti       the paper: ResNet18, 640x192, Adam 1e-4, 30 epochs, batch 12, lr/10 every 10, freeze at 25
  paper-cityscapes  the paper: 512x192, batch 8, freeze at epoch 5
  authors-kitti     the authors' released code and defaults for KITTI (smoothness 2e-4, their trainer's
                    flow-net input, APM and flow smoothness, no pyramid distillation)
  authors-cityscapes the same for Cityscapes: 10 epochs, lr 1e-5, step 5, smoothness 2e-4
The paper-* and tiny presets follow the paper where it is explicit, the authors' code elsewhere
(docs/FIDELITY.md lists every switch and what each preset picks).
"""
from __future__ import annotations

import copy
import json
from dataclasses import asdict, dataclass, field, fields, is_dataclass
from typing import Literal, Optional, Tuple, Union, get_args, get_origin, get_type_hints


@dataclass
class ModelConfig:
    num_layers: int = 18
    enc_widths: Tuple[int, ...] = (64, 128, 256, 512)
    dec_widths: Tuple[int, ...] = (16, 32, 64, 128, 256)
    pose_dec_width: int = 256
    pose_enc_widths: Optional[Tuple[int, ...]] = None  # the pose encoder's stage widths (None: enc_widths)
    # the multi-frame depth decoder's widths (None: dec_widths, the teacher's); a start saved narrower is widened
    # with its function kept (`load_weights`)
    multi_dec_widths: Optional[Tuple[int, ...]] = None
    # the multi-frame depth decoder's full-resolution layer also reads the current frame (a departure: the
    # authors' and Monodepth2's decoders have no skip at full resolution); a start without it gets zero weights there
    decoder_image_skip: bool = False
    pose_translation_scale: float = 0.01  # the pose decoder's translation output scale (official: 0.01)
    init_depth: Optional[float] = None   # metres the depth decoders start at (None: Monodepth2's init, ~0.2)
    flow_conv: Tuple[int, ...] = (32, 64, 128, 256, 512, 512, 512)
    flow_up: Tuple[int, ...] = (512, 512, 256, 128, 64, 32, 16)
    num_depth_bins: int = 96
    fusion: str = "both"                 # static | dynamic | complementary | concatenate | both
    cost_metric: str = "photometric"     # photometric | l1 | ssim (Table 3)
    cost_alpha: float = 0.4
    depth_binning: str = "linear"        # linear | inverse | log
    min_depth: float = 0.1               # disp_to_depth range
    max_depth: float = 100.0
    min_depth_bin: float = 0.1           # initial adaptive-bin range (ManyDepth's start values)
    adaptive_bins: bool = True           # follow the teacher's depth range (ManyDepth); False: fixed bins
    max_depth_bin: float = 10.0
    height: int = 192
    width: int = 640
    pretrained: bool = False             # torchvision ImageNet weights from the local cache only
    use_flow_net: bool = True
    # --- fidelity switches (docs/FIDELITY.md). Defaults: the authors' released code, which produced
    # their published weights and numbers; the paper-* presets switch to the paper where it is explicit.
    decoder_skip: str = "prematching"    # 1/4-res decoder skip: prematching (authors, ManyDepth) | postmatching
    flow_scale: float = 0.1              # residual-flow output scale; the flow is in normalised grid units
    # not in the paper: >0 gives the flow net a FlowNetC-style correlation of radius this many 8-px cells
    # (`flow_net.CorrelationFeatures`); a start without it gets zero weights there, its flow kept
    flow_correlation: int = 0
    # not in the paper: >0 gives the flow net a block match of its two aligned images, radius this many 4-px
    # cells (`networks.block_match`), that its decoder reads and its heads add through learnt gates; a start
    # without it gets zero weights there, its flow kept (`flow_net.grow_flow_net`)
    flow_block_match: int = 0
    # with the block match: its gates also read the match's own features (displacement by sign, cost) and its
    # evidence (what it gains over no motion), not the decoder's alone, whose last 8-channel layers carry one sign of
    # x; a start without it gets zero weights there (its flow kept). An experiment, not adopted (docs/FIDELITY.md)
    flow_match_gate: bool = False
    flow_input: str = "authors_eval"     # flow-net input layout at inference: authors_eval | authors_train
    flow_input_train: str = "authors_eval"  # ... in training (their trainer.py differs: authors_train)
    flow_input_grad: bool = True         # the flow-net input (teacher depth, pose) keeps its gradient (authors)
    flow_volume_source: str = "full_resized"  # dynamic volume's flow: full-res head resized (authors) | quarter head
    cost_ssim_term: str = "authors"      # authors: alpha (1-SSIM)/2 | paper: alpha (1-SSIM) (Eq. 18)
    cost_l1_term: str = "shared_min"     # shared_min: min(|F^S-F|, |F^D-F|) for both (authors) | own (Eq. 11, 12)
    cost_edge_mask: str = "authors"      # authors: the static hypotheses' mask for both | own: each volume's
    fusion_form: str = "authors"         # CV_com: authors (min / sum / 0, concat unmasked) | paper (Eq. 7)
    consistency_cost: str = "complementary"  # lowest-cost depth of the consistency mask: complementary | fused | dynamic
    cost_volume_grad: bool = False       # backprop through the cost volume into layers 0-1 (authors: no)
    # an experiment, not a model: the true residual flow of frame -1 (gt_flow - rigid flow of gt_depth and
    # gt_pose/-1; synthetic data only) replaces the flow net's everywhere it is used (the dynamic volume, the
    # warps, the diagnostics), to measure what a perfect residual-flow net would give the fusion
    oracle_residual_flow: bool = False
    # intrinsics used when a user gives none: (fx/W, fy/H, cx/W, cy/H) of the image as uploaded.
    # KITTI's normalised K (Monodepth2); the synthetic presets store their renderer's.
    default_intrinsics: Tuple[float, ...] = (0.58, 1.92, 0.5, 0.5)


@dataclass
class LossConfig:
    ssim_weight: float = 0.85
    apm: bool = True                     # adaptive photometric loss (Eq. 08-090)
    automask: bool = True
    smoothness: float = 1e-3             # Monodepth2's; the authors' released code uses 2e-4
    pyramid_distillation: bool = True    # Eq. 10
    pd_form: str = "paper"               # paper: Eq. 10 as printed | authors: their commented-out form
    pd_weight: float = 1.0               # paper form: weight, q, eps of F(x) = (|x| + eps)^q
    pd_q: float = 0.4
    pd_eps: float = 0.1
    apm_form: str = "paper"              # paper: 1 - max(SSIM) (Eq. 09) | authors: mean of both (1-SSIM)/2
    flow_smoothness_form: str = "authors"  # authors: |grad| of the normalised flow, every scale | edge_aware
    consistency: bool = True             # ManyDepth's consistency loss
    consistency_weight: float = 1.0      # its weight (an L1 of depths: its size follows the depth's units)
    flow_smoothness: float = 1e-4
    teacher: bool = True                 # train the single-frame teacher jointly
    # not in the paper: >0 leaves out of the teacher's photometric loss the pixels whose residual flow
    # (the flow net's, any source frame) is longer than this many pixels, i.e. what the flow net takes
    # for moving objects, whose photometric optimum is a wrong depth; 0 (the paper): every pixel
    teacher_motion_mask_px: float = 0.0
    # not in the paper: L1 of the pose net's output to ground-truth poses where the data have them
    # (synthetic). The `tiny` preset uses it so a CPU budget escapes the "camera barely moves"
    # minimum the pose net falls into from random weights; the depth stays self-supervised.
    pose_supervision: float = 0.0
    pose_supervision_translation: str = "direction"  # direction | metres (see losses.pose_supervision_loss)
    # not in the paper either: PackNet-SfM's velocity supervision, |(|t| - |t_gt|)| of the pose net's
    # translation against the data's (synthetic) ground truth, so a model predicts metres (their
    # default weight 0.1); 0 in the paper presets, where the scale stays self-supervised.
    velocity_supervision: float = 0.0


@dataclass
class TrainConfig:
    epochs: int = 30
    steps: Optional[int] = None          # overrides epochs when set
    batch_size: int = 12
    lr: float = 1e-4
    lr_step_epochs: int = 10
    lr_gamma: float = 0.1
    freeze_teacher_epoch: int = 25       # teacher, pose and flow nets frozen from this epoch on
    matching_augmentation: bool = True
    depth_bin_ema: float = 0.99
    checkpoint_every: int = 500          # steps; plus one at each epoch end
    keep_checkpoints: int = 3
    num_workers: int = 0
    seed: int = 0
    amp: bool = True                     # CUDA only
    channels_last: bool = True           # model and 4-D batch tensors channels-last (CPU and CUDA)
    log_every: int = 50
    val_every: Optional[int] = None      # steps; None = each epoch end
    val_batches: int = 8
    val_diagnostics: bool = True         # per-volume diagnostic metrics at each validation (synthetic data)
    # train to convergence: stop once `early_stop_metric` (lower = better) has not improved by more than
    # `early_stop_min_delta` (relative) for this many validations; RUN_DIR/best holds the best weights
    early_stop_patience: Optional[int] = None
    early_stop_metric: str = "abs_rel_ms"
    early_stop_min_delta: float = 0.01
    # random (W, H) windows of the full-size training frames (multiples of 32); the focal length in
    # pixels stays the full frame's, so the volumes keep its parallax at a fraction of the CPU cost.
    # Validation, inference and the saved weights stay at model.width x model.height.
    crop: Optional[Tuple[int, ...]] = None
    # "net": the pose net's pose drives every warp (the paper). "ground_truth" (synthetic data): the
    # renderer's pose drives the warps and the volumes in training, and the pose net learns from the
    # pose supervision alone -- a depth learnt under a pose 20% off has no photometric signal left
    # (see the tiny preset). Validation and inference always use the pose net.
    warp_pose: str = "net"
    # layers 0-1 of the matching encoder do not learn (their BN statistics stay): for a model whose
    # matching features were pretrained (`dsviz pretrain matching`), as ManyDepth builds its volumes from
    # ImageNet features; the photometric loss otherwise pulls them away from matching
    freeze_matching_features: bool = False
    # the residual-flow net does not learn in this schedule (eval mode): for a flow net
    # pretrained on the true residual (`dsviz pretrain flow`), whose EPE the self-supervised losses took from
    # 2.55 px back to 5.2 px before the freeze step (docs/FIDELITY.md)
    freeze_flow_net: bool = False
    # the pose net does not learn in this schedule (eval mode): for a pose net pretrained on the renderer's
    # motion (`dsviz pretrain pose`); 100 steps of the photometric loss at lr 3e-4 took its test length
    # error from 2.1% to 5.0% (`make demo`), so a schedule that trains the teacher on keeps it as it is
    freeze_pose_net: bool = False
    # what `dsviz pretrain flow` builds the flow net's input from: "truth" (a teacher disparity equal to
    # the true depth, the true pose) or "model" (the loaded teacher's disparity and the pose net's motion,
    # in eval mode, no gradient: the input the flow net meets at inference). The target is the true
    # residual flow either way.
    flow_pretrain_input: str = "truth"
    # flying patches per training sample in `dsviz pretrain flow` (`training.flying_patches`: FlyingChairs-style
    # flat objects moving by a random residual on top of their rigid flow, truth exact; 0: the renderer's
    # movers only), and the largest residual a patch moves by, as a fraction of the image width
    flow_pretrain_patches: int = 0
    flow_pretrain_patch_residual: float = 0.1
    # weight of the rotation term (|R - R_gt|_1, radians-sized entries) in `dsviz pretrain pose`'s loss,
    # against the translation's L1 in metres. At 1 the frame-to-frame rotation (median 0.06 deg) is 1/50
    # of the loss, and the shipped pose net had learnt none of it: its rotation error equalled the true
    # rotation (median 0.066 vs 0.058 deg), which costs the static volume 0.024 of its delta<1.25
    pose_pretrain_rotation_weight: float = 1.0
    # weight of a direction term (|t/|t| - t_gt/|t_gt||_1) added to `dsviz pretrain pose`'s loss, for the
    # pose net's last degree of direction; at 10 it measured no better than 0 (docs/FIDELITY.md), so 0 ships
    pose_pretrain_direction_weight: float = 0.0
    # weight of a second cross-entropy in `dsviz pretrain matching`: on moving pixels, of the dynamic volume
    # under the true motion plus the true residual flow (0: static visible pixels only, as before)
    matching_pretrain_moving_weight: float = 0.0
    # --weights saved for another frame size are accepted (a start for training at a new size: every
    # tensor must still match). Off by default, as at inference: nets trained at one size saw objects,
    # parallax and flow at that many pixels, and only fine-tuning tells how they fare at another
    weights_any_size: bool = False


@dataclass
class DataConfig:
    dataset: str = "synthetic"           # synthetic | kitti | cityscapes
    path: Optional[str] = None
    splits_dir: Optional[str] = None
    split: Optional[str] = None
    synthetic_sequences: int = 8
    synthetic_frames: int = 20
    synthetic_val_sequences: int = 2
    # (W, H) of a larger synthetic camera that each sequence is seen through a window of (None: frames
    # show the whole field of view). Keeps the focal length in pixels -- the volumes' parallax -- long.
    synthetic_sensor: Optional[Tuple[int, ...]] = None
    # each training scene's chance of a crossing car (the test and validation scenes keep the renderer's 0.4):
    # crossing cars are the residual flow's hardest movers and few scenes have one (docs/FIDELITY.md)
    synthetic_crossing_car_prob: float = 0.4
    # the synthetic training samples' chance of a left-right mirror (`hflip_sample`, truth and camera with it).
    # The real loaders flip at 0.5 in training, as Monodepth2, ManyDepth and the authors do; the synthetic set
    # did not, and its streets have a handedness (oncoming traffic on the left): an experiment (docs/FIDELITY.md)
    synthetic_flip_p: float = 0.0
    seed: int = 0


@dataclass
class Config:
    preset: str = "paper-kitti"
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    data: DataConfig = field(default_factory=DataConfig)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        return dataclass_from_dict(cls, d)


class ConfigError(ValueError):
    """A config key or value that does not fit the dataclasses; the message names the key."""


def _homogeneous(tp) -> bool:
    """Tuple[X, ...] or List[X] (any length), as opposed to a fixed Tuple[X, Y]."""
    args = get_args(tp)
    return bool(args) and (get_origin(tp) is list or (len(args) == 2 and args[1] is Ellipsis))


def _type_name(tp) -> str:
    if is_dataclass(tp):
        return f"a {tp.__name__} section"
    origin, args = get_origin(tp), get_args(tp)
    if origin is Union:
        inner = [a for a in args if a is not type(None)]
        return " or ".join(_type_name(a) for a in inner) + " or null"
    if origin in (tuple, list):
        if _homogeneous(tp):
            return f"a list of {_type_name(args[0])}"
        return f"a list of {len(args)} ({', '.join(_type_name(a) for a in args)})"
    if origin is Literal:
        return "one of " + ", ".join(json.dumps(a) for a in args)
    if tp is bool:
        return "bool (true/false)"
    return getattr(tp, "__name__", str(tp))


def _coerce(value, tp, key: str):
    """`value` (as JSON gives it) checked against the field type `tp`: bool, int, float (an int is
    accepted), str, Optional[X], Literal[...], Tuple[X, ...] / Tuple[X, Y] / List[X] (from a list),
    nested dataclasses."""
    if is_dataclass(tp):
        return dataclass_from_dict(tp, value, key + ".")
    origin, args = get_origin(tp), get_args(tp)
    if origin is Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return value
        raise ConfigError(f"{key} must be {_type_name(tp)}, got {value!r}")
    if origin is Union:
        if value is None and type(None) in args:
            return None
        for a in (a for a in args if a is not type(None)):
            try:
                return _coerce(value, a, key)
            except ConfigError as e:
                if not str(e).startswith(f"{key} must be "):  # a nested key's error says more
                    raise
        raise ConfigError(f"{key} must be {_type_name(tp)}, got {type(value).__name__} {value!r}")
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key} must be {_type_name(tp)}, got {value!r}")
        if _homogeneous(tp):
            items = [_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
        elif args:
            if len(value) != len(args):
                raise ConfigError(f"{key} must be {_type_name(tp)}, got {len(value)} values")
            items = [_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            items = list(value)
        return tuple(items) if origin is tuple else items
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    else:
        raise ConfigError(f"{key}: fields of type {tp!r} are not supported by the config loader")
    raise ConfigError(f"{key} must be {_type_name(tp)}, got {type(value).__name__} {value!r}")


def dataclass_from_dict(cls, d, prefix: str = ""):
    """A `cls` from a dict as `asdict` writes it. Unknown keys and wrong types raise ConfigError naming
    the key; missing keys keep their defaults (an older config.json still loads)."""
    if not isinstance(d, dict):
        where = prefix.rstrip(".") or "the config"
        raise ConfigError(f"{where} must be an object of {cls.__name__} fields, got {type(d).__name__}")
    hints = get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    unknown = [k for k in d if k not in names]
    if unknown:
        raise ConfigError(f"unknown config key {prefix + str(unknown[0])!r} ({cls.__name__} has {', '.join(names)})")
    return cls(**{k: _coerce(v, hints[k], prefix + k) for k, v in d.items()})


_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def _parse_text(text: str, tp, key: str):
    """A command-line value for a field of type `tp`: JSON (`false`, `3`, `1e-4`, `[16, 32]`, `null`,
    `"static"`) or the plain spellings `yes`/`off`, `none`, `16,32,64` and unquoted strings."""
    t = text.strip()
    origin, args = get_origin(tp), get_args(tp)
    optional = origin is Union and type(None) in args
    if optional:
        if t.lower() in ("none", "null", ""):
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            try:
                return _parse_text(t, inner[0], key)
            except ConfigError as e:
                if not str(e).startswith(f"{key} must be "):
                    raise
                raise ConfigError(f"{key} must be {_type_name(tp)}, got {text!r}") from None
    if origin is Literal and not _is_json(t):
        return _coerce(t, tp, key)  # an unquoted string choice
    if tp is str:
        if t.startswith('"'):
            try:
                return _coerce(json.loads(t), str, key)
            except json.JSONDecodeError:
                pass
        return t
    if tp is bool and t.lower() in _TRUE + _FALSE:
        return t.lower() in _TRUE
    try:
        value = json.loads(t)
    except json.JSONDecodeError:
        if origin in (tuple, list):
            value = [json.loads(v) if _is_json(v) else v.strip() for v in t.split(",") if v.strip()]
        else:
            raise ConfigError(f"{key} must be {_type_name(tp)}, got {text!r}") from None
    if origin in (tuple, list) and not isinstance(value, list):
        value = [value]  # one element: `--set model.enc_widths=16`
    return _coerce(value, tp, key)


def _is_json(text: str) -> bool:
    try:
        json.loads(text)
        return True
    except json.JSONDecodeError:
        return False


def parse_override(item: str) -> Tuple[str, str]:
    """`section.field=value` -> (key, value text); ConfigError when there is no `=`."""
    if "=" not in item:
        raise ConfigError(f"--set expects KEY=VALUE (e.g. loss.apm=false), got {item!r}")
    key, value = item.split("=", 1)
    return key.strip(), value


def set_field(cfg, key: str, text: str):
    """Sets the field `key` (dotted, e.g. `loss.apm`) of the dataclass `cfg` from its command-line
    text, strictly: the key must exist and the value must fit the field's type."""
    parts = key.split(".")
    obj = cfg
    for i, name in enumerate(parts):
        names = [f.name for f in fields(obj)]
        where = ".".join(parts[:i + 1])
        if name not in names:
            raise ConfigError(f"--set {key}: unknown config key {where!r} ({type(obj).__name__} has {', '.join(names)})")
        tp = get_type_hints(type(obj))[name]
        if i < len(parts) - 1:
            if not is_dataclass(tp):
                raise ConfigError(f"--set {key}: {where!r} is a value, not a config section")
            obj = getattr(obj, name)
            continue
        if is_dataclass(tp):
            sub = ", ".join(f.name for f in fields(tp))
            raise ConfigError(f"--set {key}: {where!r} is a config section; set one of its fields ({sub})")
        try:
            value = _parse_text(text, tp, key)
        except ConfigError as e:
            raise ConfigError(f"--set {e}") from None
        setattr(obj, name, value)
    return cfg


def apply_overrides(cfg, items):
    """`section.field=value` strings (the `--set` flag) applied to a Config in place; returns it.
    Unknown keys and values of the wrong type raise ConfigError naming the key."""
    for item in items:
        set_field(cfg, *parse_override(item))
    return cfg


def _paper_forms(c: Config) -> Config:
    """Where the paper is explicit, the paper (docs/FIDELITY.md); elsewhere the authors' code."""
    m = c.model
    m.cost_ssim_term, m.cost_l1_term = "paper", "own"  # Eq. 18; Eq. 11, 12 score each volume on its own
    m.cost_edge_mask = "own"  # Eq. 7 needs each volume's own occluded set (a shared mask makes its cases vanish)
    m.fusion_form = "paper"   # Eq. 7
    c.loss.apm_form = "paper"  # Eq. 08-090
    # Eq. 10 as printed flattens the multi-frame depth (docs/FIDELITY.md, the PD table); the authors'
    # commented-out form is the pyramid distillation that trains
    c.loss.pd_form = "authors"
    return c


def _authors_forms(c: Config) -> Config:
    """The authors' released trainer (their code has no active pyramid distillation)."""
    c.model.flow_input_train = "authors_train"
    c.loss.apm_form = "authors"
    c.loss.pyramid_distillation = False
    c.loss.flow_smoothness_form = "authors"
    return c


def _tiny() -> Config:
    """The CPU preset: a narrow DS-Depth on the synthetic scenes, 256x96 frames of the whole field of
    view (fx = 0.58 W, principal point centred). A camera in which the volumes can see: under forward
    motion a pixel's hypotheses slide toward the principal point, so with it inside the frame none leave
    the source. Measured (`benchmarks/window_camera.py --sequences 16 --margins none,0.25,0.5`, oracle
    RGB volume on the 64x24 grid, static visible pixels): whole frames O (interior) 0.001, oracle
    δ<1.25 0.403 / top-1 0.214; 256x96 windows of a 1280x384 sensor placed anywhere (the camera before)
    O 0.565, δ 0.625 / top-1 0.377 (on the few pixels observed); windows keeping the principal point
    1/4 inside O 0.009, δ 0.385 / top-1 0.078 (a narrow field of view sees mostly far, low-parallax
    surfaces). The 2-px border of
    the grid that every volume masks is 21.9% of its pixels whatever the camera.
    Training, validation and inference use the same frame size: the residual flow is predicted in
    units of the image size, so a larger frame at test time would scale it. Velocity supervision gives
    the pose, and so the depth, metres; the depth itself stays self-supervised. A metric model needs no
    adaptive bins: they stay at 1-80 m, the scenes' range (the adaptive ones follow the teacher, which
    early on spans 18-32 m: half the true depths fell outside and the net learned to ignore its volume).
    The disparity's range is 1-1000 m (not 0.1-100): metric depths of 5-80 m then sit at sigmoid outputs
    of 0.2-0.01 instead of 0.02-0.001, where the sigmoid's slope (and so the teacher's learning) is ~10x
    steeper (measured: 0.1-100 left the teacher at AbsRel 0.65 for 750 steps)."""
    c = Config(preset="tiny")
    # the pose net at twice the other encoders' width: from scratch on 3000 fresh 3-frame sequences (2400
    # steps, `dsviz pretrain pose`) its held-out length error is 3.8% / 90th percentile 10.2% against 5.2% /
    # 14.0% at 16-128, and 64-512 adds nothing (3.65% / 11.6%); 4800 steps reach 2.6% / 7.8% on the test split
    c.model = ModelConfig(enc_widths=(16, 32, 64, 128), dec_widths=(8, 16, 32, 64, 128), pose_dec_width=128,
                          pose_enc_widths=(32, 64, 128, 256),
                          # the flow net at half width: 1.9 instead of 5.6 GFLOP of a 31 GFLOP step (it was the
                          # largest part); a tiny step 0.69 s instead of 0.78 (benchmarks/bench_training.py)
                          flow_conv=(8, 16, 24, 32, 48, 48, 48), flow_up=(48, 48, 32, 24, 16, 8, 8),
                          num_depth_bins=32, height=96, width=256, min_depth_bin=1.0, max_depth_bin=80.0,
                          adaptive_bins=False,
                          pose_translation_scale=1.0, init_depth=10.0, min_depth=1.0, max_depth=1000.0,
                          default_intrinsics=(0.58, 0.58 * 256 / 96, 0.5, 0.5))
    # 14 epochs of 270 steps: what a 2-core CPU trains in under an hour (0.75 s a step); stops early
    # once validation has not improved for 8 validations (2000 steps)
    c.train = TrainConfig(epochs=14, batch_size=4, lr=3e-4, lr_step_epochs=11, freeze_teacher_epoch=12,
                          checkpoint_every=250, log_every=10, val_batches=4, val_every=250,
                          early_stop_patience=8)
    # 240 sequences of 7 frames (1200 samples): each sequence has one camera speed, and with 60 of them the
    # pose net learnt the training speeds (length error 2-3% on training pairs) but missed new ones by a
    # median 10% / 90th percentile 24% (held-out, after 1500 supervised steps, `dsviz pretrain pose`)
    c.data = DataConfig(dataset="synthetic", synthetic_sequences=240, synthetic_frames=7, synthetic_val_sequences=8)
    # the translation in metres: through 20-degree windows the pose net settled on the backward motion
    # (t_z -1.0 m for +0.6..+1.4 m) with 2-6x too far a depth -- a local minimum (with the true pose and
    # depth the same photometric loss is 3-20x lower, measured at step 400) that the direction-only
    # term cannot leave: it has no gradient at the antiparallel solution
    # Weight 1, not 0.1: at 0.1 the pose net's translation stayed 20-30% off (0.66 vs 0.50 m) after 650
    # steps, and with that pose the photometric loss no longer told the true depth from the predicted one
    # (0.034 vs 0.036; 0.014 vs 0.048 under the true pose) -- the teacher sat at AbsRel 0.63
    c.loss.pose_supervision = 1.0
    c.loss.pose_supervision_translation = "metres"
    # ... and even at weight 1 it stayed ~20% off from random weights. A pose net pretrained on the
    # renderer's motion first (`dsviz pretrain pose`) starts close, so the pose net's own motion drives
    # the warps and the volumes in training, as in the paper: the volumes then see in training the motion
    # they get at inference (with the renderer's pose in training they met a 13%-off motion only at test)
    c.train.warp_pose = "net"
    # layers 0-1 pretrained to match (`dsviz pretrain matching`, the stand-in for ImageNet) stay as they
    # are: trained on by the photometric loss they matched worse than random features (docs/FIDELITY.md)
    c.train.freeze_matching_features = True
    c.loss.velocity_supervision = 0.1
    # the rotation term x30 in `dsviz pretrain pose`: at 1 it is 1/50 of the loss and the pose net learnt no
    # rotation (its error equalled the true frame-to-frame rotation, median 0.06 deg)
    c.train.pose_pretrain_rotation_weight = 30.0
    # the consistency loss is an L1 of depths; in metres it is ~30x a scale-free ManyDepth model's (their
    # depths sit at ~1/30 of metric). At 0.05 its gradient on the multi-frame decoder was 6.7x the photometric
    # term's (`benchmarks/loss_balance.py`) and the net mostly copied its teacher; at 0.005 it is 0.59x, and
    # the shipped checkpoint's last 1000 steps reach AbsRel 0.216 against 0.235 at 0.05 (docs/FIDELITY.md).
    # 0.001 (session 16): the same last stage scores better than at 0.005 on whole images and on moving
    # objects, and its lead over static-only there widens from 0.87x to 0.84x over 3 seeds (README)
    c.loss.consistency_weight = 0.001
    return _paper_forms(c)


def _paper_kitti() -> Config:
    return _paper_forms(Config(preset="paper-kitti", data=DataConfig(dataset="kitti")))


def _paper_cityscapes() -> Config:
    c = Config(preset="paper-cityscapes", data=DataConfig(dataset="cityscapes"))
    c.model.width, c.model.height = 512, 192
    c.train = TrainConfig(batch_size=8, freeze_teacher_epoch=5)
    return _paper_forms(c)


def _authors_kitti() -> Config:
    c = Config(preset="authors-kitti", data=DataConfig(dataset="kitti"))
    c.loss.smoothness = 2e-4
    return _authors_forms(c)


def _authors_cityscapes() -> Config:
    c = Config(preset="authors-cityscapes", data=DataConfig(dataset="cityscapes"))
    c.model.width, c.model.height = 512, 192
    c.train = TrainConfig(batch_size=8, freeze_teacher_epoch=5, epochs=10, lr=1e-5, lr_step_epochs=5)
    c.loss.smoothness = 2e-4
    return _authors_forms(c)


PRESETS = {"tiny": _tiny, "paper-kitti": _paper_kitti, "paper-cityscapes": _paper_cityscapes,
           "authors-kitti": _authors_kitti, "authors-cityscapes": _authors_cityscapes}


def get_preset(name: str) -> Config:
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}")
    return copy.deepcopy(PRESETS[name]())
