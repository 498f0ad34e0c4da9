"""`dsviz pretrain pose|matching|flow`: the supervised stages that stand in for the paper's pretraining
on synthetic data (`dsdepth.training.pretrain`); each writes a run folder the next stage, or
`dsviz train --weights RUN_DIR`, starts from.

    dsviz pretrain pose --out runs/pre-pose --steps 1500
    dsviz pretrain matching --out runs/pre-match --steps 600            # side by side with pose
    dsviz pretrain flow --weights runs/pre-pose --weights runs/pre-match --out runs/pre-flow --steps 800
    dsviz train --weights runs/pre-flow --out runs/tiny
    dsviz pretrain flow --out runs/pre-flow --resume                    # continue after a kill
    dsviz pretrain flow --weights runs/tiny/best --out runs/refit --steps 4800 --set train.flow_pretrain_input=model
"""
from __future__ import annotations

# flow: at 5e-4 the ReLUs before its heads died within 800 steps
STAGE_LR = {"pose": 1e-3, "matching": 1e-3, "flow": 2e-4}
STAGE_STEPS = {"pose": 1500, "matching": 600, "flow": 800}


def add_arguments(p):
    from dsdepth.config import PRESETS
    from dsdepth.training.pretrain import STAGES
    from dsviz.commands import WEIGHTS_HELP, add_device_argument

    p.add_argument("stage", choices=STAGES, help="what to pretrain: the pose net, the matching features "
                   "(layers 0-1) or the residual-flow net")
    p.add_argument("--preset", choices=sorted(PRESETS), default="tiny", help="model and data (default tiny)")
    p.add_argument("--out", metavar="RUN_DIR", required=True, help="run folder of this stage")
    p.add_argument("--steps", type=int, help=f"optimizer steps (default {STAGE_STEPS})")
    p.add_argument("--weights", metavar="DIR", action="append",
                   help=f"start from this: {WEIGHTS_HELP}; repeated: each further one a pretraining run whose "
                        "stage's modules replace the first one's (join stages trained side by side)")
    p.add_argument("--resume", action="store_true", help="continue from the newest checkpoint of --out")
    p.add_argument("--lr", type=float, help=f"Adam learning rate (default {STAGE_LR})")
    p.add_argument("--batch-size", type=int, help="default: the preset's")
    p.add_argument("--threads", type=int, help="torch CPU threads")
    p.add_argument("--seed", type=int, help="seed of the sampling order (the scenes stay the preset's)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a Config field (as dsviz train)")
    add_device_argument(p, "auto")


def run(args) -> int:
    import torch

    from dsdepth.config import apply_overrides, get_preset
    from dsdepth.training.pretrain import pretrain
    from dsdepth.predictor import resolve_weights
    from dsviz.cli import UserError

    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = apply_overrides(get_preset(args.preset), args.overrides)
    if cfg.data.dataset != "synthetic":
        raise UserError(f"pretraining needs the renderer's truth: --preset {args.preset} trains on {cfg.data.dataset}")
    if args.batch_size:
        cfg.train.batch_size = args.batch_size
    if args.seed is not None:
        cfg.train.seed = args.seed
    for w in args.weights or ():
        resolve_weights(w)  # a wrong folder stops here, with its one line
    steps = args.steps or STAGE_STEPS[args.stage]
    if steps < 1:
        raise UserError(f"--steps must be >= 1, got {steps}")
    print(f"pretraining {args.stage} of {cfg.preset} for {steps} steps (batch {cfg.train.batch_size}) -> {args.out}; "
          f"{args.device}", flush=True)
    r = pretrain(cfg, args.stage, args.out, steps, weights=args.weights, resume=args.resume,
                 lr=args.lr or STAGE_LR[args.stage], device=args.device,
                 log=lambda s: print(s, flush=True))
    print(f"done: {args.stage} step {r['step']}, weights {r['folder']}")
    return 0
