"""Screenshot of the Viser browser in headless Chromium (software WebGL), saved to docs/viser.png.

    .venv/bin/python benchmarks/screenshot_viser.py [--weights DIR] [--frames N] [--out docs/viser.png]

Renders a short `dsviz synth` sequence (ground truth included), runs it through the model (the
demo checkpoint if there is one, else random `tiny` weights), opens `dsviz view` on it with the
ground-truth and final-depth layers accumulated along the true poses, probes one pixel so the
matching-curve panel is filled, loads the page in Chromium, and also checks the PNG export
(`client.get_render`) through the connected page.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
import types
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]


def random_weights(folder: Path) -> str:
    import torch

    from dsdepth.checkpoint import save_weights_folder
    from dsdepth.config import get_preset
    from dsdepth.model.model import DSDepth

    cfg = get_preset("tiny")
    torch.manual_seed(0)
    save_weights_folder(DSDepth(cfg.model), folder, cfg)
    return str(folder)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", help="weights folder (default: demo, else random tiny weights)")
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--out", default=str(ROOT / "docs" / "viser.png"))
    ap.add_argument("--wait", type=float, default=10.0, help="seconds for the page to draw")
    a = ap.parse_args()

    import torch

    from dsdepth.data.synthetic import write_sequences
    from dsdepth.predictor import DEMO_WEIGHTS
    from dsviz.commands.view import open_browser

    torch.set_num_threads(2)
    tmp = Path(tempfile.mkdtemp(prefix="dsviz-shot-"))
    write_sequences(tmp / "synth", sequences=1, frames=a.frames, size=(256, 96), seed=3, log=lambda *x: None)
    seq = next(p for p in (tmp / "synth").iterdir() if (p / "poses.txt").exists())
    weights = a.weights or ("demo" if (DEMO_WEIGHTS / "encoder.pth").is_file() else random_weights(tmp / "w"))
    args = types.SimpleNamespace(run=None, frames=str(seq), weights=weights, intrinsics=None, poses="gt",
                                 max_frames=None, host="127.0.0.1", port=0, device="cpu", max_depth=40.0,
                                 no_watch=True)
    t0 = time.perf_counter()
    b, th = open_browser(args)
    th.join()
    print(f"{len(b.entries)} frames predicted with {weights} in {time.perf_counter() - t0:.1f} s; {b.url}")
    b.layers.boxes["ground truth"].value = True
    b.style.accumulate.value = True
    b.style.point_size.value = 0.08
    b.show(len(b.entries) - 1)
    d = b.entries[-1].samples[0]
    H, W = d["depth"].shape[-2:]
    b.probe(len(b.entries) - 1, W // 2, H // 2 + H // 5)
    b.server.initial_camera.position = (-6.0, -7.0, -9.0)
    b.server.initial_camera.look_at = (0.0, 0.0, 12.0)
    print(f"{b.drawn_points():,} points drawn")

    from playwright.sync_api import sync_playwright

    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(b.url)
        page.wait_for_timeout(a.wait * 1000)
        # viser's "software WebGL" notice would cover the scene; it is expected here
        page.add_style_tag(content=".mantine-Notifications-root, .mantine-Notification-root {display: none !important}")
        # nodes fade in over seconds under software WebGL: shoot until two shots agree
        prev = None
        for k in range(8):
            png = page.screenshot(path=str(out), timeout=240_000)
            if png == prev:
                break
            prev = png
            page.wait_for_timeout(5000)
        print(f"page stable after {k} extra shots")
        clients = list(b.server.get_clients().values())
        if clients:
            png = b.export_png(clients[0], tmp / "view.png", height=360, width=640)
            import cv2
            img = cv2.imread(str(png))
            print(f"PNG export through the page: {png} {img.shape[1]}x{img.shape[0]}, mean {img.mean():.1f}")
        else:
            print("no client connected: PNG export not checked")
        browser.close()
    b.stop()
    print(f"screenshot -> {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
