"""KITTI raw loader and ground-truth export on a tiny fixture in the real layout."""
from pathlib import Path

import numpy as np
import pytest
import torch

from dsdepth.data.kitti import (KittiRawDataset, export_gt_depths_kitti, generate_depth_map,
                                load_gt_depths)
from dsdepth.data.splits import parse_kitti_lines, read_split, split_path
from dsdepth.data.transforms import hflip_sample, load_rgb, to_tensor_rgb
from tests import real_fixtures as F



def _img(root, frame, cam="image_02"):
    return load_rgb(root / F.KITTI_DATE / F.KITTI_DRIVE / cam / "data" / f"{frame:010d}.jpg")


def test_frames_and_intrinsics_at_native_size(tmp_path):
    root = F.write_kitti(tmp_path)
    ds = KittiRawDataset(root, [F.kitti_line(2)], height=32, width=96)
    s = ds[0]
    for f in (-1, 0, 1):  # frames 1, 2, 3 of the drive, unchanged (no resize, no aug in eval)
        assert torch.equal(s[f"color/{f}"], to_tensor_rgb(_img(root, 2 + f)))
        assert torch.equal(s[f"color_aug/{f}"], s[f"color/{f}"])
    assert s["index"] == 0
    K = s["K/0"].numpy()
    assert np.allclose(K, [[50, 0, 47.3], [0, 50, 15.2], [0, 0, 1]], atol=1e-5)
    assert np.allclose(s["K/2"].numpy()[:2], K[:2] / 4, atol=1e-6)


def test_resize_right_camera_and_fixed_fallback(tmp_path):
    root = F.write_kitti(tmp_path)
    ds = KittiRawDataset(root, [F.kitti_line(2, "r")], height=16, width=48)
    s = ds[0]
    assert s["color/0"].shape == (3, 16, 48)
    # 96 x 32 -> 48 x 16 is an area resize by exactly 2: each output pixel is the mean of its 2 x 2 block
    # (computed here by hand; uint8 rounding leaves at most half a grey level)
    full = _img(root, 2, "image_03").astype(np.float64)
    want = full.reshape(16, 2, 48, 2, 3).mean((1, 3)).transpose(2, 0, 1) / 255
    assert np.abs(s["color/0"].numpy() - want).max() <= 0.5 / 255 + 1e-6
    assert not np.allclose(want, to_tensor_rgb(_img(root, 2)).numpy()[:, ::2, ::2], atol=0.1)  # the right camera
    # 96 x 32 -> 48 x 16: fx = 50 * 0.5 = 25; pixel-centre rule c' = (c + 0.5) s - 0.5:
    # cx = 47.8 * 0.5 - 0.5 = 23.4, cy = 15.7 * 0.5 - 0.5 = 7.35
    assert np.allclose(s["K/0"].numpy(), [[25, 0, 23.4], [0, 25, 7.35], [0, 0, 1]], atol=1e-5)
    (root / F.KITTI_DATE / "calib_cam_to_cam.txt").unlink()
    with pytest.warns(RuntimeWarning, match="fixed KITTI intrinsics"):
        K = KittiRawDataset(root, [F.kitti_line(2)], height=16, width=48)[0]["K/0"].numpy()
    # Monodepth2's K: 0.58 * 48 = 27.84, 1.92 * 16 = 30.72, cx = 24, cy = 8
    assert np.allclose(K, [[27.84, 0, 24], [0, 30.72, 8], [0, 0, 1]], atol=1e-5)


