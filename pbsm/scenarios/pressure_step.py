"""A step of one regulator's set point: into a muscle held at a fixed volume, and into the free arm.

The paper (IV-A) says that gauge pressures "can take a relatively long time to settle (around
100 ms for large pressure steps)".  Two rigs show the simulated regulators against that:

* :func:`fixed_volume_step`: one regulator filling the volume of a muscle held at a pose
  (:func:`pbsm.physics.pneumatics.regulator_ode`), the case its time constant and flow limit were
  estimated for;
* :func:`free_arm_step`: the same set-point step into one muscle of the whole plant
  (:func:`pbsm.physics.plant.plant_step`) with no controller, so that the joint moves and the
  muscle's volume changes while it fills: pressure and motion are coupled.

Both use the plant's sample period and RK4 sub-steps (``man.sampling``).

Examples
--------
>>> from pbsm import params
>>> from pbsm.scenarios import pressure_step
>>> man = params.load_manipulator()
>>> run = pressure_step.fixed_volume_step(man, 0, [0.87, -1.4], 0.5, 2.5, 0.3)
>>> bool(0.0 < run.settling_time(0.02) < 0.3)
True
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pbsm.params import Manipulator
from pbsm.physics import actuation, plant, pneumatics
from pbsm.scenarios import metrics

__all__ = ["PressureStep", "fixed_volume_step", "free_arm_step"]


@dataclass(frozen=True)
class PressureStep:
    """One step: times ``t`` (s, the step at 0), the stepped muscle's gauge pressure ``p`` (bar),
    the joint angles ``q`` (rad, ``(N + 1, 2)``; fixed for the fixed-volume rig), the set points
    ``p_from`` and ``p_to`` (bar) and the muscle (0..3 for muscles 1..4)."""

    t: np.ndarray
    p: np.ndarray
    q: np.ndarray
    p_from: float
    p_to: float
    muscle: int

    def settling_time(self, band: float) -> float:
        """Time until ``p`` stays within ``band`` times the step height of its final value (s).

        The final value is the last sample (a dead band or the motion may keep it off the set point),
        so the run must be long enough to have settled; ``inf`` if it is still outside at the end.
        """
        if not (math.isfinite(band) and 0 < band < 1):
            raise ValueError(f"band = {band!r} is not allowed; it must be a fraction in (0, 1)")
        return metrics.settling_time(self.t, self.p, float(self.p[-1]), band * abs(self.p_to - self.p_from))

    def first_time_beyond(self, joint: int, angle_deg: float) -> float:
        """First time (s) at which joint ``joint`` (0 or 1) reaches ``angle_deg`` from its start (``inf`` if never)."""
        if joint not in (0, 1):
            raise ValueError(f"joint = {joint!r} is not allowed; the arm has joints 0 and 1")
        q = np.degrees(self.q[:, joint])
        side = np.sign(angle_deg - q[0])
        hit = np.nonzero(side * (q - angle_deg) >= 0)[0]
        return float(self.t[hit[0]]) if hit.size else math.inf


def _check(muscle: int, p_from: float, p_to: float, duration_s: float) -> None:
    if muscle not in (0, 1, 2, 3):
        raise ValueError(f"muscle = {muscle!r} is not allowed; it must be 0..3 (muscles 1..4)")
    for name, v in (("p_from", p_from), ("p_to", p_to)):
        if not math.isfinite(v):
            raise ValueError(f"{name} = {v!r} is not allowed; a set point must be finite (bar)")
    if p_from == p_to:
        raise ValueError(f"p_to = {p_to!r} is not allowed; it must differ from p_from")
    if not (math.isfinite(duration_s) and duration_s > 0):
        raise ValueError(f"duration_s = {duration_s!r} is not allowed; it must be a finite number > 0")


def _steps(man: Manipulator, duration_s: float) -> int:
    n = int(round(duration_s / man.sampling.period_s))
    if n < 1:
        raise ValueError(f"duration_s = {duration_s!r} is not allowed; it is shorter than one sample period")
    return n


def fixed_volume_step(man: Manipulator, muscle: int, q, p_from: float, p_to: float, duration_s: float) -> PressureStep:
    """The set point of ``muscle`` stepped from ``p_from`` to ``p_to`` (bar), its volume held at pose ``q`` (rad).

    The pressure starts settled at ``p_from``.
    """
    _check(muscle, p_from, p_to, duration_s)
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (2,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q = {q.tolist()} is not allowed; it must be 2 finite joint angles (rad)")
    volume = float(np.asarray(actuation.muscle_volumes(man)(q)).ravel()[muscle])
    ode = pneumatics.regulator_ode(man.pneumatics, volume)
    step = plant.rk4_step(ode, man.sampling.period_s, man.sampling.plant_substeps, "regulator_step")
    n = _steps(man, duration_s)
    p = plant.rollout(step, p_from, [np.full(n, float(p_to))])[:, 0]
    t = man.sampling.period_s * np.arange(n + 1)
    return PressureStep(t, p, np.tile(q, (n + 1, 1)), float(p_from), float(p_to), muscle)


def free_arm_step(
    man: Manipulator, muscle: int, q0, p_hold, p_to: float, duration_s: float, hold_s: float
) -> PressureStep:
    """The set point of ``muscle`` stepped to ``p_to`` (bar) on the free arm, with no controller.

    The arm starts at rest at ``q0`` (rad) with the four pressures and set points ``p_hold`` (bar)
    and moves under them (gravity, friction, end stops) for ``hold_s``; then the set point of
    ``muscle`` steps from ``p_hold[muscle]`` to ``p_to`` while the others stay.  ``t = 0`` is the step.
    """
    p_hold = np.asarray(p_hold, dtype=float).reshape(-1)
    if p_hold.shape != (4,) or not np.all(np.isfinite(p_hold)):
        raise ValueError(f"p_hold = {p_hold.tolist()} is not allowed; it must be 4 finite pressures (bar)")
    _check(muscle, float(p_hold[muscle]), p_to, duration_s)
    q0 = np.asarray(q0, dtype=float).reshape(-1)
    if q0.shape != (2,) or not np.all(np.isfinite(q0)):
        raise ValueError(f"q0 = {q0.tolist()} is not allowed; it must be 2 finite joint angles (rad)")
    if not (math.isfinite(hold_s) and hold_s >= 0):
        raise ValueError(f"hold_s = {hold_s!r} is not allowed; it must be a finite number >= 0")
    step = plant.plant_step(man)
    x = np.asarray(plant.initial_state(q0, p_hold), dtype=float)
    n_hold = int(round(hold_s / man.sampling.period_s))
    if n_hold:
        x = plant.rollout(step, x, [np.tile(p_hold[:, None], (1, n_hold)), np.zeros((2, n_hold))])[-1]
    n = _steps(man, duration_s)
    p_ref = p_hold.copy()
    p_ref[muscle] = p_to
    xs = plant.rollout(step, x, [np.tile(p_ref[:, None], (1, n)), np.zeros((2, n))])
    t = man.sampling.period_s * np.arange(n + 1)
    return PressureStep(t, xs[:, plant.P][:, muscle], xs[:, plant.Q], float(p_hold[muscle]), float(p_to), muscle)
