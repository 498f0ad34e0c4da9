"""The tiny DS-Depth from scratch to a trained model, as a queue that resumes whatever is unfinished.

Jobs (each a `dsviz` command with `--resume`, one torch thread, at most `--parallel` at a time; a job
starts once the jobs it needs are done; a finished job is skipped):

    pose      dsviz pretrain pose                  (the pose net on the renderer's motion)
    matching  dsviz pretrain matching              (layers 0-1 on the true-motion volume), beside pose
    flow      dsviz pretrain flow --weights matching      (the residual-flow net, on the true pose)
    full      dsviz train --weights flow --weights pose ... the full DS-Depth (both volumes, APM, PD)
    full-refit  dsviz pretrain flow --weights full/best --set train.flow_pretrain_input=model --steps 4800
              (the flow net refit on the trained teacher's and pose net's input: the shipped checkpoint)
    ship-pose, ship-refit, ship-pose-ft, ship-refit-ft, ship-matching, ship-final   (after full-refit, in
              this order: the stages that made the shipped checkpoint out of full-refit; README, `dsviz train`)
              ship-pose     dsviz pretrain pose, 4800 steps on 3000 fresh 3-frame sequences (from scratch)
              ship-refit    dsviz pretrain flow --weights full-refit --weights ship-pose, 1600 steps at 1e-4,
                            on the model's input (that pose net's motion)
              ship-pose-ft  the pose net fine-tuned: 2400 steps at 1e-4 (same data)
              ship-refit-ft the flow net refit once more on its motion (1600 steps at 1e-4)
              ship-matching the matching features trained on: 1200 steps at 3e-4
              ship-final    dsviz train from it, 1000 steps at 1e-4, teacher/pose/flow frozen from step 0
                            (at the consistency weight of then, 0.05)
    ship-teach, ship-refit-more, ship-matching2, ship-final2   (session 14, after ship-final)
              ship-teach       dsviz train from ship-final, 2400 steps at 1e-4, the pose and flow nets frozen
                               (train.freeze_pose_net, freeze_flow_net): the teacher and multi-frame net learn
              ship-refit-more  ship-refit-ft resumed from 1600 to 3200 steps (a copy of its folder, --resume)
              ship-matching2   the matching features 1200 steps more at 3e-4 from ship-teach with that flow net
                               (SHIP_MATCHING2_SETS: the moving-pixel term too)
              ship-final2      the multi-frame fine-tune on them, as ship-final at consistency 0.005 (the
                               preset's then); ship-final2/last was the checkpoint until session 16
    ship-teach2, ship-matching3, ship-final3   (session 15, after ship-final2)
              ship-teach2      ship-teach resumed from 2400 to 3600 steps (a copy of its folder; the rate
                               steps down at epoch 11, step ~3300)
              ship-matching3   as ship-matching2, from ship-teach2 and ship-refit-more
              ship-final3      as ship-final2, from ship-matching3
    ship-final4   (session 16) ship-final2 at the preset's consistency weight, 0.001 (ship-final2 and
              ship-final3 pin session 15's 0.005): ship-final4/last was the shipped checkpoint until session 17
    ship-static4, ship-final4-s1, ship-static4-s1, ..., ship-row1 ... ship-row5   (the ablation on the shipped
              recipe) ship-final4's fine-tune with train.seed=S (ship-final4 itself is seed 0), and the same
              with --fusion static --set model.use_flow_net=false (the ManyDepth row): both from ship-matching2,
              the same teacher, pose net and features, so the rows differ only by the dynamic volume.
              ship-row1 ... ship-row5: the middle rows of Table 5 (as row1..row5 below) on that same start
              and schedule (with --seeds, ship-row4-s1, ...). Not part of the default set; name them with --jobs and --seeds 0,1,2.
    ship-final6-1000x7   (session 17) ship-final4's fine-tune continued for 1000 steps on 1000 training
              sequences of 7 frames (the preset's: 240): the shipped checkpoint of sessions 17-18
    ship-teach5-3000x3, ship-final5-3000x3, ship-final7, ship-final8   (sessions 17-18, the default chain's end)
              the teach run (2400 steps, as ship-teach, from ship-final4) and the fine-tune after it on 3000
              sequences of 3 frames (SCENES), then 2000 steps at 1e-4 and 1000 at 1e-5 on them (LONGER):
              ship-final8/last is the shipped checkpoint (since session 19)
    ship-final6-3000x3, ship-teach5-1000x7, ship-final5-1000x7
              (session 17, not in the default set) ship-final6's stage on 3000 x 3 scenes, and the teach run
              with its fine-tune on 1000 x 7
    ship-final9, ship-final10, ship-final8-noaug; ship-final7b ... ship-final10b, ship-final8b-noaug
              (session 18, LONGER: not in the default set but 7 and 8) the fine-tune continued from ship-final5-3000x3
              (chain "") and from ship-final6-1000x7 (chain "b"): 2000 steps at 1e-4 and 1000 at 1e-5 on
              3000 sequences of 3 frames (7, 8), the same on 6000 (9, 10); -noaug: 1000 steps more from 8
              without matching augmentation; ship-final7-decay, ship-final7b-decay: 1000 steps at 1e-5 on
              3000 x 3 straight from the chain's start
    ship-final9-noaug-decay, ship-hybrid, ship-teach6-mask, ship-final11-mask
              (session 19, teacher_jobs: not in the default set) the 1e-5 step after ship-final8-noaug; ship-final8's
              multi-frame net trained 1000 steps under ship-final6-1000x7's teacher (--teacher); ship-teach5-3000x3
              again with the teacher's motion mask (loss.teacher_motion_mask_px), and 1000 steps at 1e-5 after it
    ship-teach7-decay, ship-teach7-decay-noaug
              (session 21, TEACHER_DECAY: not in the default set) 1000 steps at 1e-5 from ship-final8 and from
              ship-final8-noaug (without augmentation), the teacher training too (pose and flow nets frozen); ship-final8-refit,
              ship-final9-newflow: the flow net refit on ship-final8's own input (1600 steps at 1e-4), then
              ship-final8's 1e-5 step from it
    ship-loss-ARM, ship-loss-ARM-decay   (sessions 23-24, LOSS_ARMS; with --seeds, -sS; not in the default set)
              1000 steps at 1e-4 from ship-final8 on 3000 x 3 scenes with one change to the loss (ctrl: none;
              nossim: L1 alone, loss.ssim_weight=0; ssim50: 0.5; nosmooth: loss.smoothness=0), then 1000 at 1e-5;
              ship-bins-inverse[-decay] (session 24, BIN_ARMS) the same with the depth bins uniform in 1/depth;
              ship-bins-log[-decay] (session 25) with a constant ratio between neighbouring bins;
              ship-size-512x192[-decay] (session 25, SIZE_ARMS) with every frame at 512x192, the same scenes;
              ship-size-512x192-joint[-decay] the same with the teacher, pose and flow nets learning too, and
              ship-size-256x96-joint[-decay] its control at the preset's size
              ship-size-512x192-joint-frozen[-decay], ship-size-256x96-joint-frozen[-decay] (session 26) from
              each -joint arm, the teacher, pose and flow nets frozen again: 1000 steps at 1e-4, then 1000 at 1e-5
    ship-512-pose, ship-512-flow, ship-512-matching, ship-512-teach, ship-512-refit, ship-512-final[-decay]
              (session 26, not in the default set) ship-final8's chain again at 512x192 from its weights: the pose
              and flow nets and the matching features supervised at the new size (1200 / 800 / 1200 steps at 1e-4),
              the teacher learning with pose and flow frozen (1000 steps), the flow net refit on its input (1600),
              then the multi-frame fine-tune on the new features with everything else frozen (1000 at 1e-4, 1000
              at 1e-5), all on 3000 x 3 scenes; ship-512-final-f8feat (session 27) that fine-tune on the refit's own
              features (ship-final8's, frozen since), without ship-512-matching; ship-512-pose-more (session 27) the pose
              stage resumed in a copy of its folder to 3600 steps; ship-512p-teach ... ship-512p-final-decay (session
              28) the teach, refit and fine-tunes again under that pose net (CHAIN512_POSE)
    ship-256-teach, ship-256-refit, ship-256-final, ship-256-final-decay   (session 26) their control at 256x96:
              the same teach, refit and fine-tunes from ship-final8 (whose pose, flow and features are at 256x96)
              ship-256r3-teach ... ship-256r3-final-decay: the same round again from ship-256-final-decay
              ship-256-teach-s1 ... ship-256-final-decay-s1 (session 27): round 2 with train.seed=1
    ship-static5-3000x3, ship-static7, ship-static8; ship-final5-3000x3-s1, ship-final7-s1, ship-final8-s1, ...
              (session 20, the ablation on the shipped chain; with --seeds, per seed; not in the default set)
              ship-final5-3000x3, ship-final7 and ship-final8 from ship-teach5-3000x3 again with train.seed=S, and the
              same three with --fusion static --set model.use_flow_net=false (the ManyDepth row): the same
              teacher, pose net and features, so the rows differ only by the dynamic volume;
              ship-row1-5-3000x3, ship-row1-7, ship-row1-8 ... ship-row5-8 (session 21, seed 0 only) the same chain
              for the middle rows of Table 5 (TABLE5_ROWS' fusion, APM and PD); ship-row5-5-3000x3-apma ...
              ship-row5-8-apma (seed 0) and ship-final5-3000x3-apma ... ship-final8-apma[-sS] (session 23, every
              seed): rows 5 and 6 with the APM in the authors' form (APM_AUTHORS_ROWS)
    ship-static, ship-final2-s1, ship-static-s1, ...   (session 15) the same two rows on ship-final2 (0.005)
    static    the same with --fusion static --set model.use_flow_net=false  (the ManyDepth row)
    (--seeds 0,1,2 gives full/static once per seed: full-s1, static-s1, ...)
    row1..row5 the other rows of Table 5, same start and schedule (ablation_synthetic.py's indices):
              1 dynamic only, 2 complementary, 3 concatenate, 4 both (fusion module, no APM, no PD),
              5 both + APM; with --seeds, once per seed (row4-s1, ...). Not part of the default set.

    .venv/bin/python benchmarks/pipeline_synthetic.py --out runs/pipeline            # all of it
    .venv/bin/python benchmarks/pipeline_synthetic.py --out runs/pipeline --jobs pose,matching,flow,full
    .venv/bin/python benchmarks/pipeline_synthetic.py --out runs/pipeline --status   # what is done
    .venv/bin/python benchmarks/pipeline_synthetic.py --out runs/p512 --size 512x192 --init-weights demo
              # every stage fine-tuned at another frame size from the shipped weights, then full/static

Logs: OUT/<job>.log. Kill it any time; run the same command again to go on. `--set KEY=VALUE`
(repeatable) is passed to the two training jobs (e.g. train.freeze_matching_features=true).
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def job_name(row: int, seed: int) -> str:
    """The folder (and job) of an ablation row (ablation_synthetic.ROWS index) and seed: 0 -> static, 6 -> full,
    1-5 -> rowR; seed s > 0 adds -sS."""
    return {0: "static", 6: "full"}.get(row, f"row{row}") + ("" if seed == 0 else f"-s{seed}")


# the ablations on a shipped recipe's last stage: recipe -> (folders of rows 0 and 6, the --set it pins, has
# the middle rows). final4 is session 16's checkpoint's (the shipped one's start); final2 session 15's, at the consistency weight of then
SHIP_RECIPES = {"final4": ({0: "ship-static4", 6: "ship-final4"}, (), True),
                "final2": ({0: "ship-static", 6: "ship-final2"}, ("--set", "loss.consistency_weight=0.005"), False)}


# session 20: the ablation on the shipped chain's last three stages (CHAIN8, from ship-teach5-3000x3): each
# stage's own command with train.seed, the static row (STATIC_ROW) through all three; recipe -> rows 0 and 6
# (and, since session 21, the middle rows of Table 5, seed 0: ship-row1-8 ... ship-row5-8)
SHIP_CHAIN_RECIPES = {"final8": {0: "ship-static8", 6: "ship-final8", **{r: f"ship-row{r}-8" for r in range(1, 6)}}}
CHAIN8 = ("ship-final5-3000x3", "ship-final7", "ship-final8")
# session 22: rows 1 (the dynamic volume alone) and 4 (both volumes), no APM, no PD, over the seeds too: on
# seed 0 they read 0.151 and 0.155 on whole images, 0.274 and 0.295 on moving objects, against DS-Depth's
# 0.155 and 0.337 (the APM loss costing the objects 0.04): readings to check before they change the recipe
CHAIN8_SEEDED_ROWS = (1, 4)
# session 23: rows 5 and 6 (the fusion module with APM, without and with PD) with the APM in the authors' form
# (the mean of the two views' SSIM terms, docs/FIDELITY.md row 9) instead of the paper's max: the paper's form
# cost the moving objects 0.04. Row 6 over every seed, row 5 seed 0; folders ship-final8-apma[-sS], ship-row5-8-apma
APM_AUTHORS_ROWS = {5: 0, 6: None}  # row -> the only seed it runs (None: every seed)
APM_AUTHORS = ("--set", "loss.apm_form=authors")
# the same table with those two rows in the authors' form (rows 0-4 have no APM: the same runs)
SHIP_CHAIN_RECIPES["final8-apma"] = {**SHIP_CHAIN_RECIPES["final8"], 5: "ship-row5-8-apma", 6: "ship-final8-apma"}
STATIC_ROW = ("--fusion", "static", "--set", "model.use_flow_net=false")  # the ManyDepth row: no dynamic volume


def ship_job_name(row: int, seed: int, recipe: str = "final4") -> str:
    """The folder of an ablation run on a shipped recipe's last stage (SHIP_RECIPES, SHIP_CHAIN_RECIPES); seed
    s > 0 adds -sS. final4: 0 -> ship-static4, 6 -> ship-final4, 1-5 -> ship-rowR; final2: 0 -> ship-static,
    6 -> ship-final2; final8 (rows 0 and 6 only): 0 -> ship-static8, 6 -> ship-final8."""
    folders = SHIP_CHAIN_RECIPES[recipe] if recipe in SHIP_CHAIN_RECIPES else SHIP_RECIPES[recipe][0]
    return folders.get(row, f"ship-row{row}") + ("" if seed == 0 else f"-s{seed}")


def chain8_name(stage: str, row: int, seed: int, variant: str = "") -> str:
    """A CHAIN8 stage's folder for ablation row 6 (DS-Depth: the stage itself), 0 (static only:
    ship-static5-3000x3, ship-static7, ship-static8) or 1-5 (Table 5's middle rows: ship-row4-5-3000x3,
    ship-row4-7, ship-row4-8 for row 4); a variant (e.g. "apma") adds -apma, then seed s > 0 adds -sS."""
    kind = {6: "-final", 0: "-static"}.get(row, f"-row{row}-")
    return stage.replace("-final", kind) + (f"-{variant}" if variant else "") + ("" if seed == 0 else f"-s{seed}")


def set_args(items) -> list:
    """`key=value` strings as `dsviz` arguments: --set key=value --set ..."""
    return [a for item in items for a in ("--set", item)]


def jobs_for(out: Path, seeds, train_sets, train_steps=None, size=None, init=None, pretrain_steps=None,
             pretrain_lr=None, init_weights=None):
    """size: (W, H) of every job's frames (model.width/height; None = the preset's). init: a finished
    pipeline folder whose pre-* stages each pretraining stage starts from (fine-tuned, e.g. at a new size).
    init_weights: instead of init, one weights folder (a checkpoint, `demo`) that every stage starts from;
    the flow stage then joins this queue's matching stage to it. pretrain_steps / pretrain_lr: {stage: value}
    overriding the stages' defaults."""
    if init and init_weights:
        raise ValueError("give init or init_weights, not both")
    py = [sys.executable, "-m", "dsviz.cli"]
    common = ["--threads", "1", "--device", "cpu"]
    if size:
        common += ["--set", f"model.width={size[0]}", "--set", f"model.height={size[1]}"]

    def pre(stage):
        start = ["--weights", str(Path(init) / f"pre-{stage}")] if init else []
        if init_weights and stage != "flow":  # the flow stage's start is below: it needs the matching stage too
            start = ["--weights", str(init_weights)]
        if (init or init_weights) and size:  # the start was trained at another size
            start += ["--set", "train.weights_any_size=true"]
        steps = ["--steps", str(pretrain_steps[stage])] if pretrain_steps and stage in pretrain_steps else []
        lr = ["--lr", str(pretrain_lr[stage])] if pretrain_lr and stage in pretrain_lr else []
        return start + steps + lr

    jobs = {
        "pose": (py + ["pretrain", "pose", "--out", str(out / "pre-pose"), "--resume"] + pre("pose") + common, ()),
        "matching": (py + ["pretrain", "matching", "--out", str(out / "pre-matching"), "--resume"]
                     + pre("matching") + common, ()),
        # the flow stage starts from this run's matching features; with init, its flow net is init's; with
        # init_weights, everything but the matching layers is that folder's (the first --weights loads whole)
        "flow": (py + ["pretrain", "flow"]
                 + (["--weights", str(init_weights)] if init_weights else [])
                 + ["--weights", str(out / "pre-matching"),
                    "--out", str(out / "pre-flow"), "--resume"] + pre("flow") + common, ("matching",)),
    }
    sets = set_args(train_sets) + (["--steps", str(train_steps)] if train_steps else [])
    for seed in seeds:
        train = ["train", "--preset", "tiny", "--weights", str(out / "pre-flow"), "--weights", str(out / "pre-pose"),
                 "--set", f"train.seed={seed}",  # the weights' and the sampling's seed; the scenes stay the preset's
                 "--num-workers", "0", "--no-progress", "--no-snapshots", "--resume"] + common + sets
        full, static = job_name(6, seed), job_name(0, seed)
        jobs[full] = (py + train + ["--out", str(out / full)], ("flow", "pose"))
        # the flow net refit on what the trained teacher and pose net give it (the shipped checkpoint's last step)
        refit = ["--steps", str((pretrain_steps or {}).get("refit", 4800))]
        jobs[f"{full}-refit"] = (py + ["pretrain", "flow", "--weights", str(out / full / "best"),
                                       "--out", str(out / f"{full}-refit"), "--resume",
                                       "--set", "train.flow_pretrain_input=model"] + refit + common, (full,))
        if seed == seeds[0]:
            jobs.update(ship_jobs(out, py, common, f"{full}-refit"))
            jobs.update(scenes_jobs(out, py, common))
            jobs.update(longer_jobs(out, py, common))
            jobs.update(teacher_jobs(out, py, common))
            jobs.update(teacher_decay_jobs(out, py, common))
            jobs.update(chain512_jobs(out, py, common))
            for prefix, start in CHAIN256_ROUNDS.items():
                for s in (0,) + CHAIN256_SEEDS.get(prefix, ()):
                    jobs.update(chain256_jobs(out, py, common, prefix, start, s))
        jobs.update(ship_ablation_jobs(out, py, common, seed))
        jobs.update(chain8_ablation_jobs(out, jobs, seed))
        jobs.update(loss_arm_jobs(out, py, common, seed))
        jobs.update(loss_arm_jobs(out, py, common, seed, BIN_ARMS, "ship-bins"))
        jobs.update(loss_arm_jobs(out, py, common, seed, SIZE_ARMS, "ship-size"))
        jobs.update(frozen_after_joint_jobs(out, py, common, seed))
        jobs[static] = (py + train + ["--out", str(out / static), "--fusion", "static",
                                              "--set", "model.use_flow_net=false"], ("flow", "pose"))
        for row in TABLE5_ROWS:
            jobs[job_name(row, seed)] = (py + train + ["--out", str(out / job_name(row, seed))] + table5_row_args(row),
                                      ("flow", "pose"))
    return jobs


