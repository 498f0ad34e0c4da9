"""The embedded synthetic driving data set: rendered on the fly (with a disk cache) or read from
a folder written by `dsviz synth` / `write_sequences`.

Per frame (see `synthetic_render`): rgb uint8, depth float32 metres z-depth (0 = sky = invalid),
obj_id uint16 (0 = sky), flow float32 H x W x 2 pixels to the previous frame, occlusion bool.
Samples use target frames 1 .. M-2 (they need t-1 and t+1). The per-pixel object id is not in
the sample dict (not part of the loader contract); `dataset.sequences[s].frame(t)` has it.

Folder layout (KITTI-odometry-like):
    DIR/<seq>/image/%06d.png         RGB
    DIR/<seq>/depth/%06d.npy         float32 metres H x W, 0 = sky (invalid)
    DIR/<seq>/dynamic_mask/%06d.png  0/255 moving-object pixels
    DIR/<seq>/object_id/%06d.png     uint16 object id, 0 = sky
    DIR/<seq>/flow/%06d.npy          float32 H x W x 2 pixels, this frame -> previous frame
    DIR/<seq>/occlusion/%06d.png     0/255 pixels of this frame not visible in the previous one
    DIR/<seq>/poses.txt              camera-to-world 3x4 row-major per line (KITTI odometry)
    DIR/<seq>/K.txt                  3x3 intrinsics in pixels (pixel centres at integers)
Depth is z-depth along the optical axis (not ray length). Camera frame x right, y down, z
forward; world = camera frame of frame 0. Frame 0 has no previous frame: flow 0, occlusion 255
everywhere. Sky: depth 0, object id 0, flow of a point at infinity (camera rotation only).
"""
from __future__ import annotations

import hashlib
import json
import os
import random
from collections import OrderedDict
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from dsdepth import sizes
from dsdepth.data import NUM_SCALES
from dsdepth.data import scene_cache
from dsdepth.data import synthetic_render
from dsdepth.data import synthetic_scene
from dsdepth.data.transforms import ColorAug, hflip_sample, intrinsics_pyramid, to_tensor_rgb
from dsdepth.io import write_npz, write_png

VERSION = "synthetic-v4"  # bump when the renderer changes: it keys the cache (v3: textured surfaces)
SPLITS = {"train": 0, "val": 1, "test": 2}
README = __doc__[__doc__.index("Folder layout"):]


def parse_size(size: Union[str, Sequence[int]], what: str = "size") -> Tuple[int, int]:
    """'WxH' or (W, H) -> (W, H): multiples of 8, at least 16 (the data's pyramid halves three times);
    what: the name the error gives it (e.g. a flag)."""
    return sizes.parse_size(size, 8, 16, what, why=f"for the {NUM_SCALES}-scale pyramid")


