"""The search space of a tuning: the parameters a controller declares tunable, their bounds, and the
map between their values and the unit cube CMA-ES works in (log-scaled where a bound is positive)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from pbsm.control.controllers import Controller
from pbsm.params import Controllers, Tuning

__all__ = ["SearchSpace", "search_space", "parse_bounds"]


@dataclass(frozen=True)
class SearchSpace:
    """The tuned parameters ``names`` of ``controller`` with their bounds ``(low, high)``, the start
    values ``start`` (the controller's parameters from the settings: Table I for the paper's) and the
    full parameter vector ``base`` the tuned values are written into."""

    controller: str
    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    start: tuple[float, ...]
    base: tuple[float, ...]
    param_names: tuple[str, ...]

    @property
    def log(self) -> tuple[bool, ...]:
        """Per parameter: searched on a log scale (its low bound is positive)."""
        return tuple(lo > 0 for lo in self.low)

    def to_unit(self, values: Sequence[float]) -> np.ndarray:
        """Parameter values as a point of the unit cube."""
        out = []
        for v, lo, hi, lg in zip(values, self.low, self.high, self.log, strict=True):
            out.append((math.log(v) - math.log(lo)) / (math.log(hi) - math.log(lo)) if lg else (v - lo) / (hi - lo))
        return np.array(out, dtype=float)

    def from_unit(self, u: Sequence[float]) -> dict[str, float]:
        """A point of the unit cube (clipped to it) as ``{name: value}``."""
        out = {}
        for name, x, lo, hi, lg in zip(self.names, np.clip(u, 0.0, 1.0), self.low, self.high, self.log, strict=True):
            value = math.exp(math.log(lo) + x * (math.log(hi) - math.log(lo))) if lg else lo + x * (hi - lo)
            out[name] = float(hi if x == 1.0 else min(max(value, lo), hi))  # the bounds themselves, exactly
        return out

    def vector(self, values: Mapping[str, float]) -> np.ndarray:
        """The controller's full parameter vector with ``values`` over the base."""
        full = dict(zip(self.param_names, self.base, strict=True))
        full.update(values)
        return np.array([full[n] for n in self.param_names], dtype=float)


def parse_bounds(text: str) -> tuple[str, tuple[float, float] | None]:
    """``"kp=0.5:8"`` as ``("kp", (0.5, 8.0))``; ``"kp"`` as ``("kp", None)`` (its declared bounds)."""
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not name:
        raise ValueError(f"--param {text!r} is not allowed; write NAME or NAME=LOW:HIGH, e.g. kp=0.5:8")
    if not sep:
        return name, None
    lo, colon, hi = rest.partition(":")
    try:
        if not colon:
            raise ValueError
        return name, (float(lo), float(hi))
    except ValueError:
        raise ValueError(
            f"--param {text!r} is not allowed; write NAME=LOW:HIGH with two numbers, e.g. kp=0.5:8"
        ) from None


def search_space(
    controller: Controller,
    ctl: Controllers,
    tuning: Tuning,
    period_s: float,
    params: Mapping[str, tuple[float, float] | None] | None = None,
) -> SearchSpace:
    """The search space of ``controller``: every parameter it declares tunable with its declared bounds,
    or only those of ``params`` (``{name: (low, high)}``, ``None`` for the declared bounds).

    Raises
    ------
    ValueError
        One line naming the value: a controller with nothing tunable, a parameter that is not declared
        tunable, bounds that are inverted, not finite, not positive for a log-scaled gain, or that
        exclude the start value.
    """
    declared = controller.tunable_bounds(tuning)
    if not declared:
        raise ValueError(f"controller {controller.name!r} declares no tunable parameters (Controller.tunable)")
    chosen = dict.fromkeys(declared) if not params else dict(params)
    for name in chosen:
        if name not in declared:
            raise ValueError(
                f"parameter {name!r} of {controller.name} is not declared tunable; tunable: {', '.join(declared)}"
            )
    base = controller.parameters(ctl, period_s)
    values = dict(zip(controller.param_names, base.tolist(), strict=True))
    low, high, start = [], [], []
    for name, given in chosen.items():
        lo, hi = declared[name] if given is None else (float(given[0]), float(given[1]))
        if not (math.isfinite(lo) and math.isfinite(hi)) or not lo < hi:
            raise ValueError(f"bounds {lo!r}:{hi!r} of {name} are not allowed; they need finite LOW < HIGH")
        if declared[name][0] > 0 and lo <= 0:
            raise ValueError(f"bounds {lo!r}:{hi!r} of {name} are not allowed; a log-scaled gain needs LOW > 0")
        x0 = values[name]
        if not lo <= x0 <= hi:
            raise ValueError(
                f"bounds {lo!r}:{hi!r} of {name} exclude its start value {x0!r} (the controller settings' value)"
            )
        low.append(lo)
        high.append(hi)
        start.append(x0)
    return SearchSpace(
        controller.name,
        tuple(chosen),
        tuple(low),
        tuple(high),
        tuple(start),
        tuple(base.tolist()),
        controller.param_names,
    )
