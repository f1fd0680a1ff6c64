"""Faults a user of a pneumatic arm worries about, as references with a fault schedule.

The arm holds the push test's target; at ``onset_s`` (``models/experiments.toml``, ``[faults]``):

* ``sensor-glitch``: one sample of joint 1's encoder reads ``glitch_deg`` off;
* ``valve-stuck``: the arm is lowered from the target by the circle's radius at the 10 s circle's tip
  speed (:func:`lowering`), and as the move starts the regulator of muscle ``stuck_muscle`` sticks
  shut (the muscle keeps its air) for ``stuck_s``.  A valve stuck while the arm holds still would
  change nothing: it holds the pressure the muscle already has, which is the one the arm needs.
  Lowering the arm needs muscle 1 (the one lifting against gravity) to let air out
  (:func:`holding_delta_p`), and the shut muscle, lengthened by the move, gains pressure instead;
* ``supply-drop``: the valves' range shrinks to ``supply_factor`` of its top for ``supply_s``;
* ``payload``: ``payload_kg`` appears at the tip and drops after ``payload_s``;
* ``restart``: the controller is off (every valve at ``p_m``) from the start of the run until
  ``onset_s + restart_off_s``, the arm sags, and the controller starts with a large error and zero
  state (:func:`fault_window` gives the last ``restart_off_s`` of that, the part after the onset;
  :func:`active_periods` the whole outage);
* ``hose-leak``: a muscle's hose leaks (rate ``leak_rate_1_s``) for ``leak_s``.

:func:`healthy_reference` is the same reference without the fault, the twin a fault is judged against.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from pbsm.control.controllers import Controller, get_controller
from pbsm.params import Controllers, Experiments, Manipulator
from pbsm.physics import actuation, arm
from pbsm.scenarios import trajectories
from pbsm.scenarios.simulate import FAULT, Result, nominal_faults, simulate

__all__ = [
    "FAULTS",
    "fault_window",
    "active_periods",
    "lowering",
    "holding_delta_p",
    "trapped_pressure",
    "stuck_valve_demand",
    "fault_reference",
    "healthy_reference",
    "run_healthy",
]

FAULTS = ("sensor-glitch", "valve-stuck", "supply-drop", "payload", "restart", "hose-leak")


def _check_kind(kind: str) -> None:
    if kind not in FAULTS:
        raise ValueError(f"fault {kind!r} is not known; choose from {', '.join(FAULTS)}")


def fault_window(kind: str, exp: Experiments) -> tuple[float, float]:
    """Start and end (s) of the fault (for ``restart``: from the onset to the controller's start)."""
    _check_kind(kind)
    f = exp.faults
    length = {
        "sensor-glitch": 0.0,
        "valve-stuck": f.stuck_s,
        "supply-drop": f.supply_s,
        "payload": f.payload_s,
        "restart": f.restart_off_s,
        "hose-leak": f.leak_s,
    }
    return f.onset_s, f.onset_s + length[kind]


def active_periods(res: Result, man: Manipulator) -> list[tuple[float, float]]:
    """The periods ``[t0, t1)`` (s) in which a run's fault inputs differ from a healthy run's.

    Read from the run's own schedule (``res.fault``), so they are what the plant and the controller
    saw: for ``restart`` the controller's whole outage from ``t = 0``, for ``sensor-glitch`` the one
    sample, ``t1 = t0 + T``.
    """
    T = man.sampling.period_s
    off = np.any(res.fault != nominal_faults(man, len(res.t)), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], off.astype(np.int8), [0]])))
    return [(float(res.t[i]), float(res.t[j - 1] + T)) for i, j in zip(edges[::2], edges[1::2], strict=True)]


