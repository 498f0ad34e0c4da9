"""dsdepth.model.compiled: the compiled chunk cost, flow-net input error and photometric errors agree with the
eager code (values and gradients); the Predictor, `dsviz eval` and the Trainer compile by default;
DSVIZ_NO_COMPILE and the compile-failure fallback leave a working eager model; inductor's disk cache
is where it persists and a second process reuses it.

The compile-heavy tests are marked slow: each compiles a few small graphs (~20-60 s on 2 busy cores
the first time, seconds from the cache that conftest pins)."""
import copy
import json
import os
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import torch

from dsdepth.model import compiled as fast

from dsdepth.training import losses
from dsdepth.model.cost_volume import CostForm, build_cost_volumes, chunk_costs_hwc, depth_bins
from dsdepth.model.networks.matching_encoder import MatchingEncoder
from tests.train_utils import MICRO

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _inputs(b=2, c=4, h=12, w=20, d=8):
    g = torch.Generator().manual_seed(0)
    cur, src = torch.rand(b, c, h, w, generator=g), torch.rand(b, c, h, w, generator=g)
    K = torch.tensor([[0.58 * w, 0, 0.5 * w], [0, 1.92 * h, 0.5 * h], [0, 0, 1.0]]).expand(b, 3, 3)
    T = torch.eye(4).repeat(b, 1, 1)
    T[:, 0, 3], T[:, 2, 3] = -0.3, -0.2
    flow = torch.randn(b, 2, h, w, generator=g)
    return cur, src, T, K, depth_bins(1.0, 15.0, d), flow


def _micro_cfg():
    from dsdepth.config import apply_overrides, get_preset

    cfg = apply_overrides(get_preset("tiny"), [f"{k}={v}" for k, v in MICRO.items()])
    cfg.model.height, cfg.model.width = 64, 128
    cfg.train.crop, cfg.data.synthetic_sensor = None, None
    return cfg


@pytest.fixture
def fresh_state(monkeypatch):
    """Each test starts with no recorded compile failure and restores the process-wide flags after."""
    monkeypatch.delenv("DSVIZ_NO_COMPILE", raising=False)
    monkeypatch.setattr(fast, "_FAILED", False)
    monkeypatch.setattr(fast, "_WARNED", False)


def _broken_compile(monkeypatch):
    def broken(self):
        def fn(*args, **kwargs):
            raise RuntimeError("no C++ compiler")
        return fn

    monkeypatch.setattr(fast.CompiledFn, "compiled", property(broken))


# ------------------------------------------------------------------ no compiling needed

@torch.no_grad()
def test_channels_last_chunk_cost_equals_eager_without_compiling():
    # the function fast.py compiles, run eagerly: same numbers as the grid_sample path
    cur, src, T, K, bins, flow = _inputs()
    forms = [CostForm(m) for m in ("photometric", "l1", "ssim")]
    forms.append(CostForm(ssim_scale=0.5, shared_l1=True, edge_mask="authors"))  # the authors' scoring
    for form in forms:
        ref = build_cost_volumes(cur, src, T, K, bins, [None, flow], form)
        got = build_cost_volumes(cur, src, T, K, bins, [None, flow], form, cost_fn=chunk_costs_hwc)
        for chunk in (1, 3):  # the chunk size (adaptive on the compiled path) never changes the numbers
            again = build_cost_volumes(cur, src, T, K, bins, [None, flow], form, chunk=chunk, cost_fn=chunk_costs_hwc)
            assert all(torch.equal(a.cost, g.cost) for a, g in zip(again, got))
        for r, g in zip(ref, got):
            assert torch.equal(r.missing, g.missing)
            assert (r.cost - g.cost).abs().max() <= 2e-6, form


def test_no_compile_env_forces_eager(monkeypatch, fresh_state):
    from dsdepth.model.model import DSDepth
    from dsdepth.predictor import Predictor

    monkeypatch.setenv("DSVIZ_NO_COMPILE", "1")
    enc = MatchingEncoder(widths=(4, 8, 8, 8), num_depth_bins=8)
    assert fast.enable_fast_cost(enc) is False
    assert enc.cost_fn is None
    assert fast.warm_up(enc, height=32, width=64) is False
    cfg = _micro_cfg()
    p = Predictor(DSDepth(cfg.model), cfg)
    assert p.compiled is False and p.model.encoder.cost_fn is None
    assert p.model.rigid_error_fn is not None and not isinstance(p.model.rigid_error_fn, fast.CompiledFn)
    loss = losses.DSDepthLoss()
    assert fast.enable_fast_losses(loss) is False and loss.kernels is losses.EAGER_KERNELS


