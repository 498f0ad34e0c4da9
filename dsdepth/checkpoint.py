"""Read and write the official DS-Depth weights-folder layout, atomically.

A folder holds `encoder.pth` (matching encoder + `height`, `width`, `min_depth_bin`, `max_depth_bin`),
`depth.pth`, `mono_encoder.pth`, `mono_depth.pth`, `pose_encoder.pth`, `pose.pth`, `flow.pth` -- the
authors' layout, so their folders load here and ours load in their code. dsviz adds two optional
files that official readers ignore: `dsviz_config.json` (the full Config, to rebuild e.g. the tiny
preset) and `trainer_state.pth` (optimizer, scheduler, step, RNG: for `--resume`).
Loading is strict: every learned tensor used, none missing, shapes equal; the encoder's
`backprojector.*` constant grids are dropped. Everything is read with `weights_only=True`.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import torch

from dsdepth.assets import asset_dir
from dsdepth.config import Config, ModelConfig, get_preset

PARTS = ("encoder", "depth", "mono_encoder", "mono_depth", "pose_encoder", "pose", "flow")
ENCODER_SCALARS = ("height", "width", "min_depth_bin", "max_depth_bin")
CONFIG_FILE = "dsviz_config.json"
STATE_FILE = "trainer_state.pth"
DEMO_WEIGHTS = asset_dir("demo_weights")
WEIGHTS_RE = re.compile(r"^weights_(\d+)$")  # a run folder's checkpoints: weights_<step>/


class CheckpointError(ValueError):
    """A weights folder that does not match; the message is one line naming file, key and shapes."""


# ---------------------------------------------------------------------------- which folder to load

def checkpoints(run_dir) -> List[Path]:
    """Complete checkpoint folders of a run (those with a trainer state), oldest first (by step)."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    found = []
    for p in run_dir.iterdir():
        m = WEIGHTS_RE.match(p.name)
        if m and p.is_dir() and (p / STATE_FILE).is_file():
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found)]


def newest_checkpoint(run_dir) -> Optional[Path]:
    c = checkpoints(run_dir)
    return c[-1] if c else None


def step_of(folder) -> int:
    m = WEIGHTS_RE.match(Path(folder).name)
    if not m:
        raise ValueError(f"{folder} is not a weights_<step> folder")
    return int(m.group(1))


def demo_weights() -> Path:
    """The shipped tiny checkpoint (package data); FileNotFoundError with one line when it is missing."""
    if not (DEMO_WEIGHTS / "encoder.pth").is_file():
        raise FileNotFoundError(f"the demo checkpoint is not in {DEMO_WEIGHTS} (an install without package "
                                f"data?); train one with `dsviz train --preset tiny` and pass --weights RUN_DIR/last")
    return DEMO_WEIGHTS


def resolve_weights(path, *, newest_without_last: bool) -> Path:
    """'demo' (the shipped checkpoint), a weights folder, or a run folder -> the weights folder to load.

    A run folder resolves to its `last` link. A run folder without `last` (copied without symlinks, or
    killed between writing a checkpoint and pointing `last` at it) resolves to its newest complete
    checkpoint when `newest_without_last` (training starts from it: any complete checkpoint of the run is a
    valid start); otherwise it stays as given, so loading names what is missing (inference shows only what
    the run itself declared its newest). Anything else is returned as a Path, unchecked."""
    if str(path) == "demo":
        return demo_weights()
    p = Path(path)
    if p.is_dir() and not (p / "encoder.pth").exists():
        if (p / "last").exists():
            return p / "last"
        newest = newest_checkpoint(p) if newest_without_last else None
        if newest is not None:
            return newest
    return p


def _backprojector(model) -> Dict[str, torch.Tensor]:
    """The constant pixel grids the authors' encoder stores (`backprojector.*`), at 1/4 resolution."""
    h, w, d = model.cfg.height // 4, model.cfg.width // 4, model.cfg.num_depth_bins
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    id_coords = torch.stack([xs, ys], 0)
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones(h * w)], 0)
    return {"backprojector.id_coords": id_coords, "backprojector.ones": torch.ones(d, 1, h * w),
            "backprojector.pix_coords": pix.unsqueeze(0).repeat(d, 1, 1)}


def model_state_files(model) -> Dict[str, Dict[str, object]]:
    """{part: state dict} in the official layout (no `module.` prefixes)."""
    out = {}
    for part in PARTS:
        mod = getattr(model, part, None)
        if mod is None:
            continue
        sd = {k: v.detach().cpu() for k, v in mod.state_dict().items()}
        if part == "encoder":
            sd.update(_backprojector(model))
            sd.update(height=int(model.cfg.height), width=int(model.cfg.width),
                      min_depth_bin=float(model.min_depth_bin), max_depth_bin=float(model.max_depth_bin))
        out[part] = sd
    return out


def save_weights_folder(model, folder, config: Optional[Config] = None, trainer_state: Optional[dict] = None) -> Path:
    """Writes the folder atomically: everything goes to a temporary sibling folder that is renamed
    into place only when complete, so a reader (or a kill -9) never sees a partial folder."""
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.tmp-", dir=folder.parent))
    try:
        for part, sd in model_state_files(model).items():
            torch.save(sd, tmp / f"{part}.pth")
        if config is not None:
            (tmp / CONFIG_FILE).write_text(config.to_json())
        if trainer_state is not None:
            torch.save(trainer_state, tmp / STATE_FILE)
        for f in tmp.iterdir():  # data on disk before the rename makes it visible
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        old = None
        if folder.exists():
            old = folder.with_name(f".{folder.name}.old-{os.getpid()}")
            os.rename(folder, old)
        os.rename(tmp, folder)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return folder


