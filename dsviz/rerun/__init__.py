"""Rerun: renders `dsviz.products` in a recording.

    sinks.py      where a recording goes (file, running viewer, spawned viewer); a run's recording id
    entities.py   what one sample logs, at which entity path (leaf names = Diagnostics fields)
    blueprint.py  the layout a recording opens with, and its readme
    observer.py   RerunObserver (training, on a worker thread) and log_prediction (dsviz infer, the page)
    args.py       the sink flags of `dsviz train` / `dsviz infer` (the only place that reads argparse)

Importing this package imports no Rerun: `dsviz --help` stays fast.
"""
