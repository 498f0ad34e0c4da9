"""The synthetic data set: determinism, sample contract, and that its ground truth is *right*
(geometry to < 0.01 px, brightness constancy under the GT warp, moving objects break the
rigid warp), plus the `dsviz synth` folder round trip."""
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dsdepth.data import FRAME_IDS, NUM_SCALES
from dsdepth.data.synthetic import SyntheticDataset, parse_size, write_example_pair, write_sequences

W, H = 256, 96


@pytest.fixture(scope="module")
def ds():
    return SyntheticDataset(split="val", num_sequences=3, frames_per_sequence=5, size=(W, H), seed=7,
                            cache_dir=False)


@pytest.fixture(scope="module")
def samples(ds):
    return [ds[i] for i in range(len(ds))]


def _pixels(h, w):
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    return torch.stack([xs, ys], -1)  # H x W x 2


def _rigid_target(s):
    """Where each pixel of t lands in t-1 by GT depth + GT pose (H x W x 2, float64), with
    this test's own pinhole maths (independent of the renderer's)."""
    d, K, T = s["gt_depth"][0].double(), s["K/0"].double(), s["gt_pose/-1"].double()
    h, w = d.shape
    pix = torch.cat([_pixels(h, w), torch.ones(h, w, 1, dtype=torch.float64)], -1).reshape(-1, 3).T
    X = torch.linalg.inv(K) @ pix * d.reshape(1, -1)
    p = K @ (T[:3, :3] @ X + T[:3, 3:])
    return (p[:2] / p[2:]).T.reshape(h, w, 2)


def _warp(img, target):
    """img 3 x H x W sampled at target (H x W x 2 pixels), grid_sample align_corners=True."""
    h, w = img.shape[-2:]
    g = torch.stack([target[..., 0] / (w - 1) * 2 - 1, target[..., 1] / (h - 1) * 2 - 1], -1).float()
    return F.grid_sample(img[None], g[None], align_corners=True, padding_mode="border")[0]


def _interior(s, ds, i):
    """Pixels whose 3x3 neighbourhood shows one object (geometry edges alias at 1 ray/px)."""
    seq, t = ds.index[i]
    ids = torch.from_numpy(ds.sequences[seq].frame(t)["obj_id"].astype(np.float32))[None, None]
    return (F.max_pool2d(ids, 3, 1, 1) == -F.max_pool2d(-ids, 3, 1, 1))[0, 0]


def _interior_at_target(s, ds, i):
    """Pixels whose GT flow target in t-1 lies inside the same object, away from its edges."""
    seq, t = ds.index[i]
    ids_cur = torch.from_numpy(ds.sequences[seq].frame(t)["obj_id"].astype(np.int64))
    ids = torch.from_numpy(ds.sequences[seq].frame(t - 1)["obj_id"].astype(np.float32))[None, None]
    inner = (F.max_pool2d(ids, 5, 1, 2) == -F.max_pool2d(-ids, 5, 1, 2))[0, 0]
    tgt = (_pixels(H, W) + s["gt_flow"].permute(1, 2, 0).double()).round().long()
    x, y = tgt[..., 0].clamp(0, W - 1), tgt[..., 1].clamp(0, H - 1)
    return inner[y, x] & (ids[0, 0].long()[y, x] == ids_cur)


def test_sample_contract(ds, samples):
    assert len(ds) == 3 * 3
    s = samples[0]
    for k in FRAME_IDS:
        for name in ("color", "color_aug"):
            x = s[f"{name}/{k}"]
            assert x.shape == (3, H, W) and x.dtype == torch.float32 and 0 <= x.min() and x.max() <= 1
        if k:
            assert s[f"gt_pose/{k}"].shape == (4, 4)
    for sc in range(NUM_SCALES):
        K = s[f"K/{sc}"]
        assert K.shape == (3, 3) and torch.isclose(K[0, 0], s["K/0"][0, 0] / 2 ** sc)
    assert s["gt_depth"].shape == (1, H, W) and s["gt_flow"].shape == (2, H, W)
    for k in ("gt_dynamic_mask", "gt_occlusion"):
        assert s[k].shape == (1, H, W) and set(s[k].unique().tolist()) <= {0.0, 1.0}
    assert s["index"] == 0
    d = s["gt_depth"]
    assert (d == 0).any() and (d > 0).mean(dtype=torch.float32) > 0.5 and d.max() < 400  # sky is 0
    # camera drives forward 0.5..1.5 m per frame: t-1 is behind, t+1 ahead (z of X_src = T X_cur)
    assert 0.4 < s["gt_pose/-1"][2, 3] < 1.6 and -1.6 < s["gt_pose/1"][2, 3] < -0.4
    assert torch.allclose(s["gt_pose/-1"].inverse(), s["gt_pose/1"], atol=0.2)  # near-constant motion
    # at least one sample shows moving objects
    assert any(x["gt_dynamic_mask"].sum() > 20 for x in samples)