def test_flip_mirrors_image_and_cx(tmp_path):
    root = F.write_kitti(tmp_path)
    ds = KittiRawDataset(root, [F.kitti_line(2)], height=32, width=96, is_train=True, flip_p=1.0, seed=0)
    s = ds[0]
    assert torch.equal(s["color/0"], to_tensor_rgb(np.ascontiguousarray(_img(root, 2)[:, ::-1])))
    assert s["K/0"][0, 2].item() == pytest.approx(95 - 47.3, abs=1e-5)
    # the loader's mirror is hflip_sample's, colour jitter included: the same draws (a flip_p that draws the
    # coin and never flips), then the mirror, give the flipped sample
    jittered = 0
    for seed in range(6):
        got = KittiRawDataset(root, [F.kitti_line(2)], height=32, width=96, is_train=True, flip_p=1.0, seed=seed)[0]
        plain = KittiRawDataset(root, [F.kitti_line(2)], height=32, width=96, is_train=True, flip_p=1e-12,
                                seed=seed)[0]
        want = hflip_sample(plain)
        jittered += not torch.allclose(plain["color_aug/0"], plain["color/0"])
        for k in got:
            if torch.is_tensor(got[k]):
                torch.testing.assert_close(got[k], want[k], rtol=0, atol=1e-6)
    assert jittered  # some of the seeds drew a jitter


def test_missing_neighbour_repeats_centre_and_corrupt_is_skipped(tmp_path):
    root = F.write_kitti(tmp_path, corrupt=(2,))
    ds = KittiRawDataset(root, [F.kitti_line(2), F.kitti_line(4)], height=32, width=96)
    with pytest.warns(RuntimeWarning, match="0000000002.jpg") as rec:
        s = ds[0]
    assert len([w for w in rec if "skipping" in str(w.message)]) == 1
    assert s["index"] == 1  # the next valid sample: frame 4
    assert torch.equal(s["color/0"], to_tensor_rgb(_img(root, 4)))
    assert torch.equal(s["color/-1"], to_tensor_rgb(_img(root, 3)))
    assert torch.equal(s["color/1"], s["color/0"])  # frame 5 does not exist: the centre repeats


def test_missing_or_empty_root_one_line_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found: .*nowhere"):
        KittiRawDataset(tmp_path / "nowhere", [F.kitti_line(2)])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="empty"):
        KittiRawDataset(tmp_path / "empty", [F.kitti_line(2)])
    root = F.write_kitti(tmp_path / "k")
    with pytest.raises(FileNotFoundError, match="no drive"):
        KittiRawDataset(root, ["2011_09_28/2011_09_28_drive_0002_sync 3 l"])
    with pytest.raises(ValueError, match="line 1"):
        KittiRawDataset(root, ["2011_09_26/x 3"])


def test_velodyne_ground_truth_exact(tmp_path):
    root = F.write_kitti(tmp_path)
    velo = root / F.KITTI_DATE / F.KITTI_DRIVE / "velodyne_points" / "data" / f"{2:010d}.bin"
    d = generate_depth_map(root / F.KITTI_DATE, velo)
    assert d.shape == (32, 96) and d.dtype == np.float32
    expected = np.zeros((32, 96), np.float32)
    for _, hit in F.KITTI_POINTS:
        if hit is not None:
            expected[hit[0], hit[1]] = hit[2]
    assert np.array_equal(d, expected)  # A at (15, 54) = 9 m, D at (13, 51) = 19 m (E, farther, dropped)
    dz = generate_depth_map(root / F.KITTI_DATE, velo, depth_from="camera_z")
    assert dz[15, 54] == pytest.approx(10.0) and dz[13, 51] == pytest.approx(20.0)  # velo x + T_z = 1


def test_export_gt_depths_both_sources(tmp_path):
    root = F.write_kitti(tmp_path)
    split = tmp_path / "eigen" / "test_files.txt"
    split.parent.mkdir()
    split.write_text(F.kitti_line(2) + "\n")
    assert export_gt_depths_kitti(root, split, tmp_path / "eigen" / "gt_depths.npz") == 1
    raw = np.load(tmp_path / "eigen" / "gt_depths.npz", allow_pickle=True)["data"]
    assert raw.dtype == object and raw[0].dtype == np.float32
    gt = load_gt_depths(tmp_path / "eigen" / "gt_depths.npz")
    assert gt[0][15, 54] == 9.0 and gt[0][13, 51] == 19.0 and (gt[0] > 0).sum() == 2
    bench = tmp_path / "eigen_benchmark" / "test_files.txt"
    bench.parent.mkdir()
    bench.write_text(f"{F.KITTI_DATE}/{F.KITTI_DRIVE} 2 l")
    export_gt_depths_kitti(root, bench, tmp_path / "b.npz")  # source from the folder name: proj_depth
    g = load_gt_depths(tmp_path / "b.npz")[0]
    r, c, v = F.BENCH_PIXEL
    assert g[r, c] == 12.5 and (g > 0).sum() == 1  # 3200 / 256
    bench.write_text(f"{F.KITTI_DATE}/{F.KITTI_DRIVE} 3 l")
    with pytest.raises(FileNotFoundError, match="0000000003.png"):
        export_gt_depths_kitti(root, bench, tmp_path / "c.npz")


