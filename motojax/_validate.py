"""Host-boundary number checks, the one set every constructor uses: each error names the field
and the value. Python and NumPy scalars are accepted alike and come back as Python numbers, so
that hashed settings (the compiled program's key) do not depend on which kind was passed."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def finite(name: str, value: Any) -> float:
    """``value`` as a finite float, or ValueError naming ``name`` and the value."""
    if isinstance(value, bool | np.bool_):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if np.ndim(value) != 0:
        raise ValueError(f"{name} must be a single number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def positive(name: str, value: Any, allow_zero: bool = False) -> float:
    """``value`` as a finite float > 0 (>= 0 with ``allow_zero``), or ValueError."""
    v = finite(name, value)
    if v < 0.0 or (v == 0.0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def between(name: str, value: Any, low: float, high: float) -> float:
    """``value`` as a float strictly inside (low, high), or ValueError."""
    v = finite(name, value)
    if not low < v < high:
        raise ValueError(f"{name} must be in ({low}, {high}), got {value!r}")
    return v


def count(name: str, value: Any, minimum: int = 1) -> int:
    """``value`` as a Python int >= ``minimum`` (Python or NumPy integer), or ValueError."""
    ok = isinstance(value, int | np.integer) and not isinstance(value, bool | np.bool_)
    if not ok or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


def choice(name: str, value: Any, options: tuple[str, ...]) -> str:
    """``value`` if it is one of ``options``, or ValueError listing them."""
    if value not in options:
        raise ValueError(f"{name} must be one of {list(options)}, got {value!r}")
    return value
