"""The trainer in-process: the loss falls, checkpoints are in the official layout, the teacher freezes
and the adaptive bins stop with it, and a resumed run reproduces the remaining steps bitwise (CPU)."""
import shutil

import pytest
import torch

from dsdepth.training import run_dir as R
from dsdepth.checkpoint import PARTS, load_trainer_state
from dsdepth.training.optim import make_schedule
from dsdepth.training.sampling import ResumableBatchSampler, SeededDataset
from dsdepth.training.trainer import Trainer
from tests.train_utils import micro_config, synth_cache  # noqa: F401  (fixture)


def _losses(run):
    return {r["step"]: r["losses"] for r in R.read_jsonl(run / R.LOSSES)}


def _load(folder, part):
    return torch.load(folder / f"{part}.pth", map_location="cpu", weights_only=True)


def test_sampler_resumes_mid_epoch_and_shards_disjointly():
    s = ResumableBatchSampler(10, 2, seed=3)
    s.set_epoch(1)
    full = list(s)
    s.set_epoch(1, start_batch=2)
    assert list(s) == full[2:]
    s.set_epoch(2)
    assert list(s) != full  # a new permutation each epoch
    for n, distinct in ((12, 12), (10, 10)):  # 10: padded to 12 (two repeats), still every sample seen
        seen = []
        for r in range(3):
            sh = ResumableBatchSampler(n, 2, seed=3, rank=r, world_size=3)
            sh.set_epoch(0)
            seen += [i for b in sh for i, _ in b]
        assert len(seen) == 12 and set(seen) == set(range(n)) and len(set(seen)) == distinct
    with pytest.raises(ValueError, match="too few"):
        ResumableBatchSampler(3, 4)


def test_seeded_samples_do_not_touch_the_global_rng():
    import random

    class Draw(torch.utils.data.Dataset):
        def __len__(self):
            return 4

        def __getitem__(self, i):
            return (random.random(), torch.rand(1).item())

    ds = SeededDataset(Draw())
    torch.manual_seed(0)
    before = torch.get_rng_state()
    a, b = ds[(1, 123)], ds[(1, 123)]
    assert a == b and ds[(1, 124)] != a
    assert torch.equal(torch.get_rng_state(), before)


def test_schedule_in_steps_keeps_the_epoch_fractions():
    cfg = micro_config().train
    cfg.epochs, cfg.freeze_teacher_epoch, cfg.lr_step_epochs, cfg.steps = 4, 3, 3, None
    s = make_schedule(cfg, batches_per_epoch=10)
    assert (s.total_steps, s.freeze_step, s.lr_step_size) == (40, 30, 30)
    cfg.steps = 100
    s = make_schedule(cfg, batches_per_epoch=10)
    assert (s.total_steps, s.freeze_step, s.lr_step_size) == (100, 75, 75)


