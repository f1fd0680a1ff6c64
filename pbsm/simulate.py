"""The sampled-data closed loop as one compiled CasADi function, and the :class:`Result` it gives.

Every controller period ``T``: the encoder quantises the joint angles, the controller differences and
low-pass filters them into velocities, computes its Delta-p commands from the reference and its own
model, and sends ``p_m +/- Delta-p`` (clipped to the valve range) to the regulators; the plant, with
the hand's force on the tip, is integrated over ``T`` by RK4 with the set points held.  The step is
iterated by ``mapaccum`` over chunks of :data:`CHUNK` samples, compiled once per controller space and
parameter set (content-hash cache), so an experiment of any length costs a few calls.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from pbsm import actuation, arm, compile, plant, pneumatics, trajectories
from pbsm.controllers import N_MODEL_ERROR, ControllerSpec, controller_output
from pbsm.params import Controllers, Manipulator

__all__ = [
    "CHUNK",
    "N_XC",
    "Result",
    "quantize",
    "closed_loop_step",
    "closed_loop_chunk",
    "initial_state",
    "chunk_runner",
    "simulate",
    "replay_tip",
]

CHUNK = 1000
N_XC = plant.N_STATES + 8  # plant, a(k-1), a(k-2), previous measured angles, velocity estimate
N_Y = 11  # Delta-p (2), law output (2), valve saturation flag, tip force (2), tip position (2) and velocity (2)


def quantize(man: Manipulator, q):
    """Encoder reading of ``q``: the nearest multiple of one count (CasADi or NumPy)."""
    res = 2 * math.pi / man.sensor.encoder_counts_per_rev
    floor = ca.floor if isinstance(q, (ca.SX, ca.MX)) else np.floor
    return res * floor(q * (1.0 / res) + 0.5)


@functools.lru_cache(maxsize=16)
def _plant_with_hand(man: Manipulator) -> ca.Function:
    x, p_ref, hand = ca.SX.sym("x", plant.N_STATES), ca.SX.sym("p_ref", 4), ca.SX.sym("hand", 4)
    f_tip = trajectories.hand_force(man.arm, x[plant.Q], x[plant.DQ], hand)
    xdot = plant.plant_ode(man)(x, p_ref, f_tip)
    return ca.Function("plant_hand_ode", [x, p_ref, hand], [xdot], ["x", "p_ref", "hand"], ["xdot"])


@functools.lru_cache(maxsize=16)
def closed_loop_step(man: Manipulator, ctl: Controllers, spec: ControllerSpec) -> ca.Function:
    """``closed_loop_step(xc, ref, hand, gains, mu) -> (xc_next, y)``: one controller period.

    ``xc`` (20): plant state, ``a(k-1)``, ``a(k-2)``, the previous encoder angles and the velocity
    estimate.  ``y`` (11): Delta-p commands, the law's output, valve saturation (0/1), tip force, tip
    position and tip velocity (all at the start of the period).
    """
    xc, ref, hand = ca.SX.sym("xc", N_XC), ca.SX.sym("ref", 8), ca.SX.sym("hand", 4)
    gains, mu = ca.SX.sym("gains", 6), ca.SX.sym("mu", N_MODEL_ERROR)
    n = plant.N_STATES
    x, a1, a2, q_prev, dq_prev = xc[:n], xc[n : n + 2], xc[n + 2 : n + 4], xc[n + 4 : n + 6], xc[n + 6 : n + 8]
    T = man.sampling.period_s
    q_m = quantize(man, x[plant.Q])
    alpha = math.exp(-2 * math.pi * ctl.estimation.velocity_filter_hz * T)
    dq_m = alpha * dq_prev + (1 - alpha) * (q_m - q_prev) / T
    dp, f, a = controller_output(spec, man, ctl, q_m, dq_m, ref, a1, a2, gains, mu)
    p_m = ctl.delta_p.mean_pressure_bar
    wanted = ca.vertcat(p_m + dp[0], p_m - dp[0], p_m + dp[1], p_m - dp[1])
    p_ref = pneumatics.set_point(man.pneumatics, wanted)
    saturated = ca.if_else(ca.mmax(ca.fabs(wanted - p_ref)) > 0, 1.0, 0.0)
    step = plant.rk4_step(_plant_with_hand(man), T, man.sampling.plant_substeps, "plant_hand_step")
    x_next = step(x, p_ref, hand)
    f_tip = trajectories.hand_force(man.arm, x[plant.Q], x[plant.DQ], hand)
    r = arm.forward_kinematics(man.arm)(x[plant.Q])
    dr = ca.mtimes(arm.jacobian(man.arm)(x[plant.Q]), x[plant.DQ])
    xc_next = ca.vertcat(x_next, a, a1, q_m, dq_m)
    y = ca.vertcat(dp, f, saturated, f_tip, r, dr)
    name = f"closed_loop_step_{spec.space}"
    return ca.Function(
        name, [xc, ref, hand, gains, mu], [xc_next, y], ["xc", "ref", "hand", "gains", "mu"], ["xc_next", "y"]
    )


@functools.lru_cache(maxsize=16)
def closed_loop_chunk(man: Manipulator, ctl: Controllers, spec: ControllerSpec, n: int = CHUNK) -> ca.Function:
    """``n`` closed-loop periods in one function (``mapaccum``); gains and ``mu`` are held."""
    step = closed_loop_step(man, ctl, spec)
    return step.mapaccum(f"closed_loop_{spec.space}", n, [0], [0])


_COMPILED: dict = {}


def chunk_runner(
    man: Manipulator, ctl: Controllers, spec: ControllerSpec, compiled: bool = True
) -> compile.BufferedCall:
    """The closed-loop chunk, compiled (or in the VM), ready to be called on NumPy arrays; cached."""
    key = (man, ctl, spec.space, compiled)
    if key not in _COMPILED:
        fn = closed_loop_chunk(man, ctl, spec)
        if compiled:
            fn = compile.compile_functions([fn], f"pbsm_loop_{spec.space}")[fn.name()]
        _COMPILED[key] = compile.BufferedCall(fn)
    return _COMPILED[key]


def initial_state(man: Manipulator, ctl: Controllers, q0) -> np.ndarray:
    """The arm at rest at ``q0`` on the pressures that hold it there; the proxy on the robot."""
    q0 = np.asarray(q0, dtype=float)
    dp = actuation.delta_p_from_torque(man, ctl.delta_p, q0, arm.gravity(man.arm)(q0))
    p_m = ctl.delta_p.mean_pressure_bar
    x0 = plant.initial_state(q0, [p_m + dp[0], p_m - dp[0], p_m + dp[1], p_m - dp[1]])
    return np.concatenate([x0, np.zeros(4), quantize(man, q0), np.zeros(2)])


@dataclass
class Result:
    """Time series of one closed-loop run (rows are samples) and what produced it."""

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    p: np.ndarray
    q_d: np.ndarray
    dq_d: np.ndarray
    r: np.ndarray
    dr: np.ndarray
    r_d: np.ndarray
    dp_cmd: np.ndarray
    p_ref: np.ndarray
    f_law: np.ndarray
    saturated: np.ndarray
    f_tip: np.ndarray
    hand: np.ndarray
    hand_active: np.ndarray
    events: tuple = ()
    meta: dict = field(default_factory=dict)

    @property
    def tip_error(self) -> np.ndarray:
        """``|r_d - r|`` (m)."""
        return np.hypot(*(self.r_d - self.r).T)


def simulate(
    man: Manipulator,
    ctl: Controllers,
    spec: ControllerSpec,
    ref: trajectories.Reference,
    gains,
    mu,
    compiled: bool = True,
    meta: dict | None = None,
) -> Result:
    """Run the closed loop over the reference ``ref``; the arm starts at rest on ``ref.q_d[0]``."""
    gains = np.asarray(gains, dtype=float)
    mu = np.asarray(mu, dtype=float)
    if gains.shape != (6,) or mu.shape != (N_MODEL_ERROR,):
        raise ValueError(f"gains need 6 entries and mu {N_MODEL_ERROR}; got {gains.size} and {mu.size}")
    run = chunk_runner(man, ctl, spec, compiled)
    n = len(ref)
    refs, hands = ref.stacked(), ref.hand.T
    pad = (-n) % CHUNK
    refs = np.hstack([refs, np.repeat(refs[:, -1:], pad, axis=1)])
    hands = np.hstack([hands, np.zeros((4, pad))])
    states = np.empty((N_XC, n + pad + 1))
    y = np.empty((N_Y, n + pad))
    states[:, 0] = initial_state(man, ctl, ref.q_d[0])
    for start in range(0, n + pad, CHUNK):
        sl = slice(start, start + CHUNK)
        x_chunk, y_chunk = run(states[:, start], refs[:, sl], hands[:, sl], gains, mu)
        states[:, start + 1 : start + CHUNK + 1] = x_chunk
        y[:, sl] = y_chunk
    states, y = states[:, :n], y[:, :n]
    q, dq = states[plant.Q], states[plant.DQ]
    p_m, pn = ctl.delta_p.mean_pressure_bar, man.pneumatics
    dp = y[0:2].T
    wanted = np.column_stack([p_m + dp[:, 0], p_m - dp[:, 0], p_m + dp[:, 1], p_m - dp[:, 1]])
    return Result(
        t=ref.t,
        q=q.T,
        dq=dq.T,
        p=states[plant.P].T,
        q_d=ref.q_d,
        dq_d=ref.dq_d,
        r=y[7:9].T,
        dr=y[9:11].T,
        r_d=ref.r_d,
        dp_cmd=dp,
        p_ref=np.clip(wanted, pn.min_pressure_bar, pn.max_pressure_bar),
        f_law=y[2:4].T,
        saturated=y[4] > 0.5,
        f_tip=y[5:7].T,
        hand=ref.hand,
        hand_active=ref.hand[:, 2] > 0,
        events=ref.events,
        meta={"controller": spec.name, "gains": gains.tolist(), "mu": mu.tolist(), **(meta or {})},
    )


def replay_tip(man: Manipulator, res: Result, substeps: int) -> np.ndarray:
    """The tip path when the plant is driven open-loop by ``res``'s set points and hand, integrated
    with ``substeps`` RK4 sub-steps per period: the integration error of a run, free of the
    feedback (whose encoder quantisation turns rounding-level differences into whole counts)."""
    step = plant.rk4_step(_plant_with_hand(man), man.sampling.period_s, substeps, "plant_hand_step")
    x0 = plant.initial_state(res.q[0], res.p[0])
    xs = plant.rollout(step, x0, [res.p_ref.T, res.hand.T])
    q = xs[: len(res.t), plant.Q]
    return np.asarray(arm.forward_kinematics(man.arm).map(len(res.t))(q.T)).T