def sequence_seed(seed: int, split: str, index: int) -> int:
    """Independent seed of sequence `index` of `split` (train/val/test never share a scene)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    return int(np.random.SeedSequence([int(seed), SPLITS[split], int(index)]).generate_state(1)[0])


def relative_pose(T_cur: np.ndarray, T_src: np.ndarray) -> np.ndarray:
    """camera-to-world poses -> T_cur_to_src (X_src = T @ X_cur), 4x4 float64."""
    return np.linalg.inv(T_src) @ T_cur


class SequenceRenderer:
    """Frames of one procedural sequence with their ground truth; small in-memory LRU plus an
    optional disk cache. Picklable (the open3d scene is built inside each render call)."""

    def __init__(self, seed: int, size=(256, 96), num_frames: int = 20, cache_dir: Optional[Path] = None,
                 lru: int = 8, sensor=None, window_margin=synthetic_scene.WINDOW_MARGIN,
                 crossing_car_prob: float = synthetic_scene.CROSSING_CAR_PROB):
        self.seed, self.size, self.num_frames = int(seed), tuple(size), int(num_frames)
        self.sensor = tuple(int(v) for v in sensor) if sensor else None
        self.spec = synthetic_scene.make_scene(self.seed, self.size[0], self.size[1], self.num_frames, self.sensor,
                                               window_margin, crossing_car_prob)
        # the default's key is the key from before the knob, so existing caches stay valid
        key = json.dumps([VERSION, self.seed, list(self.size), self.num_frames]
                         + ([list(self.sensor), window_margin] if self.sensor else [])
                         + ([] if crossing_car_prob == synthetic_scene.CROSSING_CAR_PROB
                            else [["crossing_car_prob", float(crossing_car_prob)]]))
        self.cache_dir = Path(cache_dir) / hashlib.sha1(key.encode()).hexdigest()[:16] if cache_dir else None
        if self.cache_dir is not None:
            scene_cache.mark_used(self.cache_dir)
        self._lru: "OrderedDict[int, dict]" = OrderedDict()
        self._lru_size = lru

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_lru"] = OrderedDict()
        return d

    @property
    def K(self) -> np.ndarray:
        return self.spec.K

    def pose(self, t: int) -> np.ndarray:
        """4x4 camera-to-world of frame t."""
        return self.spec.cam_to_world(t)

    def forget(self) -> None:
        """Drop the frames held in memory (the disk cache keeps them)."""
        self._lru.clear()

    def _remember(self, t, fr):
        self._lru[t] = fr
        self._lru.move_to_end(t)
        while len(self._lru) > self._lru_size:
            self._lru.popitem(last=False)
        return fr

    def _cached(self, t):
        if t in self._lru:
            self._lru.move_to_end(t)
            return self._lru[t]
        if self.cache_dir is not None:
            path = self.cache_dir / f"{t:06d}.npz"
            if path.exists():
                try:
                    with np.load(path) as z:
                        return self._remember(t, {k: z[k] for k in z.files})
                except (OSError, ValueError, KeyError):
                    pass  # a damaged cache file is simply rendered again
        return None

    def frame(self, t: int) -> Dict[str, np.ndarray]:
        """rgb, depth, obj_id, flow (t -> t-1), occlusion of frame t (numpy, see module doc)."""
        if not 0 <= t < self.num_frames:
            raise IndexError(f"frame {t} outside 0..{self.num_frames - 1}")
        fr = self._cached(t)
        if fr is not None:
            return fr
        fr = synthetic_render.render_frame(self.spec, t)
        if t == 0:
            H, W = fr["depth"].shape
            flow, occ = np.zeros((H, W, 2), np.float32), np.ones((H, W), bool)
        else:
            prev = self._cached(t - 1) or synthetic_render.render_frame(self.spec, t - 1)
            flow, occ = synthetic_render.flow_to_previous(self.spec, t, fr, prev)
        fr.update(flow=flow, occlusion=occ)
        if self.cache_dir is not None and scene_cache.has_room(self.cache_dir):
            write_npz(self.cache_dir / f"{t:06d}.npz", fr, compress=False)
        return self._remember(t, fr)

    def dynamic_mask(self, obj_id: np.ndarray) -> np.ndarray:
        moving = np.concatenate([[False], self.spec.moving])
        return moving[obj_id]


class _FolderSequence:
    """One sequence folder written by `write_sequences` (same interface as SequenceRenderer)."""

    def __init__(self, path: Path):
        self.path = path
        self.K = np.loadtxt(path / "K.txt").reshape(3, 3)
        poses = np.loadtxt(path / "poses.txt", ndmin=2)
        self._poses = [np.vstack([p.reshape(3, 4), [0, 0, 0, 1]]) for p in poses]
        self.num_frames = len(sorted((path / "image").glob("*.png")))
        if self.num_frames != len(self._poses):
            raise ValueError(f"{path}: {self.num_frames} images but {len(self._poses)} poses")

    def pose(self, t):
        return self._poses[t]

    def forget(self) -> None:
        """Nothing to drop: a folder's frames are read from disk each time."""

    def frame(self, t):
        import cv2

        n = f"{t:06d}"
        rgb = cv2.imread(str(self.path / "image" / f"{n}.png"), cv2.IMREAD_COLOR)
        if rgb is None:
            raise FileNotFoundError(f"cannot read {self.path / 'image' / (n + '.png')}")
        read = lambda d: cv2.imread(str(self.path / d / f"{n}.png"), cv2.IMREAD_UNCHANGED)
        return dict(rgb=cv2.cvtColor(rgb, cv2.COLOR_BGR2RGB), depth=np.load(self.path / "depth" / f"{n}.npy"),
                    obj_id=read("object_id"), flow=np.load(self.path / "flow" / f"{n}.npy"),
                    occlusion=read("occlusion") > 127, dynamic=read("dynamic_mask") > 127)


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dsviz" / "synthetic"


