"""`dsviz train`: DS-Depth training with a progress bar, checkpoints that survive and optional viewers.

    dsviz train --data synthetic --steps 300 --out runs/tiny            # the tiny preset, CPU minutes
    dsviz train --data kitti --data-path KITTI_RAW --splits-dir SPLITS --out runs/kitti --device cuda
    dsviz train --out runs/tiny --resume                                # continue the newest checkpoint
    torchrun --nproc_per_node 2 --no-python dsviz train ...              # DDP (gloo on CPU, nccl on CUDA)

`--set SECTION.FIELD=VALUE` (repeatable) overrides any Config field, e.g. `--set loss.apm=false`
for the ablations (`dsdepth.config.apply_overrides`: unknown keys and wrong types are refused).
With `--resume` the run's own config.json is used, so the loss curve continues as it would have:
only --steps/--epochs, --num-workers and how the process runs (device, threads, viewers) may
change; any other flag must equal the saved value or the command stops with one line naming it.
"""
from __future__ import annotations

import copy
import json
import sys
import time
import warnings
from pathlib import Path

from dsdepth.sizes import check_size, parse_size

DATA_PRESET = {"synthetic": "tiny", "kitti": "paper-kitti", "cityscapes": "paper-cityscapes"}


def add_arguments(p):
    from dsdepth.config import PRESETS
    from dsviz.commands import WEIGHTS_HELP, add_device_argument

    p.add_argument("--data", choices=("synthetic", "kitti", "cityscapes"),
                   help="training data (default synthetic: rendered on the fly)")
    p.add_argument("--data-path", metavar="DIR", help="data root (synthetic: a `dsviz synth` folder; default: render)")
    p.add_argument("--splits-dir", metavar="DIR", help="folder of split lists (eigen_zhou/, cityscapes_preprocessed/)")
    p.add_argument("--split", help="split name under --splits-dir (default eigen_zhou / cityscapes_preprocessed)")
    p.add_argument("--preset", choices=sorted(PRESETS), help="default: tiny for synthetic, paper-* otherwise")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--steps", type=int, help="training budget in optimizer steps (the schedule scales to it)")
    g.add_argument("--epochs", type=int, help="training budget in epochs")
    p.add_argument("--batch-size", type=int, help="per process (under torchrun the effective batch is N times this)")
    p.add_argument("--size", metavar="WxH", help="network input size, multiples of 32, each side >= 64")
    p.add_argument("--out", metavar="RUN_DIR", help="run folder (default runs/<preset>-<time>)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint of --out")
    add_device_argument(p, "auto")
    p.add_argument("--weights", metavar="DIR", action="append",
                   help=f"start from this: {WEIGHTS_HELP} (it may hold parts the model lacks, e.g. a full "
                        "checkpoint for --fusion static; those are left out); repeated: each further one a "
                        "`dsviz pretrain` run whose stage's modules replace the first one's")
    p.add_argument("--teacher", metavar="DIR",
                   help="with --weights: the single-frame teacher from this weights folder instead (the "
                        "multi-frame net trained against another run's teacher)")
    p.add_argument("--log-every", type=int, help="steps between viewer/snapshot logs")
    p.add_argument("--checkpoint-every", type=int, help="steps between checkpoints (plus one each epoch)")
    p.add_argument("--val-every", type=int, help="steps between validations (default: each epoch end)")
    p.add_argument("--val-batches", type=int, help="validation batches per validation")
    p.add_argument("--num-workers", type=int, help="DataLoader worker processes")
    p.add_argument("--threads", type=int, help="torch CPU threads per process (on a busy CPU fewer can be faster)")
    p.add_argument("--seed", type=int, help="seed of the initial weights, the sampling order and the synthetic scenes")
    p.add_argument("--lr", type=float, help="Adam learning rate (default: the preset's)")
    p.add_argument("--fusion", choices=("static", "dynamic", "complementary", "concatenate", "both"),
                   help="cost-volume fusion (ablation)")
    p.add_argument("--pretrained", action="store_true", help="ImageNet ResNet weights from the local torchvision cache")
    p.add_argument("--synthetic-sequences", type=int, help="synthetic training sequences")
    p.add_argument("--synthetic-frames", type=int, help="frames per synthetic sequence")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a Config field, e.g. loss.apm=false, train.keep_checkpoints=5")
    p.add_argument("--no-snapshots", action="store_true", help="do not write diagnostics snapshots for the viewers")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (one line per --log-every steps)")
    from dsviz.rerun.args import add_rerun_arguments
    add_rerun_arguments(p)
    p.add_argument("--log-viser", action="store_true", help="show training in a Viser point-cloud browser")
    p.add_argument("--viser-port", type=int, default=8080, help="port of --log-viser's browser (default 8080)")


