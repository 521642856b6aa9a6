"""Host-boundary number checks shared by the constructors: each error names the argument."""

from __future__ import annotations

import math
from typing import Any


def finite(name: str, value: Any) -> float:
    """``value`` as a finite float, or ValueError naming ``name`` and the value."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def positive(name: str, value: Any) -> float:
    """``value`` as a finite float > 0, or ValueError naming ``name`` and the value."""
    v = finite(name, value)
    if v <= 0.0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v
