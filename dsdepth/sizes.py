"""Image sizes `WxH`: one parser and one check, the multiple a parameter.

Each user states its own rule: the synthetic renderer needs multiples of 8 (the data's 4-scale
pyramid halves three times), the network multiples of 32 (its encoders downsample 32x).
"""
from __future__ import annotations

from typing import Sequence, Tuple, Union


def check_size(w: int, h: int, multiple: int, minimum: int, what: str = "size", why: str = "") -> Tuple[int, int]:
    """(w, h) if each side is a multiple of `multiple` and at least `minimum`; else one-line ValueError
    naming `what`, the size and `why` (the reason for the multiple)."""
    if w % multiple or h % multiple or w < minimum or h < minimum:
        reason = f" ({why})" if why else ""
        raise ValueError(f"{what} {w}x{h}: each side must be a multiple of {multiple} and at least {minimum}{reason}")
    return w, h


def parse_size(size: Union[str, Sequence[int]], multiple: int, minimum: int, what: str = "size",
               why: str = "") -> Tuple[int, int]:
    """'WxH' or (W, H) -> (W, H), checked by `check_size`; ValueError naming the problem otherwise.

    >>> parse_size("256x96", 32, 64)
    (256, 96)
    """
    try:
        if isinstance(size, str):
            w, h = (int(v) for v in size.lower().split("x"))
        else:
            w, h = (int(v) for v in size)
    except (ValueError, TypeError):
        raise ValueError(f"{what} must be WxH (e.g. 256x96), got {size!r}") from None
    return check_size(w, h, multiple, minimum, what, why)
