"""The official weights-folder layout: strict loading, round trips, one-line errors."""
import json
from pathlib import Path

import pytest
import torch

from dsdepth.checkpoint import (CheckpointError, PARTS, config_from_folder, load_weights_folder,
                                save_weights_folder)
from dsdepth.config import get_preset
from dsdepth.model.model import DSDepth
from tests.conftest import make_batch

# every key and tensor shape of the authors' published weights folder (640x192, 96 bins): data, in the repo
MANIFEST = Path(__file__).resolve().parent / "data" / "official_checkpoint_manifest.json"


def write_manifest_folder(folder: Path, seed=0, drop=None, reshape=None):
    """A folder shaped like the authors' published one: random tensors of the manifest's shapes."""
    man = json.loads(MANIFEST.read_text())
    g = torch.Generator().manual_seed(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for part, spec in man.items():
        sd = {}
        for k, shape in spec.items():
            if (part, k) == drop:
                continue
            if shape == "int":
                sd[k] = {"height": 192, "width": 640}[k]
            elif shape == "float":
                sd[k] = {"min_depth_bin": 2.5, "max_depth_bin": 61.0}[k]
            elif k.endswith("num_batches_tracked"):
                sd[k] = torch.tensor(7)
            else:
                if (part, k) == (reshape or (None, None))[:2]:
                    shape = reshape[2]
                sd[k] = torch.rand(shape, generator=g) * 0.1 + (1.0 if "running_var" in k else 0.0)
        torch.save(sd, folder / f"{part}.pth")
    return folder


def test_official_manifest_folder_loads_strictly(tmp_path):
    folder = write_manifest_folder(tmp_path / "official")
    cfg = config_from_folder(folder)
    assert (cfg.model.width, cfg.model.height) == (640, 192)
    assert cfg.model.fusion == "both" and cfg.model.num_depth_bins == 96
    model, _ = load_weights_folder(folder)
    assert float(model.min_depth_bin) == pytest.approx(2.5) and float(model.max_depth_bin) == pytest.approx(61.0)
    # every learned tensor (and buffer) of every part came from the folder, under its own name
    man = json.loads(MANIFEST.read_text())
    compared = 0
    for part in PARTS:
        sd = torch.load(folder / f"{part}.pth", weights_only=True)
        own = getattr(model, part).state_dict()
        assert own, part
        for k, v in own.items():
            assert k in sd, (part, k)
            assert torch.equal(v, sd[k]), (part, k)
            compared += 1
        # what the folder holds beyond the model's tensors: the encoder's scalars and constant pixel grids
        extra = set(sd) - set(own)
        assert all(k in ("height", "width", "min_depth_bin", "max_depth_bin") or k.startswith("backprojector.")
                   for k in extra), (part, sorted(extra))
    assert compared == sum(len(man[p]) for p in PARTS) - sum(
        1 for p in PARTS for k in man[p] if k in ("height", "width", "min_depth_bin", "max_depth_bin")
        or k.startswith("backprojector."))


def test_round_trip_reproduces_outputs_exactly(tmp_path):
    cfg = get_preset("tiny")
    torch.manual_seed(0)
    model = DSDepth(cfg.model).eval()
    model.min_depth_bin.fill_(1.7)
    batch = make_batch(cfg.model, batch_size=1)
    with torch.no_grad():
        a = model(batch)
    save_weights_folder(model, tmp_path / "w", cfg)
    assert sorted(p.name for p in (tmp_path / "w").iterdir()) == sorted(
        [f"{p}.pth" for p in PARTS] + ["dsviz_config.json"])
    enc = torch.load(tmp_path / "w" / "encoder.pth", weights_only=True)
    assert enc["height"] == 96 and enc["width"] == 256 and enc["min_depth_bin"] == pytest.approx(1.7)
    loaded, cfg2 = load_weights_folder(tmp_path / "w")
    assert cfg2.preset == "tiny"
    with torch.no_grad():
        b = loaded(batch)
    assert torch.equal(a.depth, b.depth) and torch.equal(a.mono_depth, b.mono_depth)
    # saving over an existing folder replaces it whole, leaving no temporary folders behind
    save_weights_folder(loaded, tmp_path / "w", cfg2)
    assert [p.name for p in tmp_path.iterdir()] == ["w"]


def _one_line(e):
    s = str(e.value)
    assert "\n" not in s
    return s


def test_missing_key_names_file_and_key(tmp_path):
    folder = write_manifest_folder(tmp_path / "o", drop=("depth", "decoder.5.conv.conv.bias"))
    with pytest.raises(CheckpointError) as e:
        load_weights_folder(folder)
    s = _one_line(e)
    assert "depth.pth" in s and "decoder.5.conv.conv.bias" in s and "[64]" in s


def test_misshaped_tensor_names_shapes(tmp_path):
    folder = write_manifest_folder(tmp_path / "o", reshape=("pose", "net.3.weight", [6, 256, 1, 1]))
    with pytest.raises(CheckpointError) as e:
        load_weights_folder(folder)
    s = _one_line(e)
    assert "pose.pth" in s and "net.3.weight" in s and "[6, 256, 1, 1]" in s and "[12, 256, 1, 1]" in s


def test_missing_file_and_corrupt_file(tmp_path):
    folder = write_manifest_folder(tmp_path / "o")
    (folder / "mono_depth.pth").unlink()
    with pytest.raises(CheckpointError) as e:
        load_weights_folder(folder)
    assert "mono_depth.pth" in _one_line(e)
    write_manifest_folder(folder)
    (folder / "pose.pth").write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError) as e:
        load_weights_folder(folder)
    assert "pose.pth" in _one_line(e)
    with pytest.raises(FileNotFoundError):
        load_weights_folder(tmp_path / "nowhere")