class SyntheticDataset(torch.utils.data.Dataset):
    """Samples of the embedded synthetic driving data (keys: `dsdepth/data/__init__.py`).

    root: a folder written by `dsviz synth` (then split/num_sequences/seed/size are ignored);
      None renders on the fly. split: train | val | test (disjoint seeds). size: (W, H) or 'WxH'.
    cache_dir: None = `default_cache_dir()`, False = no disk cache, else a folder; bounded (`scene_cache`).
    sensor: None = each frame shows the camera's whole field of view; (W_s, H_s) = each sequence is seen
    through its own size-d window of a W_s x H_s camera (`synthetic_scene.window_intrinsics`), which keeps
    the principal point `window_margin` of the window from its edges (None: anywhere).
    crossing_car_prob: each scene's chance of a crossing car (`synthetic_scene.make_scene`).
    flip_p: each sample's chance of being mirrored left-right, truth and camera with it (`hflip_sample`; drawn
    from `random` after the colour jitter, nothing drawn at 0).
    Each sequence of `frames_per_sequence` frames gives frames_per_sequence - 2 samples.
    """

    # sequences whose frames stay in memory at once: each renderer keeps its last 8 frames, and over 3000
    # sequences that held every frame ever read (18.6 GB by step 725 of a 512x192 run: the 24 GB machine swapped)
    MEMORY_SEQUENCES = 64

    def __init__(self, root=None, split: str = "train", num_sequences: int = 8, frames_per_sequence: int = 20,
                 size=(256, 96), seed: int = 0, augment: bool = False, cache_dir=None, sensor=None,
                 window_margin=synthetic_scene.WINDOW_MARGIN,
                 crossing_car_prob: float = synthetic_scene.CROSSING_CAR_PROB, flip_p: float = 0.0):
        if not 0.0 <= flip_p <= 1.0:
            raise ValueError(f"flip_p must be in [0, 1], got {flip_p}")
        self.augment, self.flip_p = augment, float(flip_p)
        self._in_memory: "OrderedDict[int, None]" = OrderedDict()
        if root is not None:
            root = Path(root)
            if not root.is_dir():
                raise FileNotFoundError(f"synthetic data folder {root} does not exist")
            dirs = sorted(p for p in root.iterdir() if (p / "poses.txt").exists())
            if not dirs:
                raise FileNotFoundError(f"{root} holds no sequence folders (<seq>/poses.txt)")
            self.sequences = [_FolderSequence(p) for p in dirs]
        else:
            if frames_per_sequence < 3:
                raise ValueError(f"frames_per_sequence must be >= 3, got {frames_per_sequence}")
            if num_sequences < 1:
                raise ValueError(f"num_sequences must be >= 1, got {num_sequences}")
            size = parse_size(size)
            cache = None if cache_dir is False else Path(cache_dir) if cache_dir else default_cache_dir()
            self.sequences = [SequenceRenderer(sequence_seed(seed, split, i), size, frames_per_sequence, cache,
                                               sensor=sensor, window_margin=window_margin,
                                               crossing_car_prob=crossing_car_prob)
                              for i in range(num_sequences)]
            if cache is not None:  # bounded: `scene_cache`'s module doc
                scene_cache.prune(cache, scene_cache.max_bytes(), keep=[q.cache_dir for q in self.sequences])
        self.index = [(s, t) for s, seq in enumerate(self.sequences) for t in range(1, seq.num_frames - 1)]

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, i: int) -> Dict[str, torch.Tensor]:
        if not 0 <= i < len(self):
            raise IndexError(f"sample {i} outside 0..{len(self) - 1}")
        s, t = self.index[i]
        seq = self.sequences[s]
        self._hold(s)
        cur = seq.frame(t)
        out = {f"color/{k}": to_tensor_rgb(seq.frame(t + k)["rgb"] if k else cur["rgb"]) for k in (-1, 0, 1)}
        aug = ColorAug() if self.augment else None
        frames = [out[f"color/{k}"] for k in (-1, 0, 1)]
        for k, f in zip((-1, 0, 1), aug(frames) if aug else [f.clone() for f in frames]):
            out[f"color_aug/{k}"] = f
        out.update(intrinsics_pyramid(seq.K))
        dyn = cur["dynamic"] if "dynamic" in cur else seq.dynamic_mask(cur["obj_id"])
        out["gt_depth"] = torch.from_numpy(np.ascontiguousarray(cur["depth"], np.float32))[None]
        out["gt_dynamic_mask"] = torch.from_numpy(dyn.astype(np.float32))[None]
        out["gt_flow"] = torch.from_numpy(np.ascontiguousarray(cur["flow"], np.float32)).permute(2, 0, 1).contiguous()
        out["gt_occlusion"] = torch.from_numpy(cur["occlusion"].astype(np.float32))[None]
        for k in (-1, 1):
            T = relative_pose(seq.pose(t), seq.pose(t + k))
            out[f"gt_pose/{k}"] = torch.from_numpy(T.astype(np.float32))
        out["index"] = i
        if self.flip_p > 0 and random.random() < self.flip_p:
            out = hflip_sample(out)
        return out

    def _hold(self, s: int) -> None:
        """Mark sequence s as in use; past MEMORY_SEQUENCES, the least recently used one forgets its frames."""
        self._in_memory[s] = None
        self._in_memory.move_to_end(s)
        while len(self._in_memory) > self.MEMORY_SEQUENCES:
            old, _ = self._in_memory.popitem(last=False)
            self.sequences[old].forget()