# the pose stage's data for the shipped pose net: one camera speed per sample, on many more sequences
POSE_DATA = ["--set", "data.synthetic_sequences=3000", "--set", "data.synthetic_frames=3",
             "--set", "data.synthetic_val_sequences=40"]
SHIP_JOBS = ("ship-pose", "ship-refit", "ship-pose-ft", "ship-refit-ft", "ship-matching", "ship-final",
             "ship-teach", "ship-refit-more", "ship-matching2", "ship-final2", "ship-teach2", "ship-matching3",
             "ship-final3", "ship-final4", "ship-final6-1000x7", "ship-teach5-3000x3", "ship-final5-3000x3",
             "ship-final7", "ship-final8")
SHIP_TRAIN_JOBS = ("ship-final", "ship-teach", "ship-final2", "ship-teach2", "ship-final3", "ship-final4",
                   "ship-final6-1000x7", "ship-teach5-3000x3", "ship-final5-3000x3", "ship-final7",
                   "ship-final8")  # `dsviz train` jobs;
# the other ship-* pretrain. Jobs that start as a copy of another job's folder and resume it (a stage continued
# past its first end):
POSE512_MORE = "ship-512-pose-more"  # ship-512-pose resumed to POSE512_MORE_STEPS (chain512_jobs)
COPY_FIRST = {"ship-refit-more": "ship-refit-ft", "ship-teach2": "ship-teach", POSE512_MORE: "ship-512-pose"}
SHIP_MATCHING2_SETS = ("train.matching_pretrain_moving_weight=1.0",)
# ship-final2 / ship-final3 and their ablation ran at the tiny preset's consistency weight of the time
CONSISTENCY_0005 = SHIP_RECIPES["final2"][1]


