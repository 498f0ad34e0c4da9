"""Config loading and `--set` overrides are strict: unknown keys and wrong types are one-line errors
naming the key; what `asdict` wrote (run folders, the shipped checkpoint) loads back unchanged."""
import json
import re
from dataclasses import asdict, fields, is_dataclass

import pytest

from dsdepth.config import PRESETS, Config, ConfigError, apply_overrides, get_preset
from dsdepth.predictor import DEMO_WEIGHTS


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_round_trips_through_json(name):
    # every field type the dataclasses use (new fields included) must be readable back
    cfg = get_preset(name)
    back = Config.from_dict(json.loads(cfg.to_json()))
    assert back == cfg
    assert isinstance(back.model.enc_widths, tuple) and isinstance(back.model.default_intrinsics, tuple)


def test_shipped_checkpoint_config_loads():
    d = json.loads((DEMO_WEIGHTS / "dsviz_config.json").read_text())
    cfg = Config.from_dict(d)
    assert cfg.preset == "tiny" and (cfg.model.width, cfg.model.height) == (512, 192)
    # the full DS-Depth of the current preset: both volumes, "both" fusion, APM, PD in the
    # authors' form; the networks are today's `tiny` ones at the checkpoint's own frame size (the one model
    # field `dsviz demo-run` carries besides the schedule), so the weights load into `--preset tiny --set
    # model.width=512 --set model.height=192`
    from dataclasses import replace

    from dsviz.commands.demo_run import CARRIED_MODEL

    tiny = get_preset("tiny")
    own = replace(tiny.model, **{k: getattr(cfg.model, k) for k in CARRIED_MODEL})
    assert cfg.model == own, "the shipped weights were trained with another tiny network: retrain them"
    assert cfg.loss == tiny.loss, "the shipped weights were trained with another tiny loss"
    assert cfg.model.fusion == "both" and cfg.loss.apm and cfg.loss.pyramid_distillation and cfg.loss.pd_form == "authors"
    back = json.loads(cfg.to_json())

    def subset(a, b):  # every saved key kept with its value; fields added since then take defaults
        return all(k in b and (subset(v, b[k]) if isinstance(v, dict) else v == b[k]) for k, v in a.items())

    assert subset(d, back)


def test_missing_keys_keep_their_defaults():
    # a config.json written before a field existed still loads
    cfg = Config.from_dict({"preset": "tiny", "model": {"height": 64}})
    assert cfg.model.height == 64 and cfg.model.width == Config().model.width


@pytest.mark.parametrize("d, words", [
    ({"model": {"height": "96"}}, "model.height must be int, got str '96'"),
    ({"model": {"height": 96.0}}, "model.height must be int"),
    ({"model": {"hieght": 96}}, "unknown config key 'model.hieght'"),
    ({"colour": 1}, "unknown config key 'colour'"),
    ({"model": [96]}, "model must be an object of ModelConfig fields"),
    ({"model": {"pretrained": 1}}, "model.pretrained must be bool"),
    ({"train": {"lr": "1e-4"}}, "train.lr must be float"),
    ({"train": {"lr": True}}, "train.lr must be float"),
    ({"train": {"steps": "none"}}, "train.steps must be int or null"),
    ({"model": {"enc_widths": 16}}, "model.enc_widths must be a list of int"),
    ({"model": {"enc_widths": [16, "32"]}}, "model.enc_widths[1] must be int"),
    ({"data": {"path": 3}}, "data.path must be str or null"),
    ({"preset": None}, "preset must be str"),
])
def test_from_dict_refuses_unknown_keys_and_wrong_types(d, words):
    with pytest.raises(ConfigError) as e:
        Config.from_dict(d)
    msg = str(e.value)
    assert words in msg and "\n" not in msg


def test_from_dict_accepts_what_json_gives():
    cfg = Config.from_dict({"train": {"lr": 1, "steps": None, "val_every": 5}, "data": {"path": "/x"},
                            "model": {"default_intrinsics": [1, 2, 0.5, 0.5]}})
    assert cfg.train.lr == 1.0 and isinstance(cfg.train.lr, float) and cfg.train.steps is None
    assert cfg.train.val_every == 5 and cfg.data.path == "/x"
    assert cfg.model.default_intrinsics == (1.0, 2.0, 0.5, 0.5)


def test_checkpoint_config_with_a_wrong_type_names_the_file(tmp_path):
    from dsdepth.checkpoint import CheckpointError, config_from_folder

    folder = tmp_path / "w"
    folder.mkdir()
    for f in DEMO_WEIGHTS.iterdir():
        (folder / f.name).write_bytes(f.read_bytes())
    d = json.loads((folder / "dsviz_config.json").read_text())
    d["model"]["height"] = "96"
    (folder / "dsviz_config.json").write_text(json.dumps(d))
    with pytest.raises((CheckpointError, ConfigError), match=r"dsviz_config.json.*model.height must be int"):
        config_from_folder(folder)


def test_overrides_follow_the_field_types():
    cfg = apply_overrides(get_preset("tiny"), [
        "loss.apm=false", "loss.automask=yes", "model.enc_widths=8,8,16,16", "model.dec_widths=[4, 4, 8, 8, 16]",
        "train.steps=none", "train.val_every=7", "train.lr=1e-3", "model.max_depth=80", 'model.fusion="static"',
        "model.cost_metric=l1", "data.path=/data/x", "model.default_intrinsics=0.5,1,0.5,0.5", "preset=mine"])
    assert cfg.loss.apm is False and cfg.loss.automask is True
    assert cfg.model.enc_widths == (8, 8, 16, 16) and cfg.model.dec_widths == (4, 4, 8, 8, 16)
    assert cfg.train.steps is None and cfg.train.val_every == 7 and cfg.train.lr == 1e-3
    assert cfg.model.max_depth == 80.0 and isinstance(cfg.model.max_depth, float)
    assert cfg.model.fusion == "static" and cfg.model.cost_metric == "l1" and cfg.data.path == "/data/x"
    assert cfg.model.default_intrinsics == (0.5, 1.0, 0.5, 0.5) and cfg.preset == "mine"