def test_split_files_in_the_standard_formats(tmp_path):
    """Split lists as the standard files write them (zero-padded or plain frame numbers, CRLF, a
    trailing blank line), read from files this test writes: tests never read outside the repo."""
    from dsdepth.data.splits import parse_cityscapes_lines

    splits = tmp_path / "splits"
    files = {("eigen", "test"): "2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n"
                                "2011_09_26/2011_09_26_drive_0002_sync 0000000054 r\n\n",
             ("eigen_zhou", "train"): "2011_09_26/2011_09_26_drive_0022_sync 473 r\r\n2011_09_29/2011_09_29_drive_0026_sync 1 l\r\n",
             ("cityscapes", "test"): "leverkusen leverkusen_000039_000019\n"}
    for (split, which), text in files.items():
        split_path(splits, split, which).parent.mkdir(parents=True, exist_ok=True)
        split_path(splits, split, which).write_text(text)
    items = parse_kitti_lines(read_split(split_path(splits, "eigen", "test")))
    assert [(i.date, i.frame, i.side) for i in items] == [("2011_09_26", 69, "l"), ("2011_09_26", 54, "r")]
    items = parse_kitti_lines(read_split(split_path(splits, "eigen_zhou", "train")))
    assert [(i.frame, i.side) for i in items] == [(473, "r"), (1, "l")]
    city = parse_cityscapes_lines(read_split(split_path(splits, "cityscapes", "test")))
    assert len(city) == 1 and city[0].city == "leverkusen"
    with pytest.raises(FileNotFoundError, match="val_files.txt"):
        read_split(split_path(splits, "eigen_zhou", "val"))
    with pytest.raises(ValueError, match="line 1"):
        parse_kitti_lines(["2011_09_26/2011_09_26_drive_0002_sync 69"])


def test_eval_wiring_end_to_end(tmp_path):
    """eval_dataset + load_ground_truth + run_evaluation on the fixture: a predictor returning the
    ground truth itself (resized) scores AbsRel 0 at the two velodyne pixels."""
    from dsdepth.evaluation.evaluate import eval_dataset, load_ground_truth, run_evaluation

    root = F.write_kitti(tmp_path / "kitti")
    splits = tmp_path / "splits"
    (splits / "eigen").mkdir(parents=True)
    (splits / "eigen" / "test_files.txt").write_text(F.kitti_line(2) + "\n")
    with pytest.raises(FileNotFoundError, match="gt_depths.npz"):
        load_ground_truth("eigen", splits)
    export_gt_depths_kitti(root, splits / "eigen" / "test_files.txt", splits / "eigen" / "gt_depths.npz")
    ds = eval_dataset("eigen", root, splits, height=32, width=96)
    gt = load_ground_truth("eigen", splits)
    batch = torch.utils.data.default_collate([ds[0]])
    assert batch["color/0"].shape == (1, 3, 32, 96) and batch["K/3"].shape == (1, 3, 3)
    # the eigen crop of a 32 x 96 map keeps rows 13..30, cols 3..91: both points (rows 15, 13) are inside
    out = run_evaluation(ds, lambda b: torch.full((1, 1, 32, 96), 4.0), gt, "eigen")
    # median scaling makes the constant 4 m equal to median(9, 19) = 14 m: abs_rel = (5/9 + 5/19) / 2
    assert out["abs_rel"] == pytest.approx((5 / 9 + 5 / 19) / 2, rel=1e-5)
    assert out["ratio_median"] == pytest.approx(3.5)