def _load(path: Path) -> dict:
    try:
        sd = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt or not a torch file
        raise CheckpointError(f"{path}: cannot be read as a weights file ({type(e).__name__}: {str(e).splitlines()[0][:120]})")
    if not isinstance(sd, dict):
        raise CheckpointError(f"{path}: expected a state dict, got {type(sd).__name__}")
    return {k[7:] if k.startswith("module.") else k: v for k, v in sd.items()}


def check_folder(folder) -> Path:
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"weights folder {folder} does not exist")
    names = {p.name for p in folder.iterdir()}
    missing = [f"{p}.pth" for p in PARTS if f"{p}.pth" not in names and p != "flow"]
    if missing:
        raise CheckpointError(f"weights folder {folder}: missing {', '.join(missing)} (expected the official layout: "
                              f"{', '.join(p + '.pth' for p in PARTS)})")
    return folder


def config_from_folder(folder) -> Config:
    """The folder's Config: dsviz's own `dsviz_config.json`, else inferred from the official files
    (the authors-kitti preset, since such folders come from the authors' code; size and depth-bin
    range from encoder.pth; fusion from which tensors exist)."""
    folder = check_folder(folder)
    if (folder / CONFIG_FILE).is_file():
        try:
            return Config.from_dict(json.loads((folder / CONFIG_FILE).read_text()))
        except (ValueError, TypeError) as e:  # JSONDecodeError and ConfigError (a key or type) are ValueErrors
            raise CheckpointError(f"{folder / CONFIG_FILE}: not a dsviz config ({e})")
    enc = _load(folder / "encoder.pth")
    if any(k.startswith("prematching_conv.") for k in enc):
        raise CheckpointError(f"weights folder {folder}: this is a ManyDepth folder (encoder has prematching_conv.*, "
                              f"no reduce.*); dsviz runs DS-Depth folders")
    cfg = get_preset("authors-kitti")
    m = cfg.model
    for k in ENCODER_SCALARS:
        if k not in enc:
            raise CheckpointError(f"{folder / 'encoder.pth'}: missing '{k}' (official encoders store it)")
    m.height, m.width = int(enc["height"]), int(enc["width"])
    m.min_depth_bin, m.max_depth_bin = float(enc["min_depth_bin"]), float(enc["max_depth_bin"])
    if "reduce_conv.0.weight" in enc:
        m.num_depth_bins = int(enc["reduce_conv.0.weight"].shape[1]) - int(enc["reduce_conv.0.weight"].shape[0])
    if not (folder / "flow.pth").is_file():
        m.fusion, m.use_flow_net = "static", False
    elif "reduce.0.weight" not in enc:
        m.fusion = "dynamic"
    cfg.preset = "official"
    return cfg


def load_state_into(model, folder, any_size: bool = False) -> Tuple[float, float]:
    """Strictly loads every part of `folder` into `model`; returns the saved (min, max) depth bins.
    any_size: accept weights saved for another frame size (a start for training at a new size; the
    tensors must still match). Inference never sets it: a net is run at the size it was trained for."""
    folder = check_folder(folder)
    bins = (float(model.min_depth_bin), float(model.max_depth_bin))
    for part in PARTS:
        mod = getattr(model, part, None)
        path = folder / f"{part}.pth"
        if mod is None:
            continue
        if not path.is_file():
            raise CheckpointError(f"weights folder {folder}: missing {part}.pth (the model has a {part} network)")
        sd = _load(path)
        if part == "encoder":
            for k in ENCODER_SCALARS:
                if k not in sd:
                    raise CheckpointError(f"{path}: missing '{k}'")
            if not any_size and (int(sd["height"]) != model.cfg.height or int(sd["width"]) != model.cfg.width):
                raise CheckpointError(f"{path}: saved for {sd['width']}x{sd['height']} but the model is "
                                      f"{model.cfg.width}x{model.cfg.height}")
            bins = (float(sd["min_depth_bin"]), float(sd["max_depth_bin"]))
            sd = {k: v for k, v in sd.items() if k not in ENCODER_SCALARS and not k.startswith("backprojector.")}
        want = mod.state_dict()
        for k, v in want.items():
            if k not in sd:
                raise CheckpointError(f"{path}: missing key '{k}' (expected shape {list(v.shape)})")
            got = sd[k]
            if not torch.is_tensor(got) or tuple(got.shape) != tuple(v.shape):
                shape = list(got.shape) if torch.is_tensor(got) else type(got).__name__
                raise CheckpointError(f"{path}: key '{k}' has shape {shape} but the model expects {list(v.shape)}")
        extra = sorted(set(sd) - set(want))
        if extra:
            raise CheckpointError(f"{path}: unexpected key '{extra[0]}'" + (f" (+{len(extra) - 1} more)" if len(extra) > 1 else "")
                                  + " -- the folder was saved from a different architecture or preset")
        mod.load_state_dict(sd, strict=True)
    model.min_depth_bin.fill_(bins[0])
    model.max_depth_bin.fill_(bins[1])
    return bins


def load_weights_folder(folder, device="cpu", model_cfg: Optional[ModelConfig] = None):
    """Builds the model a folder describes and loads it strictly. Returns (model, config)."""
    from dsdepth.model.model import DSDepth

    cfg = config_from_folder(folder)
    if model_cfg is not None:
        cfg.model = model_cfg
    cfg.model.pretrained = False
    model = DSDepth(cfg.model)
    load_state_into(model, folder)
    return model.to(device).eval(), cfg


def load_trainer_state(folder) -> Optional[dict]:
    path = Path(folder) / STATE_FILE
    if not path.is_file():
        return None
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise CheckpointError(f"{path}: cannot be read ({type(e).__name__})")