def lowering(man: Manipulator, exp: Experiments, t: np.ndarray, start_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Tip position (m) and velocity (m/s) of the valve-stuck case's move, ``(N, 2)`` each.

    From ``start_s`` the target goes straight down by the circle's radius on a half cosine lasting a
    quarter of the slow circle's period: its peak speed ``(pi/2) r / (P/4) = 2 pi r / P`` is the
    tip speed of the paper's 10 s circle (0.063 m/s), a motion the arm makes in the paper's
    experiments.  Before ``start_s`` the target is the push target, after the move it is held.
    """
    c = exp.circle
    drop, duration = c.diameter_m / 2, c.period_slow_s / 4
    target = np.array([exp.push.target_x_m, exp.push.target_y_m])
    u = np.clip((np.asarray(t, dtype=float) - start_s) / duration, 0.0, 1.0)
    moving = (u > 0) & (u < 1)
    down = np.array([0.0, -drop])
    r_d = target + 0.5 * (1 - np.cos(math.pi * u))[:, None] * down
    dr_d = np.where(moving, 0.5 * math.pi / duration * np.sin(math.pi * u), 0.0)[:, None] * down
    return r_d, dr_d


def holding_delta_p(man: Manipulator, ctl: Controllers, r, payload_kg: float = 0.0) -> np.ndarray:
    """The Delta-p per joint (bar, about ``p_m``) that holds the plant still with its tip at ``r`` (m).

    Eq. (16) with the plant's own gravity (and ``payload_kg`` at the tip) and torque functions: the
    static pressures the arm needs, leaving out friction and hysteresis (which widen them into a
    band).  Muscle ``2j-1`` needs ``p_m + dp_j``, muscle ``2j`` needs ``p_m - dp_j``.
    """
    if not (math.isfinite(payload_kg) and payload_kg >= 0):
        raise ValueError(f"payload {payload_kg!r} kg is not allowed; it must be a finite mass >= 0")
    q = arm.inverse_kinematics(man.arm, np.asarray(r, dtype=float))
    jac = np.asarray(arm.jacobian(man.arm)(q))
    tau = np.asarray(arm.gravity(man.arm)(q)).ravel() + payload_kg * man.arm.gravity_m_s2 * jac.T @ [0.0, 1.0]
    return np.asarray(actuation.delta_p_from_torque(man, ctl.delta_p, q, tau), dtype=float).ravel()


def trapped_pressure(man: Manipulator, muscle: int, p0_bar: float, q0, q1) -> float:
    """Gauge pressure (bar) of muscle ``muscle`` (1-4) shut at ``p0_bar`` in pose ``q0`` and moved to ``q1``.

    A shut muscle keeps its air: ``(p + p_atm) V^n`` stays constant (the regulator's volume term,
    :func:`pbsm.physics.pneumatics.regulator_rate` with ``valve_open = 0``), with ``V`` the muscle's
    volume and dead volume (:func:`pbsm.physics.actuation.muscle_volumes`) and ``n`` the polytropic index.
    """
    if muscle not in (1, 2, 3, 4):
        raise ValueError(f"muscle {muscle!r} is not allowed; the arm has muscles 1 to 4")
    pn = man.pneumatics
    vol = actuation.muscle_volumes(man)
    v0, v1 = (float(np.asarray(vol(q)).ravel()[muscle - 1]) for q in (q0, q1))
    return (p0_bar + pn.atmospheric_pressure_bar) * (v0 / v1) ** pn.polytropic_index - pn.atmospheric_pressure_bar


def stuck_valve_demand(man: Manipulator, ctl: Controllers, exp: Experiments) -> dict:
    """What the valve-stuck case asks of the arm, from statics (friction and hysteresis left out).

    The stuck muscle's pressure that holds the arm on the target (``p_start_bar``) and on the lowered
    target (``p_end_bar``), the pressure it has there when shut on the target all the way
    (``p_trapped_bar``, :func:`trapped_pressure`), and ``partner_dp_bar``: how much farther than
    the healthy holding Delta-p the other muscle of the pair must go (bar, one muscle doing the work of
    two) to hold the lowered target against that trapped pressure.  A joint law whose correction is
    limited to Delta-p_lm cannot hold the lowered target while ``partner_dp_bar`` exceeds the limit.
    """
    f = exp.faults
    i = f.stuck_muscle - 1
    joint, sign = i // 2, 1.0 if i % 2 == 0 else -1.0  # muscle 2j-1 gets p_m + dp_j, muscle 2j p_m - dp_j
    far = np.array([exp.faults.onset_s + exp.circle.period_slow_s])  # after the lowering has ended
    r0 = np.array([exp.push.target_x_m, exp.push.target_y_m])
    r1 = lowering(man, exp, far, exp.faults.onset_s)[0][0]
    q0, q1 = (arm.inverse_kinematics(man.arm, r) for r in (r0, r1))
    p_m = ctl.delta_p.mean_pressure_bar
    p_start = p_m + sign * holding_delta_p(man, ctl, r0)[joint]
    p_end = p_m + sign * holding_delta_p(man, ctl, r1)[joint]
    p_trapped = trapped_pressure(man, f.stuck_muscle, p_start, q0, q1)
    m = np.asarray(actuation.torque_functions(man)(q1)).ravel()
    excess_torque = (p_trapped - p_end) * m[i]
    return {
        "p_start_bar": float(p_start),
        "p_end_bar": float(p_end),
        "p_trapped_bar": float(p_trapped),
        "partner_dp_bar": float(abs(excess_torque / m[i ^ 1])),
    }


def _reference(kind: str, man: Manipulator, exp: Experiments) -> trajectories.Reference:
    """The fault study's reference without its fault: the held target (the lowering for ``valve-stuck``)."""
    start, end = fault_window(kind, exp)
    f = exp.faults
    T = man.sampling.period_s
    hint = "a shorter faults.onset_s or faults.observe_s, or a longer sampling.period_s"
    t = trajectories.sample_times(f.onset_s + f.observe_s, T, f"the {kind} fault", hint)

    def tip(s):
        if kind == "valve-stuck":
            return lowering(man, exp, t[s], start)
        n = len(t[s])
        return np.tile([exp.push.target_x_m, exp.push.target_y_m], (n, 1)), np.zeros((n, 2))

    return trajectories.cartesian_reference(man.arm, t, tip, events=(start, end), fault=nominal_faults(man, t.size))


def healthy_reference(kind: str, man: Manipulator, exp: Experiments) -> trajectories.Reference:
    """The reference of fault ``kind`` with a healthy schedule: the run the fault is compared with."""
    _check_kind(kind)
    return _reference(kind, man, exp)


def fault_reference(kind: str, man: Manipulator, exp: Experiments) -> trajectories.Reference:
    """The fault study's reference with the fault's schedule."""
    _check_kind(kind)
    ref = _reference(kind, man, exp)
    start, end = fault_window(kind, exp)
    f = exp.faults
    t = ref.t
    sched = ref.fault.copy()
    during = (t >= start) & (t < end)
    if kind == "sensor-glitch":
        sched[np.searchsorted(t, start), FAULT.offset("encoder_offset")] = math.radians(f.glitch_deg)
    elif kind == "valve-stuck":
        sched[during, FAULT.offset("valve_open") + f.stuck_muscle - 1] = 0.0
    elif kind == "supply-drop":
        sched[during, FAULT.offset("supply_max")] = f.supply_factor * man.pneumatics.max_pressure_bar
    elif kind == "payload":
        sched[during, FAULT.offset("payload")] = f.payload_kg
    elif kind == "restart":
        sched[t < end, FAULT.offset("controller_on")] = 0.0
    else:
        sched[during, FAULT.offset("leak_rate") + f.leak_muscle - 1] = f.leak_rate_1_s
    return dataclasses.replace(ref, fault=sched)


def run_healthy(
    kind: str,
    controller: str | Controller,
    man: Manipulator,
    ctl: Controllers,
    exp: Experiments,
    model_error: float = 1.0,
) -> Result:
    """The closed loop on :func:`healthy_reference` with ``controller``'s default parameters and the
    controller's model error scaled by ``model_error``: the twin of ``experiments.run("fault", ...)``.

    ``Result.meta`` has ``experiment = "fault"``, ``fault = kind`` and ``healthy = True``, so the
    fault metrics (:func:`pbsm.scenarios.experiments.compute_metrics`) measure the twin over the
    fault's window too.
    """
    spec = get_controller(controller)
    if not (math.isfinite(model_error) and model_error >= 0):
        raise ValueError(f"model error {model_error!r} is not allowed; it must be a finite number >= 0")
    ref = healthy_reference(kind, man, exp)
    gains = spec.parameters(ctl, man.sampling.period_s)
    meta = {
        "experiment": "fault",
        "fault": kind,
        "healthy": True,
        "seed": 0,
        "model_error": float(model_error),
        "period_s": None,
        "gain_scale": 1.0,
        "overrides": {},
    }
    res = simulate(man, ctl, spec, ref, gains, ctl.model_error.vector(model_error), meta=meta)
    res.settings = exp  # the settings the twin was made with: its metrics measure against them
    return res
