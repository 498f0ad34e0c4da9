"""DS-Depth: self-supervised multi-frame depth with static + dynamic cost volumes.

The model core. It imports no viewer: the model *returns* what it computed
(:class:`dsdepth.model.outputs.Outputs` and :class:`dsdepth.model.outputs.Diagnostics`), observers
decide what to show. Layout: ``model/`` (network, volumes, geometry), ``training/``, ``evaluation/``,
``data/``; ``config``, ``checkpoint``, ``predictor`` and ``device`` at the top.

``from dsdepth import DSDepth, Diagnostics, Outputs, Predictor`` works (loaded on first use).
"""
__version__ = "0.1.0"

_LAZY = {"DSDepth": "dsdepth.model.model", "Outputs": "dsdepth.model.outputs",
         "Diagnostics": "dsdepth.model.outputs", "Predictor": "dsdepth.predictor"}


def __getattr__(name):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dsdepth' has no attribute {name!r}")