def _check_out_dir(out_dir) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output path {out} exists and is not a folder")
    if not out.parent.is_dir():
        raise ValueError(f"parent folder of {out} does not exist")
    try:
        out.mkdir(exist_ok=True)
        probe = out / ".write_test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"output folder {out} is not writable ({e.strerror})") from None
    return out


def write_sequences(out_dir, sequences: int = 2, frames: int = 20, size=(256, 96), seed: int = 0,
                    split: str = "train", log=print, sensor=None) -> Path:
    """Renders `sequences` sequences of `frames` frames into the folder layout of the module doc;
    the same scenes as `SyntheticDataset(split=split, seed=seed, size=size, sensor=sensor, ...)`."""
    size = parse_size(size)
    if sequences < 1 or frames < 1:
        raise ValueError(f"need at least 1 sequence and 1 frame, got {sequences} and {frames}")
    out = _check_out_dir(out_dir)
    (out / "README").write_text("Synthetic driving data written by `dsviz synth` "
                                f"(size {size[0]}x{size[1]}, seed {seed}, split {split}).\n\n" + README)
    for i in range(sequences):
        seq = SequenceRenderer(sequence_seed(seed, split, i), size, frames, cache_dir=None, sensor=sensor)
        d = out / f"{i:02d}"
        for sub in ("image", "depth", "dynamic_mask", "object_id", "flow", "occlusion"):
            (d / sub).mkdir(parents=True, exist_ok=True)
        poses = []
        for t in range(frames):
            fr = seq.frame(t)
            n = f"{t:06d}"
            write_png(d / "image" / f"{n}.png", fr["rgb"])
            np.save(d / "depth" / f"{n}.npy", fr["depth"].astype(np.float32))
            write_png(d / "dynamic_mask" / f"{n}.png", seq.dynamic_mask(fr["obj_id"]).astype(np.uint8) * 255)
            write_png(d / "object_id" / f"{n}.png", fr["obj_id"].astype(np.uint16))
            np.save(d / "flow" / f"{n}.npy", fr["flow"].astype(np.float32))
            write_png(d / "occlusion" / f"{n}.png", fr["occlusion"].astype(np.uint8) * 255)
            poses.append(seq.pose(t)[:3].reshape(-1))
        np.savetxt(d / "poses.txt", np.array(poses), fmt="%.9e")
        np.savetxt(d / "K.txt", seq.K, fmt="%.9f")
        if log:
            log(f"wrote {d}: {frames} frames {size[0]}x{size[1]} (image, depth, dynamic_mask, object_id, "
                f"flow, occlusion, poses.txt, K.txt)")
    return out


