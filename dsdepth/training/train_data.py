"""The training and validation sets a Config describes (synthetic, KITTI, Cityscapes).

- synthetic: rendered on the fly (disk-cached) at the model size; `data.path` may name a folder
  written by `dsviz synth` for training (validation is always the rendered `val` split, so runs
  stay comparable).
- kitti: `data.path` = KITTI raw root, `data.splits_dir/<split>/{train,val}_files.txt`
  (split default `eigen_zhou`).
- cityscapes: `data.path` = ManyDepth's preprocessed triplets, split `cityscapes_preprocessed`.
The validation sets of KITTI/Cityscapes have no ground truth at training time (as in ManyDepth):
validation reports their loss only.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Optional, Tuple

import torch

from dsdepth.config import Config

DEFAULT_SPLITS = {"kitti": "eigen_zhou", "cityscapes": "cityscapes_preprocessed"}


def _need(value, flag: str, dataset: str):
    if not value:
        raise ValueError(f"--data {dataset} needs {flag}")
    return value


def _check_size(ds, cfg: Config, what: str):
    s = ds[0]
    h, w = s["color/0"].shape[1:]
    if (w, h) != (cfg.model.width, cfg.model.height):
        raise ValueError(f"{what} frames are {w}x{h} but the model is {cfg.model.width}x{cfg.model.height} "
                         f"(pass --size {w}x{h})")


def build_datasets(cfg: Config) -> Tuple[torch.utils.data.Dataset, Optional[torch.utils.data.Dataset]]:
    """(train set with augmentation -- `train.crop`-sized windows if set --, validation set or None).
    Synthetic data seen through a sensor (`data.synthetic_sensor`) renders the training windows
    directly; other data are cropped at random from full-size frames."""
    crop = cfg.train.crop
    if crop:
        w, h = (int(v) for v in crop)
        if w % 32 or h % 32 or w > cfg.model.width or h > cfg.model.height:
            raise ValueError(f"train.crop must be multiples of 32 no larger than the model's "
                             f"{cfg.model.width}x{cfg.model.height}, got {w}x{h}")
    train, val = _build(cfg)
    if crop and not (cfg.data.dataset == "synthetic" and cfg.data.synthetic_sensor and not cfg.data.path):
        from dsdepth.data.transforms import RandomCrop

        train = RandomCrop(train, (w, h))
    return train, val


def _build(cfg: Config):
    d, m = cfg.data, cfg.model
    if d.dataset == "synthetic":
        from dsdepth.data.synthetic import SyntheticDataset

        size = (m.width, m.height)
        windows = tuple(cfg.train.crop) if (cfg.train.crop and d.synthetic_sensor) else size
        if d.path:
            train = SyntheticDataset(root=d.path, augment=True, flip_p=d.synthetic_flip_p)
            _check_size(train, cfg, f"synthetic data in {d.path}:")
        else:
            train = SyntheticDataset(split="train", num_sequences=d.synthetic_sequences,
                                     frames_per_sequence=d.synthetic_frames, size=windows, seed=d.seed, augment=True,
                                     sensor=d.synthetic_sensor, crossing_car_prob=d.synthetic_crossing_car_prob,
                                     flip_p=d.synthetic_flip_p)
        val = None
        if d.synthetic_val_sequences > 0:
            val = SyntheticDataset(split="val", num_sequences=d.synthetic_val_sequences,
                                   frames_per_sequence=d.synthetic_frames, size=size, seed=d.seed,
                                   sensor=d.synthetic_sensor)
        return train, val
    if d.dataset in ("kitti", "cityscapes"):
        from dsdepth.data.splits import split_path

        root = _need(d.path, "--data-path (the data root)", d.dataset)
        splits = _need(d.splits_dir, "--splits-dir (the folder holding e.g. "
                       f"{DEFAULT_SPLITS[d.dataset]}/train_files.txt)", d.dataset)
        split = d.split or DEFAULT_SPLITS[d.dataset]
        if not Path(root).is_dir():
            raise FileNotFoundError(f"--data-path {root} does not exist")
        train_file = split_path(splits, split, "train")
        val_file = split_path(splits, split, "val")
        if d.dataset == "kitti":
            from dsdepth.data.kitti import KittiRawDataset as RealDataset
        else:
            from dsdepth.data.cityscapes import CityscapesPreprocessedDataset as RealDataset
        train = RealDataset(root, train_file, height=m.height, width=m.width, is_train=True)
        val = None
        if val_file.is_file():
            try:
                val = RealDataset(root, val_file, height=m.height, width=m.width, is_train=False)
            except (FileNotFoundError, ValueError) as e:  # no validation drive present: train anyway
                warnings.warn(f"no validation set ({e})", RuntimeWarning, stacklevel=2)
        return train, val
    raise ValueError(f"unknown data set {d.dataset!r}; choose synthetic, kitti or cityscapes")
