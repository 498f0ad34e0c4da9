"""`dsviz demo [--weights DIR|demo] [--host 127.0.0.1] [--port 7860] [--share]`: the Gradio page."""
from __future__ import annotations


def add_arguments(p):
    from dsviz.commands import WEIGHTS_HELP, add_device_argument

    p.add_argument("--weights", default="demo", help=f"{WEIGHTS_HELP} (default demo)")
    p.add_argument("--host", default="127.0.0.1", help="interface to serve on (0.0.0.0 exposes it to the network)")
    p.add_argument("--port", type=int, default=7860, help="port to serve on (default 7860)")
    p.add_argument("--share", action="store_true", help="also open a public gradio.live link (off unless asked)")
    add_device_argument(p)
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (default 1: on a shared/loaded CPU more threads made a request ~10x slower)")


def run(args) -> int:
    if not 0 < args.port < 65536:
        raise ValueError(f"--port must be 1-65535, got {args.port}")
    from dsviz.gradio.page import DemoApp

    import signal
    import sys

    print(f"loading {args.weights} and warming up ...", flush=True)
    app = DemoApp(args.weights, device=args.device, threads=args.threads)
    # a `kill` (SIGTERM) must also delete the temporary folder, as Ctrl-C does
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    try:
        app.launch(host=args.host, port=args.port, share=args.share)
    except OSError as e:  # port taken and the like: one line, not a traceback
        raise ValueError(f"cannot serve on {args.host}:{args.port}: {str(e).splitlines()[0]}")
    finally:
        app.close()
    return 0