def fine_tune(out: Path, py, common, name, start, extra, steps="1000", freeze=("train.freeze_teacher_epoch=0",),
              stages=()):
    """A `dsviz train --preset tiny` job from the job `start`'s weights at 1e-4 (the ship-* fine-tunes);
    stages: pretraining jobs whose modules are loaded on top (`--weights` after the first)."""
    cmd = py + ["train", "--preset", "tiny", "--weights", str(out / start)] + [
        a for j in stages for a in ("--weights", str(out / j))] + ["--steps", steps,
                "--set", "train.lr=1e-4"] + set_args(freeze) + extra + [
        "--num-workers", "0", "--no-progress", "--no-snapshots", "--resume", "--out", str(out / name)] + common
    return name, (cmd, tuple(dict.fromkeys((start,) + tuple(stages))))


def pretrain_stage(out: Path, py, common, name, what, weights, extra, needs):
    """A `dsviz pretrain WHAT` job from the jobs `weights` (each a `--weights`), resumable, in OUT/NAME."""
    cmd = py + ["pretrain", what] + [a for w in weights for a in ("--weights", str(out / w))] + [
        "--out", str(out / name), "--resume"] + extra + common
    return name, (cmd, needs)


def ship_jobs(out: Path, py, common, refit: str):
    """The stages that turned the full run's refit (`refit`, a job name) into the shipped checkpoint, each
    starting from the one before (README: the pose net, the flow refits, the matching features, the
    multi-frame fine-tune); the teach run on more scenes and its fine-tunes (scenes_jobs, longer_jobs:
    ship-teach5-3000x3 ... ship-final8) continue ship-final4, and ship-final8/last is assets/demo_weights."""
    model_input = ["--set", "train.flow_pretrain_input=model"]
    stage = partial(pretrain_stage, out, py, common)
    fine_tune_ = partial(fine_tune, out, py, common)
    return dict([
        stage("ship-pose", "pose", [], ["--steps", "4800"] + POSE_DATA, ()),
        stage("ship-refit", "flow", [refit, "ship-pose"], ["--steps", "1600", "--lr", "1e-4"] + model_input,
              (refit, "ship-pose")),
        stage("ship-pose-ft", "pose", ["ship-refit"], ["--steps", "2400", "--lr", "1e-4"] + POSE_DATA, ("ship-refit",)),
        stage("ship-refit-ft", "flow", ["ship-pose-ft"], ["--steps", "1600", "--lr", "1e-4"] + model_input,
              ("ship-pose-ft",)),
        stage("ship-matching", "matching", ["ship-refit-ft"], ["--steps", "1200", "--lr", "3e-4"], ("ship-refit-ft",)),
        fine_tune_("ship-final", "ship-matching", ["--set", "loss.consistency_weight=0.05"]),
        fine_tune_("ship-teach", "ship-final", [], "2400", ("train.freeze_pose_net=true", "train.freeze_flow_net=true")),
        stage("ship-refit-more", "flow", [], ["--steps", "3200", "--lr", "1e-4"] + model_input, ("ship-refit-ft",)),
        stage("ship-matching2", "matching", ["ship-teach", "ship-refit-more"],
              ["--steps", "1200", "--lr", "3e-4"] + set_args(SHIP_MATCHING2_SETS),
              ("ship-teach", "ship-refit-more")),
        fine_tune_("ship-final2", "ship-matching2", list(CONSISTENCY_0005)),
        # session 15: the teach run resumed to 3600 steps, the features and the fine-tune again on it
        fine_tune_("ship-teach2", "ship-teach", [], "3600", ("train.freeze_pose_net=true", "train.freeze_flow_net=true")),
        stage("ship-matching3", "matching", ["ship-teach2", "ship-refit-more"],
              ["--steps", "1200", "--lr", "3e-4"] + set_args(SHIP_MATCHING2_SETS),
              ("ship-teach2", "ship-refit-more")),
        fine_tune_("ship-final3", "ship-matching3", list(CONSISTENCY_0005)),
        # session 16: ship-final2 at the preset's lighter consistency weight (0.001): the shipped checkpoint
        fine_tune_("ship-final4", "ship-matching2", []),
    ])