def test_loss_falls_official_layout_freeze_and_bitwise_resume(tmp_path, synth_cache):
    # one sample, six steps, a checkpoint after each; the teacher freezes before step 6
    cfg = micro_config(steps=6, samples=1, lr=1e-3, epochs=6, freeze_teacher_epoch=5, lr_step_epochs=100,
                       checkpoint_every=1, keep_checkpoints=10)
    a = tmp_path / "a"
    Trainer(cfg, a, log=lambda m: None).fit()
    la = _losses(a)
    assert sorted(la) == [1, 2, 3, 4, 5, 6]
    first = (la[1]["total"] + la[2]["total"]) / 2
    last = (la[4]["total"] + la[5]["total"]) / 2
    assert last < first, la
    assert la[5]["teacher_photometric"] < la[1]["teacher_photometric"]

    # official layout, newest checkpoint behind `last`, the resolved config beside it
    w6 = a / "weights_6"
    assert (a / "last").is_symlink() and (a / "last").resolve() == w6.resolve()
    assert {p.name for p in w6.glob("*.pth")} >= {f"{p}.pth" for p in PARTS}
    enc = _load(w6, "encoder")
    assert (enc["height"], enc["width"]) == (64, 64)
    assert {"min_depth_bin", "max_depth_bin"} <= set(enc)
    assert (a / "config.json").is_file()
    st = load_trainer_state(w6)
    assert st["step"] == 6 and {"optimizer", "scheduler", "rng"} <= set(st)
    assert {"global", "matching_aug"} <= set(st["rng"][0])

    # frozen from step 6: teacher unchanged, multi-frame net still learning, depth bins stopped
    w4, w5 = a / "weights_4", a / "weights_5"
    m5, m6 = _load(w5, "mono_encoder"), _load(w6, "mono_encoder")
    assert all(torch.equal(m5[k], m6[k]) for k in m5)
    e5 = _load(w5, "encoder")
    assert any(not torch.equal(e5[k], enc[k]) for k in e5 if torch.is_tensor(e5[k]) and e5[k].is_floating_point())
    assert e5["min_depth_bin"] == enc["min_depth_bin"] and e5["max_depth_bin"] == enc["max_depth_bin"]
    assert _load(w4, "encoder")["min_depth_bin"] != e5["min_depth_bin"]
    assert "teacher_photometric" in la[5] and "teacher_photometric" not in la[6]

    # resume from the step-3 checkpoint: steps 4..6 come out the same
    b = tmp_path / "b"
    b.mkdir()
    shutil.copytree(a / "weights_3", b / "weights_3")
    tr = Trainer(cfg, b, resume=True, log=lambda m: None)
    assert tr.step == 3
    tr.fit()
    lb = _losses(b)
    assert sorted(lb) == [4, 5, 6]
    for step in (4, 5, 6):
        for name, v in la[step].items():
            assert abs(lb[step][name] - v) <= 1e-6, (step, name, v, lb[step][name])
    assert R.checkpoints(b)[-1].name == "weights_6"


def test_early_stop_at_convergence_keeps_the_best(tmp_path, monkeypatch, synth_cache):
    """A validation metric that stops improving ends training after `patience` validations; RUN_DIR/best
    holds the weights of the best one, and a resumed run does not train on."""
    from dsdepth.training import trainer as T
    from dsdepth.checkpoint import load_trainer_state

    cfg = micro_config(steps=40, samples=2, val_every=2, early_stop_patience=2, early_stop_min_delta=0.0)
    cfg.data.synthetic_val_sequences = 1
    scores = iter([0.5, 0.4, 0.45, 0.41, 0.3, 0.2, 0.1, 0.05] + [0.01] * 20)
    weights = []  # the model's weights at each validation (steps 2, 4, 6, 8)

    def fake_validate(model, *a, **k):
        weights.append({k: v.detach().clone() for k, v in model.state_dict().items()})
        return {"loss": 1.0, "abs_rel_ms": next(scores)}

    monkeypatch.setattr(T, "validate", fake_validate)
    tr = T.Trainer(cfg, tmp_path / "run", log=lambda *a, **k: None)
    res = tr.fit()
    tr.close()
    assert res["converged"] and res["best_step"] == 4 and res["step"] == 8  # 0.4 at step 4, then 2 worse
    from dsdepth.checkpoint import load_weights_folder

    assert len(weights) == 4
    best = load_weights_folder(tmp_path / "run" / "best")[0].state_dict()
    assert best.keys() == weights[1].keys()
    for k, v in weights[1].items():  # best/ is step 4's model, tensor by tensor
        assert torch.equal(best[k], v), k
    assert any(not torch.equal(best[k], v) for k, v in weights[3].items() if v.is_floating_point())  # not step 8's
    assert load_trainer_state(tmp_path / "run" / "last")["early_stop"]["stopped"]
    tr = T.Trainer(cfg, tmp_path / "run", resume=True, log=lambda *a, **k: None)
    assert tr.fit()["step"] == 8  # converged runs stay converged
    tr.close()
