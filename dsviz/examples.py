"""The shipped example frame pairs: package data under assets/examples/<name>/ (prev.png, cur.png, K.txt,
optional pose.txt and ground truth), found through dsdepth.assets so that a wheel install has them too;
their listing, their ground truth, and `ExampleDataset`, one folder as the one-sample data set `dsviz eval
--data-path assets/examples/<name>` evaluates (the Gradio page's numbers for the pair, by construction)."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, List

import numpy as np
import torch

from dsdepth.assets import asset_dir

EXAMPLES_DIR = asset_dir("examples")


def is_example_folder(path) -> bool:
    p = Path(path)
    return (p / "cur.png").is_file() and (p / "prev.png").is_file()


def list_examples(root: Path = EXAMPLES_DIR) -> List[Dict[str, object]]:
    """Example pairs under assets/examples/<name>/, as `dsdepth.data.synthetic.write_example_pair` writes
    them: prev.png, cur.png, K.txt, optional pose.txt (true T_cur_to_src), depth.npz (true depth of cur,
    float16 metres), dynamic_mask.png, flow.npy, occlusion.png (`load_ground_truth`)."""
    out = []
    for d in sorted(p for p in Path(root).glob("*") if (p / "cur.png").is_file() and (p / "prev.png").is_file()):
        K = np.loadtxt(d / "K.txt") if (d / "K.txt").is_file() else None
        pose = np.loadtxt(d / "pose.txt") if (d / "pose.txt").is_file() else None
        out.append({"name": d.name, "dir": str(d), "prev": str(d / "prev.png"), "cur": str(d / "cur.png"), "K": K,
                    "pose": pose, "depth": str(d / "depth.npz") if (d / "depth.npz").is_file() else None})
    return out


# test-split seeds chosen among 0-15 for a street with moving cars in view (as windows of a larger sensor);
# of the whole field of view the moving objects are 13%, 7% and 2% of their pixels
EXAMPLE_SEEDS = (2, 12, 4)
EXAMPLE_FRAME = 5


def shipped_model_size() -> tuple:
    """(W, H) the shipped checkpoint (assets/demo_weights) was trained at, from its dsviz_config.json."""
    from dsdepth.checkpoint import config_from_folder
    from dsdepth.predictor import demo_weights

    model = config_from_folder(demo_weights()).model
    return model.width, model.height


def write_shipped_examples(root: Path = EXAMPLES_DIR, log=print) -> List[Path]:
    """(Re)writes assets/examples/scene{0,1,2}: `write_example_pair` of EXAMPLE_SEEDS at EXAMPLE_FRAME, the whole
    field of view at the shipped checkpoint's size (its own camera, so the page runs them without resizing)."""
    from dsdepth.data.synthetic import write_example_pair

    size, out = shipped_model_size(), []
    for i, seed in enumerate(EXAMPLE_SEEDS):
        d = Path(root) / f"scene{i}"
        write_example_pair(d, seed=seed, size=size, frame=EXAMPLE_FRAME)
        log(f"wrote {d}: test seed {seed}, frame {EXAMPLE_FRAME}, {size[0]}x{size[1]}")
        out.append(d)
    return out


GROUND_TRUTH_FILES = {"depth": "depth.npz", "dynamic_mask": "dynamic_mask.png", "flow": "flow.npy",
                      "occlusion": "occlusion.png", "pose": "pose.txt"}


def load_ground_truth(folder) -> Dict[str, np.ndarray]:
    """An example folder's truth as `Predictor.predict(ground_truth=...)` takes it, for the files that
    exist: depth H x W float32 metres (0 = invalid), dynamic_mask / occlusion H x W bool, flow H x W x 2
    float32 pixels (cur -> prev), pose 4 x 4 true T_cur_to_src."""
    import cv2

    d = Path(folder)
    out: Dict[str, np.ndarray] = {}
    if (d / "depth.npz").is_file():
        with np.load(d / "depth.npz") as z:
            out["depth"] = z["depth"].astype(np.float32)
    for key in ("dynamic_mask", "occlusion"):
        p = d / GROUND_TRUTH_FILES[key]
        if p.is_file():
            m = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
            if m is None:
                raise ValueError(f"cannot read {p}")
            out[key] = m > 127
    if (d / "flow.npy").is_file():
        out["flow"] = np.load(d / "flow.npy").astype(np.float32)
    if (d / "pose.txt").is_file():
        out["pose"] = np.loadtxt(d / "pose.txt").reshape(4, 4)
    return out


class ExampleDataset(torch.utils.data.Dataset):
    """One example folder as a data set of one sample in `dsdepth.data`'s format (unbatched): color/0,
    color/-1, K/0..K/3, gt_depth, gt_dynamic_mask, gt_occlusion, gt_flow, gt_pose/-1, index; built by
    `dsdepth.predictor.pair_batch` at size (W, H) with the folder's K.txt, the very batch the Gradio page
    gives the model for these frames (its fields blank: the pose net estimates the motion)."""

    def __init__(self, folder, size):
        self.folder = Path(folder)
        if not is_example_folder(self.folder):
            raise FileNotFoundError(f"{self.folder} is not an example folder (prev.png, cur.png, K.txt, truth)")
        if not (self.folder / "K.txt").is_file():
            raise FileNotFoundError(f"{self.folder / 'K.txt'} is missing: an example needs its intrinsics")
        self.size = tuple(size)

    def __len__(self) -> int:
        return 1

    def __getitem__(self, i: int) -> Dict[str, torch.Tensor]:
        from dsdepth.data.transforms import load_rgb
        from dsdepth.predictor import pair_batch, read_K_file

        if i != 0:
            raise IndexError(i)
        prev, cur = load_rgb(self.folder / "prev.png"), load_rgb(self.folder / "cur.png")
        K = read_K_file(self.folder / "K.txt", cur.shape[1], cur.shape[0])
        batch, _, _, _ = pair_batch(prev, cur, K, self.size, ground_truth=load_ground_truth(self.folder))
        out = {k: v[0] for k, v in batch.items()}
        out["index"] = 0
        return out
