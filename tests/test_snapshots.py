"""Snapshots: the format round-trips, the observer writes every N steps atomically and thins old
files, `dsviz infer`'s .npz reads as a snapshot, bad folders give one-line errors."""
import types

import numpy as np
import pytest

from dsviz import snapshots as S
from tests.fixtures import distinct_diagnostics as fake_diagnostics, tiny_model_outputs


def test_roundtrip_keeps_values_and_meta(tmp_path):
    d = fake_diagnostics(B=3)
    arrays = S.encode(d, samples=2, step=7, epoch=1, losses={"loss": 0.25}, info={"lr": 1e-4, "rank": 0})
    assert arrays["cost_static"].dtype == np.float16 and arrays["color"].dtype == np.uint8
    snap = S.load_snapshot(S.write_npz(tmp_path / "s.npz", arrays))
    g = snap.diagnostics
    assert snap.num_samples == 2 and snap.step == 7 and snap.epoch == 1 and snap.losses == {"loss": 0.25}
    assert g.color.dtype.is_floating_point and np.abs(g.color.numpy() - d.color[:2].numpy()).max() <= 0.5 / 255 + 1e-6
    np.testing.assert_allclose(g.cost_static.numpy(), d.cost_static[:2].numpy(), atol=1e-3)
    np.testing.assert_array_equal(g.depth.numpy(), d.depth[:2].numpy())  # depths stay float32
    assert g.gt_depth is not None and g.fusion_choice.dtype == d.fusion_choice.dtype
    np.testing.assert_allclose(g.fused_activation.numpy(), d.fused_activation[:2].numpy(), atol=2e-3)
    np.testing.assert_array_equal(g.gt_pose.numpy(), d.gt_pose[:2].numpy())
    np.testing.assert_array_equal(snap.gt_pose, d.gt_pose[:2].numpy())
    for name in ("occlusion_static", "occlusion_dynamic", "lowest_cost_depth_dynamic", "mono_depth"):
        np.testing.assert_array_equal(getattr(g, name).numpy(), getattr(d, name)[:2].numpy(), err_msg=name)
    assert arrays["cost_oracle"].dtype == np.float16  # the oracle volume (true pose) travels like the others
    np.testing.assert_allclose(g.cost_oracle.numpy(), d.cost_oracle[:2].numpy(), atol=1e-3)
    np.testing.assert_array_equal(g.lowest_cost_depth_oracle.numpy(), d.lowest_cost_depth_oracle[:2].numpy())
    assert not list(tmp_path.glob(".*"))  # no temp file left behind


def test_optional_fields_may_be_absent(tmp_path):
    """A model without the learned concat branch (fused_activation None) and data without ground
    truth still make snapshots the viewers read."""
    d = fake_diagnostics(B=1, gt=False, fused_activation=False)
    snap = S.load_snapshot(S.write_npz(tmp_path / "s.npz", S.encode(d, samples=1)))
    g = snap.diagnostics
    assert g.fused_activation is None and g.gt_depth is None and g.gt_pose is None and snap.gt_pose is None
    assert g.cost_oracle is None and g.lowest_cost_depth_oracle is None
    np.testing.assert_allclose(g.cost_fused.numpy(), d.cost_fused.numpy(), atol=1e-3)


def test_observer_every_n_atomic_and_bounded(tmp_path):
    obs = S.SnapshotObserver(tmp_path, every=3, samples=1, keep=4)
    for step in range(0, 31):
        want = obs.wants_diagnostics(step)
        assert want == (step % 3 == 0)
        out = types.SimpleNamespace(diagnostics=fake_diagnostics() if want else None)
        obs.on_step(step, {"index": np.arange(2)}, out, {"loss": 1.0}, dict(epoch=0, lr=1e-4, rank=0))
    obs.close()
    steps = [int(p.stem.split("_")[1]) for p in S.list_snapshots(tmp_path)]
    assert len(steps) == 4 and steps[0] == 0 and steps[-1] == 30  # first and newest stay, the rest thinned
    assert not list((tmp_path / "snapshots").glob(".*tmp*"))
    assert S.load_snapshot(tmp_path / "snapshots" / "step_00000030.npz").num_samples == 1


def test_other_ranks_write_nothing(tmp_path):
    obs = S.SnapshotObserver(tmp_path, every=1, background=False)
    obs.on_step(0, {}, types.SimpleNamespace(diagnostics=fake_diagnostics()), {}, {"rank": 1})
    assert not (tmp_path / "snapshots").exists()