def test_manydepth_folder_is_recognised(tmp_path):
    folder = write_manifest_folder(tmp_path / "md")
    enc = torch.load(folder / "encoder.pth", weights_only=True)
    enc = {k: v for k, v in enc.items() if not k.startswith("reduce.")}
    enc["prematching_conv.0.weight"] = torch.zeros(16, 64, 1, 1)
    torch.save(enc, folder / "encoder.pth")
    (folder / "flow.pth").unlink()
    with pytest.raises(CheckpointError) as e:
        config_from_folder(folder)
    assert "ManyDepth" in _one_line(e)


def test_tiny_weights_into_paper_model_fail_clearly(tmp_path):
    save_weights_folder(DSDepth(get_preset("tiny").model), tmp_path / "tiny", get_preset("tiny"))
    model = DSDepth(get_preset("paper-kitti").model)
    from dsdepth.checkpoint import load_state_into
    with pytest.raises(CheckpointError) as e:
        load_state_into(model, tmp_path / "tiny")
    assert "encoder.pth" in _one_line(e)


def test_weights_of_another_frame_size_load_only_when_asked(tmp_path):
    """Inference refuses a folder saved for another size (the residual flow is in units of the image
    size); a training start at a new size (`train.weights_any_size`) takes every tensor as it is."""
    from dsdepth.checkpoint import load_state_into
    cfg = get_preset("tiny")
    torch.manual_seed(0)
    save_weights_folder(DSDepth(cfg.model), tmp_path / "small", cfg)
    big = get_preset("tiny").model
    big.width, big.height = 512, 192
    model = DSDepth(big)
    with pytest.raises(CheckpointError) as e:
        load_state_into(model, tmp_path / "small")
    assert "saved for 256x96 but the model is 512x192" in _one_line(e)
    load_state_into(model, tmp_path / "small", any_size=True)
    torch.manual_seed(0)
    small = DSDepth(cfg.model)
    for (k, a), b in zip(model.state_dict().items(), small.state_dict().values()):
        if a.shape == b.shape and not k.startswith("encoder.backprojector"):
            assert torch.equal(a, b), k


