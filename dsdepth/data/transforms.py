"""Shared per-sample transforms: intrinsics at each scale (`dsdepth.model.geometry.resize_intrinsics`), colour augmentation, image loading.

Colour augmentation follows Monodepth2: with probability 0.5, brightness/contrast/saturation in
[0.8, 1.2] and hue in [-0.1, 0.1], the *same* jitter for every frame of a sample (so photometric
matching between frames stays valid); the network sees `color_aug/*`, the losses `color/*`.
"""
from __future__ import annotations

import math
import random
from typing import Dict, Optional, Sequence

import numpy as np
import torch

from dsdepth.data import NUM_SCALES
from dsdepth.model.geometry import resize_intrinsics


def intrinsics_pyramid(K: np.ndarray, num_scales: int = NUM_SCALES) -> Dict[str, torch.Tensor]:
    """{'K/s': 3x3 float32 tensor}: K at full network resolution for the 1/2**s grid of the strided
    encoder/decoder (a subsampling: fx, fy, cx, cy divided by 2**s, `resize_intrinsics(subsample=True)`)."""
    K = np.asarray(K, dtype=np.float32)
    return {f"K/{s}": torch.from_numpy(resize_intrinsics(K, 1.0 / 2 ** s, subsample=True).astype(np.float32))
            for s in range(num_scales)}


# the mirror x -> -x of the camera frame: a point X of a world is MIRROR @ X of its mirrored world
MIRROR = torch.diag(torch.tensor([-1.0, 1.0, 1.0, 1.0]))
_IMAGE_KEYS = ("color/", "color_aug/", "gt_depth", "gt_dynamic_mask", "gt_occlusion")