def test_thinning_spreads_evenly():
    steps = list(range(0, 100, 10))
    dropped = S.to_drop(steps, 5)
    kept = sorted(set(steps) - set(dropped))
    assert len(kept) == 5 and kept[0] == 0 and kept[-1] == 90
    assert max(np.diff(kept)) <= 30


def test_infer_npz_reads_as_snapshot(tmp_path):
    from dsviz.commands.infer import save_prediction

    d = fake_diagnostics(B=1)
    pred = types.SimpleNamespace(diagnostics=d, depth=d.depth[0, 0].numpy(), mono_depth=d.mono_depth[0, 0].numpy(),
                                 input_size=(64, 32))
    snap = S.load_snapshot(save_prediction(tmp_path / "p.npz", pred))
    assert snap.num_samples == 1 and snap.diagnostics.cost_fused.shape == d.cost_fused.shape
    np.testing.assert_allclose(snap.diagnostics.color.numpy(), d.color.numpy())


def test_real_model_snapshot_size(tmp_path):
    batch, out = tiny_model_outputs()
    obs = S.SnapshotObserver(tmp_path, every=5, samples=2)
    obs.on_step(5, batch, out, {"loss": out.depth.mean()}, dict(epoch=0, lr=3e-4, rank=0, it_per_s=1.0))
    obs.close()
    (path,) = S.list_snapshots(tmp_path)
    snap = S.load_snapshot(path)
    assert snap.gt_pose.shape == (2, 4, 4) and snap.diagnostics.gt_depth.shape == (2, 1, 64, 128)
    assert snap.diagnostics.cost_static.shape == (2, 32, 16, 32)
    np.testing.assert_allclose(snap.diagnostics.cost_fused.numpy(), out.diagnostics.cost_fused[:2].numpy(), rtol=2e-3, atol=2e-3)
    assert path.stat().st_size < 1_000_000, path.stat().st_size  # a third of the tiny preset's 256x96


def test_bad_folders(tmp_path):
    with pytest.raises(FileNotFoundError, match="no snapshots"):
        S.list_snapshots(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        S.list_snapshots(tmp_path / "nope")
    (tmp_path / "snapshots").mkdir()
    bad = tmp_path / "snapshots" / "step_00000001.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="unreadable snapshot"):
        S.load_snapshot(bad)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(ValueError, match="not a dsviz snapshot"):
        S.load_snapshot(tmp_path / "other.npz")


def test_matching_augmented_samples_are_not_snapshotted(tmp_path):
    """A static-camera sample's volume was matched against the current frame, yet a snapshot stores it
    beside the source frame and the true pose: such samples are left out (sample 1 of [aug, ok, ok] is the
    one written: its argmins are shifted by 1), and a batch of augmented samples only moves the
    snapshot to the next step."""
    obs = S.SnapshotObserver(tmp_path, every=5, samples=1, background=False)
    d = fake_diagnostics(B=3)
    out = types.SimpleNamespace(diagnostics=d, augmentation_mask=np.array([1.0, 0.0, 0.0]).reshape(3, 1, 1, 1))
    obs.on_step(0, {"index": np.array([10, 11, 12])}, out, {}, dict(rank=0))
    snap = S.load_snapshot(tmp_path / "snapshots" / "step_00000000.npz")
    np.testing.assert_allclose(snap.diagnostics.cost_static[0].numpy(), d.cost_static[1].numpy(), atol=1e-3)
    np.testing.assert_allclose(snap.diagnostics.color_source[0].numpy(), d.color_source[1].numpy(), atol=1 / 255)
    with np.load(tmp_path / "snapshots" / "step_00000000.npz") as z:
        assert z["index"].tolist() == [11]
    all_aug = types.SimpleNamespace(diagnostics=d, augmentation_mask=np.ones((3, 1, 1, 1)))
    assert obs.wants_diagnostics(5)
    obs.on_step(5, {}, all_aug, {}, dict(rank=0))
    assert not (tmp_path / "snapshots" / "step_00000005.npz").exists()
    assert obs.wants_diagnostics(6)  # taken at the next step instead
    obs.on_step(6, {}, out, {}, dict(rank=0))
    assert (tmp_path / "snapshots" / "step_00000006.npz").exists() and not obs.wants_diagnostics(7)