@pytest.mark.parametrize("item, words", [
    ("loss.nope=1", "unknown config key 'loss.nope'"),
    ("nope.apm=1", "unknown config key 'nope'"),
    ("loss.apm=maybe", "loss.apm must be bool (true/false)"),
    ("model.height=96.5", "model.height must be int"),
    ("model.height=abc", "model.height must be int"),
    ("train.lr=fast", "train.lr must be float"),
    ("train.steps=1.5", "train.steps must be int or null"),
    ("model.enc_widths=8,x", "model.enc_widths[1] must be int"),
    ("model=3", "'model' is a config section"),
    ("model.height.x=3", "'model.height' is a value"),
    ("loss.apm", "expects KEY=VALUE"),
])
def test_overrides_refuse_unknown_keys_and_wrong_types(item, words):
    cfg = get_preset("tiny")
    before = asdict(cfg)
    with pytest.raises(ConfigError) as e:
        apply_overrides(cfg, [item])
    msg = str(e.value)
    assert words in msg and "\n" not in msg, msg
    assert asdict(cfg) == before


def _other_value(tp, v):
    """A value of field type `tp` that differs from `v` (so setting it is seen)."""
    from typing import Literal, Tuple, Union, get_args, get_origin

    origin, args = get_origin(tp), get_args(tp)
    if origin is Union:  # Optional[X]: None <-> a value
        inner = next(a for a in args if a is not type(None))
        return _other_value(inner, None) if v is None else None
    if origin is Literal:
        return next(a for a in args if a != v)
    if tp is bool:
        return not v
    if tp is int:
        return 3 if v is None else v + 1
    if tp is float:
        return 0.25 if v is None else v * 2 + 0.5
    if tp is str:
        return "x" if v is None else v + "_x"
    if origin in (tuple, Tuple):
        one = args[0]
        return tuple(_other_value(one, x) for x in (v if v is not None else (1, 2)))
    raise AssertionError(f"no test value for {tp}")


def test_every_field_can_be_set_from_its_own_text():
    """Generic over the dataclasses: each field, set by `--set` text to a value that differs from the
    preset's, holds that value (a `--set` that did nothing would leave the preset's)."""
    from typing import get_type_hints

    cfg = get_preset("paper-kitti")

    def walk(obj, prefix):
        hints = get_type_hints(type(obj))
        for f in fields(obj):
            v = getattr(obj, f.name)
            if is_dataclass(v):
                yield from walk(v, prefix + f.name + ".")
            else:
                yield prefix + f.name, hints[f.name], v

    items = list(walk(cfg, ""))
    assert len(items) > 40
    for key, tp, old in items:
        v = _other_value(tp, old)
        assert v != old, key
        text = "none" if v is None else (",".join(map(str, v)) if isinstance(v, tuple) else str(v).lower()
                                         if isinstance(v, bool) else str(v))
        probe = apply_overrides(get_preset("paper-kitti"), [f"{key}={text}"])
        got = probe
        for name in key.split("."):
            got = getattr(got, name)
        assert got == v and type(got) is type(v), (key, text, got)


def test_the_parsers_follow_any_dataclass_field_types():
    """The loader and `--set` are driven by the field types, so fields added later need no code."""
    from dataclasses import dataclass, field
    from typing import List, Literal, Optional, Tuple

    from dsdepth.config import dataclass_from_dict, set_field

    @dataclass
    class Sub:
        mode: Literal["a", "b"] = "a"
        pair: Tuple[int, float] = (1, 2.0)
        xs: List[int] = field(default_factory=list)
        o: Optional[float] = None

    @dataclass
    class Top:
        sub: Sub = field(default_factory=Sub)
        n: Optional[Tuple[int, ...]] = None

    t = dataclass_from_dict(Top, {"sub": {"mode": "b", "pair": [3, 4], "xs": [1], "o": 2}, "n": [1, 2]})
    assert t == Top(Sub("b", (3, 4.0), [1], 2.0), (1, 2))
    for key, text in (("sub.mode", "a"), ("sub.pair", "5,6"), ("n", "none"), ("sub.o", "0.5"), ("sub.xs", "[7,8]")):
        set_field(t, key, text)
    assert t == Top(Sub("a", (5, 6.0), [7, 8], 0.5), None)
    for key, text, words in (("sub.mode", "c", 'sub.mode must be one of "a", "b"'),
                             ("sub.pair", "1", "sub.pair must be a list of 2 (int, float)"),
                             ("n", "1,x", "n[1] must be int"), ("sub.o", "abc", "sub.o must be float or null")):
        with pytest.raises(ConfigError, match=re.escape(words)):
            set_field(t, key, text)
    for d, words in (({"sub": {"mode": "c"}}, "sub.mode must be one of"), ({"n": "a"}, "n must be a list of int or null"),
                     ({"sub": {"pair": [1, 2, 3]}}, "got 3 values"), ({"sub": {"zz": 1}}, "unknown config key 'sub.zz'")):
        with pytest.raises(ConfigError, match=re.escape(words)):
            dataclass_from_dict(Top, d)
