"""Opt-in compiled cost volumes for inference.

`enable_fast_cost(model)` gives the matching encoder a `torch.compile`d (inductor) version of
`dsdepth.cost_volume.chunk_costs_hwc`: bilinear sampling, SSIM and L1 of one chunk of bins fused into
two C++ loops, ~10x faster than the eager per-chunk ops on a CPU. It is used only where no gradient is
needed (training keeps the eager path). Compilation happens at the first call for each input shape
(~40 s on a 2-core CPU, then cached on disk by inductor), so call `warm_up(model)` before anything is
timed or served. `DSVIZ_NO_COMPILE=1` forces the eager path. If compiling fails, one warning is given
and the model goes on eagerly.

    model = DSDepth(cfg).eval(); enable_fast_cost(model); warm_up(model)
"""
from __future__ import annotations

import os
import warnings

import torch

from .cost_volume import build_cost_volumes, chunk_costs_hwc

_COMPILED = None


def compile_disabled() -> bool:
    return os.environ.get("DSVIZ_NO_COMPILE", "").strip() not in ("", "0")


def _compiled():
    global _COMPILED
    if _COMPILED is None:  # one compiled function per process: its shape cache is shared by all models
        _COMPILED = torch.compile(chunk_costs_hwc, dynamic=False)
    return _COMPILED


class CompiledCost:
    """The encoder's `cost_fn`: calls the compiled chunk cost; on a compile/run failure warns once,
    answers that chunk with the eager function and detaches itself from the encoder (eager from then on)."""

    def __init__(self, encoder):
        self.encoder, self.fn, self.failed = encoder, _compiled(), False

    def __call__(self, *args):
        if not self.failed:
            try:
                return self.fn(*args)
            except Exception as e:  # inductor needs a working C++ compiler; a failure must not stop inference
                self.failed = True
                warnings.warn(f"dsdepth.fast: compiled cost volume failed ({type(e).__name__}: {str(e)[:200]}); "
                              "using the eager cost volume", RuntimeWarning, stacklevel=2)
                if self.encoder.cost_fn is self:
                    self.encoder.cost_fn = None
        return chunk_costs_hwc(*args)  # the rest of the volume being built; the next one goes eager


def _encoder(model):
    enc = getattr(model, "encoder", model)
    if not hasattr(enc, "cost_fn"):
        raise ValueError(f"expected a DSDepth model or its MatchingEncoder, got {type(model).__name__}")
    return enc


def enable_fast_cost(model) -> bool:
    """Sets `model.encoder.cost_fn` (model: DSDepth or MatchingEncoder) to the compiled chunk cost.
    Returns False (and leaves the eager path) when DSVIZ_NO_COMPILE=1."""
    enc = _encoder(model)
    if compile_disabled():
        enc.cost_fn = None
        return False
    enc.cost_fn = CompiledCost(enc)
    return True


def disable_fast_cost(model) -> None:
    _encoder(model).cost_fn = None


@torch.no_grad()
def warm_up(model, batch_size: int = 1, height: int = None, width: int = None) -> bool:
    """Runs the encoder's cost volumes (static and dynamic) once on random features at the model's
    input size (cfg.height x cfg.width, or the given one), so that compilation happens now.
    Returns True if the compiled path is (still) active afterwards."""
    enc = _encoder(model)
    if enc.cost_fn is None:
        return False
    cfg = getattr(model, "cfg", None)
    if cfg is None and not (height and width):
        raise ValueError("warm_up needs height and width when given a bare MatchingEncoder")
    height, width = height or cfg.height, width or cfg.width
    p = next(enc.parameters())
    h, w, c = height // 4, width // 4, enc.num_ch_enc[1]
    g = torch.Generator().manual_seed(0)
    cur, src = (torch.rand(batch_size, c, h, w, generator=g).to(p) for _ in range(2))
    K = torch.tensor([[0.58 * w, 0, 0.5 * w], [0, 1.92 * h, 0.5 * h], [0, 0, 1.0]]).expand(batch_size, 3, 3).to(p)
    T = torch.eye(4).expand(batch_size, 4, 4).clone().to(p)
    T[:, 2, 3] = -0.5
    bins = torch.linspace(1.0, 20.0, enc.num_depth_bins).to(p)
    build_cost_volumes(cur, src, T, K, bins, [None, torch.zeros(batch_size, 2, h, w).to(p)], enc.form,
                       cost_fn=enc.cost_fn)
    return enc.cost_fn is not None
