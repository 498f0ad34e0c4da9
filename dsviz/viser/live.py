"""`dsviz train --log-viser`: the browser inside the training process, fed by a trainer observer.

    obs = ViserObserver.serve(host="127.0.0.1", port=8080, out_dir=run_dir, every=N)
    # the trainer: obs.wants_diagnostics(step) -> forward(diagnostics=True); obs.on_step(...); obs.close()

Only rank 0 serves (elsewhere every hook is a no-op). The training thread only copies the first
`samples` samples of the diagnostics to the CPU on logging steps; a worker thread builds the
clouds and hands them to viser (whose own thread talks to the browsers), so the page stays
responsive and training does not wait on it. History lives in the server (viser replays it to
a browser that connects late), at most `keep` steps, thinned evenly like the snapshot folder.
"""
from __future__ import annotations

import os
import queue
import threading
import warnings
from typing import Optional

from dsviz.snapshots import Snapshot, _scalar


class ViserObserver:
    def __init__(self, browser, every: int = 50, samples: int = 2):
        if every < 1:
            raise ValueError(f"--log-every must be >= 1 step, got {every}")
        self.browser, self.every, self.samples = browser, int(every), int(samples)
        self.error: Optional[BaseException] = None
        self._queue: "queue.Queue" = queue.Queue(maxsize=4)
        self._thread = threading.Thread(target=self._work, name="dsviz-viser-live", daemon=True)
        self._thread.start()

    @classmethod
    def serve(cls, host: str = "127.0.0.1", port: int = 8080, out_dir=".", every: int = 50, samples: int = 2,
              keep: int = 50):
        """Starts the browser (rank 0 only; elsewhere an observer that does nothing) on host:port
        (0 = any free port); exports go to out_dir."""
        if int(os.environ.get("RANK", "0")) != 0:
            return _Inactive()
        from dsviz.viser.server import Browser

        browser = Browser(host, int(port), unit="step", keep=keep, out_dir=str(out_dir), title="dsviz train")
        print(f"viser: live point clouds at {browser.url}", flush=True)
        return cls(browser, every, samples)

    # ----------------------------------------------------------------- observer protocol
    def wants_diagnostics(self, step: int) -> bool:
        return step % self.every == 0

    def on_step(self, step, batch, outputs, losses, info) -> None:
        diag = getattr(outputs, "diagnostics", None)
        info = dict(info or {})
        if diag is None or not self.wants_diagnostics(step) or int(info.get("rank", 0)) != 0:
            return
        from dsviz.products import matched_samples
        from dsviz.snapshots import take

        # never a matching-augmented sample: its volume was matched against another frame than the shown source
        idx = matched_samples(outputs, diag.batch_size)[:self.samples]
        if not idx:
            return
        gt_pose = batch.get("gt_pose/-1") if isinstance(batch, dict) else None
        snap = Snapshot(diagnostics=take(diag, idx), step=int(step), epoch=int(info.get("epoch", 0)),
                        losses={k: _scalar(v) for k, v in (losses or {}).items()},
                        info={k: v for k, v in info.items() if isinstance(v, (int, float, str))},
                        gt_pose=None if gt_pose is None else gt_pose.detach().cpu().numpy()[idx],
                        label=f"step {int(step)}")
        self._queue.put(snap)  # bounded: a stalled viewer slows training a little, never fills memory

    def on_validation(self, step, epoch, metrics) -> None:
        # the headline numbers; the diagnostic ones (diag/...) are per frame in the metrics panel
        head = [(k, v) for k, v in (metrics or {}).items() if not k.startswith("diag/") and v is not None]
        text = ", ".join(f"{k} {float(v):.4g}" for k, v in head[:7])
        self._queue.put(("validation", f"validation at step {step} (epoch {epoch}): {text}"))

    def flush(self) -> None:
        self._queue.join()

    def close(self) -> None:
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        self.browser.stop()

    def _work(self) -> None:
        while True:
            job = self._queue.get()
            try:
                if job is None:
                    return
                if isinstance(job, tuple):
                    self.browser.set_note(job[1])
                else:
                    self.browser.add_snapshot(job)
            except Exception as e:  # the viewer must never stop training; warn once
                if self.error is None:
                    warnings.warn(f"viser logging failed: {e}")
                self.error = e
            finally:
                self._queue.task_done()


class _Inactive:
    """Ranks other than 0: every hook does nothing."""

    def wants_diagnostics(self, step):
        return False

    def on_step(self, *a, **k):
        pass

    def on_validation(self, *a, **k):
        pass

    def close(self):
        pass
