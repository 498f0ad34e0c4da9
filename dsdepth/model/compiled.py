"""Compiled kernels (torch.compile / inductor) for the hot spots, with an eager fallback.

What is compiled, and where it is switched on by default:
  cost volume   `enable_fast_cost(model)`: the matching encoder's per-chunk cost
                (`dsdepth.model.cost_volume.chunk_costs_hwc`: bilinear sampling, SSIM and L1 of a chunk of
                bins fused into two C++ loops, ~10x the eager ops). Used wherever the volume needs no
                gradient: inference, validation, the diagnostics forward, and training with
                `ModelConfig.cost_volume_grad=False` (the default; True keeps the eager volume).
  losses        `enable_fast_losses(loss_fn)`: the per-pixel photometric errors of `DSDepthLoss`
                (SSIM + L1, forward and backward fused), same numbers to float noise.
`enable_fast(model, loss_fn)` does both (the Trainer calls it); `prepare_inference(model)` is the
cost-volume part plus channels-last weights (the Predictor, hence `dsviz infer/view/demo`, and `dsviz eval`). `DSVIZ_NO_COMPILE=1` forces the eager path everywhere. If compiling fails (inductor needs a
C++ compiler), one warning is given and everything goes on eagerly.

Cost: inductor compiles at the first call for each input shape (and once more for a backward): tens
of seconds on a 2-core CPU. The result is cached on disk, so a second process loads it in a few
seconds. The cache lives in `TORCHINDUCTOR_CACHE_DIR` if set, else `$XDG_CACHE_HOME/dsviz/inductor`
(`~/.cache/dsviz/inductor`), which survives reboots (inductor's own default is /tmp/torchinductor_<user>).
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import torch

from dsdepth.model.cost_volume import build_cost_volumes, chunk_costs_hwc


def compile_disabled() -> bool:
    return os.environ.get("DSVIZ_NO_COMPILE", "").strip() not in ("", "0")


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "dsviz" / "inductor"


def _use_persistent_cache() -> None:
    """Points inductor's on-disk cache at a folder that persists, unless the user chose one. (Importing
    torch._dynamo writes inductor's /tmp default into the variable: that value is replaced too.)"""
    current = os.environ.get("TORCHINDUCTOR_CACHE_DIR")
    if current:
        from torch._inductor.runtime.cache_dir_utils import default_cache_dir as inductor_default

        if os.path.abspath(current) != os.path.abspath(inductor_default()):
            return
    os.environ["TORCHINDUCTOR_CACHE_DIR"] = str(default_cache_dir())


_use_persistent_cache()  # before anything compiles
RECOMPILE_LIMIT = 64
_FAILED = False  # one failure (no compiler, an inductor bug) sends every compiled function eager
_WARNED = False


def _fail(what: str, e: Exception) -> None:
    global _FAILED, _WARNED
    _FAILED = True
    if not _WARNED:
        _WARNED = True
        warnings.warn(f"dsdepth.model.compiled: compiling {what} failed ({type(e).__name__}: {str(e)[:200]}); "
                      "using the eager code from now on", RuntimeWarning, stacklevel=3)


def compiled_failed() -> bool:
    return _FAILED


class CompiledFn:
    """`fn` compiled by inductor (static shapes) at its first call; on any compile or run failure:
    one warning (process-wide), then `fn` eagerly. `fn` must draw no random numbers (inductor's differ)."""

    _cache = {}  # fn -> its compiled version, shared by every model in the process (one shape cache)

    def __init__(self, fn, name: str = None):
        self.fn, self.name = fn, name or fn.__name__

    @property
    def compiled(self):
        c = CompiledFn._cache.get(self.fn)
        if c is None:
            _use_persistent_cache()
            import torch._dynamo.config as dynamo_config

            # one graph per input shape (batch sizes, partial bin chunks, train/eval): dynamo's default of
            # 8 per function would silently send the rest eager
            dynamo_config.recompile_limit = max(dynamo_config.recompile_limit, RECOMPILE_LIMIT)
            c = CompiledFn._cache[self.fn] = torch.compile(self.fn, dynamic=False)
        return c

    def __call__(self, *args, **kwargs):
        if not _FAILED:
            try:
                return self.compiled(*args, **kwargs)
            except Exception as e:  # a failure must not stop inference or training
                _fail(self.name, e)
        return self.fn(*args, **kwargs)


