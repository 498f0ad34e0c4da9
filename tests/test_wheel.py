"""The package as a user gets it: build the wheel from a clean copy of the checkout, install it
(non-editable) into a throwaway environment, and from a folder outside the checkout run
`dsviz infer --weights demo` on a shipped example and list the examples, with nothing but the
installed files. torch and the other dependencies come from this interpreter's site-packages
through a .pth file written after the install, so nothing is downloaded but the build backend
(setuptools, from PyPI or pip's cache, as `pip wheel` always does)."""
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parent.parent
SKIP_COPY = shutil.ignore_patterns(".git", ".venv", "build", "dist", "runs", "*.egg-info", "__pycache__",
                                   ".pytest_cache", ".cache", "node_modules", ".venv-*", "*.rrd")


def _run(cmd, cwd, env=None, timeout=600):
    r = subprocess.run([str(c) for c in cmd], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{cmd[:4]} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


def _dependency_dirs():
    """This interpreter's site-packages folders (torch, numpy, ...), none of which may hold the
    project itself: the installed wheel must be the only dsdepth/dsviz the environment can see."""
    dirs = [p for p in sys.path if p.rstrip("/").endswith(("site-packages", "dist-packages")) and Path(p).is_dir()]
    for d in dirs:
        assert not (Path(d) / "dsdepth").exists(), f"{d} holds a dsdepth package; the wheel test needs an editable install"
    return dirs


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, dsviz script, env) of a fresh environment holding only the built wheel."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(REPO, src, ignore=SKIP_COPY)  # a clean tree: no stale build/ leaks into the wheel
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--disable-pip-version-check", "-q",
          "-w", tmp / "dist", src], cwd=tmp)
    wheels = list((tmp / "dist").glob("dsviz-*.whl"))
    assert len(wheels) == 1, wheels
    env_dir = tmp / "env"
    _run([sys.executable, "-m", "venv", "--without-pip", env_dir], cwd=tmp)
    py = env_dir / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", py, "install", "--no-deps", "--no-index",
          "--disable-pip-version-check", "-q", wheels[0]], cwd=tmp)
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=tmp).stdout.strip())
    assert (site / "dsdepth" / "_assets" / "demo_weights" / "encoder.pth").is_file()
    (site / "dsviz_test_deps.pth").write_text("\n".join(_dependency_dirs()) + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "DSVIZ_DEBUG")}
    env.update(OMP_NUM_THREADS="1", RERUN_TELEMETRY_ENABLED="false", GRADIO_ANALYTICS_ENABLED="False",
               XDG_CACHE_HOME=str(tmp / "cache"), VIRTUAL_ENV=str(env_dir))
    outside = tmp / "elsewhere"
    outside.mkdir()
    return py, env_dir / "bin" / "dsviz", env, env_dir, outside


PROBE = """
import json, dsdepth, dsviz
from dsdepth.predictor import DEMO_WEIGHTS
from dsviz.gradio import io  # what the Gradio page lists
ex = io.list_examples()
print(json.dumps({"dsdepth": dsdepth.__file__, "dsviz": dsviz.__file__, "weights": str(DEMO_WEIGHTS),
                  "examples": [[e["name"], e["prev"], e["cur"], e["depth"], e["K"] is not None] for e in ex]}))
"""


@pytest.mark.slow  # builds a wheel and a virtual environment, then one inference: ~15 s idle, more when shared
def test_wheel_installs_and_runs_the_demo_outside_the_checkout(installed):
    py, dsviz, env, env_dir, outside = installed
    info = json.loads(_run([py, "-c", PROBE], cwd=outside, env=env).stdout.strip().splitlines()[-1])
    for key in ("dsdepth", "dsviz", "weights"):  # the installed copy, not the checkout
        assert Path(info[key]).resolve().is_relative_to(env_dir.resolve()), (key, info[key])
    names = [e[0] for e in info["examples"]]
    assert names == ["scene0", "scene1", "scene2"], names
    for name, prev, cur, depth, has_K in info["examples"]:
        for f in (prev, cur, depth):
            assert Path(f).is_file() and Path(f).resolve().is_relative_to(env_dir.resolve()), f
        assert has_K, name

    prev, cur = info["examples"][0][1:3]
    r = _run([dsviz, "infer", "--weights", "demo", "--prev", prev, "--cur", cur, "--out", "pred.npz"],
             cwd=outside, env=env)
    assert "-> pred.npz" in r.stdout, r.stdout
    with np.load(outside / "pred.npz") as z:
        depth = z["depth_full"]
        assert depth.shape[::-1] == tuple(z["input_size"]) == Image.open(cur).size  # the example's own size
        assert np.isfinite(depth).all() and depth.min() > 0
        assert "cost_static" in z.files and "fusion_choice" in z.files


@pytest.mark.slow
def test_installed_demo_run_refuses_without_the_shipped_weights(installed):
    """An install that lost its package data stops with one line instead of training from random weights."""
    py, dsviz, env, env_dir, outside = installed
    site = Path(_run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], cwd=outside).stdout.strip())
    weights = site / "dsdepth" / "_assets" / "demo_weights"
    moved = weights.with_name("demo_weights.away")
    weights.rename(moved)
    try:
        r = subprocess.run([str(dsviz), "demo-run", "--steps", "1", "--no-rerun", "--out", "runs/demo"], cwd=outside,
                           env=env, capture_output=True, text=True, timeout=300)
    finally:
        moved.rename(weights)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "demo checkpoint" in lines[0] and "--from-scratch" in lines[0], r.stderr
    assert not (outside / "runs" / "demo" / "weights_1").exists()