def test_frames_in_memory_are_bounded_and_a_forgotten_frame_reads_the_same(samples):
    """Each renderer keeps its last frames; the data set lets only MEMORY_SEQUENCES renderers hold any, so
    memory does not grow with the number of sequences read (3000 at 512x192 swapped the machine)."""
    small = SyntheticDataset(split="val", num_sequences=3, frames_per_sequence=5, size=(W, H), seed=7, cache_dir=False)
    small.MEMORY_SEQUENCES = 1
    per_seq = len(small) // 3
    first = small[0]
    assert len(small.sequences[0]._lru) > 0
    small[per_seq]  # a sample of sequence 1: sequence 0 forgets its frames
    assert len(small.sequences[0]._lru) == 0 and len(small.sequences[1]._lru) > 0
    again = small[0]  # rendered again
    for k in ("color/0", "color/-1", "color/1", "gt_depth", "gt_flow", "gt_occlusion"):
        assert torch.equal(again[k], first[k]) and torch.equal(first[k], samples[0][k]), k
    assert sum(len(q._lru) > 0 for q in small.sequences) == 1


def test_deterministic_and_splits_differ(samples):
    again = SyntheticDataset(split="val", num_sequences=1, frames_per_sequence=5, size=(W, H), seed=7, cache_dir=False)
    other = SyntheticDataset(split="train", num_sequences=1, frames_per_sequence=5, size=(W, H), seed=7, cache_dir=False)
    a = again[1]
    for k in ("color/0", "color/-1", "gt_depth", "gt_flow", "gt_occlusion", "gt_pose/-1"):
        assert torch.equal(a[k], samples[1][k]), k
    assert not torch.equal(other[1]["color/0"], a["color/0"])


def test_static_ground_truth_matches_projection(samples):
    """Back-project with GT depth and K, move by the GT pose, project: equals the GT flow target
    on every static, non-sky pixel to well under 0.01 px."""
    worst = 0.0
    for s in samples:
        st = (s["gt_depth"][0] > 0) & (s["gt_dynamic_mask"][0] == 0)
        target = _pixels(H, W) + s["gt_flow"].permute(1, 2, 0).double()
        worst = max(worst, (_rigid_target(s) - target).norm(dim=-1)[st].max().item())
    assert worst < 1e-3


def test_geometry_module_agrees(samples):
    from dsdepth.model import geometry
    s = samples[4]
    K, T = s["K/0"][None], s["gt_pose/-1"][None]
    pix = geometry.project(geometry.backproject(s["gt_depth"][None], torch.linalg.inv(K)), K, T)[0]
    st = (s["gt_depth"][0] > 0) & (s["gt_dynamic_mask"][0] == 0)
    target = _pixels(H, W).float() + s["gt_flow"].permute(1, 2, 0)
    assert (pix - target).norm(dim=-1)[st].max() < 0.01


def test_brightness_constancy_and_moving_objects(ds, samples):
    """Warping t-1 into t with GT depth + pose reproduces t on static visible pixels; on moving
    objects only the GT flow does. Thresholds measured at 256x96 (1 ray per pixel, bilinear
    resampling of filtered procedural textures): static ~0.01 mean abs error."""
    st_err, dyn_rigid, dyn_flow = [], [], []
    for i, s in enumerate(samples):
        cur, prev = s["color/0"], s["color/-1"]
        keep = (s["gt_depth"][0] > 0) & (s["gt_occlusion"][0] == 0) & _interior(s, ds, i)
        dyn = s["gt_dynamic_mask"][0] > 0
        rigid, gt = _rigid_target(s), _pixels(H, W) + s["gt_flow"].permute(1, 2, 0).double()
        e_rigid = (_warp(prev, rigid) - cur).abs().mean(0)
        e_flow = (_warp(prev, gt) - cur).abs().mean(0)
        st_err.append(e_rigid[keep & ~dyn])
        # moving objects where their own motion puts the rigid warp > 2 px off (for the car that
        # drives with the camera the offset is the camera's whole motion)
        moved = (rigid - gt).norm(dim=-1) > 2.0
        sel = keep & dyn & moved & _interior_at_target(s, ds, i)
        dyn_rigid.append(e_rigid[sel])
        dyn_flow.append(e_flow[sel])
    st, dr, df = (torch.cat(x) for x in (st_err, dyn_rigid, dyn_flow))
    print(f"static mean {st.mean():.4f} median {st.median():.4f}; moving rigid {dr.mean():.4f} "
          f"GT flow {df.mean():.4f} ({dr.numel()} px)")
    assert st.numel() > 0.4 * len(samples) * H * W
    assert st.mean() < 0.02, st.mean()
    assert torch.quantile(st, 0.5) < 0.01
    assert dr.numel() > 200
    assert df.mean() < 0.03, df.mean()
    assert dr.mean() > 2.5 * df.mean() and dr.mean() > 0.03, (dr.mean(), df.mean())


