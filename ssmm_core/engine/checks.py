"""Argument checks shared by the core: a clear ValueError naming the offending value."""
from __future__ import annotations

import math


def finite(name: str, value) -> float:
    """``value`` as a float; ValueError naming ``name`` if it is not a finite real number."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x!r}")
    return x


def positive(name: str, value) -> float:
    x = finite(name, value)
    if x <= 0.0:
        raise ValueError(f"{name} must be positive, got {x!r}")
    return x


def nonneg(name: str, value) -> float:
    x = finite(name, value)
    if x < 0.0:
        raise ValueError(f"{name} must be non-negative, got {x!r}")
    return x


def finite_all(names, *values) -> list:
    """``values`` as floats, ValueError naming the first that is not a finite number: the
    checks of :func:`finite` in order, preceded by one sum of them all (cheap on the path
    taken every step)."""
    try:
        out = [float(v) for v in values]
        if math.isfinite(sum(out)):  # not finite: a non-finite value, or a sum that overflows
            return out
    except (TypeError, ValueError):
        pass
    return [finite(name, v) for name, v in zip(names, values)]
