"""The command line shared by the benchmarks that score weights folders on the synthetic test split
(`dynamic_ceiling.py`, `pose_volume.py`): --weights (repeatable), --test-sequences, --test-frames, --threads,
--split."""
import argparse


def parser(doc: str, sequences: int, frames: int) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("--weights", action="append", default=None, help="a weights folder, or demo (repeatable)")
    ap.add_argument("--test-sequences", type=int, default=sequences)
    ap.add_argument("--test-frames", type=int, default=frames)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--split", default="test", choices=("train", "val", "test"),
                    help="the synthetic split scored (default test; train: the training seeds at the renderer's "
                         "crossing-car share, to ask whether a net fits what it was shown)")
    return ap


def each_folder(a, batch_size: int, data=None):
    """(name, model, test loader) per --weights folder (default demo), threads set: the synthetic test split at
    the folder's frame size, through `data`'s camera (a DataConfig; default the folder's own)."""
    import torch

    from dsdepth.checkpoint import load_weights_folder, resolve_weights
    from dsdepth.data.synthetic import SyntheticDataset

    torch.set_num_threads(a.threads)
    for w in a.weights or ["demo"]:
        model, cfg = load_weights_folder(resolve_weights(w, newest_without_last=True))
        d = data or cfg.data
        test = SyntheticDataset(split=a.split, num_sequences=a.test_sequences, frames_per_sequence=a.test_frames,
                                size=(cfg.model.width, cfg.model.height), seed=d.seed, sensor=d.synthetic_sensor)
        yield w, model, torch.utils.data.DataLoader(test, batch_size=batch_size, shuffle=False)


def depths_on_test_split(model, loader):
    """(truths, multi-frame depths, teacher depths): lists of H x W float arrays (metres), one per test frame."""
    import torch

    gts, preds, mono = [], [], []
    model.eval()
    with torch.no_grad():
        for batch in loader:
            out = model(batch)
            for i in range(batch["gt_depth"].shape[0]):
                gts.append(batch["gt_depth"][i, 0].numpy())
                preds.append(out.depth[i, 0].numpy())
                mono.append(out.mono_depth[i, 0].numpy())
    return gts, preds, mono
