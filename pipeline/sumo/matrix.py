"""The run matrix's options of ``socialav sumo``: the AV shares, how many AVs a share is on
the ring and where they sit, and the seeds."""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np

from ..errors import InputError


def parse_share_list(text: str | Sequence[float]) -> list[float]:
    """``--av-share``: numbers or fractions (``1/22``) in [0, 1], comma-separated, each once."""
    items: list[float] = []
    raw = [s.strip() for s in text.split(",")] if isinstance(text, str) else list(text)
    for item in raw:
        try:
            if isinstance(item, str):
                m = re.fullmatch(r"(\d+(?:\.\d*)?)/(\d+(?:\.\d*)?)", item)
                value = float(m.group(1)) / float(m.group(2)) if m else float(item)
            else:
                value = float(item)
        except (ValueError, ZeroDivisionError):
            raise InputError(f"--av-share: cannot read {item!r} as a share in [0, 1]") from None
        if not (math.isfinite(value) and 0.0 <= value <= 1.0):
            raise InputError(f"--av-share: {item!r} is outside [0, 1]")
        if any(abs(value - o) < 1e-12 for o in items):
            raise InputError(f"--av-share: {item!r} is given twice")
        items.append(value)
    if not items:
        raise InputError("--av-share: no share given")
    return items


def n_avs(share: float, n_vehicles: int) -> int:
    """round(share N), halves up."""
    return int(math.floor(share * n_vehicles + 0.5 + 1e-9))


def av_slots(n_av: int, n_vehicles: int, seed: int) -> tuple[int, ...]:
    """The AVs' ring slots: evenly spaced from an offset drawn from ``seed``."""
    if n_av == 0:
        return ()
    offset = int(np.random.default_rng(seed).integers(n_vehicles))
    return tuple(sorted({(offset + (j * n_vehicles) // n_av) % n_vehicles
                         for j in range(n_av)}))


def parse_seed_list(text: str | Sequence[int]) -> list[int]:
    """``--seeds``: integers >= 0, comma-separated, each once."""
    raw = [s.strip() for s in text.split(",")] if isinstance(text, str) else list(text)
    out: list[int] = []
    for item in raw:
        try:
            seed = int(item)
        except (TypeError, ValueError):
            raise InputError(f"--seeds: {item!r} is not an integer") from None
        if seed < 0 or seed >= 2**31 or seed in out:
            raise InputError(f"--seeds: {item!r} must be in [0, 2^31) and given once")
        out.append(seed)
    if not out:
        raise InputError("--seeds: no seed given")
    return out
