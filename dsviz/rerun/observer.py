"""Streams Diagnostics to Rerun: `RerunObserver` for `dsviz train`, `log_prediction` for `dsviz infer`
and the Gradio page. Both log each sample with `dsviz.rerun.entities.log_sample`.

Timelines: `step` and `epoch` (training), `frame` (inference). All Rerun calls of training run on
one worker thread: the training thread only queues references to tensors it has finished with
(the worker slices them into samples on the CPU and renders), and a viewer that is absent or
closes, or a disk that fills, turns logging off with one warning instead of stopping training.
"""
from __future__ import annotations

import collections
import logging
import shutil
import threading
from pathlib import Path
from typing import Dict, Optional

from dsviz import products
from dsviz.rerun.entities import log_sample, log_scalars, log_static
from dsviz.rerun.sinks import Sink, open_recording, rerun_command, run_recording

log = logging.getLogger("dsviz.rerun")


class RerunObserver:
    """Trainer observer (see `dsdepth.training.trainer`): `wants_diagnostics(step)`, `on_step(...)`,
    `on_validation(...)`, `close()`. Logs scalars every step and the diagnostics of the first
    `num_samples` samples every `every` steps, all on one worker thread.

    The queue is bounded: at most `max_pending` diagnostics batches wait (a full queue drops the
    oldest one), scalars up to 4096 entries. Any error in the worker (sink gone, disk full, bad
    data) logs one warning and turns logging off; training never sees it.
    """

    def __init__(self, sink: Sink, every: int = 50, num_samples: int = 2, has_gt: bool = True,
                 max_pending: int = 2, min_free_bytes: int = 64 << 20, announce: bool = True,
                 recording_id: Optional[str] = None, fused_activation: bool = True):
        self.recording_id, self.fused_activation = recording_id, fused_activation
        self.sink, self.every, self.num_samples = sink, max(1, int(every)), max(1, int(num_samples))
        self.has_gt, self.max_pending, self.min_free_bytes = has_gt, max(1, max_pending), min_free_bytes
        self.enabled, self.warned, self.dropped, self.logged_steps = True, False, 0, 0
        self._jobs = collections.deque()
        self._heavy = 0
        self._cv = threading.Condition()
        self._closing = False
        self._rec = None
        self._volume_every = None
        if announce and sink.kind == "save":
            target = Path(sink.target)
            opens = str(target)
            if recording_id is not None and target.name != "recording.rrd":  # a resumed run's part
                opens = f"{target.parent}/recording*.rrd"
            print(f"Rerun: recording to {sink.target}; open it with: {rerun_command()} {opens}", flush=True)
        self._thread = threading.Thread(target=self._run, name="dsviz-rerun", daemon=True)
        self._thread.start()

    @classmethod
    def for_run(cls, run_dir, sink: Optional[Sink] = None, **kw) -> "RerunObserver":
        """The observer of a training run: into `sink`, or (None) the run's own recording,
        RUN_DIR/recording.rrd (a resumed run RUN_DIR/recording.partN.rrd, the same recording:
        see `run_recording`)."""
        if sink is None:
            path, rid = run_recording(run_dir)
            sink = Sink("save", str(path))
            kw.setdefault("recording_id", rid)
        return cls(sink, **kw)

    # -- the trainer's side (cheap: no copies, no Rerun calls)
    def wants_diagnostics(self, step: int) -> bool:
        """Every `every` steps, and the first step (so a short run shows something at once)."""
        return self.enabled and (step % self.every == 0 or step == 1)

    def on_step(self, step: int, batch, outputs, losses: Dict[str, float], info: Dict) -> None:
        if not self.enabled or info.get("rank", 0) != 0:
            return
        scalars = {f"loss/{k}": v for k, v in losses.items()}
        scalars.update(lr=info.get("lr"), it_per_s=info.get("it_per_s"),
                       **{f"depth_bins/{k}": info.get(k) for k in ("min_depth_bin", "max_depth_bin")})
        self._put(("scalars", step, info.get("epoch", 0), "train", scalars), heavy=False)
        diag = getattr(outputs, "diagnostics", None)
        if diag is not None and (step % self.every == 0 or step == 1):
            # the first samples matching augmentation left alone (an augmented one's volume was not
            # matched against the source frame it would be shown beside); none: nothing this step
            idx = products.matched_samples(outputs, diag.batch_size)[:self.num_samples]
            if idx:
                self._put(("diagnostics", step, info.get("epoch", 0), diag, idx), heavy=True)

    def on_validation(self, step: int, epoch: int, metrics: Dict[str, float]) -> None:
        """Every number as a scalar under `val/`: the diagnostic ones (`diag/<what>/<metric>/<region>`)
        form the one tree `val/diag/...`; NaN (an empty region) and None are skipped."""
        if self.enabled:
            self._put(("scalars", step, epoch, "val", dict(metrics)), heavy=False)

    def close(self, timeout: float = 60.0) -> None:
        """Logs what is queued (up to `timeout` s), flushes and closes the sink."""
        with self._cv:
            self._closing = True
            self._cv.notify_all()
        self._thread.join(timeout)
        if self._thread.is_alive():
            self._warn(f"gave up waiting {timeout:.0f} s for the last Rerun logs")
        elif self.sink.kind == "save" and self.enabled and Path(self.sink.target).exists():
            mb = Path(self.sink.target).stat().st_size / 1e6
            print(f"Rerun: {self.logged_steps} logged steps, {mb:.1f} MB in {self.sink.target}", flush=True)

    # -- the worker's side
    def _put(self, job, heavy: bool) -> None:
        with self._cv:
            if heavy:
                if self._heavy >= self.max_pending:  # drop the oldest diagnostics batch
                    for j, old in enumerate(self._jobs):
                        if old[0] == "diagnostics":
                            del self._jobs[j]
                            break
                    self._heavy -= 1
                    self.dropped += 1
                self._heavy += 1
            elif len(self._jobs) >= 4096:
                self._jobs.popleft()
                self.dropped += 1
            self._jobs.append(job)
            self._cv.notify()

    def _warn(self, reason: str) -> None:
        if not self.warned:
            self.warned = True
            log.warning(f"warning: Rerun logging is off from now on ({self.sink.describe()}): {reason}; training goes on")

    def _disable(self, reason: str) -> None:
        self._warn(reason)
        self.enabled = False
        with self._cv:
            self._jobs.clear()
            self._heavy = 0

    def _run(self) -> None:
        try:
            from dsviz.rerun.blueprint import default_blueprint

            self._rec = open_recording(self.sink, default_blueprint(self.num_samples, self.has_gt,
                                                                 fused_activation=self.fused_activation),
                                       recording_id=self.recording_id)
            log_static(self._rec, self.num_samples, validation_diagnostics=self.has_gt)
        except Exception as e:  # noqa: BLE001 -- any failure of the sink turns logging off, never training
            self._disable(str(e).splitlines()[0] if str(e) else type(e).__name__)
        while True:
            with self._cv:
                while not self._jobs and not self._closing:
                    self._cv.wait()
                if not self._jobs:
                    break
                job = self._jobs.popleft()
                if job[0] == "diagnostics":
                    self._heavy -= 1
            if not self.enabled:
                continue
            try:
                self._do(job)
            except Exception as e:  # noqa: BLE001
                self._disable(f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
        if self._rec is not None:
            try:
                if self.enabled:
                    self._rec.flush(timeout_sec=30.0)
                self._rec.disconnect()
            except Exception as e:  # noqa: BLE001
                self._disable(str(e).splitlines()[0])

    def _do(self, job) -> None:
        kind, step, epoch = job[:3]
        rec = self._rec
        rec.set_time("step", sequence=int(step))
        rec.set_time("epoch", sequence=int(epoch))
        if kind == "scalars":
            log_scalars(rec, job[3], job[4])
            return
        diag, idx = job[3], job[4]
        if self.sink.kind == "save":
            free = shutil.disk_usage(Path(self.sink.target).resolve().parent).free
            if free < self.min_free_bytes:
                raise OSError(f"only {free / 1e6:.0f} MB left on the disk of {self.sink.target}")
        if self._volume_every is None:  # full tensors every log while small, else every 10th log
            D, h, w = diag.cost_static.shape[1:]
            self._volume_every = 1 if D * h * w <= (1 << 17) else 10
        volumes = self.logged_steps % self._volume_every == 0
        for slot, i in enumerate(idx):
            log_sample(rec, products.sample_of(diag, i), prefix=f"s{slot}", cost_volumes=volumes)
        self.logged_steps += 1
        if self.sink.kind != "save":
            rec.flush(timeout_sec=10.0)  # raises once the viewer has been unreachable for a while


# ----------------------------------------------------------------------------- inference
def log_prediction(pred, sink: Sink, rec=None, frame: int = 0) -> Optional[Path]:
    """Logs a `Prediction` (its first sample) on the `frame` timeline. Without `rec` it opens the
    sink, logs, and closes it. A sink that fails logs one warning and returns None. Returns the
    .rrd path when it saved one."""
    own = rec is None
    diag = pred.diagnostics
    try:
        if own:
            from dsviz.rerun.blueprint import default_blueprint

            rec = open_recording(sink, default_blueprint(1, diag.gt_depth is not None, training=False,
                                                         fused_activation=diag.fused_activation is not None,
                                                         oracle=diag.cost_oracle is not None))
            log_static(rec, 1)
        rec.set_time("frame", sequence=int(frame))
        log_sample(rec, products.sample_of(diag, 0), prefix="s0")
        if own:
            rec.flush(timeout_sec=30.0)
            rec.disconnect()
    except Exception as e:  # noqa: BLE001 -- the depth is already written; Rerun is a bonus
        log.warning(f"warning: Rerun logging failed ({sink.describe()}): {str(e).splitlines()[0] if str(e) else e}")
        return None
    if sink.kind == "save" and own:
        print(f"Rerun: wrote {sink.target}; open it with: {rerun_command()} {sink.target}", flush=True)
        return Path(sink.target)
    return None