def ship_ablation_jobs(out: Path, py, common, seed: int):
    """The last stage of a shipped recipe (1000 steps at 1e-4 from ship-matching2, the teacher frozen) with
    `train.seed` = seed, with both volumes and with the static one only, for both recipes: final4 (the
    preset's consistency weight; ship-final4 is its seed 0 and the shipped checkpoint) and final2 (0.005;
    ship-final2 is its seed 0). final4 also has the middle rows of Table 5 (ship-row1[-sS] ...
    ship-row5[-sS]: TABLE5_ROWS' fusion, APM and PD)."""
    jobs = {}
    static = list(STATIC_ROW)
    for recipe, (_, pinned, middle_rows) in SHIP_RECIPES.items():
        rows = [(6, []), (0, static)]
        if middle_rows:  # the paper's other rows (its Table 5; the README runs them with seed 0)
            rows += [(row, table5_row_args(row)) for row in TABLE5_ROWS]
        for row, extra in rows:
            name = ship_job_name(row, seed, recipe)
            if name in SHIP_JOBS:
                continue  # ship-final4 / ship-final2 are the chain's own runs
            # a row other than DS-Depth may lack parts of ship-matching2 (the static row: the flow net and the
            # concatenation branch; complementary / concatenate: the fusion module): a start with a further
            # (pretraining) --weights may leave out parts (load_weights); ship-matching2's own features again
            _, (cmd, needs) = fine_tune(out, py, common, name, "ship-matching2",
                                        list(pinned) + ["--set", f"train.seed={seed}"] + extra,
                                        stages=("ship-matching2",) if row != 6 else ())
            jobs[name] = (cmd, needs)
    return jobs


