"""Device names as users type them, checked against this machine before any work starts."""
from __future__ import annotations

DEVICE_HELP = "cpu | cuda | cuda:N | mps | auto (cuda when available, else cpu)"


def resolve_device(name: str) -> str:
    """'auto' | 'cpu' | 'cuda' | 'cuda:N' | 'mps' -> the torch device string to use here.
    Raises ValueError with one line when the name is unknown or the device is not available."""
    import torch  # here, so that command-line parsers can read DEVICE_HELP without loading torch

    text = str(name).strip().lower()
    if text == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    try:
        d = torch.device(text)
    except (RuntimeError, ValueError):
        raise ValueError(f"--device {name!r}: unknown device; use {DEVICE_HELP}") from None
    if d.type == "cpu":
        return "cpu"
    if d.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"--device {name}: no CUDA device is available on this machine "
                             f"(torch {torch.__version__}, CUDA build {torch.version.cuda}); use --device cpu")
        n = torch.cuda.device_count()
        if d.index is not None and d.index >= n:
            raise ValueError(f"--device {name}: this machine has {n} CUDA device(s) (cuda:0..cuda:{n - 1})")
        return str(d)
    if d.type == "mps":
        if not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
            raise ValueError(f"--device {name}: MPS (Apple GPU) is not available on this machine; use --device cpu")
        return "mps"
    raise ValueError(f"--device {name!r}: dsviz runs on {DEVICE_HELP}")