def test_defaults_compile_predictor_eval_and_trainer(fresh_state):
    # what each entry point sets up, without running (and so without compiling) anything
    from dsdepth.model.model import DSDepth
    from dsdepth.predictor import Predictor
    from dsdepth.training.trainer import Trainer
    from tests.conftest import make_batch

    cfg = _micro_cfg()
    p = Predictor(DSDepth(cfg.model), cfg)
    assert p.compiled and isinstance(p.model.encoder.cost_fn, fast.CompiledCost)
    assert isinstance(p.model.rigid_error_fn, fast.CompiledFn)
    assert p.model.encoder.layer0[0].weight.is_contiguous(memory_format=torch.channels_last)
    assert Predictor(DSDepth(cfg.model), cfg, compile=False).model.encoder.cost_fn is None
    b = make_batch(cfg.model, batch_size=1)
    samples = [{k: v[0] for k, v in b.items() if torch.is_tensor(v) and v.dim() > 1} for _ in range(2)]
    cfg.train.batch_size = 1
    tr = Trainer(cfg, "/nonexistent-run-dir", datasets=(samples, None), log=lambda *a: None)
    assert tr.compiled and isinstance(tr.model.encoder.cost_fn, fast.CompiledCost)
    assert all(isinstance(k, fast.CompiledFn) for k in tr.loss_fn.kernels)


def test_eval_command_hands_the_evaluator_a_compiled_channels_last_model(monkeypatch, fresh_state, tmp_path):
    # `dsviz eval` itself, up to the evaluator (stopped there): the model it evaluates has the compiled cost
    # and flow-net input error and channels-last weights; with DSVIZ_NO_COMPILE=1 the eager ones
    from dsdepth.checkpoint import save_weights_folder
    from dsdepth.evaluation import evaluate
    from dsdepth.model.model import DSDepth
    from dsviz.cli import build_parser
    from dsviz.commands import eval as eval_cmd

    cfg = _micro_cfg()
    weights = save_weights_folder(DSDepth(cfg.model), tmp_path / "w", cfg)
    seen = []

    class Stop(Exception):
        pass

    def evaluator(model, ds, split, **kw):
        seen.append((model.encoder.cost_fn, model.rigid_error_fn,
                     model.encoder.layer0[0].weight.is_contiguous(memory_format=torch.channels_last), split))
        raise Stop

    monkeypatch.setattr(evaluate, "evaluate_model", evaluator)
    # run() is called without dsviz.cli.main, which resolves --device (default auto): name the device
    args = build_parser().parse_args(["eval", "--weights", str(weights), "--synthetic-sequences", "1",
                                      "--synthetic-frames", "3", "--device", "cpu"])
    for no_compile in (False, True):
        if no_compile:
            monkeypatch.setenv("DSVIZ_NO_COMPILE", "1")
        with pytest.raises(Stop):
            eval_cmd.run(args)
    (cost, rigid, cl, split), (cost_e, rigid_e, cl_e, _) = seen
    assert isinstance(cost, fast.CompiledCost) and isinstance(rigid, fast.CompiledFn) and cl and split == "synthetic"
    assert cost_e is None and not isinstance(rigid_e, fast.CompiledFn) and rigid_e is not None and cl_e


@torch.no_grad()
def test_compile_failure_warns_once_and_falls_back(monkeypatch, fresh_state):
    enc = MatchingEncoder(widths=(4, 8, 8, 8), num_depth_bins=8)
    fast.enable_fast_cost(enc)
    _broken_compile(monkeypatch)
    cur, src, T, K, bins, flow = _inputs()
    with pytest.warns(RuntimeWarning, match="eager") as record:
        got = build_cost_volumes(cur, src, T, K, bins, [None, flow], cost_fn=enc.cost_fn)
        # every other compiled function now runs eagerly, without a second warning
        x, y = torch.rand(1, 3, 8, 8), torch.rand(1, 3, 8, 8)
        k = fast.CompiledFn(losses.reprojection_error)
        assert torch.equal(k(x, y), losses.reprojection_error(x, y))
    assert len(record) == 1 and enc.cost_fn is None
    ref = build_cost_volumes(cur, src, T, K, bins, [None, flow])
    assert all((r.cost - g.cost).abs().max() <= 2e-6 for r, g in zip(ref, got))
    assert fast.enable_fast_cost(enc) is False  # a later model starts eager at once