def chain8_ablation_jobs(out: Path, jobs: dict, seed: int) -> dict:
    """CHAIN8 per seed and row (6 both volumes, 0 STATIC_ROW, CHAIN8_SEEDED_ROWS; with seed 0 also TABLE5_ROWS'
    1-5), each stage from the row's stage before, the first from ship-teach5-3000x3 (the same teacher, pose
    and flow nets for every row): the shipped stage's own
    command (in `jobs`) with train.seed and the row's switches. A static-only start from a full checkpoint
    leaves out its flow net and concatenation branch (load_weights)."""
    new = {}
    rows = [(6, []), (0, list(STATIC_ROW))]
    # the paper's other rows with one seed, as on final4; CHAIN8_SEEDED_ROWS over every seed
    rows += [(row, table5_row_args(row)) for row in TABLE5_ROWS if seed == 0 or row in CHAIN8_SEEDED_ROWS]
    rows = [(row, extra, "") for row, extra in rows]
    rows += [(row, (table5_row_args(row) if row in TABLE5_ROWS else []) + list(APM_AUTHORS), "apma")
             for row, only in APM_AUTHORS_ROWS.items() if only in (None, seed)]
    for row, extra, variant in rows:
        prev = "ship-teach5-3000x3"
        for stage in CHAIN8:
            name = chain8_name(stage, row, seed, variant)
            if name != stage:  # seed 0 of row 6 is the chain itself
                cmd = list(jobs[stage][0])
                i = cmd.index("--num-workers")
                cmd = cmd[:i] + ["--set", f"train.seed={seed}"] + extra + cmd[i:]
                cmd[cmd.index("--weights") + 1] = str(out / prev)
                cmd[cmd.index("--out") + 1] = str(out / name)
                new[name] = (cmd, (prev,))
            prev = name
    return new


# session 17: the training scenes of the teach run and fine-tune (the preset: 240 sequences of 7 frames)
SCENES = {"1000x7": ("data.synthetic_sequences=1000",),
          "3000x3": ("data.synthetic_sequences=3000", "data.synthetic_frames=3")}


def scenes_jobs(out: Path, py, common):
    """On the SCENES' training data: ship-final6-<scenes> (ship-final4's command from ship-final4 itself: its
    fine-tune continued), ship-teach5-<scenes> (ship-teach's command from ship-final4) and ship-final5-<scenes>
    (ship-final4's from ship-teach5)."""
    fine_tune_ = partial(fine_tune, out, py, common)
    jobs = {}
    for tag, sets in SCENES.items():
        data = set_args(sets)
        jobs.update([fine_tune_(f"ship-final6-{tag}", "ship-final4", data),
                     fine_tune_(f"ship-teach5-{tag}", "ship-final4", data, "2400",
                                ("train.freeze_pose_net=true", "train.freeze_flow_net=true")),
                     fine_tune_(f"ship-final5-{tag}", f"ship-teach5-{tag}", data)])
    return jobs


# the rows of Table 5 between the two ends (0 static only = `static`, 6 DS-Depth = `full`):
# index in ablation_synthetic.ROWS -> (fusion, APM, pyramid distillation)
TABLE5_ROWS = {1: ("dynamic", False, False), 2: ("complementary", False, False), 3: ("concatenate", False, False),
               4: ("both", False, False), 5: ("both", True, False)}


def table5_row_args(row: int) -> list:
    """`dsviz train` switches of a TABLE5_ROWS row: --fusion F --set loss.apm=... --set loss.pyramid_distillation=..."""
    fusion, apm, pd = TABLE5_ROWS[row]
    return ["--fusion", fusion, "--set", f"loss.apm={str(apm).lower()}",
            "--set", f"loss.pyramid_distillation={str(pd).lower()}"]


# session 18: the multi-frame fine-tune continued (teacher, pose and flow frozen) on more scenes, 2000 steps at
# 1e-4 then 1000 at 1e-5 (the preset's step down, x0.1), once on 3000 and once on 6000 sequences of 3 frames;
# chain "" from ship-final5-3000x3 (the teacher of the teach run on those scenes), chain "b" from
# ship-final6-1000x7 (session 16's teacher); -noaug: ship-final8[b] 1000 steps more without matching augmentation;
# -decay: 1000 steps at 1e-5 from the chain's start
LONGER = ((7, "2000", "1e-4", "3000x3"), (8, "1000", "1e-5", "3000x3"), (9, "2000", "1e-4", "6000x3"),
          (10, "1000", "1e-5", "6000x3"))
LONGER_SCENES = {"3000x3": SCENES["3000x3"], "6000x3": ("data.synthetic_sequences=6000", "data.synthetic_frames=3")}
LONGER_CHAINS = {"": "ship-final5-3000x3", "b": "ship-final6-1000x7"}
NO_AUGMENTATION = ("train.matching_augmentation=false",)  # the -noaug stages
# session 23: ship-final9's and ship-final10's stages again with the multi-frame decoder widened to Monodepth2's
# widths, or reading the image at full resolution (its start widened, function kept): ship-final9-wide,
# ship-final10-wide, ship-final9-imgskip, ship-final10-imgskip (chain "" only; the outlines, README `dsviz eval`)
DECODER_ARMS = {"wide": ("model.multi_dec_widths=16,32,64,128,256",), "imgskip": ("model.decoder_image_skip=true",)}
STEP_DOWN = ("train.lr=1e-5",)  # the -decay stages: the preset's x0.1 of fine_tune's 1e-4
# sessions 23-24: the photometric loss's terms, one at a time, on 1000 steps at 1e-4 from ship-final8 (3000 x 3
# scenes) and 1000 at 1e-5 after them: ship-loss-ARM[-sS] and ship-loss-ARM-decay[-sS]; "ctrl" is the same
# schedule with the preset's loss, so each arm is read against a run of the same length, not against ship-final8
LOSS_ARMS = {"ctrl": (), "nossim": ("loss.ssim_weight=0",), "ssim50": ("loss.ssim_weight=0.5",),
             "nosmooth": ("loss.smoothness=0",)}