def hflip_sample(sample: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
    """A sample (`dsdepth.data` keys) of the mirrored world, its ground truth exact: every image and map
    flipped left-right (C x H x W), the flow's x component negated (pixels), cx -> (W - 1) - cx (the mirror of
    the integer pixel grid) with the pyramid rebuilt from it (`intrinsics_pyramid`), and each 4 x 4 pose
    T_cur_to_src conjugated by the mirror, MIRROR @ T @ MIRROR (a yaw and a sideways motion change sign).
    The flip of Monodepth2, ManyDepth and the authors' loaders, with the truth that a synthetic frame carries."""
    out = dict(sample)
    for k, v in sample.items():
        if k.startswith(_IMAGE_KEYS):
            out[k] = v.flip(-1)
    if "gt_flow" in sample:
        out["gt_flow"] = sample["gt_flow"].flip(-1) * sample["gt_flow"].new_tensor([-1.0, 1.0]).view(2, 1, 1)
    K = sample["K/0"].numpy().copy()
    K[0, 2] = (sample["color/0"].shape[-1] - 1) - K[0, 2]
    out.update(intrinsics_pyramid(K, sum(k.startswith("K/") for k in sample)))
    for k in ("gt_pose/-1", "gt_pose/1"):
        if k in sample:
            M = MIRROR.to(sample[k].dtype)
            out[k] = M @ sample[k] @ M
    return out


_RGB2YIQ = torch.tensor([[0.299, 0.587, 0.114], [0.596, -0.274, -0.322], [0.211, -0.523, 0.312]])
_YIQ2RGB = torch.linalg.inv(_RGB2YIQ)
_GRAY = torch.tensor([0.299, 0.587, 0.114])


class ColorAug:
    """Samples one jitter and applies it to several frames (3 x H x W float tensors in [0, 1]).

    Brightness, contrast and saturation as torchvision defines them; hue as a rotation of the
    chroma plane in YIQ space (one 3 x 3 matrix), which is what an HSV hue shift approximates and
    ~50x cheaper than torchvision's RGB->HSV->RGB round trip (that took ~0.45 s per 3-frame sample
    at 256 x 96 and dominated data loading). Hand-written for that reason: `benchmarks/bench_handwritten.py`
    measured 1.00 ms against ColorJitter's 31.04 ms for three 3 x 96 x 256 frames (benchmarks/README.md)."""

    def __init__(self, brightness=0.2, contrast=0.2, saturation=0.2, hue=0.1, p=0.5,
                 rng: Optional[random.Random] = None):
        self.ranges = (brightness, contrast, saturation, hue)
        self.p = p
        self.rng = rng or random

    def __call__(self, frames: Sequence[torch.Tensor]):
        if self.rng.random() >= self.p:
            return [f.clone() for f in frames]
        b, c, s, h = self.ranges
        fb = self.rng.uniform(1 - b, 1 + b)
        fc = self.rng.uniform(1 - c, 1 + c)
        fs = self.rng.uniform(1 - s, 1 + s)
        fh = self.rng.uniform(-h, h)
        order = list(range(4))
        self.rng.shuffle(order)
        x = torch.stack(list(frames), 0)  # F x 3 x H x W
        for o in order:
            if o == 0:
                x = (x * fb).clamp(0, 1)
            elif o == 1:
                mean = torch.einsum("fchw,c->f", x, _GRAY.to(x)) / (x.shape[2] * x.shape[3])
                x = (fc * x + (1 - fc) * mean.view(-1, 1, 1, 1)).clamp(0, 1)
            elif o == 2:
                gray = torch.einsum("fchw,c->fhw", x, _GRAY.to(x)).unsqueeze(1)
                x = (fs * x + (1 - fs) * gray).clamp(0, 1)
            else:
                a = 2 * math.pi * fh
                rot = torch.tensor([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
                M = (_YIQ2RGB @ rot @ _RGB2YIQ).to(x)
                x = torch.einsum("ij,fjhw->fihw", M, x).clamp(0, 1)
        return list(x.unbind(0))


def to_tensor_rgb(img: np.ndarray) -> torch.Tensor:
    """H x W x 3 uint8 -> 3 x H x W float32 in [0, 1]."""
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected an H x W x 3 RGB image, got shape {tuple(img.shape)}")
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div_(255.0)


def load_rgb(path, size=None) -> np.ndarray:
    """Reads an image file as H x W x 3 uint8 RGB (resized to size=(W, H) with area/linear
    interpolation if given). Raises ValueError naming the file if it cannot be decoded."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {path} (missing or corrupt)")
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
        interp = cv2.INTER_AREA if size[0] < img.shape[1] else cv2.INTER_LINEAR
        img = cv2.resize(img, tuple(size), interpolation=interp)
    return img


IMAGE_KEYS = ("color/", "color_aug/", "gt_depth", "gt_dynamic_mask", "gt_flow", "gt_occlusion")


def crop_sample(sample: Dict[str, torch.Tensor], x0: int, y0: int, w: int, h: int) -> Dict[str, torch.Tensor]:
    """The same w x h window (left/top x0, y0 in pixels) of every image of a sample dict, with the
    intrinsics pyramid's principal point shifted by (x0, y0): the focal length in pixels, and so the
    parallax a cost volume sees, stays that of the full frame. Flows and poses are unchanged (flows are
    pixel displacements, which a crop does not change)."""
    out = {}
    for k, v in sample.items():
        if torch.is_tensor(v) and k.startswith(IMAGE_KEYS):
            out[k] = v[..., y0:y0 + h, x0:x0 + w].contiguous()
        else:
            out[k] = v
    K = sample["K/0"].numpy().astype(np.float64).copy()
    K[0, 2] -= x0
    K[1, 2] -= y0
    out.update(intrinsics_pyramid(K.astype(np.float32)))
    return out


class RandomCrop(torch.utils.data.Dataset):
    """Random w x h windows of a data set's full-resolution samples (see `crop_sample`). The offset is
    drawn from numpy's global RNG, which the trainer's `SeededDataset` seeds per sample, so a resumed run
    draws the same crops. Offsets are multiples of `align` (8: the network's /8 pyramid sees the same
    pixel phase as in the full frame at 1/4, 1/8)."""

    def __init__(self, dataset, size, align: int = 8):
        self.dataset, (self.w, self.h), self.align = dataset, (int(size[0]), int(size[1])), int(align)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, i):
        s = self.dataset[i]
        H, W = s["color/0"].shape[1:]
        if self.w > W or self.h > H:
            raise ValueError(f"crop {self.w}x{self.h} is larger than the frames ({W}x{H})")
        x0 = self.align * np.random.randint(0, (W - self.w) // self.align + 1)
        y0 = self.align * np.random.randint(0, (H - self.h) // self.align + 1)
        return crop_sample(s, x0, y0, self.w, self.h)
