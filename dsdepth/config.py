"""Dataclass configs and presets. A run's `config.json` is `asdict(Config)`.

Presets:
  tiny              narrow networks, 256x96, synthetic data: trains on a laptop CPU in minutes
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
from dataclasses import MISSING, asdict, dataclass, field, fields, is_dataclass
from typing import Optional, Tuple


@dataclass
class ModelConfig:
    num_layers: int = 18
    enc_widths: Tuple[int, ...] = (64, 128, 256, 512)
    dec_widths: Tuple[int, ...] = (16, 32, 64, 128, 256)
    pose_dec_width: int = 256
    flow_conv: Tuple[int, ...] = (32, 64, 128, 256, 512, 512, 512)
    flow_up: Tuple[int, ...] = (512, 512, 256, 128, 64, 32, 16)
    num_depth_bins: int = 96
    fusion: str = "both"                 # static | dynamic | complementary | concatenate | both
    cost_metric: str = "photometric"     # photometric | l1 | ssim (Table 3)
    cost_alpha: float = 0.4
    depth_binning: str = "linear"        # linear | inverse
    min_depth: float = 0.1               # disp_to_depth range
    max_depth: float = 100.0
    min_depth_bin: float = 0.1           # initial adaptive-bin range (ManyDepth's start values)
    max_depth_bin: float = 10.0
    height: int = 192
    width: int = 640
    pretrained: bool = False             # torchvision ImageNet weights from the local cache only
    use_flow_net: bool = True
    # --- fidelity switches (docs/FIDELITY.md). Defaults: the authors' released code, which produced
    # their published weights and numbers; the paper-* presets switch to the paper where it is explicit.
    decoder_skip: str = "prematching"    # 1/4-res decoder skip: prematching (authors, ManyDepth) | postmatching
    flow_scale: float = 0.1              # residual-flow output scale; the flow is in normalised grid units
    flow_input: str = "authors_eval"     # flow-net input layout at inference: authors_eval | authors_train
    flow_input_train: str = "authors_eval"  # ... in training (their trainer.py differs: authors_train)
    flow_input_grad: bool = True         # the flow-net input (teacher depth, pose) keeps its gradient (authors)
    flow_volume_source: str = "full_resized"  # dynamic volume's flow: full-res head resized (authors) | quarter head
    cost_ssim_term: str = "authors"      # authors: alpha (1-SSIM)/2 | paper: alpha (1-SSIM) (Eq. 18)
    cost_l1_term: str = "shared_min"     # shared_min: min(|F^S-F|, |F^D-F|) for both (authors) | own (Eq. 11, 12)
    cost_edge_mask: str = "authors"      # authors: the static hypotheses' mask for both | own: each volume's
    fusion_form: str = "authors"         # CV_com: authors (min / sum / 0, concat unmasked) | paper (Eq. 7)
    consistency_cost: str = "complementary"  # lowest-cost depth of the consistency mask: complementary | fused
    cost_volume_grad: bool = False       # backprop through the cost volume into layers 0-1 (authors: no)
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
    flow_smoothness: float = 1e-4
    teacher: bool = True                 # train the single-frame teacher jointly
    # not in the paper: L1 of the pose net's output to ground-truth poses where the data have them
    # (synthetic). The `tiny` preset uses it so a CPU budget escapes the "camera barely moves"
    # minimum the pose net falls into from random weights; the depth stays self-supervised.
    pose_supervision: float = 0.0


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


@dataclass
class DataConfig:
    dataset: str = "synthetic"           # synthetic | kitti | cityscapes
    path: Optional[str] = None
    splits_dir: Optional[str] = None
    split: Optional[str] = None
    synthetic_sequences: int = 8
    synthetic_frames: int = 20
    synthetic_val_sequences: int = 2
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
        return _from_dict(cls, d)


def _from_dict(cls, d):
    kw = {}
    for f in fields(cls):
        if f.name not in d:
            continue
        v = d[f.name]
        default = f.default_factory() if f.default_factory is not MISSING else f.default  # type: ignore
        if is_dataclass(default):
            v = _from_dict(type(default), v)
        elif isinstance(default, tuple):
            v = tuple(v)
        kw[f.name] = v
    return cls(**kw)


def _paper_forms(c: Config) -> Config:
    """Where the paper is explicit, the paper (docs/FIDELITY.md); elsewhere the authors' code."""
    m = c.model
    m.cost_ssim_term, m.cost_l1_term = "paper", "own"  # Eq. 18; Eq. 11, 12 score each volume on its own
    m.cost_edge_mask = "own"  # Eq. 7 needs each volume's own occluded set (a shared mask makes its cases vanish)
    m.fusion_form = "paper"   # Eq. 7
    c.loss.apm_form = "paper"  # Eq. 08-090
    return c


def _authors_forms(c: Config) -> Config:
    """The authors' released trainer (their code has no active pyramid distillation)."""
    c.model.flow_input_train = "authors_train"
    c.loss.apm_form = "authors"
    c.loss.pyramid_distillation = False
    c.loss.flow_smoothness_form = "authors"
    return c


def _tiny() -> Config:
    c = Config(preset="tiny")
    c.model = ModelConfig(enc_widths=(16, 32, 64, 128), dec_widths=(8, 16, 32, 64, 128), pose_dec_width=64,
                          flow_conv=(16, 32, 48, 64, 96, 96, 96), flow_up=(96, 96, 64, 48, 32, 16, 8),
                          num_depth_bins=32, height=96, width=256,
                          default_intrinsics=(0.58, 0.58 * 256 / 96, 0.5, 0.5))
    c.train = TrainConfig(epochs=4, batch_size=4, lr=3e-4, lr_step_epochs=3, freeze_teacher_epoch=3,
                          checkpoint_every=100, log_every=10, val_batches=4)
    c.data = DataConfig(dataset="synthetic", synthetic_sequences=6, synthetic_frames=16)
    c.loss.pose_supervision = 0.05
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