# session 24: the volumes' depth hypotheses uniform in inverse depth (uniform in pixel shift) instead of ManyDepth's
# linear 1-80 m (2.55 m apart: the pixels under 5 m read 0.37 and too far), on the same schedule as LOSS_ARMS, whose
# ctrl is its control: ship-bins-inverse[-decay][-sS]; session 25: a constant ratio between neighbours (log, 15% a
# step over 1-80 m in 32 bins), the middle between the two: ship-bins-log[-decay][-sS]
BIN_ARMS = {"inverse": ("model.depth_binning=inverse",), "log": ("model.depth_binning=log",)}
# session 25: the same schedule with every frame at twice the size (the same scenes and field of view at 512x192,
# the start's 256x96 weights carried over: every layer is convolutional), for the error at the depth outlines;
# scored on the 256x96 truth with `dsviz eval --score-size 256x96`: ship-size-512x192[-decay][-sS]
# -joint: the teacher, pose and flow nets learning too (frozen in the others from the first step): at 512x192 the
# frozen teacher read 0.59 (validation, step 250), so the multi-frame net learnt against a teacher its new size had
# broken; 256x96-joint is that arm's control at the preset's size
BIG = ("model.width=512", "model.height=192", "train.weights_any_size=true")
JOINT = ("train.freeze_teacher_epoch=99",)
SIZE_ARMS = {"512x192": BIG, "512x192-joint": BIG + JOINT, "256x96-joint": JOINT}
# session 26: after a -joint arm (its teacher relearnt), the shipped chain's second half: the teacher, pose and
# flow nets frozen again, 1000 steps at 1e-4 then 1000 at 1e-5 (ship-size-SIZE-joint-frozen[-decay][-sS]), so the
# multi-frame net learns under the teacher its size gave; 256x96 is 512x192's control
FROZEN_AFTER_JOINT = {"512x192": BIG, "256x96": ()}


def longer_jobs(out: Path, py, common):
    """LONGER's stages on each of LONGER_CHAINS: ship-final7[b] ... ship-final10[b], each from the one before,
    ship-final8[b]-noaug, and ship-final7[b]-decay (1000 steps at 1e-5 from the chain's start)."""
    jobs = {}
    for chain, start in LONGER_CHAINS.items():
        prev = start
        for n, steps, lr, scenes in LONGER:
            data = set_args(LONGER_SCENES[scenes])
            name = f"ship-final{n}{chain}"
            rate = ["--set", f"train.lr={lr}"] if lr != "1e-4" else []  # fine_tune's own rate is 1e-4
            jobs.update([fine_tune(out, py, common, name, prev, data + rate, steps)])
            if n == 8:
                jobs.update([fine_tune(out, py, common, f"{name}-noaug", name, data + set_args(NO_AUGMENTATION))])
            prev = name
        # the 1e-5 step straight from the start, without the 2000 steps at 1e-4 before it
        jobs.update([fine_tune(out, py, common, f"ship-final7{chain}-decay", start,
                               set_args(LONGER_SCENES["3000x3"] + STEP_DOWN))])
    for arm, sets in DECODER_ARMS.items():
        prev = "ship-final8"
        for n, steps, lr, scenes in LONGER[2:]:
            rate = ["--set", f"train.lr={lr}"] if lr != "1e-4" else []
            name = f"ship-final{n}-{arm}"
            jobs.update([fine_tune(out, py, common, name, prev, set_args(LONGER_SCENES[scenes]) + rate + set_args(sets), steps)])
            prev = name
    return jobs


def loss_arm_jobs(out: Path, py, common, seed: int, arms=None, prefix: str = "ship-loss") -> dict:
    """The jobs of `arms` (default LOSS_ARMS) for one seed (train.seed; seed 0 names no -s0): PREFIX-ARM from
    ship-final8, then PREFIX-ARM-decay from it at 1e-5, each 1000 steps on 3000 x 3 scenes with the arm's --set."""
    jobs, tail = {}, "" if seed == 0 else f"-s{seed}"
    data = set_args(LONGER_SCENES["3000x3"] + (f"train.seed={seed}",))
    for arm, sets in (LOSS_ARMS if arms is None else arms).items():
        first = f"{prefix}-{arm}{tail}"
        jobs.update([fine_tune(out, py, common, first, "ship-final8", data + set_args(sets))])
        jobs.update([fine_tune(out, py, common, f"{prefix}-{arm}-decay{tail}", first,
                               data + set_args(sets + STEP_DOWN))])
    return jobs


def frozen_after_joint_jobs(out: Path, py, common, seed: int) -> dict:
    """FROZEN_AFTER_JOINT's jobs for one seed: ship-size-SIZE-joint-frozen from ship-size-SIZE-joint (fine_tune's
    frozen teacher, the size's --set, 1000 steps at 1e-4), then -frozen-decay from it at 1e-5."""
    jobs, tail = {}, "" if seed == 0 else f"-s{seed}"
    data = set_args(LONGER_SCENES["3000x3"] + (f"train.seed={seed}",))
    for size, sets in FROZEN_AFTER_JOINT.items():
        first = f"ship-size-{size}-joint-frozen{tail}"
        jobs.update([fine_tune(out, py, common, first, f"ship-size-{size}-joint{tail}", data + set_args(sets))])
        jobs.update([fine_tune(out, py, common, f"ship-size-{size}-joint-frozen-decay{tail}", first,
                               data + set_args(sets + STEP_DOWN))])
    return jobs


# session 26: ship-final8's chain redone at 512x192, every net re-learnt at the new size before the multi-frame
# net is fine-tuned. The -joint arms let the flow net learn from the photometric loss alone, and it drifted (residual
# flow on static pixels 0.1 -> 0.9 px at 256x96, 1.7 px at 512x192, validation), which the frozen stage after it did not
# undo (0.165 against ship-final8's 0.155); and at 512x192 the 256x96 pose net reads 0.77 of the true length, the flow
# net 69% EPE on moving pixels. So, as the shipped chain did: the pose and flow nets supervised on the renderer's truth
# at the new size (beside each other), the teacher learning with them frozen, the flow net refit on that teacher's and
# pose net's input, then the multi-frame fine-tune with everything else frozen, and its 1e-5 step.
CHAIN512_PRETRAIN = ("ship-512-pose", "ship-512-flow", "ship-512-matching")
# session 27: with the true pose the 512x192 teach run's test AbsRel fell 0.164 -> 0.154 (at 256x96 0.152 -> 0.153),
# its pose net off by 3.8% median on the test pairs (the 256x96 one 2.1%): ship-512-pose resumed to 3600 steps
POSE512_MORE_STEPS = "3600"
# the 512x192 rounds of teach, refit, fine-tune and its 1e-5 step (PREFIX-teach ... PREFIX-final-decay), each under
# its pose net: ship-512-* under ship-512-pose, ship-512p-* (session 28) the same commands under ship-512-pose-more
CHAIN512_POSE = {"ship-512": "ship-512-pose", "ship-512p": POSE512_MORE}
TEACH_FREEZE = ("train.freeze_teacher_epoch=99", "train.freeze_pose_net=true", "train.freeze_flow_net=true")