def test_occlusion_marks_out_of_view_and_hidden(samples):
    for s in samples:
        target = _pixels(H, W) + s["gt_flow"].permute(1, 2, 0).double()
        outside = (target[..., 0] < 0) | (target[..., 0] > W - 1) | (target[..., 1] < 0) | (target[..., 1] > H - 1)
        assert bool((s["gt_occlusion"][0][outside] == 1).all())
    assert sum(s["gt_occlusion"].sum() for s in samples) > 0
    assert all(s["gt_occlusion"].mean() < 0.3 for s in samples)


def test_synth_folder_round_trip(tmp_path, ds):
    from dsviz.cli import main

    out = tmp_path / "synth"
    assert main(["synth", "--out", str(out), "--sequences", "1", "--frames", "5", "--size", f"{W}x{H}",
                 "--seed", "7", "--split", "val"]) == 0
    seq = out / "00"
    for sub, ext in (("image", "png"), ("depth", "npy"), ("dynamic_mask", "png"), ("flow", "npy"),
                     ("occlusion", "png"), ("object_id", "png")):
        assert len(list((seq / sub).glob(f"*.{ext}"))) == 5, sub
    assert (out / "README").read_text().startswith("Synthetic")
    assert np.loadtxt(seq / "poses.txt").shape == (5, 12)
    back = SyntheticDataset(root=out)
    assert len(back) == 3
    a, b = back[1], ds[1]  # sequence 0, target frame 2 of the same scene
    for k, v in a.items():
        if k == "index":
            continue
        tol = 1e-5 if k.startswith("gt_pose") else 0
        assert torch.allclose(v, b[k], atol=tol, rtol=0), k


def test_bad_input_errors(tmp_path):
    from dsviz.cli import main

    with pytest.raises(ValueError, match="WxH"):
        parse_size("256by96")
    with pytest.raises(ValueError, match="does not exist"):
        write_sequences(tmp_path / "no" / "such", sequences=1, frames=1)
    assert main(["synth", "--out", str(tmp_path / "x"), "--size", "12x3"]) == 2
    with pytest.raises(FileNotFoundError):
        SyntheticDataset(root=tmp_path / "missing")


def test_example_pair_and_disk_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("DSVIZ_CACHE_MIN_FREE_GB", "0")  # written however full the disk (`scene_cache`)
    paths = write_example_pair(tmp_path / "pair", seed=3, size=(W, H), frame=2)
    assert all(p.exists() for p in paths.values())
    assert np.loadtxt(paths["K"]).shape == (3, 3) and np.loadtxt(paths["pose"]).shape == (4, 4)
    cache = tmp_path / "cache"
    a = SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(W, H), seed=3, cache_dir=cache)[0]
    files = list(cache.rglob("*.npz"))
    assert len(files) == 3 and not list(cache.rglob("*.tmp*"))
    b = SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(W, H), seed=3, cache_dir=cache)[0]
    assert all(torch.equal(a[k], b[k]) for k in a if k != "index")


def test_picklable_for_workers(ds):
    import pickle

    clone = pickle.loads(pickle.dumps(ds))
    assert torch.equal(clone[2]["gt_depth"], ds[2]["gt_depth"])


def test_mover_kinds_name_each_moving_object_by_its_motion():
    """Every moving object, and only those, gets one of MOVER_KINDS; a lead car moves at the camera's speed along
    z, oncoming cars towards it, crossers sideways, walkers along z; every kind occurs over 30 scenes."""
    from dsdepth.data.synthetic_scene import CAR, MOVER_KINDS, PED, make_scene

    seen = set()
    for seed in range(30):
        spec = make_scene(seed, W, H, 8)
        kinds = spec.mover_kinds()
        assert ((kinds != "") == spec.moving).all()
        for k, kind, v in zip(kinds, spec.kind, spec.vel):
            if not k:
                continue
            seen.add(k)
            if k == "lead car":
                assert kind == CAR and np.allclose(v, (0, 0, spec.cam[0]))
            elif k == "oncoming car":
                assert kind == CAR and v[0] == 0 and v[2] < 0
            elif k.startswith("crossing"):
                assert v[0] != 0 and v[2] == 0 and (kind == CAR) == (k == "crossing car")
            else:
                assert kind == PED and v[0] == 0 and v[2] != 0
    assert seen == set(MOVER_KINDS)