def test_training_uses_the_cost_fn_only_without_cost_volume_grad():
    # cost_volume_grad=False: the volume is built under no_grad, so the (compiled) cost_fn serves training
    # too; True: the eager path, which backpropagates into the current frame's layer-1 features
    cur_img, src_img = torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)
    _, _, T, K, bins, _ = _inputs(h=8, w=16)
    flow = torch.zeros(2, 2, 8, 16)
    for grad in (False, True):
        enc = MatchingEncoder(widths=(4, 8, 8, 8), num_depth_bins=8, cost_volume_grad=grad).train()
        calls = []

        def spy(*args):
            calls.append(1)
            return chunk_costs_hwc(*args)

        enc.cost_fn = spy
        m = enc(cur_img, src_img, T, K, bins, flow)
        assert bool(calls) == (not grad)
        m.fused_activation.sum().backward()  # the fused volume's gradient reaches layer 0 only through the cost
        assert (enc.layer0[0].weight.grad is not None) == grad


def test_cache_dir_defaults_to_a_persistent_folder(monkeypatch, tmp_path):
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    fast._use_persistent_cache()
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(tmp_path / "dsviz" / "inductor")
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", "/somewhere/else")
    fast._use_persistent_cache()  # a user's choice is kept
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == "/somewhere/else"
    from torch._inductor.runtime.cache_dir_utils import default_cache_dir

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", default_cache_dir())  # what importing dynamo leaves there
    fast._use_persistent_cache()
    assert os.environ["TORCHINDUCTOR_CACHE_DIR"] == str(tmp_path / "dsviz" / "inductor")


def test_bad_model_is_named():
    with pytest.raises(ValueError, match="MatchingEncoder"):
        fast.enable_fast_cost(torch.nn.Linear(2, 2))


# ------------------------------------------------------------------ compiling (slow)

@pytest.mark.slow
@torch.no_grad()
def test_compiled_equals_eager(fresh_state):
    enc = MatchingEncoder(widths=(4, 8, 8, 8), num_depth_bins=8)
    assert fast.enable_fast_cost(enc)
    cur, src, T, K, bins, flow = _inputs()
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # the fallback must not have been taken
        got = build_cost_volumes(cur, src, T, K, bins, [None, flow], cost_fn=enc.cost_fn)
    print(f"compile + first run: {time.perf_counter() - t:.1f} s")
    assert enc.cost_fn is not None
    ref = build_cost_volumes(cur, src, T, K, bins, [None, flow])
    for r, g in zip(ref, got):
        assert torch.equal(r.missing, g.missing)
        assert (r.cost - g.cost).abs().max() <= 2e-6


@pytest.mark.slow
def test_compiled_photometric_errors_equal_eager_value_and_gradient(fresh_state):
    g = torch.Generator().manual_seed(0)
    target, a, b = (torch.rand(2, 3, 24, 40, generator=g) for _ in range(3))
    fns = {"reprojection": lambda k, x, y: k.reprojection(y, target),
           "apm": lambda k, x, y: k.apm(target, x, y), "apm_authors": lambda k, x, y: k.apm_authors(target, x, y)}
    compiled = losses.PhotometricKernels(*(fast.CompiledFn(f) for f in losses.EAGER_KERNELS))
    from dsdepth.model.networks.flow_net import rigid_error_norm
    fns["flow-net input error"] = lambda k, x, y: (fast.CompiledFn(rigid_error_norm) if k is compiled
                                                  else rigid_error_norm)(target, y)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        for name, f in fns.items():
            out = []
            for k in (losses.EAGER_KERNELS, compiled):
                x, y = a.clone().requires_grad_(), b.clone().requires_grad_()
                v = f(k, x, y)
                (v * torch.linspace(0, 1, v.numel()).view_as(v)).sum().backward()
                out.append((v.detach(), x.grad, y.grad))
            (ve, *ge), (vc, *gc) = out
            assert (ve - vc).abs().max() <= 1e-6, name
            for e, c in zip(ge, gc):
                assert (e is None) == (c is None), name
                if e is not None:
                    assert (e - c).abs().max() <= 1e-6 * max(1.0, e.abs().max().item()), name