def chain512_jobs(out: Path, py, common) -> dict:
    """ship-512-pose, ship-512-flow, ship-512-matching (dsviz pretrain from ship-final8 at 512x192, 1200 / 800 /
    1200 steps at 1e-4; the features with ship-matching2's moving-pixel term: at 512x192 the static volume read
    0.566 against the raw-RGB oracle's 0.633, where at 256x96 it matches it),
    ship-512-teach (1000 steps at 1e-4, the teacher and multi-frame net learning, pose and flow nets frozen),
    ship-512-refit (the flow net on the model's input, 1600 steps at 1e-4), ship-512-final[-decay] (from the
    refit with ship-512-matching's features, fine_tune's frozen teacher, 1000 steps at 1e-4, then 1000 at 1e-5),
    all on 3000 x 3 scenes at 512x192; ship-512p-teach ... ship-512p-final-decay the same four under ship-512-pose-more."""
    size, data = set_args(BIG), set_args(LONGER_SCENES["3000x3"])

    def stage(name, what, weights, extra):
        return pretrain_stage(out, py, common, name, what, weights, ["--lr", "1e-4"] + extra + size, tuple(weights))

    jobs = dict([stage("ship-512-pose", "pose", ["ship-final8"], ["--steps", "1200"] + POSE_DATA),
                 stage("ship-512-flow", "flow", ["ship-final8"], ["--steps", "800"]),
                 pretrain_stage(out, py, common, POSE512_MORE, "pose", [], ["--lr", "1e-4", "--steps",
                                POSE512_MORE_STEPS] + POSE_DATA + size, ("ship-512-pose",)),
                 stage("ship-512-matching", "matching", ["ship-final8"], ["--steps", "1200"] +
                       set_args(SHIP_MATCHING2_SETS))])
    for prefix, pose in CHAIN512_POSE.items():
        teach, refit, final = (f"{prefix}-{s}" for s in ("teach", "refit", "final"))
        jobs.update([fine_tune(out, py, common, teach, "ship-final8", data + size, freeze=TEACH_FREEZE,
                               stages=(pose, "ship-512-flow")),
                     stage(refit, "flow", [teach], ["--steps", "1600", "--set", "train.flow_pretrain_input=model"]),
                     fine_tune(out, py, common, final, refit, data + size, stages=("ship-512-matching",))])
        jobs.update([fine_tune(out, py, common, f"{final}-decay", final, data + size + set_args(STEP_DOWN))])
    # session 27: the fine-tune on the refit's own features (ship-final8's, frozen since), to measure
    # what ship-512-matching adds; it also gives a 512x192 result while that stage runs
    jobs.update([fine_tune(out, py, common, "ship-512-final-f8feat", "ship-512-refit", data + size)])
    return jobs


# the rounds of ship-256-*: the second round of the shipped chain from ship-final8 (ship-512-*'s control), and a
# third from the second's end (it read 0.152 against ship-final8's 0.155)
CHAIN256_ROUNDS = {"ship-256": "ship-final8", "ship-256r3": "ship-256-final-decay"}


def chain256_jobs(out: Path, py, common, prefix: str = "ship-256", start: str = "ship-final8", seed: int = 0) -> dict:
    """ship-512-*'s control at the preset's size, from `start` (ship-final8, whose pose, flow and matching
    stages are already at 256x96): PREFIX-teach, PREFIX-refit, PREFIX-final, PREFIX-final-decay, their commands
    ship-512-*'s without the size (one more round of the shipped chain's teach-refit-fine-tune). Seed s > 0
    (CHAIN256_SEEDS) adds train.seed=s to every stage and -sS to every name (the round's replicate)."""
    tail = "" if seed == 0 else f"-s{seed}"
    seeded = () if seed == 0 else (f"train.seed={seed}",)
    data = set_args(LONGER_SCENES["3000x3"] + seeded)
    teach, refit, final = (f"{prefix}-{stage}{tail}" for stage in ("teach", "refit", "final"))
    return dict([
        fine_tune(out, py, common, teach, start, data, freeze=TEACH_FREEZE),
        pretrain_stage(out, py, common, refit, "flow", [teach],
                       ["--lr", "1e-4", "--steps", "1600", "--set", "train.flow_pretrain_input=model"]
                       + set_args(seeded), (teach,)),
        fine_tune(out, py, common, final, refit, data),
        fine_tune(out, py, common, f"{prefix}-final-decay{tail}", final, data + set_args(STEP_DOWN))])


# the replicates of CHAIN256_ROUNDS' rounds (session 27: round 2 read 0.152 on seed 0; shipping it needs another seed)
CHAIN256_SEEDS = {"ship-256": (1,)}


# session 19: the multi-frame net of chain "" under chain "b"'s teacher (`dsviz train --teacher`), the 1e-5 step
# after -noaug, and the teach run of chain "" again with the teacher's photometric loss off the pixels the
# residual-flow net takes for moving (`loss.teacher_motion_mask_px`), with the 1e-5 step after it
TEACHER_MOTION_MASK_PX = "1.0"


def teacher_jobs(out: Path, py, common):
    """ship-final9-noaug-decay (1000 steps at 1e-5 from ship-final8-noaug, still without augmentation);
    ship-hybrid (ship-final8's multi-frame net with ship-final6-1000x7's teacher, 1000 steps at 1e-4);
    ship-teach6-mask, ship-final11-mask (ship-teach5-3000x3's command with the teacher's motion mask, then
    1000 steps at 1e-5 from it, the teacher frozen: ship-final7-decay's step)."""
    data = set_args(LONGER_SCENES["3000x3"])
    name, (cmd, needs) = fine_tune(out, py, common, "ship-hybrid", "ship-final8",
                                   data + ["--teacher", str(out / "ship-final6-1000x7")])
    jobs = {name: (cmd, needs + ("ship-final6-1000x7",))}
    mask = ("train.freeze_pose_net=true", "train.freeze_flow_net=true",
            f"loss.teacher_motion_mask_px={TEACHER_MOTION_MASK_PX}")
    jobs.update([fine_tune(out, py, common, "ship-final9-noaug-decay", "ship-final8-noaug",
                           data + set_args(NO_AUGMENTATION + STEP_DOWN)),
                 fine_tune(out, py, common, "ship-teach6-mask", "ship-final4", data, "2400", mask),
                 fine_tune(out, py, common, "ship-final11-mask", "ship-teach6-mask", data + set_args(STEP_DOWN))])
    return jobs


# session 21: the 1e-5 step with the teacher training too (the teach run's freezes: pose and flow nets only), from
# ship-final8 and from ship-final8-noaug (still without augmentation): the teach run, whose teacher the chain keeps,
# never had the step down that gained the multi-frame net 0.004-0.006
TEACHER_DECAY = {"ship-teach7-decay": ("ship-final8", ()),
                 "ship-teach7-decay-noaug": ("ship-final8-noaug", NO_AUGMENTATION)}