def test_crossing_car_prob_sets_the_share_of_scenes_with_a_crossing_car(tmp_path):
    """`crossing_car_prob` 1 puts a crossing car in every scene, 0 in none; the default leaves a scene as it was
    (the same spec arrays, the cache key of before the knob, so existing caches stay valid), and DataConfig's
    default is the renderer's."""
    from dsdepth.config import DataConfig
    import hashlib
    import json

    from dsdepth.data.synthetic import VERSION, SequenceRenderer
    from dsdepth.data.synthetic_scene import CROSSING_CAR_PROB, make_scene

    assert DataConfig().synthetic_crossing_car_prob == CROSSING_CAR_PROB
    count = {p: sum("crossing car" in make_scene(s, W, H, 3, crossing_car_prob=p).mover_kinds() for s in range(40))
             for p in (0.0, CROSSING_CAR_PROB, 1.0)}
    assert count[0.0] == 0 and count[1.0] == 40 and 0 < count[CROSSING_CAR_PROB] < 40
    a, b = make_scene(5, W, H, 3), make_scene(5, W, H, 3, crossing_car_prob=CROSSING_CAR_PROB)
    assert all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("p0", "vel", "box_center", "color", "K"))
    key = lambda p: SequenceRenderer(5, (W, H), 3, cache_dir=tmp_path, crossing_car_prob=p).cache_dir
    assert key(CROSSING_CAR_PROB) == SequenceRenderer(5, (W, H), 3, cache_dir=tmp_path).cache_dir != key(1.0)
    before = hashlib.sha1(json.dumps([VERSION, 5, [W, H], 3]).encode()).hexdigest()[:16]  # the key's form before
    assert key(CROSSING_CAR_PROB).name == before
    with pytest.raises(ValueError, match="crossing_car_prob"):
        make_scene(5, W, H, 3, crossing_car_prob=1.5)
    spec = SyntheticDataset(num_sequences=4, frames_per_sequence=3, size=(W, H), cache_dir=False,
                            crossing_car_prob=1.0).sequences
    assert all("crossing car" in s.spec.mover_kinds() for s in spec)


def test_a_mirrored_sample_keeps_its_truth_exact(ds, samples):
    """hflip_sample: the static GT flow is the rigid reprojection under the mirrored K and pose (< 1e-3 px, as
    unflipped), warping t-1 by it reproduces t on static interior pixels, a sideways motion changes sign, and two
    flips give the sample back bit for bit."""
    import random

    from dsdepth.data.transforms import hflip_sample

    worst, err = 0.0, []
    for i, s in enumerate(samples):
        f = hflip_sample(s)
        st = (f["gt_depth"][0] > 0) & (f["gt_dynamic_mask"][0] == 0)
        target = _pixels(H, W) + f["gt_flow"].permute(1, 2, 0).double()
        worst = max(worst, (_rigid_target(f) - target).norm(dim=-1)[st].max().item())
        keep = st & (f["gt_occlusion"][0] == 0) & _interior(s, ds, i).flip(-1)
        err.append((_warp(f["color/-1"], _rigid_target(f)) - f["color/0"]).abs().mean(0)[keep])
        assert torch.allclose(f["K/0"][0, 2], (W - 1) - s["K/0"][0, 2])
        assert f["gt_pose/-1"][0, 3] == -s["gt_pose/-1"][0, 3] and f["gt_pose/-1"][2, 3] == s["gt_pose/-1"][2, 3]
        back = hflip_sample(f)
        assert all(torch.equal(back[k], s[k]) for k in s if k != "index"), [k for k in s if k != "index" and not torch.equal(back[k], s[k])]
    assert worst < 1e-3
    assert torch.cat(err).mean() < 0.02
    # the data set's flip_p: 1 mirrors every sample; 0 draws nothing, so runs without it keep their random stream
    flipped = SyntheticDataset(split="val", num_sequences=3, frames_per_sequence=5, size=(W, H), seed=7,
                               cache_dir=False, flip_p=1.0)[2]
    assert all(torch.equal(flipped[k], hflip_sample(samples[2])[k]) for k in flipped if k != "index")
    state = random.getstate()
    ds[2]
    assert random.getstate() == state
    with pytest.raises(ValueError, match="flip_p"):
        SyntheticDataset(num_sequences=1, frames_per_sequence=3, size=(W, H), cache_dir=False, flip_p=2)


def test_synthetic_flip_p_reaches_the_training_set_only():
    """`data.synthetic_flip_p` (default 0: the shipped runs' data) mirrors training samples; validation never."""
    from dsdepth.config import get_preset
    from dsdepth.training.train_data import build_datasets

    cfg = get_preset("tiny")
    assert cfg.data.synthetic_flip_p == 0.0
    cfg.data.synthetic_sequences, cfg.data.synthetic_frames, cfg.data.synthetic_val_sequences = 1, 3, 1
    cfg.data.synthetic_flip_p = 0.5
    train, val = build_datasets(cfg)
    assert (train.flip_p, val.flip_p) == (0.5, 0.0)
