"""Latency of one page request, as a user sees it: gradio_client uploads an example pair (at its own size)
to the launched app and waits for every output (images, .glb, .npz, .ply). Prints the median of
ten after one warm-up request, the server-side split (model vs. total) the page reports, and one click
on the frame's centre (the matching-probability curves).

    .venv/bin/python benchmarks/bench_gradio.py [--weights demo|DIR] [--threads 1] [-n 10]
"""
from __future__ import annotations

import argparse
import os
import re
import socket
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="demo")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("-n", type=int, default=10)
    ap.add_argument("--example", default="scene0")
    a = ap.parse_args()

    import numpy as np
    import torch
    from gradio_client import Client, handle_file

    from dsviz.gradio import io
    from dsviz.gradio.page import DemoApp

    ex = io.EXAMPLES_DIR / a.example
    K = np.loadtxt(ex / "K.txt")
    from PIL import Image
    w, h = Image.open(ex / "cur.png").size  # the examples follow the preset's camera: click inside them
    t0 = time.perf_counter()
    app = DemoApp(a.weights, threads=a.threads)
    t_start = time.perf_counter() - t0
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    app.launch(port=port, prevent_thread_lock=True, quiet=True)
    try:
        client = Client(f"http://127.0.0.1:{port}/", verbose=False, download_files=False)
        args = (handle_file(str(ex / "prev.png")), handle_file(str(ex / "cur.png")),
                K[0, 0], K[1, 1], K[0, 2], K[1, 2], None, None, None)
        client.predict(*args, api_name="/run")  # warm-up through the whole stack
        wall, model, server = [], [], []
        for _ in range(a.n):
            t = time.perf_counter()
            r = client.predict(*args, api_name="/run")
            wall.append(time.perf_counter() - t)
            m = re.search(r"model ([\d.]+) s, total ([\d.]+) s", r[0])
            model.append(float(m.group(1)))
            server.append(float(m.group(2)))
        t = time.perf_counter()
        client.predict(w // 2, h // 2, api_name="/curve")
        t_click = time.perf_counter() - t
    finally:
        app.close()
    print(f"weights {a.weights}, example {a.example} {w}x{h} -> network {app.predictor.network_size}, "
          f"torch threads {torch.get_num_threads()}, {os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.1f}")
    print(f"start-up incl. warm-up: {t_start:.1f} s")
    print(f"{'per request (n=%d)' % a.n:28s} {'median':>8s} {'min':>8s} {'max':>8s}")
    for name, v in (("gradio_client round trip", wall), ("server: analyse", server), ("server: model forward", model)):
        print(f"{name:28s} {statistics.median(v):8.2f} {min(v):8.2f} {max(v):8.2f}")
    print(f"{'click -> curve (one)':28s} {t_click:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
