"""A point mass on a line under the PBSMC law: the law's local and global dynamics without the arm.

The mass ``M`` moves under the controller's force ``f`` and, optionally, a hand that grips it
through a spring-damper, drags the grip point out and lets go (:class:`Hand`).  Both are integrated
with the semi-implicit Euler step ``v += h (f + f_hand) / M``, ``x += h v``.  The controller is one
of three laws:

* :class:`SampledLaw` wraps the discrete law :class:`pbsm.control.pbsmc.PBSMC` (eqs. 10-13): once
  per sample period ``T`` it reads the error ``e = x_d - x``, forms ``sigma(k)`` of eq. (10) with
  the backward difference ``(e(k) - e(k-1)) / T`` for ``dr_d - dr``, as a sampled controller does,
  and holds the force for the period (``h = T``).  :func:`pid_law` is its special case
  ``lambda = 0``, ``F = inf``: the backward-Euler PID.
* :class:`ProxyWithMass` is the continuous law with a proxy of mass ``m > 0`` (eqs. 1-4), which
  must be simulated: ``m d2r_p/dt2 = F sgn(s) - F_c`` with ``s`` of eq. (2) and the coupling
  ``F_c`` of eq. (3), integrated with the mass at the step ``h`` it is given.

Examples
--------
>>> from pbsm.scenarios import point_mass
>>> law = point_mass.pbsmc_law(200.0, 100.0, 10.0, 0.4, 10.0, 0.001)
>>> run = point_mass.simulate(law, duration_s=0.5, mass_kg=1.0, target_m=0.1)
>>> bool(run.max_abs_force <= 10.0)
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pbsm.control.pbsmc import PBSMC, check_gains
from pbsm.scenarios import metrics

__all__ = ["Hand", "SampledLaw", "ProxyWithMass", "pbsmc_law", "pid_law", "PointMassRun", "simulate"]


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0):
        raise ValueError(f"{name} = {value!r} is not allowed; it must be a finite number > 0")
    return value


@dataclass(frozen=True)
class Hand:
    """A hand that grips the mass through a spring-damper and lets go.

    The grip point moves linearly from 0 to ``push_m`` over ``drag_s`` and stays there; the hand
    pulls with ``stiffness_N_m (grip - x) - damping_N_s_m v`` until ``release_s``, then lets go at once
    (a release before ``drag_s`` lets go during the drag).
    """

    push_m: float
    stiffness_N_m: float
    damping_N_s_m: float
    drag_s: float
    release_s: float

    def __post_init__(self):
        if not math.isfinite(self.push_m):
            raise ValueError(f"push_m = {self.push_m!r} is not allowed; it must be finite")
        for name in ("stiffness_N_m", "damping_N_s_m", "drag_s"):
            _positive(name, getattr(self, name))
        if not (math.isfinite(self.release_s) and self.release_s > 0):
            raise ValueError(f"release_s = {self.release_s!r} is not allowed; it must be a finite time > 0 (s)")

    def force(self, t: float, x: float, v: float) -> float:
        """The hand's force on the mass at time ``t`` (s), position ``x`` (m), velocity ``v`` (m/s)."""
        if t >= self.release_s:
            return 0.0
        grip = self.push_m * min(t / self.drag_s, 1.0)
        return self.stiffness_N_m * (grip - x) - self.damping_N_s_m * v


class SampledLaw:
    """The discrete law (eqs. 10-13) of a 1-axis :class:`~pbsm.control.pbsmc.PBSMC`, sampled every ``T``.

    ``sigma(k) = e(k) + lambda (e(k) - e(k-1)) / T`` with ``e = x_d - x`` (eq. 10, the velocity
    error by backward difference; ``e(-1) = 0``: the target was at 0 before the start).
    """

    def __init__(self, law: PBSMC):
        if not isinstance(law, PBSMC) or law.dim != 1:
            raise ValueError(f"law = {law!r} is not allowed; it must be a pbsm.control.pbsmc.PBSMC with dim = 1")
        self.law = law
        self.step_s = float(law.gains[5])
        self._lam = float(law.gains[3])
        self._e_prev = 0.0

    def reset(self) -> None:
        """Proxy on the mass, no previous error."""
        self.law.reset()
        self._e_prev = 0.0

    def force(self, x: float, v: float, target: float) -> float:
        """``f(k)`` for the mass at ``x`` (its velocity is not measured: it is differenced)."""
        err = target - x
        f = float(self.law.step(err + self._lam * (err - self._e_prev) / self.step_s)[0])
        self._e_prev = err
        return f


def pbsmc_law(kp: float, ki: float, kd: float, lam: float, limit: float, T: float) -> SampledLaw:
    """The PBSMC step with gains ``[Kp, Ki, Kd, lambda, limit, T]`` (eqs. 10-13)."""
    return SampledLaw(PBSMC(kp, ki, kd, lam, limit, T))


def pid_law(kp: float, ki: float, kd: float, T: float) -> SampledLaw:
    """The same step with ``lambda = 0`` and no limit: the backward-Euler PID (paper, section II)."""
    return SampledLaw(PBSMC(kp, ki, kd, 0.0, math.inf, T))


