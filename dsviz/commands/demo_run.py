"""`dsviz demo-run` (what `make demo` runs): trains the tiny preset on the synthetic driving scenes for
a small CPU budget into runs/demo, streaming to a Rerun recording, then says what to open next.

By default it continues from the shipped checkpoint (assets/demo_weights), so the recording shows
cost volumes, flows and masks of a model that has learnt something; `--from-scratch` starts from
random weights instead (a few minutes of CPU then shows an untrained model). Without the shipped
checkpoint (an install that lost its package data) it stops with one line instead of training from
random weights unasked.

From the shipped checkpoint the run continues the checkpoint's own last stage: its loss and the parts of
its schedule that say what learns and how fast (`CARRIED_TRAIN`: the rate, the freezes), read from its
dsviz_config.json where they differ from the tiny preset's, and its frame size (`CARRIED_MODEL`), so 100
steps go on with what the checkpoint was last trained with instead of unsettling it (at the preset's rate,
3e-4 with the pose net learning, the pose net's test length error went from 2.1% to 5.0%). The steps keep the
schedule's shape (`dsdepth.training.optim.make_schedule`, 14 schedule epochs squeezed into the budget): the learning rate
decays x0.1 at step 79 (epoch 11 of 14) and the teacher (with the pose and flow nets) freezes at step 86
(epoch 12), or from step 0 where the checkpoint's freeze epoch is 0; `--steps N` moves both in proportion.

It always resumes: a second `make demo` continues an interrupted run, or finishes at once when the
budget is spent (`--steps` larger than before extends it). It resumes only a run of the same start
(OUT/demo_start.json: the shipped checkpoint's fingerprint, or "scratch"): after the shipped checkpoint
changed (a new version) or with `--from-scratch` switched, the old run is moved aside to OUT.old-<step>
(kept, not deleted) and the demo starts afresh, so it never shows an older model as the shipped one.
"""
from __future__ import annotations

import importlib.util
import shlex
import time
from pathlib import Path

DEMO_STEPS = 100
# the schedule fields a continued demo takes from the shipped checkpoint's config: what learns, and how fast
CARRIED_TRAIN = ("lr", "freeze_teacher_epoch", "freeze_pose_net", "freeze_flow_net", "freeze_matching_features")
# ... and the size it was trained at (the shipped checkpoint is the tiny network at 512x192; the preset's 256x96
# keeps `dsviz train --preset tiny` fast), so the demo's scenes are rendered at the checkpoint's own size, and its
# flow net's block match (`model.flow_block_match`: the shipped one has it since session 33, the preset not) and
# whether its gates read the match (`model.flow_match_gate`)
CARRIED_MODEL = ("width", "height", "flow_block_match", "flow_match_gate")


def add_arguments(p):
    from dsviz.commands import add_device_argument

    p.add_argument("--out", default="runs/demo", help="run folder (default runs/demo)")
    p.add_argument("--steps", type=int, default=DEMO_STEPS, help=f"training budget (default {DEMO_STEPS})")
    add_device_argument(p)
    p.add_argument("--num-workers", type=int, default=1, help="data workers (rendering overlaps training)")
    p.add_argument("--threads", type=int, help="torch CPU threads")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--no-rerun", action="store_true", help="do not write the Rerun recording")
    g.add_argument("--rerun-spawn", action="store_true", help="stream to a native Rerun viewer started now "
                   "(instead of OUT/recording.rrd)")
    g.add_argument("--rerun-connect", metavar="URL", help="stream to a running Rerun viewer/server "
                   "(rerun+http://127.0.0.1:9876/proxy) instead of OUT/recording.rrd")
    p.add_argument("--from-scratch", action="store_true",
                   help="random initial weights instead of the shipped checkpoint (assets/demo_weights)")


def _dsviz_command() -> str:
    """`dsviz` as the README calls it after `make` (.venv/bin/dsviz: the one next to this Python)."""
    import os
    import sys

    local = Path(sys.executable).parent / "dsviz"
    if not local.exists():
        return "dsviz"
    rel = os.path.relpath(local)
    return str(local) if rel.startswith("..") else rel


def start_id(from_scratch: bool) -> str:
    """What a demo run starts from: "scratch", or "demo:<sha256 of the shipped checkpoint's files>"."""
    import hashlib

    if from_scratch:
        return "scratch"
    from dsdepth.predictor import demo_weights

    h = hashlib.sha256()
    for f in sorted(demo_weights().iterdir()):
        if f.suffix in (".pth", ".json"):
            h.update(f.name.encode() + b"\0" + f.read_bytes())
    return "demo:" + h.hexdigest()[:16]


