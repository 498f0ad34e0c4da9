"""Bad input to `dsviz train`: one line naming the problem (or a one-line warning and the run goes on),
never a traceback. The subprocess cases run concurrently to keep the wall time down."""
import pytest

from dsviz.cli import main
from tests import real_fixtures as F
from tests.train_utils import MICRO, TRAIN_MICRO, popen, synth_cache  # noqa: F401  (fixture)


def _error_line(err: str) -> str:
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if "error:" in ln]
    assert len(lines) == 1, err
    return lines[0]


def _kitti(tmp_path):
    root = F.write_kitti(tmp_path / "kitti", n_frames=8, corrupt=(2,))
    splits = tmp_path / "splits"
    (splits / "eigen_zhou").mkdir(parents=True)
    (splits / "eigen_zhou" / "train_files.txt").write_text("\n".join(F.kitti_line(i) for i in (2, 5, 6)) + "\n")
    return root, splits


def _wrong_shape_weights(tmp_path):
    from dsdepth.checkpoint import save_weights_folder
    from dsdepth.model.model import DSDepth
    from tests.train_utils import micro_config

    cfg = micro_config()
    cfg.model.num_depth_bins = 16  # the run below builds 8 bins: encoder shapes differ
    return save_weights_folder(DSDepth(cfg.model), tmp_path / "wrong_weights")


def test_bad_paths_corrupt_image_and_wrong_weights(tmp_path, synth_cache):
    kitti, splits = _kitti(tmp_path)
    (tmp_path / "empty").mkdir()
    weights = _wrong_shape_weights(tmp_path)
    kitti_args = ["--data", "kitti", "--splits-dir", splits, "--out", tmp_path / "kitti_run"]
    runs = {
        "missing": popen([*TRAIN_MICRO, "--data-path", tmp_path / "nowhere", "--steps", "1", "--out", tmp_path / "r1"],
                         synth_cache),
        "empty": popen([*TRAIN_MICRO, "--data", "kitti", "--data-path", tmp_path / "empty", "--splits-dir", splits,
                        "--steps", "1", "--out", tmp_path / "r2"], synth_cache),
        "corrupt": popen([*TRAIN_MICRO, *kitti_args, "--data-path", kitti, "--steps", "3", "--checkpoint-every", "0"],
                         synth_cache),
        "weights": popen([*TRAIN_MICRO, "--synthetic-frames", "3", "--steps", "1", "--weights", weights,
                          "--out", tmp_path / "r4"], synth_cache),
    }
    res = {k: (p.communicate(timeout=600), p.returncode) for k, p in runs.items()}

    (_, err), rc = res["missing"]
    assert rc == 2 and "nowhere" in _error_line(err) and "does not exist" in err
    (_, err), rc = res["empty"]
    assert rc == 2 and "empty" in _error_line(err)
    (_, err), rc = res["weights"]
    line = _error_line(err)
    assert rc == 2 and "encoder.pth" in line and "shape" in line
    (out, err), rc = res["corrupt"]
    assert rc == 0, err
    assert "Traceback" not in err
    warns = [ln for ln in err.splitlines() if "0000000002.jpg" in ln]
    assert warns and all(ln.startswith("dsviz train: warning: skipping sample") for ln in warns), err
    assert "done: step 3" in out
    assert (tmp_path / "kitti_run" / "weights_3" / "encoder.pth").is_file()


@pytest.mark.parametrize("argv, words", [
    (["--set", "loss.nope=1"], "unknown config key 'loss.nope'"),
    (["--set", "loss.apm=maybe"], "loss.apm must be bool (true/false)"),
    (["--set", "model.height=96.5"], "model.height must be int"),
    (["--size", "100x64"], "multiple of 32"),
    (["--resume"], "--resume needs --out"),
    (["--teacher", "demo"], "--teacher needs --weights"),
    (["--data", "kitti", "--data-path", "."], "--splits-dir"),
])
def test_bad_flags_are_one_line(argv, words, capsys, tmp_path):
    argv = ["train", *argv] + (["--out", str(tmp_path / "r")] if "--resume" not in argv else [])
    assert main(argv) == 2
    assert words in _error_line(capsys.readouterr().err)


def test_existing_run_needs_resume(capsys, tmp_path):
    (tmp_path / "run" / "weights_5").mkdir(parents=True)
    (tmp_path / "run" / "weights_5" / "trainer_state.pth").write_bytes(b"")
    assert main(["train", "--out", str(tmp_path / "run"), *[a for k, v in MICRO.items() for a in ("--set", f"{k}={v}")]]) == 2
    assert "--resume" in _error_line(capsys.readouterr().err)
