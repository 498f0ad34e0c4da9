"""The Gradio page in headless Chromium (Playwright from PyPI driving Debian's /usr/bin/chromium):
upload two frames (a shipped example: its truth gives the oracle and the diagnostic numbers' table),
run, wait for the outputs, click a pixel, the curve changes; the page is
screenshotted (to the test's tmp folder; `DSVIZ_SCREENSHOT=docs/gradio.png` refreshes the README's)."""
import os
import socket
import time
from pathlib import Path

import pytest
from PIL import Image

from dsviz.examples import EXAMPLES_DIR

import gradio  # noqa: F401,E402  (a hard dependency: an import error fails, never skips)
from playwright import sync_api  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run",
        # software WebGL, so gr.Model3D draws the cloud instead of an empty box
        "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]
ROOT = Path(__file__).resolve().parent.parent
EX = EXAMPLES_DIR / "scene0"
CUR_SRC = "(document.querySelector('#cur img') || {}).src || ''"  # the current frame's shown image

pytestmark = [pytest.mark.browser]


@pytest.fixture(scope="module")
def url():
    from dsdepth.predictor import DEMO_WEIGHTS
    from dsviz.gradio.page import DemoApp

    weights = "demo" if (DEMO_WEIGHTS / "encoder.pth").is_file() else None
    if weights is None:  # before the checkpoint is shipped: a random tiny model
        import tempfile

        from dsdepth.checkpoint import save_weights_folder
        from dsdepth.config import get_preset
        from dsdepth.model.model import DSDepth

        cfg = get_preset("tiny")
        cfg.model.pretrained = False
        weights = str(save_weights_folder(DSDepth(cfg.model), Path(tempfile.mkdtemp()) / "tiny", cfg))
    import torch

    threads = torch.get_num_threads()
    app = DemoApp(weights, threads=1, warm_up=1)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    app.launch(port=port, prevent_thread_lock=True, quiet=True)
    yield f"http://127.0.0.1:{port}/"
    app.close()
    torch.set_num_threads(threads)


def _open_page(browser, url):
    """A 1400x900 page on the app, its JS errors collected, once the Run button is there."""
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    page.wait_for_selector("#run", timeout=60_000)
    return page, errors


def test_upload_run_click_curve(url, tmp_path):
    assert Path(CHROMIUM).exists(), f"{CHROMIUM} missing: `make apt` installs Debian's chromium"
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        try:
            page, errors = _open_page(browser, url)
            page.set_input_files("#prev input[type=file]", str(EX / "prev.png"))
            page.set_input_files("#cur input[type=file]", str(EX / "cur.png"))
            page.wait_for_selector("#cur img", timeout=30_000)
            page.wait_for_selector("#prev img", timeout=30_000)
            page.click("#run")
            page.wait_for_selector("#curve .js-plotly-plot .gtitle", timeout=90_000)  # products.curve_figure
            for k in ("depth", "mono_depth", "lowest_cost_depth_static", "lowest_cost_depth_oracle", "fusion_choice",
                      "residual_flow", "probe"):
                page.wait_for_selector(f"#{k} img", timeout=30_000)
            assert "frames -> network" in page.inner_text("#status")
            import numpy as np  # an uploaded example is recognised by its pixels and runs on its own K.txt

            K = np.loadtxt(EX / "K.txt")
            assert (f"cx={K[0, 2]:.1f} cy={K[1, 2]:.1f} px from example {EX.name}'s K.txt (recognised by its pixels)"
                    in page.inner_text("#status"))
            # the example's truth: the diagnostic numbers as a table, the oracle in the chart's legend
            page.wait_for_selector("#diag_metrics table", timeout=30_000)
            table = page.inner_text("#diag_metrics table")
            assert "oracle (RGB, true motion): top-1" in table and "moving" in table
            assert "oracle (RGB, true motion)" in page.inner_text("#curve")
            before = page.text_content("#curve .gtitle")  # an SVG text node
            probe = page.locator("#probe img")
            probe.scroll_into_view_if_needed()
            box = probe.bounding_box()
            probe.click(position={"x": box["width"] * 0.3, "y": box["height"] * 0.6})
            page.wait_for_function("s => { const t = document.querySelector('#curve .gtitle'); "
                                   "return t && t.textContent !== s; }", arg=before, timeout=60_000)
            assert "complementary" in page.inner_text("#curve")  # the legend of the one chart
            x = float(page.input_value("#probe_x input"))
            width = Image.open(EX / "cur.png").size[0]
            assert abs(x - 0.3 * width) < 4 * width / 256, x  # the clicked pixel, in pixels of the frame
            assert not errors, errors
            page.locator("#cloud").scroll_into_view_if_needed()
            time.sleep(6)  # the software-rendered 3-D view needs a few seconds
            page.evaluate("window.scrollTo(0, 0)")
            shot = Path(os.environ.get("DSVIZ_SCREENSHOT") or tmp_path / "gradio.png")
            shot = shot if shot.is_absolute() else ROOT / shot
            shot.parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(shot), full_page=True)
            assert shot.stat().st_size > 50_000
        finally:
            browser.close()


