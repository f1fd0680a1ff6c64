"""Scalar measures of simulated responses (settling, rise, overshoot, drift)."""

from __future__ import annotations

import numpy as np

__all__ = ["settling_time", "relative_drift"]


def settling_time(t, y, final: float, band: float) -> float:
    """First time after which ``|y - final| <= band`` for good (``t[0]`` if always inside).

    Returns ``inf`` when the response is outside the band at the last sample.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    outside = np.nonzero(np.abs(y - final) > band)[0]
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == y.size - 1:
        return float("inf")
    return float(t[outside[-1] + 1])


def relative_drift(values, scale: float) -> np.ndarray:
    """``(values - values[0]) / scale``: drift of a conserved quantity."""
    v = np.asarray(values, dtype=float)
    return (v - v[0]) / scale