# ---------------------------------------------------------------------------- config

NETWORK_MULTIPLE, NETWORK_MIN = 32, 64  # the encoders downsample 32x
WHY_32 = "the encoders downsample 32x"


def _size(text):
    return parse_size(text, NETWORK_MULTIPLE, NETWORK_MIN, "--size", WHY_32)


def check_model_size(m):
    check_size(m.width, m.height, NETWORK_MULTIPLE, NETWORK_MIN, "network size", WHY_32)


# flag -> the Config fields it sets (dotted); a flag not given (None, or False for a switch) sets nothing
FLAG_FIELDS = {
    "data": ("data.dataset",), "data_path": ("data.path",), "splits_dir": ("data.splits_dir",),
    "split": ("data.split",), "batch_size": ("train.batch_size",), "checkpoint_every": ("train.checkpoint_every",),
    "val_every": ("train.val_every",), "val_batches": ("train.val_batches",), "lr": ("train.lr",),
    "log_every": ("train.log_every",), "seed": ("train.seed", "data.seed"), "fusion": ("model.fusion",),
    "synthetic_sequences": ("data.synthetic_sequences",), "synthetic_frames": ("data.synthetic_frames",),
    "pretrained": ("model.pretrained",), "size": ("model.width", "model.height"),
}
# what a resumed run may change: the budget and how this process runs (not what it computes)
RESUME_MAY_CHANGE = "--steps, --epochs, --num-workers, --device, --threads and the viewer flags"


def _get(cfg, key):
    for name in key.split("."):
        cfg = getattr(cfg, name)
    return cfg


def _set(cfg, key, value):
    *path, name = key.split(".")
    for part in path:
        cfg = getattr(cfg, part)
    setattr(cfg, name, value)


def _flag_values(args):
    """(flag, {field: value}) for every Config-setting flag the user gave (None = not given)."""
    for flag, keys in FLAG_FIELDS.items():
        v = getattr(args, flag, None)
        if v is None or v is False:
            continue
        yield flag, dict(zip(keys, _size(v) if flag == "size" else (v,) * len(keys)))


def _option(flag: str) -> str:
    return "--" + flag.replace("_", "-")


def check_resume_flags(args, cfg, saved: Path, run_dir: Path):
    """Refuses (one line, naming the flag) a flag that would change the resumed run's config.json;
    one that equals the saved value is accepted."""
    from dsdepth.training import run_dir as run_folder
    from dsdepth.config import apply_overrides, parse_override
    from dsviz.cli import UserError

    def refuse(what, key, value):
        raise UserError(f"--resume: {what} differs from {saved} ({key} = {json.dumps(value)}); a resumed run keeps "
                        f"its config, only {RESUME_MAY_CHANGE} may change (or choose another --out)")

    if args.preset and args.preset != cfg.preset:
        refuse(f"--preset {args.preset}", "preset", cfg.preset)
    for flag, values in _flag_values(args):
        for key, v in values.items():
            if _get(cfg, key) != v:
                refuse(f"{_option(flag)} {getattr(args, flag)}", key, _get(cfg, key))
    last = {parse_override(item)[0]: item for item in args.overrides}  # a later --set of a key overrides an earlier
    for key, item in last.items():
        probe = apply_overrides(copy.deepcopy(cfg), [item])
        if _get(probe, key) != _get(cfg, key):
            refuse(f"--set {item}", key, _get(cfg, key))
    if args.weights and run_folder.newest_checkpoint(run_dir):
        raise UserError(f"--resume: --weights {' '.join(args.weights)} would be ignored, {run_dir} continues from its own "
                        f"checkpoint {run_folder.newest_checkpoint(run_dir).name}; drop --weights (it starts a new run)")