def set_aside_other_start(out: Path, start: str):
    """If OUT holds checkpoints of another start than `start` (or of an unrecorded one), move OUT to
    OUT.old-<its step> and return that path; else None. Writes OUT/demo_start.json for a fresh run."""
    import json

    from dsdepth.checkpoint import step_of
    from dsdepth.training import run_dir as run_folder

    marker = out / "demo_start.json"
    newest = run_folder.newest_checkpoint(out) if out.is_dir() else None
    moved = None
    if newest is not None:
        try:
            recorded = json.loads(marker.read_text()).get("start")
        except (OSError, ValueError, AttributeError):
            recorded = None
        if recorded == start:
            return None
        base, n = f"{out.name}.old-{step_of(newest)}", 1
        moved = out.with_name(base)
        while moved.exists():  # an earlier set-aside run of that step stays too
            n += 1
            moved = out.with_name(f"{base}-{n}")
        out.rename(moved)
    out.mkdir(parents=True, exist_ok=True)
    marker.write_text(json.dumps({"start": start}))  # a run without checkpoints yet starts from `start` now
    return moved


def _rerun_available() -> bool:
    try:
        return importlib.util.find_spec("dsviz.rerun.observer") is not None and importlib.util.find_spec("rerun") is not None
    except (ImportError, ValueError):
        return False


def run(args) -> int:
    from dsviz.cli import build_parser
    from dsviz.commands import train

    out = Path(args.out)
    try:
        moved = set_aside_other_start(out, start_id(args.from_scratch))
    except FileNotFoundError:
        moved = None  # no shipped checkpoint: the check below says so in one line
    if moved is not None:
        print(f"note: {out} was trained from another start (an older shipped checkpoint, or --from-scratch "
              f"switched): moved it to {moved}; starting afresh", flush=True)
    argv = ["train", "--data", "synthetic", "--preset", "tiny", "--steps", str(args.steps), "--out", str(out),
            "--resume", "--device", args.device, "--num-workers", str(args.num_workers),
            "--checkpoint-every", "50", "--val-every", "50"]
    if args.threads:
        argv += ["--threads", str(args.threads)]
    if not args.from_scratch:
        # continue with the loss and the schedule's freezes and rate the checkpoint was trained with (its
        # dsviz_config.json), where they differ from the tiny preset's: the demo goes on with its last stage
        import json

        from dataclasses import asdict

        from dsdepth.config import get_preset
        from dsdepth.predictor import demo_weights
        from dsviz.cli import UserError

        try:
            weights = demo_weights()
        except FileNotFoundError as e:  # never fall back to random weights silently
            raise UserError(f"{e}; or pass --from-scratch to train from random weights") from None
        saved = json.loads((weights / "dsviz_config.json").read_text())
        trained = saved.get("loss", {})
        tiny = get_preset("tiny")
        preset = asdict(tiny.loss)
        from dsdepth.training import run_dir as run_folder

        if not run_folder.newest_checkpoint(out):  # a resumed demo continues its own checkpoint
            argv += ["--weights", "demo"]
        for k, v in trained.items():
            if k in preset and preset[k] != v:
                argv += ["--set", f"loss.{k}={json.dumps(v)}"]
        for part, keys in (("train", CARRIED_TRAIN), ("model", CARRIED_MODEL)):
            default = asdict(getattr(tiny, part))
            for k in keys:
                v = saved.get(part, {}).get(k, default[k])
                if v != default[k]:
                    argv += ["--set", f"{part}.{k}={json.dumps(v)}"]
    rerun = not args.no_rerun and _rerun_available()
    if rerun and args.rerun_connect:
        argv += ["--rerun-connect", args.rerun_connect]
    elif rerun and args.rerun_spawn:
        argv += ["--rerun-spawn"]
    elif rerun:
        argv += ["--log-rerun"]
    elif not args.no_rerun:
        print("note: dsviz.rerun / rerun-sdk not importable: training without the Rerun recording")
    print("dsviz " + " ".join(shlex.quote(a) for a in argv), flush=True)
    t0 = time.perf_counter()
    rc = train.run(build_parser().parse_args(argv))
    dt = time.perf_counter() - t0
    if rc:
        return rc
    print(f"\ndemo run finished in {dt / 60:.1f} min. Next:")
    if (out / "recording.rrd").exists():
        parts = sorted(out.glob("recording*.rrd"))  # a resumed demo adds recording.partN.rrd (one recording)
        rrd = parts[0] if len(parts) == 1 else f"{out}/recording*.rrd"
        try:
            from dsviz.rerun.sinks import rerun_command
            cmd = rerun_command()
        except ImportError:
            cmd = "rerun"
        print(f"  {cmd} {rrd}                          # the training recording (losses, cost volumes, depth)")
    dsviz = _dsviz_command()
    print(f"  {dsviz} view --run {out}                    # point clouds of the training snapshots in Viser")
    print(f"  {dsviz} demo --weights {out / 'last'}          # the Gradio page with the model you just trained")
    return 0