class ProxyWithMass:
    """The continuous law with a proxy of mass ``proxy_mass_kg`` (eqs. 1-4), integrated every ``step_s``.

    ``F_a = F sgn((x_d - x_p) - lambda v_p)`` (eqs. 1-2, a fixed target; ``sgn(0) = 0``),
    ``F_c = Kp (x_p - x) + Ki a + Kd (v_p - v)`` with ``a`` the integral of ``x_p - x`` (eq. 3),
    ``m dv_p/dt = F_a - F_c`` (eq. 4); the mass feels ``F_c``.  The proxy starts on the mass at rest.
    """

    def __init__(self, proxy_mass_kg: float, kp: float, ki: float, kd: float, lam: float, limit: float, step_s: float):
        check_gains(kp, ki, kd, lam, limit, step_s)
        self.proxy_mass_kg = _positive("proxy_mass_kg", proxy_mass_kg)
        self.kp, self.ki, self.kd, self.lam, self.limit = float(kp), float(ki), float(kd), float(lam), float(limit)
        self.step_s = float(step_s)
        self.reset()

    def reset(self) -> None:
        """Proxy on the mass (at 0), at rest, integral zero."""
        self.xp = self.vp = self.a = 0.0

    def force(self, x: float, v: float, target: float) -> float:
        """Advance the proxy one step and return the coupling force ``F_c`` on the mass."""
        h = self.step_s
        self.a += h * (self.xp - x)  # the integral of eq. (3), up to the current state
        s = (target - self.xp) - self.lam * self.vp  # eq. (2), a fixed target
        fa = self.limit * (s > 0) - self.limit * (s < 0)  # eq. (1)
        fc = self.kp * (self.xp - x) + self.ki * self.a + self.kd * (self.vp - v)  # eq. (3)
        self.vp += h * (fa - fc) / self.proxy_mass_kg  # eq. (4)
        self.xp += h * self.vp
        return fc


@dataclass(frozen=True)
class PointMassRun:
    """One run: times ``t`` (s), positions ``x`` (m, ``x[0] = 0``), the controller's force ``f`` (N) per step."""

    t: np.ndarray
    x: np.ndarray
    f: np.ndarray
    target_m: float

    @property
    def max_abs_force(self) -> float:
        """The largest ``|f|`` of the run (N)."""
        return float(np.abs(self.f).max())

    def after(self, t0: float) -> tuple[np.ndarray, np.ndarray]:
        """``(t - t0, x)`` from ``t0`` on."""
        keep = self.t >= t0 - 1e-9 * max(1.0, abs(t0))
        if not keep.any():
            raise ValueError(f"t0 = {t0!r} is not allowed; the run ends at {self.t[-1]!r} s")
        return self.t[keep] - self.t[keep][0], self.x[keep]

    def overshoot(self, t0: float) -> float:
        """How far the mass passes the target after ``t0``, as a fraction of its distance from it at ``t0``."""
        _, x = self.after(t0)
        gap = x[0] - self.target_m
        if gap == 0:
            return 0.0
        return max(0.0, float(-((x - self.target_m) / gap).min()))

    def settling_time(self, t0: float, band: float) -> float:
        """Time from ``t0`` until the mass stays within ``band`` (a fraction) of its distance at ``t0``."""
        t, x = self.after(t0)
        return metrics.settling_time(t, x, self.target_m, band * abs(x[0] - self.target_m))


def simulate(law, duration_s: float, mass_kg: float, target_m: float = 0.0, hand: Hand | None = None) -> PointMassRun:
    """The mass from rest at 0 under ``law`` (and ``hand``), target ``target_m``, for ``duration_s``.

    ``law`` is a :class:`SampledLaw` (the step is its period ``T``) or a :class:`ProxyWithMass`
    (the step is its ``step_s``); it is reset first.
    """
    if not isinstance(law, SampledLaw | ProxyWithMass):
        raise ValueError(f"law = {law!r} is not allowed; it must be a SampledLaw or a ProxyWithMass")
    duration_s, mass_kg = _positive("duration_s", duration_s), _positive("mass_kg", mass_kg)
    if not math.isfinite(target_m):
        raise ValueError(f"target_m = {target_m!r} is not allowed; it must be finite")
    if hand is not None and not isinstance(hand, Hand):
        raise ValueError(f"hand = {hand!r} is not allowed; it must be a Hand or None")
    h = law.step_s
    n = int(round(duration_s / h))
    if n < 1:
        raise ValueError(f"duration_s = {duration_s!r} is not allowed; it must hold at least one step of {h!r} s")
    law.reset()
    x = v = 0.0
    xs, fs = np.zeros(n + 1), np.zeros(n)
    for k in range(n):
        t = k * h
        f = law.force(x, v, target_m)
        push = hand.force(t, x, v) if hand is not None else 0.0
        v += h * (f + push) / mass_kg
        x += h * v
        xs[k + 1], fs[k] = x, f
    return PointMassRun(h * np.arange(n + 1), xs, fs, float(target_m))