def build_config(args, run_dir: Path):
    """The resolved Config: the run's config.json when resuming (flags that would change it are
    refused), else preset + flags + `--set` overrides."""
    from dsdepth.config import Config, apply_overrides, get_preset

    saved = run_dir / "config.json"
    if args.resume and saved.is_file():
        try:
            cfg = Config.from_dict(json.loads(saved.read_text()))
        except (ValueError, TypeError) as e:
            raise ValueError(f"{saved}: not a dsviz config ({e})") from None
        check_resume_flags(args, cfg, saved, run_dir)
        cfg.train.steps = args.steps if args.steps is not None else cfg.train.steps
        if args.epochs is not None:
            cfg.train.epochs, cfg.train.steps = args.epochs, None
        if args.num_workers is not None:
            cfg.train.num_workers = args.num_workers
        return cfg
    cfg = get_preset(args.preset or DATA_PRESET[args.data or "synthetic"])
    cfg.data.dataset = args.data or "synthetic"
    cfg.data.split = args.split or cfg.data.split
    if args.steps is not None:
        cfg.train.steps = args.steps
    if args.epochs is not None:
        cfg.train.epochs, cfg.train.steps = args.epochs, None
    if args.num_workers is not None:
        cfg.train.num_workers = args.num_workers
    for _, values in _flag_values(args):
        for key, v in values.items():
            _set(cfg, key, v)
    apply_overrides(cfg, args.overrides)  # ConfigError (a ValueError) names the key
    check_model_size(cfg.model)
    return cfg


# ---------------------------------------------------------------------------- console

class ConsoleObserver:
    """The progress bar (loss, it/s, ETA) and one summary line per validation."""

    def __init__(self, total: int, initial: int, every: int, bar: bool = True):
        from tqdm import tqdm

        self.every = max(1, every)
        self.bar = tqdm(total=total, initial=initial, unit="step", dynamic_ncols=True, mininterval=1.0,
                        file=sys.stderr, disable=not bar)
        self.plain = not bar
        self.t0, self.start = time.perf_counter(), initial

    def write(self, msg: str) -> None:
        from tqdm import tqdm

        tqdm.write(msg, file=sys.stderr if not self.plain else sys.stdout)

    def on_step(self, step, batch, outputs, losses, info):
        self.bar.update(1)
        self.bar.set_postfix(loss=f"{losses['total']:.4f}", ep=info["epoch"], lr=f"{info['lr']:.1e}", refresh=False)
        if self.plain and step % self.every == 0:
            rate = (step - self.start) / max(time.perf_counter() - self.t0, 1e-9)
            eta = (info.get("total_steps", step) - step) / max(rate, 1e-9)
            print(f"step {step}: loss {losses['total']:.4f}  {rate:.2f} it/s  ETA {eta / 60:.1f} min", flush=True)

    def on_validation(self, step, epoch, metrics):
        self.write(format_validation(step, epoch, metrics))

    def close(self):
        self.bar.close()


def format_validation(step, epoch, m) -> str:
    s = f"val @ step {step} (epoch {epoch}): loss {m.get('loss', float('nan')):.4f}"
    if "abs_rel" in m:
        teacher = m.get("teacher_abs_rel_ms", float("nan"))
        s += (f" | median-scaled AbsRel {m['abs_rel_ms']:.3f} (teacher {teacher:.3f}) d<1.25 {m['a1_ms']:.3f}"
              f" | unscaled AbsRel {m['abs_rel']:.3f}, scale x{m.get('scale_ratio', float('nan')):.1f}")
    return s


def _one_line_warnings():
    warnings.formatwarning = lambda message, category, filename, lineno, line=None: \
        f"dsviz train: warning: {message}\n"


# ---------------------------------------------------------------------------- run

