"""Cityscapes loaders (ManyDepth's preprocessed triplets and raw test images) on tiny fixtures."""
import numpy as np
import pytest
import torch

from dsdepth.data.cityscapes import (CityscapesEvalDataset, CityscapesGtDepths,
                                     CityscapesPreprocessedDataset, offset_frame_name, read_cam_txt)
from dsdepth.data.transforms import load_rgb, to_tensor_rgb
from tests import real_fixtures as F


def test_triplet_split_and_intrinsics(tmp_path):
    root = F.write_cityscapes_preprocessed(tmp_path)
    ds = CityscapesPreprocessedDataset(root, ["ulm ulm_000000_000010"], height=24, width=64)
    s = ds[0]
    full = load_rgb(root / "ulm" / "ulm_000000_000010.jpg")
    w = F.CS_FRAME[0]
    for f in (-1, 0, 1):  # left third = t-1, middle = t, right = t+1
        assert torch.equal(s[f"color/{f}"], to_tensor_rgb(np.ascontiguousarray(full[:, (f + 1) * w:(f + 2) * w])))
        mean = s[f"color/{f}"].mean(dim=(1, 2)) * 255
        assert torch.argmax(mean).item() == {-1: 0, 0: 1, 1: 2}[f]  # red, green, blue
    assert np.allclose(s["K/0"].numpy(), [[40, 0, 31.5], [0, 40, 11.5], [0, 0, 1]], atol=1e-5)
    # 64 x 24 frame -> 32 x 16: sx = 0.5, sy = 2/3: fx = 20, fy = 26.667; the pixel-centre rule
    # c' = (c + 0.5) s - 0.5: cx = 32 * 0.5 - 0.5 = 15.5, cy = 12 * 2/3 - 0.5 = 7.5
    s = CityscapesPreprocessedDataset(root, ["ulm ulm_000000_000010"], height=16, width=32)[0]
    assert s["color/0"].shape == (3, 16, 32)
    assert np.allclose(s["K/0"].numpy(), [[20, 0, 15.5], [0, 40 * 2 / 3, 7.5], [0, 0, 1]], atol=1e-4)


def test_default_training_size_and_cam_format(tmp_path):
    root = F.write_cityscapes_preprocessed(tmp_path)
    s = CityscapesPreprocessedDataset(root, ["ulm ulm_000001_000020"], is_train=True, seed=0)[0]
    assert s["color/0"].shape == (3, 192, 512) and s["color_aug/1"].shape == (3, 192, 512)
    (tmp_path / "bad_cam.txt").write_text("1,2,3")
    from dsdepth.data.kitti import UnreadableSample

    with pytest.raises(UnreadableSample, match="9 comma-separated"):
        read_cam_txt(tmp_path / "bad_cam.txt")


def test_corrupt_triplet_skipped_with_one_warning(tmp_path):
    root = F.write_cityscapes_preprocessed(tmp_path)
    (root / "ulm" / "ulm_000000_000010.jpg").write_bytes(b"\xff\xd8 broken")
    ds = CityscapesPreprocessedDataset(root, ["ulm ulm_000000_000010", "ulm ulm_000001_000020"], height=24, width=64)
    with pytest.warns(RuntimeWarning, match="ulm_000000_000010.jpg"):
        assert ds[0]["index"] == 1


def test_raw_test_images_bonnet_cut_at_416x128(tmp_path):
    root = F.write_cityscapes_raw(tmp_path)
    ds = CityscapesEvalDataset(root, ["ulm ulm_000000_000019"], height=24, width=64)
    s = ds[0]
    # 64 x 32 -> top 32 * 3 // 4 = 24 rows: the white bonnet rows are gone, values exact (png)
    assert s["color/0"].shape == (3, 24, 64)
    assert torch.allclose(s["color/0"], torch.full((3, 24, 64), 120 / 255))
    assert torch.allclose(s["color/-1"], torch.full((3, 24, 64), 60 / 255))  # frame 000017 (t-2)
    assert torch.equal(s["color/1"], s["color/0"])  # no t+2 file: centre repeated
    # K in raw pixels: fx 45, u0 31, fy 46, v0 14; no resize -> unchanged (cutting rows keeps v0)
    assert np.allclose(s["K/0"].numpy(), [[45, 0, 31], [0, 46, 14], [0, 0, 1]], atol=1e-5)
    root2 = F.write_cityscapes_raw(tmp_path / "b", with_next=True)
    s = CityscapesEvalDataset(root2, ["ulm ulm_000000_000019"])[0]
    assert s["color/0"].shape == (3, 128, 416)
    assert torch.allclose(s["color/1"], torch.full((3, 128, 416), 180 / 255), atol=1e-6)
    # 64 x 24 (after the cut) -> 416 x 128: sx = 6.5, sy = 128/24; principal point by the pixel-centre rule
    assert np.allclose(s["K/0"].numpy(), [[45 * 6.5, 0, 31.5 * 6.5 - 0.5], [0, 46 * 128 / 24, 14.5 * 128 / 24 - 0.5],
                                          [0, 0, 1]], rtol=1e-5)


def test_gt_files_and_errors(tmp_path):
    gt_dir = tmp_path / "gt_depths"
    gt_dir.mkdir()
    np.save(gt_dir / "000_depth.npy", np.full((8, 16), 3.0, np.float32))
    np.save(gt_dir / "001_depth.npy", np.full((8, 16), 4.0, np.float32))
    gts = CityscapesGtDepths(gt_dir)
    assert len(gts) == 2 and gts[1][0, 0] == 4.0
    assert offset_frame_name("ulm_000064_000012", -2) == "ulm_000064_000010"
    with pytest.raises(FileNotFoundError, match="not found: .*missing"):
        CityscapesPreprocessedDataset(tmp_path / "missing", ["ulm ulm_000000_000010"])
    with pytest.raises(FileNotFoundError, match="no city"):
        CityscapesEvalDataset(F.write_cityscapes_raw(tmp_path / "r"), ["aachen aachen_000000_000019"])
    with pytest.raises(ValueError, match="expected '<city>"):
        CityscapesPreprocessedDataset(F.write_cityscapes_preprocessed(tmp_path / "p"), ["ulm"])