def test_each_example_row_runs_on_its_own_K(url, tmp_path):
    """Clicks every example row, then Run: no output shows an error (gradio writes "Error" into every
    output of a failed event), the status line names the example's K.txt and its values, the known-motion row runs on its whole
    pose.txt. Screenshots of scene1 and scene2 go to $DSVIZ_SHOTS (default: the test's tmp folder)."""
    import numpy as np

    from dsviz.examples import list_examples

    shots = Path(os.environ.get("DSVIZ_SHOTS") or tmp_path)
    shots.mkdir(parents=True, exist_ok=True)
    examples = list_examples()
    assert len(examples) >= 3
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        try:
            page, errors = _open_page(browser, url)
            rows = page.locator("button.gallery-item")
            rows.first.wait_for(timeout=60_000)  # the gallery can render after #run on a busy machine
            assert rows.count() == len(examples)
            for i, e in enumerate(examples):
                K = np.loadtxt(Path(e["dir"]) / "K.txt")
                before = page.evaluate(CUR_SRC)
                rows.nth(i).click()
                # Run only once the row's frames have replaced the last row's: on a busy machine the
                # example's load can still be under way when the click returns, and Run would then send
                # the previous row's frames (the status would name the previous example).
                page.wait_for_function(f"b => {{ const s = {CUR_SRC}; return s && s !== b; }}", arg=before,
                                       timeout=60_000)
                page.click("#run")
                want = f"cx={K[0, 2]:.1f} cy={K[1, 2]:.1f} px from example {e['name']}'s K.txt"
                try:
                    page.wait_for_function("w => { const s = document.querySelector('#status');"
                                           " return s && s.innerText.includes(w); }", arg=want, timeout=180_000)
                except sync_api.TimeoutError:
                    raise AssertionError(f"{e['name']}: the status never named {want!r}; it reads "
                                         f"{page.inner_text('#status')!r}") from None
                for k in ("depth", "lowest_cost_depth_static", "lowest_cost_depth_oracle", "fusion_choice", "probe"):
                    page.wait_for_selector(f"#{k} img", timeout=30_000)
                page.wait_for_selector("#diag_metrics table", timeout=30_000)
                status = page.inner_text("#status")
                assert f"fx={K[0, 0]:.1f} fy={K[1, 1]:.1f}" in status, status
                if "known motion" in rows.nth(i).inner_text():
                    assert f"camera motion: example {e['name']}'s pose.txt (rotation and translation)" in status
                assert page.get_by_text("Error", exact=True).count() == 0, f"{e['name']}: an output shows an error"
                assert "oracle (RGB, true motion): top-1" in page.inner_text("#diag_metrics table")
                if e["name"] in ("scene1", "scene2"):
                    page.locator("#cloud").scroll_into_view_if_needed()
                    time.sleep(6)  # the software-rendered 3-D view needs a few seconds
                    page.evaluate("window.scrollTo(0, 0)")
                    page.screenshot(path=str(shots / f"{e['name']}.png"), full_page=True)
            assert not errors, errors
        finally:
            browser.close()
