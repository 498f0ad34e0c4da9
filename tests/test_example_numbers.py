"""The page and `dsviz eval` agree on the shipped examples: for each example pair the Gradio page's
diagnostic numbers (its oracle's included) are the numbers `dsviz eval --data-path assets/examples/<name>`
prints in its JSON, and each runs on the example's own K.txt."""
import json

import numpy as np
import pytest

from dsviz.cli import main
from dsviz.examples import EXAMPLES_DIR, list_examples


@pytest.fixture(scope="module")
def app():
    import os

    old = os.environ.get("DSVIZ_NO_COMPILE")
    os.environ["DSVIZ_NO_COMPILE"] = "1"  # eager in both, so the two runs are the same arithmetic
    from dsviz.gradio.page import DemoApp

    a = DemoApp("demo", threads=1, warm_up=0)
    yield a
    a.close()
    if old is None:
        os.environ.pop("DSVIZ_NO_COMPILE", None)
    else:
        os.environ["DSVIZ_NO_COMPILE"] = old


@pytest.mark.parametrize("name", [e["name"] for e in list_examples()])
def test_page_numbers_equal_dsviz_eval(app, name, tmp_path, capsys):
    ex = EXAMPLES_DIR / name
    K = np.loadtxt(ex / "K.txt")
    # the example row's fields (its K.txt), motion blank: the pose net, as `dsviz eval` runs
    r = app.analyse(str(ex / "prev.png"), str(ex / "cur.png"), K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    assert f"cx={K[0, 2]:.1f}" in r["status"] and f"example {name}'s K.txt" in r["status"]
    page = r["metrics"]
    assert page is not None and page["oracle/top1/all"] > 0.05  # the oracle finds depths on its true K
    out = tmp_path / "eval.json"
    assert main(["eval", "--weights", "demo", "--data", "synthetic", "--data-path", str(ex), "--json", str(out)]) == 0
    assert "differ from the camera" not in capsys.readouterr().out  # the examples are the tiny camera's windows
    ev = json.loads(out.read_text())["diagnostics"]
    oracle = [k for k in page if k.startswith("oracle/")]
    assert len(oracle) > 10
    for k in oracle + ["depth/abs_rel/all", "static/top1/all", "fused/top1/all"]:
        a, b = page[k], ev[k]
        assert (np.isnan(a) and (b is None or np.isnan(b))) or a == pytest.approx(b, rel=1e-6, abs=1e-9), k


def test_page_warns_when_the_frames_do_not_move(app):
    """Identical frames (an example's current frame twice) and black frames: the page's warnings and its
    status line say the volumes see no parallax."""
    from dsdepth.predictor import NO_MOTION

    cur = str(EXAMPLES_DIR / "scene0" / "cur.png")
    black = np.zeros((96, 256, 3), np.uint8)
    for prev_, cur_ in ((cur, cur), (black, black)):
        r = app.analyse(prev_, cur_)
        assert any(m.startswith(NO_MOTION) for m in r["warnings"]), r["warnings"]
        assert f"- warning: {NO_MOTION}" in r["status"]
    assert not any(m.startswith(NO_MOTION) for m in app.analyse(str(EXAMPLES_DIR / "scene0" / "prev.png"), cur)["warnings"])
