"""Shared per-sample transforms: intrinsics at each scale, colour augmentation, image loading.

Colour augmentation follows Monodepth2: with probability 0.5, brightness/contrast/saturation in
[0.8, 1.2] and hue in [-0.1, 0.1], the *same* jitter for every frame of a sample (so photometric
matching between frames stays valid); the network sees `color_aug/*`, the losses `color/*`.
"""
from __future__ import annotations

import random
from typing import Dict, Optional, Sequence

import numpy as np
import torch

from . import NUM_SCALES


def scale_intrinsics(K: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """K (3x3, pixels) for an image resized by (sx, sy). Pixel centres at integer coordinates
    (DESIGN.md): x' = sx * x exactly for the resize used by `cv2.resize`-style corner alignment
    of the *integer grid* is not exact; we follow Monodepth2 and scale fx, cx by sx and fy, cy by sy."""
    K = np.asarray(K, dtype=np.float32).copy()
    K[0, :] *= sx
    K[1, :] *= sy
    return K


def intrinsics_pyramid(K: np.ndarray, num_scales: int = NUM_SCALES) -> Dict[str, torch.Tensor]:
    """{'K/s': 3x3 float tensor} with K at full network resolution divided by 2**s."""
    out = {}
    for s in range(num_scales):
        out[f"K/{s}"] = torch.from_numpy(scale_intrinsics(K, 1.0 / 2 ** s, 1.0 / 2 ** s))
    return out


class ColorAug:
    """Samples one jitter and applies it to several frames (3 x H x W float tensors in [0, 1])."""

    def __init__(self, brightness=0.2, contrast=0.2, saturation=0.2, hue=0.1, p=0.5,
                 rng: Optional[random.Random] = None):
        self.ranges = (brightness, contrast, saturation, hue)
        self.p = p
        self.rng = rng or random

    def __call__(self, frames: Sequence[torch.Tensor]):
        import torchvision.transforms.functional as TF

        if self.rng.random() >= self.p:
            return [f.clone() for f in frames]
        b, c, s, h = self.ranges
        fb = self.rng.uniform(1 - b, 1 + b)
        fc = self.rng.uniform(1 - c, 1 + c)
        fs = self.rng.uniform(1 - s, 1 + s)
        fh = self.rng.uniform(-h, h)
        order = list(range(4))
        self.rng.shuffle(order)
        out = []
        for f in frames:
            x = f
            for o in order:
                if o == 0:
                    x = TF.adjust_brightness(x, fb)
                elif o == 1:
                    x = TF.adjust_contrast(x, fc)
                elif o == 2:
                    x = TF.adjust_saturation(x, fs)
                else:
                    x = TF.adjust_hue(x, fh)
            out.append(x.clamp(0, 1))
        return out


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