def teacher_decay_jobs(out: Path, py, common):
    """TEACHER_DECAY's jobs: 1000 steps at 1e-5 on 3000 x 3 scenes from their start, the teacher not frozen;
    ship-final8-refit (the flow net refit on the input ship-final8's teacher and pose net give it: the chain
    kept the flow net refit on session 14's teacher) and ship-final9-newflow (ship-final8's 1e-5 step again
    from it, every net but the multi-frame one frozen)."""
    data = set_args(LONGER_SCENES["3000x3"])
    jobs = dict(fine_tune(out, py, common, name, start, data + set_args(sets + STEP_DOWN),
                          freeze=("train.freeze_pose_net=true", "train.freeze_flow_net=true"))
                for name, (start, sets) in TEACHER_DECAY.items())
    jobs["ship-final8-refit"] = (py + ["pretrain", "flow", "--weights", str(out / "ship-final8"), "--out",
                                       str(out / "ship-final8-refit"), "--resume", "--steps", "1600", "--lr", "1e-4",
                                       "--set", "train.flow_pretrain_input=model"] + common, ("ship-final8",))
    jobs.update([fine_tune(out, py, common, "ship-final9-newflow", "ship-final8-refit", data + set_args(STEP_DOWN))])
    return jobs


DEFAULT_JOBS = ("pose", "matching", "flow", "full", "full-refit") + SHIP_JOBS + ("static",)


def done(out: Path, name: str) -> bool:
    """A pretraining job is done when its report.json exists; a training job when its run says so."""
    if name in ("pose", "matching", "flow"):
        return (out / f"pre-{name}" / "report.json").is_file()
    if (re.sub(r"-s\d+$", "", name).endswith("-refit") or name in CHAIN512_PRETRAIN + (POSE512_MORE,)
            or (name in SHIP_JOBS and name not in SHIP_TRAIN_JOBS)):
        return (out / name / "report.json").is_file()
    return (out / name / "done.json").is_file()


def prepare(out: Path, name: str, cmd) -> list:
    """The command to start job `name` with now: a COPY_FIRST job's folder is first made as a copy of the
    stage it extends (not done: it goes on), and a training run that has checkpoints (a started run, or
    such a copy) resumes them, so its start weights (and teacher) are dropped (`dsviz train --resume` refuses both)."""
    cmd = list(cmd)
    run = Path(cmd[cmd.index("--out") + 1])
    if name in COPY_FIRST and not run.exists():
        shutil.copytree(out / COPY_FIRST[name], run, symlinks=True)
        for end in ("report.json", "done.json"):
            (run / end).unlink(missing_ok=True)
    if cmd[3] == "train" and any(run.glob("weights_*")):
        for flag in ("--weights", "--teacher"):
            while flag in cmd:
                i = cmd.index(flag)
                del cmd[i:i + 2]
    return cmd


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/pipeline")
    ap.add_argument("--jobs", help="comma-separated subset (default: all)")
    ap.add_argument("--seeds", default="0", help="training seeds (default 0)")
    ap.add_argument("--parallel", type=int, default=2)
    ap.add_argument("--train-steps", type=int, help="steps of the training jobs (default: the preset's schedule)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--size", help="WxH of every job's frames, pretraining included (default: the preset's)")
    ap.add_argument("--init", help="a finished pipeline folder: each pretraining stage starts from its pre-* stage")
    ap.add_argument("--init-weights", metavar="FOLDER",
                    help="instead of --init: every stage starts from this weights folder (a checkpoint, or demo "
                         "for the shipped one), e.g. to fine-tune the stages at a new --size")
    ap.add_argument("--pretrain-steps", help="e.g. pose=300,matching=300,flow=400,refit=1000 (default: the stages' "
                                             "own; refit 4800)")
    ap.add_argument("--pretrain-lr", help="e.g. pose=1e-4 (default: the stages' own, set for a start from "
                                          "scratch; a fine-tune from --init may want less)")
    ap.add_argument("--status", action="store_true", help="print what is done and stop")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    from dsdepth.data.synthetic import parse_size  # the data's own WxH rule (multiples of 8), one error for a bad size

    try:
        size = parse_size(args.size) if args.size else None
    except ValueError as e:
        ap.error(str(e))
    per_stage = lambda text, kind: {k: kind(v) for k, v in (kv.split("=") for kv in text.split(","))} if text else None
    if args.init and args.init_weights:
        ap.error("give --init or --init-weights, not both")
    jobs = jobs_for(out, [int(s) for s in args.seeds.split(",")], args.sets, args.train_steps, size, args.init,
                    per_stage(args.pretrain_steps, int), per_stage(args.pretrain_lr, float), args.init_weights)
    if args.jobs and any(j not in jobs for j in args.jobs.split(",")):
        ap.error(f"unknown job(s) {[j for j in args.jobs.split(',') if j not in jobs]}; known: {', '.join(jobs)}")
    default = [j for j in jobs if re.sub(r"-s\d+$", "", j) in DEFAULT_JOBS  # seeds of the default jobs
               and (j in SHIP_JOBS or not j.startswith("ship-"))]  # not the ablation on the shipped recipe
    wanted = args.jobs.split(",") if args.jobs else default
    if args.status:
        for j in wanted:
            print(f"{j:16s} {'done' if done(out, j) else 'to do'}")
        return 0
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO), RERUN_TELEMETRY_ENABLED="false")
    running: dict = {}
    failed = []
    while True:
        for name, p in list(running.items()):
            if p.poll() is not None:
                del running[name]
                if p.returncode == 0 and name not in ("pose", "matching", "flow"):
                    (out / name / "done.json").write_text(json.dumps({"finished": time.time()}))
                print(f"{time.strftime('%H:%M:%S')} {name}: exit {p.returncode}", flush=True)
                if p.returncode != 0:
                    failed.append(name)
        todo = [j for j in wanted if not done(out, j) and j not in running and j not in failed]
        if not todo and not running:
            break
        ready = [j for j in todo if all(done(out, d) for d in jobs[j][1])]
        blocked = [j for j in todo if any(d in failed for d in jobs[j][1])]
        for j in blocked:
            failed.append(j)
        if todo and not ready and not running and not blocked:  # waiting on a job that is not queued
            missing = sorted({d for j in todo for d in jobs[j][1] if not done(out, d) and d not in wanted})
            print(f"cannot start {', '.join(todo)}: needs {', '.join(missing)}, not done; add it to --jobs", flush=True)
            return 1
        while ready and len(running) < args.parallel:
            j = ready.pop(0)
            cmd = prepare(out, j, jobs[j][0])
            log = open(out / f"{j}.log", "a")
            print(f"{time.strftime('%H:%M:%S')} {j}: {' '.join(cmd[2:])}", flush=True)
            running[j] = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env, cwd=REPO)
        time.sleep(5)
    print("failed: " + ", ".join(failed) if failed else "all done")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
