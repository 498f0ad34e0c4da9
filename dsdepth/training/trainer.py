"""The DS-Depth trainer: a loop over parts that live elsewhere.

    model      dsdepth.model.model.DSDepth (teacher, pose, flow and multi-frame nets, trained jointly)
    losses     dsdepth.training.losses.DSDepthLoss (every switch of the ablations via LossConfig)
    data       dsdepth.training.train_data (which sets), dsdepth.training.sampling (resumable order + seeded samples)
    schedule   dsdepth.training.optim (Adam, step decay, the freeze step)
    run folder dsdepth.training.run_dir (atomic checkpoints, `last`, jsonl logs)
    scale-out  dsdepth.training.distributed (torchrun / DDP; rank 0 alone validates, logs, checkpoints)
    viewing    observers (below): the trainer calls them and never imports a viewer

Per step: [freeze teacher/pose/flow at the freeze step] -> forward with matching augmentation
(a seeded generator) -> losses -> Adam -> adaptive depth bins (EMA of the teacher's range, until
the teacher freezes, as ManyDepth) -> lr schedule -> observers. Each epoch end: validation and a
checkpoint; plus a checkpoint every `checkpoint_every` steps. A checkpoint holds everything the
next step depends on (weights, optimizer, scheduler, every RNG, the data position), so `resume`
continues with the same loss curve -- bitwise on the CPU.
"""
from __future__ import annotations

import random
import time
import warnings
from dataclasses import fields, is_dataclass, replace
from pathlib import Path
from typing import Dict, Optional, Protocol, Sequence, runtime_checkable

import numpy as np
import torch

from dsdepth.training import distributed
from dsdepth.model import compiled
from dsdepth.training import run_dir as run_folder
from dsdepth.checkpoint import load_state_into, load_trainer_state, save_weights_folder
from dsdepth.config import Config
from dsdepth.training.losses import DSDepthLoss
from dsdepth.model.model import DSDepth
from dsdepth.training.optim import make_optimizer, make_schedule
from dsdepth.training.sampling import ResumableBatchSampler, SeededDataset, WorkerInit, capture_rng, restore_rng, sample_seed
from dsdepth.training.train_data import build_datasets
from dsdepth.training.validation import validate

STATE_VERSION = 1


@runtime_checkable
class Observer(Protocol):
    """What a viewer (Rerun, snapshots, the console, Viser) implements to watch training.

    Every method is optional (the trainer uses `getattr` with no-op defaults) and only rank 0 has
    observers. `step` counts optimizer steps from 1.
      wants_diagnostics(step) -> bool   True: the trainer runs that step's forward with
                                        diagnostics=True, so `outputs.diagnostics` is filled
      on_step(step, batch, outputs, losses, info)
                                        after the step. batch: the sample dict on the device;
                                        outputs: dsdepth.model.outputs.Outputs; losses: {name: float};
                                        info: {epoch, lr, it_per_s, min_depth_bin, max_depth_bin, rank}
      on_validation(step, epoch, metrics)  metrics: {name: float} (dsdepth.training.validation)
      close()                           at the end of training (also after an error)
    """

    def wants_diagnostics(self, step: int) -> bool: ...

    def on_step(self, step: int, batch: dict, outputs, losses: Dict[str, float], info: dict) -> None: ...

    def on_validation(self, step: int, epoch: int, metrics: Dict[str, float]) -> None: ...

    def close(self) -> None: ...


def _call(obs, name, *args, default=None):
    fn = getattr(obs, name, None)
    return fn(*args) if callable(fn) else default


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)


def _float_outputs(x):
    """AMP: the losses warp and compare images, so they run in float32 on float32 outputs."""
    if torch.is_tensor(x):
        return x.float() if x.is_floating_point() and x.dtype != torch.float32 else x
    if isinstance(x, dict):
        return {k: _float_outputs(v) for k, v in x.items()}
    if is_dataclass(x):
        return replace(x, **{f.name: _float_outputs(getattr(x, f.name)) for f in fields(x) if f.name != "diagnostics"})
    return x


