"""Screenshot of a dsviz recording in Rerun's web viewer, served locally, in headless Chromium.

    .venv/bin/python benchmarks/screenshot_rerun.py RECORDING.rrd [--out docs/rerun.png] [--wait 120]
        [--click X,Y ...]   click these viewport points first, in order (egui draws on a canvas: a tab is
                            clicked by where it is; at 1800x1000 "sample 1" is 142,49)

Uses Debian's /usr/bin/chromium through Playwright (never a downloaded browser) with software
WebGL; under swiftshader the viewer needs ~20-25 s for a small recording and ~120 s for the
16 MB `make demo` one before every view is drawn.
"""
from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

CHROMIUM_ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout: float = 30.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.3)
    raise TimeoutError(f"nothing listens on port {port} after {timeout:.0f} s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recording")
    ap.add_argument("--out", default="docs/rerun.png")
    ap.add_argument("--wait", type=float, default=120.0)
    ap.add_argument("--size", default="1800x1000", help="viewport WxH")
    ap.add_argument("--click", action="append", default=[], metavar="X,Y",
                    help="a viewport point (pixels) to click before the shot, e.g. a tab; repeatable")
    args = ap.parse_args(argv)
    rrd = Path(args.recording)
    if not rrd.is_file():
        raise SystemExit(f"error: {rrd} does not exist")
    web, grpc = free_port(), free_port()
    env = dict(os.environ, RERUN_TELEMETRY_ENABLED="false")
    server = subprocess.Popen([sys.executable, "-m", "rerun", "--bind", "127.0.0.1", "--serve-web", "--web-viewer-port", str(web),
                               "--port", str(grpc), str(rrd)], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)  # `python -m rerun` runs the viewer binary as a child: stop the group
    try:
        wait_for_port(web)
        wait_for_port(grpc)
        from playwright.sync_api import sync_playwright

        w, h = (int(v) for v in args.size.split("x"))
        url = f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path="/usr/bin/chromium", headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": w, "height": h})
            page.goto(url)
            time.sleep(args.wait)
            for text in args.click:  # egui draws on a canvas: click by position is all we can do
                x, y = (float(v) for v in text.split(","))
                page.mouse.click(x, y)
                time.sleep(3)
            Path(args.out).parent.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=args.out, timeout=180_000)  # a busy software-rendered page answers late
            browser.close()
        print(f"wrote {args.out}")
    finally:
        os.killpg(server.pid, signal.SIGTERM)
        try:
            server.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(server.pid, signal.SIGKILL)
    return 0


if __name__ == "__main__":
    sys.exit(main())