def _frames(w=160, h=72, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    return np.roll(a, 2, axis=1), a


@pytest.mark.slow
def test_predictor_compiled_equals_eager(fresh_state):
    from dsdepth.model.model import DSDepth
    from dsdepth.predictor import Predictor

    cfg = _micro_cfg()
    torch.manual_seed(0)
    model = DSDepth(cfg.model)
    with torch.no_grad():  # bins that the frames' motion lands in, so the volumes have observed entries
        model.min_depth_bin.fill_(1.0)
        model.max_depth_bin.fill_(20.0)
    eager = Predictor(copy.deepcopy(model), cfg, compile=False)
    fast_p = Predictor(model, cfg)
    T = np.eye(4)
    T[0, 3], T[2, 3] = -0.3, -0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        assert fast_p.warm_up()
        for pose in (None, T):
            e, c = eager.predict(*_frames(), pose=pose), fast_p.predict(*_frames(), pose=pose)
            assert fast_p.model.encoder.cost_fn is not None
            de, dc = e.diagnostics, c.diagnostics
            assert np.abs(e.depth - c.depth).max() <= 1e-4 * e.depth.max()
            for k in ("cost_static", "cost_dynamic", "cost_fused", "mono_depth", "residual_flow"):
                a, b = getattr(de, k), getattr(dc, k)
                assert (a - b).abs().max() <= 1e-4 * max(a.abs().max().item(), 1e-6), k
            assert torch.equal(de.missing_static, dc.missing_static)
            assert torch.equal(de.missing_dynamic, dc.missing_dynamic)
            assert de.missing_static.float().mean() < 0.99  # something observed to compare


@pytest.mark.slow
def test_trainer_step_compiled_equals_eager(monkeypatch, fresh_state):
    # the default training step (compiled cost, losses, flow-net input) against DSVIZ_NO_COMPILE=1:
    # the same losses after two steps, to float noise
    from dsdepth.training.trainer import Trainer
    from tests.conftest import make_batch

    cfg = _micro_cfg()
    cfg.train.batch_size = 2
    b = make_batch(cfg.model, batch_size=2, seed=3)
    samples = [{k: v[i] for k, v in b.items() if torch.is_tensor(v) and v.dim() > 1} for i in range(2)]
    runs = {}
    for mode in ("eager", "compiled"):
        if mode == "eager":
            monkeypatch.setenv("DSVIZ_NO_COMPILE", "1")
        else:
            monkeypatch.delenv("DSVIZ_NO_COMPILE")
        tr = Trainer(copy.deepcopy(cfg), "/nonexistent-run-dir", datasets=(samples, None), log=lambda *a: None)
        assert tr.compiled == (mode == "compiled")
        batch = tr._to_device(next(iter(tr.train_loader)))
        tr.model.train()
        with warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)
            runs[mode] = [tr.train_step(batch)[1] for _ in range(2)]
    for le, lc in zip(runs["eager"], runs["compiled"]):
        assert le.keys() == lc.keys()
        for k in le:
            assert abs(le[k] - lc[k]) <= 1e-4 * max(abs(le[k]), 1e-3), (k, le[k], lc[k])


RUNNER = """
import json, sys, time, torch
from torch._dynamo.utils import counters
sys.path.insert(0, {repo!r})
from tests.test_fast import _inputs
from dsdepth.model import compiled as fast
from dsdepth.model.cost_volume import build_cost_volumes
from dsdepth.model.networks.matching_encoder import MatchingEncoder
enc = MatchingEncoder(widths=(4, 8, 8, 8), num_depth_bins=8)
fast.enable_fast_cost(enc)
cur, src, T, K, bins, flow = _inputs(c=6)
t = time.perf_counter()
with torch.no_grad():
    build_cost_volumes(cur, src, T, K, bins, [None, flow], cost_fn=enc.cost_fn)
print(json.dumps({{"s": time.perf_counter() - t, "hit": counters["inductor"]["fxgraph_cache_hit"],
                  "dir": __import__("os").environ["TORCHINDUCTOR_CACHE_DIR"], "eager": enc.cost_fn is None}}))
"""


@pytest.mark.slow
def test_second_process_loads_the_compiled_kernel_from_disk():
    # two fresh processes that set nothing: both land in the default folder under XDG_CACHE_HOME (the one
    # conftest pins, so after the first session both load it), and the second compiles nothing
    pinned = os.environ["TORCHINDUCTOR_CACHE_DIR"]
    assert pinned.endswith(os.path.join("dsviz", "inductor"))
    env = dict(os.environ, XDG_CACHE_HOME=os.path.dirname(os.path.dirname(pinned)), OMP_NUM_THREADS="1")
    env.pop("TORCHINDUCTOR_CACHE_DIR")
    env.pop("DSVIZ_NO_COMPILE", None)
    runs = []
    for _ in range(2):
        r = subprocess.run([sys.executable, "-c", RUNNER.format(repo=REPO)], env=env, capture_output=True,
                           text=True, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        runs.append(json.loads(r.stdout.strip().splitlines()[-1]))
    first, second = runs
    print(f"first process {first['s']:.1f} s, second {second['s']:.1f} s (disk cache)")
    assert first["dir"] == second["dir"] == pinned
    assert not first["eager"] and not second["eager"]
    assert second["hit"] >= 1