class Trainer:
    """Trains `cfg` into `run_dir`. datasets: (train, val) to use instead of `cfg.data`'s.
    weights: a folder to start from (official layout; ignored when resuming a checkpoint).
    teacher: a weights folder whose single-frame teacher replaces the start weights' one (with `weights`).
    resume: continue from the newest checkpoint of `run_dir` (fresh start if there is none).
    log: where one-line messages go (rank 0 only)."""

    def __init__(self, cfg: Config, run_dir, device: str = "cpu", observers: Sequence[object] = (),
                 weights=None, resume: bool = False, datasets=None, log=print, teacher=None):
        self.cfg, t = cfg, cfg.train
        self.run_dir = Path(run_dir)
        self.dist = distributed.init(device)
        self.device = distributed.device_for(device, self.dist)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device is available (use --device cpu)")
        self.main = self.dist.is_main
        self.log = log if self.main else (lambda *a, **k: None)
        self.observers = list(observers) if self.main else []
        self.cuda = self.device.type == "cuda"

        if t.warp_pose not in ("net", "ground_truth"):
            raise ValueError(f"train.warp_pose must be 'net' or 'ground_truth', got {t.warp_pose!r}")
        if t.warp_pose == "ground_truth" and cfg.data.dataset != "synthetic":
            raise ValueError(f"train.warp_pose='ground_truth' needs true poses, which only synthetic data have "
                             f"(data.dataset is {cfg.data.dataset!r})")
        seed_everything(t.seed)  # the same initial weights on every rank
        self.model = DSDepth(cfg.model)
        if weights and not (resume and run_folder.newest_checkpoint(self.run_dir)):
            # one folder (it may hold parts this model lacks: an ablation row), or joined pretraining stages
            from dsdepth.training.pretrain import load_weights
            load_weights(self.model, weights, self.log, t.weights_any_size)
            if teacher:
                from dsdepth.training.pretrain import load_teacher
                load_teacher(self.model, teacher, self.log)
        if t.freeze_matching_features:
            self.model.freeze_matching_features()
        if t.freeze_flow_net:
            self.model.freeze_flow_net()
        if t.freeze_pose_net:
            self.model.freeze_pose_net()
        self.model.to(self.device)
        self.channels_last = t.channels_last and self.device.type in ("cpu", "cuda")
        if self.channels_last:  # oneDNN's convolutions (CPU) and cuDNN's are faster channels-last, backward most
            self.model.to(memory_format=torch.channels_last)
        self.loss_fn = DSDepthLoss(cfg.loss, cfg.model.fusion, cfg.model.min_depth, cfg.model.max_depth)
        # compiled cost volume (wherever it needs no gradient: with cost_volume_grad=False that is the
        # training forward too, plus validation and the diagnostics) and compiled photometric errors;
        # DSVIZ_NO_COMPILE=1 keeps everything eager
        self.compiled = compiled.enable_fast(self.model, self.loss_fn)

        train_set, val_set = datasets if datasets is not None else build_datasets(cfg)
        self.n_train = len(train_set)
        self.sampler = ResumableBatchSampler(len(train_set), t.batch_size, t.seed, True,
                                             self.dist.rank, self.dist.world_size)
        # the loader's own generator only seeds workers (samples are seeded by SeededDataset); giving
        # it one keeps DataLoader from drawing on the global RNG that the losses use
        self.train_loader = torch.utils.data.DataLoader(
            SeededDataset(train_set), batch_sampler=self.sampler, num_workers=t.num_workers,
            worker_init_fn=WorkerInit(), pin_memory=self.cuda, generator=torch.Generator().manual_seed(t.seed))
        self.val_loader = None
        if val_set is not None and self.main and len(val_set) > 0:
            self.val_loader = torch.utils.data.DataLoader(
                val_set, batch_size=t.batch_size, shuffle=False, num_workers=min(t.num_workers, 1),
                worker_init_fn=WorkerInit(), generator=torch.Generator().manual_seed(t.seed))
        self.schedule = make_schedule(t, self.sampler.batches_per_epoch)
        self.optimizer, self.scheduler = make_optimizer(self.model, t, self.schedule)
        self.amp_dtype = None
        if self.cuda and t.amp:
            self.amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp_dtype == torch.float16)

        # per-rank streams: matching augmentation and the losses' noise differ between ranks
        rank = self.dist.rank
        self.generator = torch.Generator().manual_seed(sample_seed(t.seed, -2, rank))
        seed_everything(sample_seed(t.seed, -3, rank))
        self.step = self.epoch = self.batch_in_epoch = 0
        self.last_saved: Optional[int] = None
        self.last_validated: Optional[int] = None
        self.metrics: Dict[str, float] = {}
        self.early = {"best": None, "best_step": None, "bad": 0, "stopped": False}
        self.resumed_from: Optional[Path] = None
        if resume:
            self._resume()
        if self.step >= self.schedule.freeze_step:
            self.model.freeze_teacher_pose_flow()
        self.ddp = distributed.wrap(self.model, self.dist, self.device)

    # ------------------------------------------------------------------ state
    def trainer_state(self) -> dict:
        mine = {"global": capture_rng(), "matching_aug": self.generator.get_state()}
        per_rank = distributed.all_gather_objects(mine, self.dist)
        return {"version": STATE_VERSION, "step": self.step, "epoch": self.epoch,
                "batch_in_epoch": self.batch_in_epoch, "world_size": self.dist.world_size,
                "optimizer": self.optimizer.state_dict(), "scheduler": self.scheduler.state_dict(),
                "scaler": self.scaler.state_dict(), "rng": per_rank,
                "teacher_frozen": bool(self.model.teacher_frozen), "early_stop": dict(self.early)}

    def _resume(self) -> None:
        ck = run_folder.newest_checkpoint(self.run_dir)
        if ck is None:
            self.log(f"no checkpoint in {self.run_dir}: starting from step 0")
            return
        state = load_trainer_state(ck)
        if not state or state.get("version") != STATE_VERSION:
            raise ValueError(f"{ck}: no usable trainer state (was it written by another dsviz version?)")
        load_state_into(self.model, ck)
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        if state.get("scaler"):
            self.scaler.load_state_dict(state["scaler"])
        self.step, self.epoch, self.batch_in_epoch = state["step"], state["epoch"], state["batch_in_epoch"]
        self.early.update(state.get("early_stop") or {})
        if self.batch_in_epoch >= self.sampler.batches_per_epoch:  # data set changed size
            self.epoch, self.batch_in_epoch = self.epoch + 1, 0
        rngs = state["rng"]
        if len(rngs) != self.dist.world_size:
            warnings.warn(f"{ck} was written by {len(rngs)} process(es), now {self.dist.world_size}: "
                          f"the data order continues but random streams restart", RuntimeWarning)
            self.generator.manual_seed(sample_seed(self.cfg.train.seed, -4 - self.step, self.dist.rank))
        else:
            mine = rngs[self.dist.rank]
            restore_rng(mine["global"])
            self.generator.set_state(mine["matching_aug"])
        self.last_saved = self.step
        self.resumed_from = ck
        self.log(f"resuming from {ck} (step {self.step}, epoch {self.epoch})")

    def checkpoint(self) -> Optional[Path]:
        """Writes RUN_DIR/weights_<step> (rank 0), points `last` at it, prunes old ones."""
        if self.last_saved == self.step:
            return None
        state = self.trainer_state()  # every rank: gathers their RNG states
        self.last_saved = self.step
        if not self.main:
            return None
        folder = save_weights_folder(self.model, self.run_dir / f"weights_{self.step}", self.cfg, state)
        run_folder.point_last(self.run_dir, folder)
        run_folder.prune(self.run_dir, self.cfg.train.keep_checkpoints)
        return folder

    # ------------------------------------------------------------------ steps
    def _to_device(self, batch: dict) -> dict:
        out = {}
        for k, v in batch.items():
            if torch.is_tensor(v):
                v = v.to(self.device, non_blocking=True)
                if self.channels_last and v.dim() == 4:
                    v = v.contiguous(memory_format=torch.channels_last)
            out[k] = v
        return out

    def _maybe_freeze(self) -> None:
        if self.step == self.schedule.freeze_step and not self.model.teacher_frozen:
            self.model.freeze_teacher_pose_flow()
            self.ddp = distributed.wrap(self.model, self.dist, self.device)  # DDP's parameter set is fixed
            self.log(f"step {self.step}: teacher, pose and flow nets frozen")

    def train_step(self, batch: dict):
        """One optimizer step on a (device) batch; returns (outputs, {loss name: float})."""
        t = self.cfg.train
        nxt = self.step + 1
        diag = any(_call(o, "wants_diagnostics", nxt, default=False) for o in self.observers)
        with torch.autocast(device_type=self.device.type, dtype=self.amp_dtype or torch.float32,
                            enabled=self.amp_dtype is not None):
            out = self.ddp(batch, diagnostics=diag, matching_augmentation=t.matching_augmentation,
                           true_pose_warps=t.warp_pose == "ground_truth",
                           generator=self.generator)
        if self.amp_dtype is not None:
            out = _float_outputs(out)
        losses = self.loss_fn(batch, out)
        total = losses["total"]
        self.optimizer.zero_grad(set_to_none=True)
        if not torch.isfinite(total.detach()):
            raise FloatingPointError(f"the loss is {float(total)} at step {nxt} (try a lower --lr)")
        self.scaler.scale(total).backward()
        self.scaler.step(self.optimizer)
        self.scaler.update()
        if not self.model.teacher_frozen:
            if self.cfg.model.adaptive_bins:
                self.model.update_depth_bins(out.mono_depth, t.depth_bin_ema)
        self.scheduler.step()
        names = list(losses)
        values = torch.stack([losses[k].detach().float() for k in names]).cpu().tolist()
        return out, dict(zip(names, values))

    def validate(self) -> Dict[str, float]:
        if self.last_validated == self.step:
            return self.metrics
        self.last_validated = self.step
        if not self.main or self.val_loader is None:
            return {}
        self.metrics = validate(self.model, self.loss_fn, self.val_loader, self.device,
                                self.cfg.train.val_batches, self._to_device, self.cfg.train.val_diagnostics)
        if self.metrics:
            finite = {k: (v if v == v and abs(v) != float("inf") else None) for k, v in self.metrics.items()}
            run_folder.append_jsonl(self.run_dir / run_folder.VALIDATION, {"step": self.step, "epoch": self.epoch, "metrics": finite})
            self._track_convergence()
            for o in self.observers:
                _call(o, "on_validation", self.step, self.epoch, dict(self.metrics))
        return self.metrics

    def _track_convergence(self) -> None:
        """Early stopping on the validation metric (rank 0): RUN_DIR/best follows the best weights."""
        t = self.cfg.train
        if not t.early_stop_patience:
            return
        v = self.metrics.get(t.early_stop_metric)
        if v is None or v != v:
            return
        e = self.early
        if e["best"] is None or v < e["best"] * (1 - t.early_stop_min_delta):
            e.update(best=float(v), best_step=self.step, bad=0)
            save_weights_folder(self.model, self.run_dir / "best", self.cfg)
        else:
            e["bad"] += 1
            if e["bad"] >= t.early_stop_patience:
                e["stopped"] = True
                self.log(f"converged: {t.early_stop_metric} {e['best']:.4f} at step {e['best_step']}, no better "
                         f"by {t.early_stop_min_delta:.0%} in {e['bad']} validations since (RUN_DIR/best)")

    def _share_stop(self) -> None:
        """Rank 0 alone validates: every rank must learn that it decided to stop (or none would)."""
        if self.dist.enabled and self.cfg.train.early_stop_patience:
            self.early["stopped"] = bool(distributed.all_gather_objects(self.early["stopped"], self.dist)[0])

    # ------------------------------------------------------------------ loop
    def describe(self) -> str:
        s, t = self.schedule, self.cfg.train
        ddp = f" x {self.dist.world_size} processes" if self.dist.enabled else ""
        return (f"{self.cfg.preset} on {self.cfg.data.dataset}: {self.n_train} samples, batch {t.batch_size}{ddp}, "
                f"{s.batches_per_epoch} steps/epoch, {s.total_steps} steps (~{s.epochs} epochs); freeze at step "
                f"{s.freeze_step}, lr {t.lr:g} x{t.lr_gamma:g} every {s.lr_step_size} steps; {self.device}")

    def fit(self) -> dict:
        """Trains to the end of the schedule; returns {step, epoch, metrics, checkpoint}."""
        t, s = self.cfg.train, self.schedule
        try:
            if self.main:
                self.run_dir.mkdir(parents=True, exist_ok=True)
                run_folder.clean_stale(self.run_dir)
                run_folder.write_text_atomic(self.run_dir / run_folder.CONFIG, self.cfg.to_json())
                for log in (run_folder.LOSSES, run_folder.VALIDATION):  # steps after the checkpoint are run (and logged) again
                    run_folder.truncate_jsonl(self.run_dir / log, self.step)
            if self.step >= s.total_steps or self.early["stopped"]:
                self.log(f"{self.run_dir}: already trained for {self.step} steps (budget {s.total_steps}"
                         + (", converged)" if self.early["stopped"] else ")"))
                return self.summary()
            self.model.train()
            last_t, rate = time.perf_counter(), None
            while self.step < s.total_steps:
                self.sampler.set_epoch(self.epoch, self.batch_in_epoch)
                for batch in self.train_loader:
                    self._maybe_freeze()
                    batch = self._to_device(batch)
                    out, losses = self.train_step(batch)
                    self.step += 1
                    self.batch_in_epoch += 1
                    now = time.perf_counter()
                    dt, last_t = max(now - last_t, 1e-9), now
                    rate = 1.0 / dt if rate is None else 0.9 * rate + 0.1 / dt
                    self._after_step(batch, out, losses, rate)
                    del out
                    end_of_epoch = self.batch_in_epoch >= s.batches_per_epoch
                    if t.val_every and self.step % t.val_every == 0:
                        self.validate()
                        self._share_stop()
                    if self.early["stopped"]:
                        break
                    if t.checkpoint_every and self.step % t.checkpoint_every == 0 and not end_of_epoch:
                        self.checkpoint()
                    if self.step >= s.total_steps:
                        break
                if self.early["stopped"]:
                    break
                if self.batch_in_epoch >= s.batches_per_epoch:
                    self.epoch, self.batch_in_epoch = self.epoch + 1, 0
                    if not t.val_every:  # val_every replaces the per-epoch validation
                        self.validate()
                        self._share_stop()
                    self.checkpoint()
            self.validate()
            self.checkpoint()
            return self.summary()
        finally:
            for o in self.observers:
                try:
                    _call(o, "close")
                except Exception as e:  # a viewer failing must not hide the training result
                    warnings.warn(f"observer {type(o).__name__}.close() failed: {e}", RuntimeWarning)

    def _after_step(self, batch, out, losses, rate) -> None:
        if not self.main:
            return
        lr = self.optimizer.param_groups[0]["lr"]
        run_folder.append_jsonl(self.run_dir / run_folder.LOSSES, {"step": self.step, "epoch": self.epoch, "lr": lr,
                                                "time": round(time.time(), 3), "losses": losses})
        if not self.observers:
            return
        info = dict(epoch=self.epoch, lr=lr, it_per_s=rate, min_depth_bin=float(self.model.min_depth_bin),
                    max_depth_bin=float(self.model.max_depth_bin), rank=self.dist.rank,
                    total_steps=self.schedule.total_steps)
        for o in self.observers:
            _call(o, "on_step", self.step, batch, out, losses, info)

    def summary(self) -> dict:
        last = self.run_dir / "last"
        return {"step": self.step, "epoch": self.epoch, "metrics": dict(self.metrics),
                "checkpoint": last.resolve() if last.exists() else None,
                "converged": bool(self.early["stopped"]), "best_step": self.early["best_step"]}

    def close(self) -> None:
        distributed.close(self.dist)


def train(cfg: Config, run_dir, **kwargs) -> dict:
    """Convenience: builds a Trainer, fits, closes the process group."""
    tr = Trainer(cfg, run_dir, **kwargs)
    try:
        return tr.fit()
    finally:
        tr.close()
