"""The fitting problem of an identification: the plant's estimates as coordinates in which their priors are
uniform, and the plant's predictions over one multiple-shooting interval with their exact Jacobians, compiled.

Every estimate of the manipulator that may be a symbol (:data:`pbsm.parametric.FIXED` lists those that
cannot) is an input ``theta`` of the compiled functions, so one library serves every choice of fitted
estimates and every parameter file of the same layout (the same fixed values): the values the fit does
not vary are passed in as numbers.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from pbsm import compile, parametric
from pbsm.params import Manipulator, estimates
from pbsm.physics import plant

__all__ = ["CFLAGS", "Estimate", "fittable", "Intervals", "interval_functions"]

CFLAGS = ("-O1", "-fPIC", "-shared", "-std=gnu89", "-fno-semantic-interposition", "-fno-math-errno")
"""The compiler's flags for the identification's functions: ``-O1``, not the closed loop's ``-O3``
(:data:`pbsm.compile.CFLAGS`).  The Jacobian over an interval is megabytes of C, which ``-O3`` compiles
three times slower for the same speed (measured on the 2-core machine: 14 s against 46 s, and 0.16 s
against 0.15 s for 100 intervals)."""


@dataclass(frozen=True)
class Estimate:
    """One estimate of the plant as the fit sees it: its range and the coordinate ``u`` in [0, 1] in which
    its prior is uniform (``theta = lo + (hi - lo) u``; for a log-uniform estimate ``log theta`` is so)."""

    key: str
    value: float
    unit: str
    lo: float
    hi: float
    log: bool

    def to_unit(self, theta):
        """The coordinate ``u`` of a value (NumPy)."""
        theta = np.asarray(theta, dtype=float)
        if self.log:
            return np.log(theta / self.lo) / math.log(self.hi / self.lo)
        return (theta - self.lo) / (self.hi - self.lo)

    def from_unit(self, u):
        """The value at coordinate ``u`` (NumPy or CasADi)."""
        if self.log:
            exp = ca.exp if isinstance(u, ca.MX | ca.SX) else np.exp
            return self.lo * exp(u * math.log(self.hi / self.lo))
        return self.lo + (self.hi - self.lo) * u

    def slope(self, u) -> np.ndarray:
        """``d theta / d u`` at ``u``."""
        if self.log:
            return np.asarray(self.from_unit(u)) * math.log(self.hi / self.lo)
        return np.full(np.shape(u), self.hi - self.lo)


def fittable(man: Manipulator) -> tuple[Estimate, ...]:
    """The estimates of ``man`` that a fit may vary, in file order (all but :data:`pbsm.parametric.FIXED`)."""
    return tuple(
        Estimate(
            r["key"],
            float(r["nominal"]),
            r["unit"],
            float(r["range"][0]),
            float(r["range"][1]),
            r["distribution"] == "log-uniform",
        )
        for r in estimates(man)
        if r["key"] not in parametric.FIXED
    )


@dataclass(frozen=True)
class Intervals:
    """The compiled functions of one multiple-shooting interval of ``samples`` samples.

    ``predict(s, p_ref, f_tip, theta) -> (y, x_end)``: from the state ``s`` (12) at the interval's first
    sample, with the set points ``p_ref`` (4 x samples) and the hand's force ``f_tip`` (2 x samples) held
    over each period, the predicted measurements ``y`` (6 x samples: ``q1, q2`` in rad and ``p1..p4`` in
    bar at each sample, the first from ``s`` itself) and the state ``x_end`` one period after the last
    sample.  ``theta``: the values of :attr:`keys` in that order.  ``jacobian`` (same inputs): the
    Jacobian of ``[vec(y); x_end]`` (``6 samples + 12`` rows) with respect to ``[s; theta]``.
    """

    predict: ca.Function
    jacobian: ca.Function
    samples: int
    keys: tuple[str, ...]


def interval_functions(man: Manipulator, samples: int) -> Intervals:
    """The compiled :class:`Intervals` of ``man`` for intervals of ``samples`` samples, with every
    :func:`fittable` estimate an input (built once per layout and length: the library is cached)."""
    return _intervals(man, int(samples))


@functools.lru_cache(maxsize=4)
def _intervals(man: Manipulator, samples: int) -> Intervals:
    keys = tuple(e.key for e in fittable(man))
    sym = parametric.symbolic_set(man, keys, [r["key"] for r in estimates(man)])
    x, p_ref, f_tip = ca.SX.sym("x", plant.N_STATES), ca.SX.sym("p_ref", 4), ca.SX.sym("f_tip", 2)
    theta = parametric.theta(keys)
    xdot = plant.ode_expression(sym, x, p_ref, f_tip)
    ode = ca.Function("ident_ode", [x, p_ref, f_tip, theta], [xdot], ["x", "p_ref", "f_tip", "theta"], ["xdot"])
    step = plant.rk4_step(ode, man.sampling.period_s, man.sampling.plant_substeps, "ident_step")
    s = ca.MX.sym("s", plant.N_STATES)
    u, f = ca.MX.sym("p_ref", 4, samples), ca.MX.sym("f_tip", 2, samples)
    th = ca.MX.sym("theta", len(keys))
    xs = step.mapaccum(samples)(s, u, f, th)
    states = ca.horzcat(s, xs[:, : samples - 1])
    y = ca.vertcat(states[plant.Q, :], states[plant.P, :])
    out = ca.vertcat(ca.vec(y), xs[:, samples - 1])
    names = ["s", "p_ref", "f_tip", "theta"]
    predict = ca.Function("ident_predict", [s, u, f, th], [y, xs[:, samples - 1]], names, ["y", "x_end"])
    jac = ca.Function("ident_jacobian", [s, u, f, th], [ca.jacobian(out, ca.vertcat(s, th))], names, ["jac"])
    fns = compile.compile_functions([predict, jac], f"pbsm_ident_{samples}", cflags=CFLAGS)
    return Intervals(fns["ident_predict"], fns["ident_jacobian"], samples, keys)
