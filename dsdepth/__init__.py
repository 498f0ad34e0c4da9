"""DS-Depth: self-supervised multi-frame depth with static + dynamic cost volumes.

The model core. It imports no viewer: the model *returns* what it computed
(:class:`dsdepth.outputs.Outputs` and :class:`dsdepth.outputs.Diagnostics`), observers decide what to show.
"""
__version__ = "0.1.0"