def test_a_wider_decoder_computes_the_narrow_ones_disparities():
    """widen_depth_decoder: every scale's disparity equal to the narrow decoder's on random features; the
    new channels are live (their read-out weights get a gradient); a narrower target is refused."""
    from dsdepth.model.networks.decoders import DepthDecoder, widen_depth_decoder

    torch.manual_seed(0)
    enc = (16, 16, 32, 64, 128)
    narrow, wide = DepthDecoder(enc, (8, 16, 32, 64, 128)), DepthDecoder(enc, (16, 32, 64, 128, 256))
    widen_depth_decoder(narrow, wide)
    feats = [torch.randn(2, c, 48 // 2 ** i, 128 // 2 ** i) for i, c in enumerate(enc)]
    a, b = narrow(feats), wide(feats)
    for s in range(4):
        assert torch.allclose(a[s], b[s], atol=1e-6), s
    assert not torch.allclose(wide.decoder[1].conv.conv.weight, torch.zeros(()))
    sum(v.sum() for v in wide(feats).values()).backward()
    head = wide.decoder[10].conv.weight.grad[0, 8:]  # scale 0's read-out of the 8 new channels
    assert head.abs().sum() > 0
    with pytest.raises(ValueError, match="at least"):
        widen_depth_decoder(wide, narrow)


def test_a_decoder_given_the_image_at_full_resolution_starts_as_the_one_without():
    """image_channels: upconv(0, 1) reads the image too; widened from a decoder without, it computes the same
    disparities whatever the image, and forgetting the image is a clear error."""
    from dsdepth.model.networks.decoders import DepthDecoder, widen_depth_decoder

    torch.manual_seed(1)
    enc = (16, 16, 32, 64, 128)
    plain, seeing = DepthDecoder(enc, (8, 16, 32, 64, 128)), DepthDecoder(enc, (8, 16, 32, 64, 128), image_channels=3)
    assert seeing.decoder[9].conv.conv.in_channels == 8 + 3
    widen_depth_decoder(plain, seeing)
    feats = [torch.randn(1, c, 48 // 2 ** i, 128 // 2 ** i) for i, c in enumerate(enc)]
    a, b = plain(feats), seeing(feats, image=torch.randn(1, 3, 96, 256))
    assert all(torch.allclose(a[s], b[s], atol=1e-6) for s in range(4))
    with pytest.raises(ValueError, match="pass image="):
        seeing(feats)
    with pytest.raises(ValueError, match="image channels"):
        widen_depth_decoder(seeing, DepthDecoder(enc, (8, 16, 32, 64, 128), image_channels=1))


@pytest.mark.parametrize("widths, image_skip, says", [
    ((16, 32, 64, 128, 256), False, "widened from (8, 16, 32, 64, 128) to (16, 32, 64, 128, 256) with"),
    (None, True, "decoder given the image at full resolution with"),
])
def test_training_from_a_narrower_checkpoint_widens_its_multi_frame_decoder(widths, image_skip, says):
    """`load_weights` into a model whose `model.multi_dec_widths` is wider than the folder's (or whose decoder
    reads the image, `model.decoder_image_skip`): the same depth as the folder's own model, the teacher's
    decoder untouched, and one log line saying so."""
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.predictor import resolve_weights
    from dsdepth.training.pretrain import load_weights

    folder = resolve_weights("demo")
    narrow, cfg = load_weights_folder(folder)
    cfg.model.multi_dec_widths, cfg.model.decoder_image_skip = widths, image_skip
    wide = DSDepth(cfg.model)
    lines = []
    load_weights(wide, folder, log=lines.append)
    assert wide.depth.num_ch_dec == (widths or cfg.model.dec_widths) and wide.mono_depth.num_ch_dec == narrow.mono_depth.num_ch_dec
    assert wide.depth.image_channels == (3 if image_skip else 0)
    assert len(lines) == 1 and says in lines[0], lines
    ds = SyntheticDataset(split="test", num_sequences=1, frames_per_sequence=3, size=(cfg.model.width, cfg.model.height),
                          seed=cfg.data.seed, sensor=cfg.data.synthetic_sensor)
    batch = {k: (v[None] if torch.is_tensor(v) else v) for k, v in ds[0].items()}
    with torch.no_grad():
        a, b = narrow.eval()(batch), wide.eval()(batch)
    assert torch.allclose(a.depth, b.depth, rtol=1e-4) and torch.equal(a.mono_depth, b.mono_depth)
    cfg.model.multi_dec_widths = (8, 8, 32, 64, 128)  # narrower somewhere: not a widening, a clear error
    with pytest.raises(CheckpointError):
        load_weights(DSDepth(cfg.model), folder, log=lines.append)


def _grown_from_a_plain_flow_net(tmp_path, **grow):
    """(model of a folder whose flow net has neither a correlation volume nor a block match, the same model with
    `grow` set (model fields) loaded from that folder by `load_weights`, its log lines, a test batch of that size):
    the shipped folder with those two switched off and a fresh flow net."""
    from dataclasses import replace

    from dsdepth.checkpoint import save_weights_folder
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.predictor import resolve_weights
    from dsdepth.training.pretrain import load_weights

    shipped, cfg = load_weights_folder(resolve_weights("demo"))
    cfg = replace(cfg, model=replace(cfg.model, flow_correlation=0, flow_block_match=0))
    torch.manual_seed(0)
    plain = DSDepth(cfg.model)
    mine = plain.state_dict()
    plain.load_state_dict({k: v for k, v in shipped.state_dict().items() if not k.startswith("flow.")} |
                          {k: v for k, v in mine.items() if k.startswith("flow.")})
    folder = save_weights_folder(plain, tmp_path / "plain", cfg)
    grown = DSDepth(replace(cfg.model, **grow))
    lines = []
    load_weights(grown, folder, log=lines.append)
    ds = SyntheticDataset(split="test", num_sequences=1, frames_per_sequence=3, size=(cfg.model.width, cfg.model.height),
                          seed=cfg.data.seed, sensor=cfg.data.synthetic_sensor)
    batch = {k: (v[None] if torch.is_tensor(v) else v) for k, v in ds[0].items()}
    return plain.eval(), grown.eval(), lines, batch


def _same_outputs(a, b) -> bool:
    return torch.equal(a.depth, b.depth) and all(torch.equal(a.residual_flow[f][s], b.residual_flow[f][s])
                                                 for f in a.residual_flow for s in range(4))


def test_a_flow_net_given_a_correlation_volume_keeps_its_flow_and_learns_through_it(tmp_path):
    """`load_weights` into a model with `model.flow_correlation` from a folder without it: the same residual flow
    and depth as the folder's own model, one log line saying so, and a gradient on the correlation encoder once
    conv4's (zero) weights on its channels have moved."""
    plain, corr, lines, batch = _grown_from_a_plain_flow_net(tmp_path, flow_correlation=2)
    assert len(lines) == 1 and "given a correlation volume (radius 2) with its flow kept" in lines[0], lines
    assert corr.flow.conv4[0].weight.shape[1] == plain.flow.conv4[0].weight.shape[1] + 25
    with torch.no_grad():
        assert _same_outputs(plain(batch), corr(batch))
    x = torch.rand(1, 12, 32, 64)
    corr.flow.conv4[0].weight.data[:, -25:] = 0.01  # as after a step: the correlation encoder now gets a gradient
    corr.flow(x)[0].square().sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in corr.flow.corr.parameters())


def test_a_flow_net_given_a_block_match_keeps_its_flow(tmp_path):
    """`load_weights` into a model with `model.flow_block_match` from a folder without it: one log line saying
    so, the same residual flow and depth as the folder's own model (zero weights on the match's features and
    closed gates), and the flow moves once a gate opens."""
    plain, matched, lines, batch = _grown_from_a_plain_flow_net(tmp_path, flow_block_match=3)
    assert len(lines) == 1 and "given a block match (radius 3 cells) with its flow kept" in lines[0], lines
    with torch.no_grad():
        a = plain(batch)
        assert _same_outputs(a, matched(batch))
        matched.flow.gate1.bias.fill_(1.0)
        c = matched(batch)
    assert not torch.equal(a.residual_flow[-1][0], c.residual_flow[-1][0])


def test_a_block_match_given_gates_that_read_it_keeps_its_flow_and_the_reverse_is_refused(tmp_path):
    """`load_weights` of the shipped folder (a block match, gates of the decoder's features) into a model with
    `model.flow_match_gate`: one log line saying so, the same flow and depth (zero weights on the match's features
    in each gate), and the flow moves once a gate reads the match; a folder with such gates does not load into a
    net without them."""
    from dataclasses import replace

    from dsdepth.checkpoint import CheckpointError, save_weights_folder
    from dsdepth.data.synthetic import SyntheticDataset
    from dsdepth.predictor import resolve_weights
    from dsdepth.training.pretrain import load_weights

    shipped, cfg = load_weights_folder(resolve_weights("demo"))
    assert cfg.model.flow_block_match > 0 and not cfg.model.flow_match_gate
    gated = DSDepth(replace(cfg.model, flow_match_gate=True))
    lines = []
    load_weights(gated, resolve_weights("demo"), log=lines.append)
    assert len(lines) == 1 and "given gates that read the match with its flow kept" in lines[0], lines
    assert gated.flow.gate1.weight.shape[1] == shipped.flow.gate1.weight.shape[1] + 6  # the features and the evidence
    ds = SyntheticDataset(split="test", num_sequences=1, frames_per_sequence=3, size=(cfg.model.width, cfg.model.height),
                          seed=cfg.data.seed, sensor=cfg.data.synthetic_sensor)
    batch = {k: (v[None] if torch.is_tensor(v) else v) for k, v in ds[0].items()}
    shipped.eval(), gated.eval()
    with torch.no_grad():
        a = shipped(batch)
        assert _same_outputs(a, gated(batch))
        gated.flow.gate1.weight[:, -1] = 1.0  # the gate opens where the match gains over no motion
        assert not torch.equal(a.residual_flow[-1][0], gated(batch).residual_flow[-1][0])
    folder = save_weights_folder(gated, tmp_path / "gated", replace(cfg, model=gated.cfg))
    with pytest.raises(CheckpointError):
        load_weights(DSDepth(cfg.model), folder, log=lambda s: None)