EXAMPLE_FILES = ("prev.png", "cur.png", "K.txt", "pose.txt", "depth.npz", "dynamic_mask.png", "flow.npy",
                 "occlusion.png")


def write_example_pair(out_dir, seed: int = 0, size=(640, 192), frame: int = 5, sensor=None) -> Dict[str, Path]:
    """Exports one (previous, current) pair of test-split sequence 0 with its full ground truth, for demos
    (the Gradio page's examples, `assets/examples/scene<seed>`):

        prev.png, cur.png     frames t-1 and t, RGB
        K.txt                 3x3 intrinsics in pixels of these frames (pixel centres at integers)
        pose.txt              4x4 T_cur_to_src: X_prev = T @ X_cur (metres)
        depth.npz             "depth": H x W float16 z-depth of cur in metres, 0 = sky (invalid)
        dynamic_mask.png      H x W 0/255: pixels of cur on a moving object
        flow.npy              H x W x 2 float16 pixels: pixel u of cur sits at u + flow in prev
        occlusion.png         H x W 0/255: pixels of cur not visible in prev
    Float16 keeps the package small: a relative step of 0.05 % (0.06 px at a 128 px flow). sensor: None = the
    frames show the camera's whole field of view; (W_s, H_s) = a size window of that camera (as the
    `tiny` preset's data, `SyntheticDataset(sensor=...)`). Returns {name without extension: path}."""
    size = parse_size(size)
    out = _check_out_dir(out_dir)
    seq = SequenceRenderer(sequence_seed(seed, "test", 0), size, frame + 1, cache_dir=None, sensor=sensor)
    paths = {n.split(".")[0]: out / n for n in EXAMPLE_FILES}
    write_png(paths["prev"], seq.frame(frame - 1)["rgb"])
    cur = seq.frame(frame)
    write_png(paths["cur"], cur["rgb"])
    np.savetxt(paths["K"], seq.K, fmt="%.9f")
    np.savetxt(paths["pose"], relative_pose(seq.pose(frame), seq.pose(frame - 1)), fmt="%.9e")
    write_npz(paths["depth"], {"depth": cur["depth"].astype(np.float16)})
    dyn = cur["dynamic"] if "dynamic" in cur else seq.dynamic_mask(cur["obj_id"])
    write_png(paths["dynamic_mask"], dyn.astype(np.uint8) * 255)
    np.save(paths["flow"], cur["flow"].astype(np.float16))
    write_png(paths["occlusion"], cur["occlusion"].astype(np.uint8) * 255)
    return paths
