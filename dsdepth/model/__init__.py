"""The network and what it computes: geometry, cost volumes, the DS-Depth model, its outputs,
the oracle volume, compiled kernels and the sub-networks (``networks/``).

``from dsdepth.model import DSDepth, Outputs, Diagnostics`` works; the names load on first use so
that importing one submodule (say ``dsdepth.model.geometry``) does not build the whole model.
"""
_LAZY = {"DSDepth": "dsdepth.model.model", "Outputs": "dsdepth.model.outputs",
         "Diagnostics": "dsdepth.model.outputs"}


def __getattr__(name):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'dsdepth.model' has no attribute {name!r}")