class CompiledCost(CompiledFn):
    """The encoder's `cost_fn`: the compiled chunk cost; after a failure it also detaches itself from
    the encoder (eager from then on, `encoder.cost_fn is None`)."""

    def __init__(self, encoder):
        super().__init__(chunk_costs_hwc, "the cost volume")
        self.encoder = encoder

    @property
    def failed(self) -> bool:
        return _FAILED

    def __call__(self, *args):
        out = super().__call__(*args)
        if _FAILED and self.encoder.cost_fn is self:
            self.encoder.cost_fn = None
        return out


def _encoder(model):
    enc = getattr(model, "encoder", model)
    if not hasattr(enc, "cost_fn"):
        raise ValueError(f"expected a DSDepth model or its MatchingEncoder, got {type(model).__name__}")
    return enc


def enable_fast_cost(model) -> bool:
    """Sets `model.encoder.cost_fn` (model: DSDepth or MatchingEncoder) to the compiled chunk cost,
    and a DSDepth's `rigid_error_fn` (the flow-net input's SSIM + L1 error) to its compiled version.
    Returns False (and leaves the eager path) when DSVIZ_NO_COMPILE=1 or compiling failed before."""
    from dsdepth.model.networks.flow_net import rigid_error_norm

    enc = _encoder(model)
    if compile_disabled() or _FAILED:
        disable_fast_cost(model)
        return False
    enc.cost_fn = CompiledCost(enc)
    if hasattr(model, "rigid_error_fn"):
        model.rigid_error_fn = CompiledFn(rigid_error_norm, "the flow-net input")
    return True


def disable_fast_cost(model) -> None:
    from dsdepth.model.networks.flow_net import rigid_error_norm

    _encoder(model).cost_fn = None
    if hasattr(model, "rigid_error_fn"):
        model.rigid_error_fn = rigid_error_norm


def enable_fast_losses(loss_fn) -> bool:
    """Gives a `DSDepthLoss` compiled photometric errors (its `kernels`); False when disabled."""
    from dsdepth.training import losses

    if compile_disabled() or _FAILED:
        loss_fn.kernels = losses.EAGER_KERNELS
        return False
    loss_fn.kernels = losses.PhotometricKernels(*(CompiledFn(f) for f in losses.EAGER_KERNELS))
    return True


def disable_fast_losses(loss_fn) -> None:
    from dsdepth.training import losses

    loss_fn.kernels = losses.EAGER_KERNELS


def prepare_inference(model) -> bool:
    """The default inference set-up (Predictor, `dsviz eval`): the compiled cost volume and flow-net
    input error (unless DSVIZ_NO_COMPILE=1), and channels-last weights on CPU/CUDA (oneDNN's and cuDNN's
    faster convolution layout; the numbers agree to float noise). Returns whether compiling is on."""
    p = next(model.parameters(), None)
    if p is not None and p.device.type in ("cpu", "cuda"):
        model.to(memory_format=torch.channels_last)
    return enable_fast_cost(model)


def enable_fast(model=None, loss_fn=None) -> bool:
    """The default set-up of every command: compiled cost volume (model) and losses (loss_fn)."""
    ok = True
    if model is not None:
        ok = enable_fast_cost(model) and ok
    if loss_fn is not None:
        ok = enable_fast_losses(loss_fn) and ok
    return ok


@torch.no_grad()
def warm_up(model, batch_size: int = 1, height: int = None, width: int = None) -> bool:
    """Runs the encoder's cost volumes (static and dynamic) once on random features at the model's
    input size (cfg.height x cfg.width, or the given one), so that compilation happens now.
    Returns True if the compiled path is (still) active afterwards."""
    model = getattr(model, "model", model)  # a Predictor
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
    flows = [None, torch.zeros(batch_size, 2, h, w).to(p)] if enc.fusion not in ("static", "dynamic") else [None]
    build_cost_volumes(cur, src, T, K, bins, flows, enc.form, cost_fn=enc.cost_fn)
    err = getattr(model, "rigid_error_fn", None)
    if isinstance(err, CompiledFn):  # the flow-net input's error, at the input size
        x = torch.rand(batch_size, 3, height, width, generator=g).to(p)
        err(x, x.flip(-1))
    return enc.cost_fn is not None