def make_observers(args, run_dir):
    """The viewers asked for, exactly as the team agreed (each import only when its flag is used)."""
    from dsviz.cli import UserError
    from dsviz.rerun.args import rerun_requested

    every = args.log_every
    observers = []
    if not args.no_snapshots:
        try:
            from dsviz.snapshots import SnapshotObserver          # always: diagnostics snapshots for the viewers
        except ImportError as e:
            warnings.warn(f"no diagnostics snapshots ({e})", RuntimeWarning)
        else:
            observers.append(SnapshotObserver(run_dir, every=every))
    if rerun_requested(args):
        try:
            from dsviz.rerun.args import observer_from_args
        except ImportError as e:
            raise UserError(f"--log-rerun needs dsviz.rerun ({e})") from None
        observers.append(observer_from_args(args, run_dir, every=every))
    if args.log_viser:
        try:
            from dsviz.viser.live import ViserObserver
        except ImportError as e:
            raise UserError(f"--log-viser needs dsviz.viser ({e})") from None
        observers.append(ViserObserver.serve(getattr(args, "viser_host", None) or "127.0.0.1", args.viser_port,
                                             out_dir=run_dir, every=every))
    return [o for o in observers if o is not None]  # from_args may decline (no sink)


def _short(e: BaseException) -> str:
    """A DataLoader worker's error arrives with the worker's traceback inside the message."""
    text = str(e)
    if "Traceback" in text:
        lines = [ln for ln in text.strip().splitlines() if ln.strip()]
        return lines[-1].strip()
    return text.splitlines()[0] if text else type(e).__name__


def default_run_dir(cfg) -> Path:
    return Path("runs") / f"{cfg.preset}-{time.strftime('%Y%m%d-%H%M%S')}"


def run(args) -> int:
    import torch

    from dsdepth.training import distributed
    from dsdepth.training import run_dir as run_folder
    from dsdepth.training.trainer import Trainer
    from dsviz.cli import UserError

    _one_line_warnings()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.resume and not args.out:
        raise UserError("--resume needs --out RUN_DIR (the run folder to continue)")
    if args.teacher and not args.weights:
        raise UserError("--teacher needs --weights: it replaces the teacher of the weights the run starts from")
    run_dir = Path(args.out) if args.out else None
    cfg = build_config(args, run_dir or Path("."))
    run_dir = run_dir or default_run_dir(cfg)
    if run_dir.exists() and not run_dir.is_dir():
        raise UserError(f"--out {run_dir} exists and is not a folder")
    if not args.resume and run_folder.checkpoints(run_dir):
        raise UserError(f"{run_dir} already holds checkpoints: pass --resume to continue it, or choose another --out")
    if args.log_every is None:
        args.log_every = cfg.train.log_every
    device = args.device
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    main = distributed.env_rank() == 0
    if not main:
        warnings.simplefilter("ignore")  # rank 0 speaks for the job

    console = ConsoleObserver(1, 0, args.log_every, bar=False)  # replaced once the schedule is known
    try:
        trainer = Trainer(cfg, run_dir, device=device, weights=args.weights, resume=args.resume, teacher=args.teacher,
                          log=lambda m: print(m, flush=True))
    except FloatingPointError as e:
        raise UserError(str(e)) from None
    try:
        if main:
            print(f"training {trainer.describe()}", flush=True)
            print(f"run folder: {run_dir}", flush=True)
        done = trainer.step >= trainer.schedule.total_steps
        if main and not done:
            console = ConsoleObserver(trainer.schedule.total_steps, trainer.step, args.log_every,
                                      bar=not args.no_progress and sys.stderr.isatty())
            trainer.log = console.write
            trainer.observers = [console] + make_observers(args, run_dir)
        try:
            summary = trainer.fit()
        except (FloatingPointError, RuntimeError) as e:
            if "DataLoader worker" in str(e) or isinstance(e, FloatingPointError):
                raise UserError(_short(e)) from None
            raise
        except (ValueError, FileNotFoundError) as e:
            raise type(e)(_short(e)) from None
    finally:
        trainer.close()
    if main:
        m = summary["metrics"]
        line = f"done: step {summary['step']}, checkpoint {run_dir / 'last'}"
        if "abs_rel" in m:
            line += f", validation median-scaled AbsRel {m['abs_rel_ms']:.3f} (unscaled {m['abs_rel']:.3f})"
        print(line, flush=True)
    return 0
