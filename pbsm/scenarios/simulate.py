"""The sampled-data closed loop as one compiled CasADi function, and the :class:`Result` it gives.

Every controller period ``T``: the encoder quantises the joint angles; the controller's tick
(:mod:`pbsm.control.controller_tick`, the same function ``pbsm codegen`` writes to C) checks them for
plausibility, differences them into the velocity estimate every controller reads, computes its Delta-p
commands from the reference and its own model, and sends ``p_m +/- Delta-p`` (clipped to the valve range) to the
regulators; the plant, with the hand's force on the tip, is integrated over ``T`` by RK4 with the set
points held.  Compiled, a plain C loop over the generated step (:func:`pbsm.compile.loop_source`) runs
a whole experiment in one call; in the virtual machine the step is iterated over chunks of
:data:`CHUNK` samples (``mapaccum``, the same function, as is the compiled loop of one chunk).  Both
are built once per controller and pair of parameter sets (keyed by the controller itself; the
library by the hash of its C source).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from pbsm import compile, lanes, parametric
from pbsm.control import controller_tick
from pbsm.control.controller_tick import DIAG, controller_tick_with_model_error, tick_expressions
from pbsm.control.controllers import MU, N_MODEL_ERROR, Controller, get_controller
from pbsm.layout import Layout
from pbsm.params import Controllers, Experiments, Manipulator, estimates
from pbsm.physics import actuation, arm, plant
from pbsm.scenarios import memory, trajectories

__all__ = [
    "CHUNK",
    "Y",
    "N_Y",
    "N_XC",
    "state_layout",
    "Result",
    "quantize",
    "closed_loop_step",
    "closed_loop_parts",
    "closed_loop_chunk",
    "initial_state",
    "FAULT",
    "N_FAULT",
    "PLANT_FAULT",
    "nominal_faults",
    "initial_state_from",
    "chunk_runner",
    "lane_runner",
    "ChunkRunner",
    "chunk_name",
    "reference_rows",
    "simulate",
    "simulate_batch",
    "replay_tip",
    "DivergenceError",
    "check_finite",
]

CHUNK = 1000
Y = Layout(dp=2, law=2, saturated=1, f_tip=2, r=2, dr=2, p_ref=4, rejected=2, sensor_fault=1)
"""The closed loop's per-sample outputs ``y``: Delta-p commands (bar), the law's output, valve
saturation (0/1), tip force (N), tip position (m) and velocity (m/s) at the start of the period, and
the set points sent to the regulators (bar), the encoder readings replaced as implausible (0/1 per
joint) and the sensor-fault flag (see :func:`pbsm.control.controller_tick.plausible_angles`)."""
N_Y = Y.size


def state_layout(controller: Controller) -> Layout:
    """The closed-loop state ``xc``: the plant state, the controller's own state, the previous encoder
    angles (rad) and the velocity estimate (rad/s): the plant's state, then the tick's
    (:func:`pbsm.control.controller_tick.state_layout`)."""
    return Layout(plant=plant.N_STATES, **controller_tick.state_layout(controller).sizes())


N_XC = state_layout(get_controller("method2")).size  # the paper's controllers: a(k-1), a(k-2) per axis


def quantize(man: Manipulator, q):
    """Encoder reading of ``q``: the nearest multiple of one count (CasADi or NumPy)."""
    res = 2 * math.pi / man.sensor.encoder_counts_per_rev
    floor = ca.floor if isinstance(q, (ca.SX, ca.MX)) else np.floor
    return res * floor(q * (1.0 / res) + 0.5)


FAULT = Layout(encoder_offset=2, valve_open=4, supply_max=1, payload=1, leak_rate=4, controller_on=1)
"""A run's fault inputs per sample: encoder offsets (rad), valve open (0/1 per regulator), the valves'
top pressure (bar), a payload at the tip (kg), leak rates (1/s per muscle), controller on (0/1)."""
N_FAULT = FAULT.size
PLANT_FAULT = Layout(pressure_offset=1, regulator_time_constant=1, valve_open=4, supply_max=1, payload=1, leak_rate=4)
"""What the plant reads of the faults and of the model error: the regulators' pressure offset (bar) and
time-constant error (relative), then the fault inputs that act on the plant."""
N_PLANT_FAULT = PLANT_FAULT.size


def nominal_faults(man: Manipulator, n: int) -> np.ndarray:
    """``(n, N_FAULT)`` fault inputs of a healthy run (:data:`FAULT`): no offset, valves free, full
    supply, no payload, no leak, controller on."""
    row = FAULT.pack(
        encoder_offset=np.zeros(2),
        valve_open=np.ones(4),
        supply_max=[man.pneumatics.max_pressure_bar],
        payload=[0.0],
        leak_rate=np.zeros(4),
        controller_on=[1.0],
    )
    rows = np.empty((n, row.size))
    for s in trajectories.sample_slices(n):  # a long run's in slices: a Ctrl-C is seen between them
        rows[s] = row
    return rows


@functools.lru_cache(maxsize=16)
def _plant_with_hand(man: Manipulator, payload: bool = False, plant_params: tuple[str, ...] = ()) -> ca.Function:
    """``plant_hand_ode(x, p_ref, hand, pf[, theta]) -> xdot``: the plant with the hand and the plant faults.

    ``pf``: see :data:`PLANT_FAULT`.  The payload's dynamics cost a third of the step, so they are
    built in only with ``payload=True``; otherwise the payload entry is not read.  With
    ``plant_params`` the plant's estimates of those keys are the input ``theta``, in that order.
    """
    pman = _parametric_plant(man, plant_params)
    x, p_ref, hand = ca.SX.sym("x", plant.N_STATES), ca.SX.sym("p_ref", 4), ca.SX.sym("hand", 4)
    pf = ca.SX.sym("pf", N_PLANT_FAULT)
    f = PLANT_FAULT.split(pf)
    faults = plant.Faults(
        pressure_offset_bar=f["pressure_offset"][0],
        regulator_time_scale=1 + f["regulator_time_constant"][0],
        valve_open=tuple(f["valve_open"][i] for i in range(4)),
        supply_max_bar=f["supply_max"][0],
        payload_kg=f["payload"][0] if payload else 0.0,
        leak_rate=tuple(f["leak_rate"][i] for i in range(4)),
    )
    f_tip = trajectories.hand_force(pman.arm, x[plant.Q], x[plant.DQ], hand)
    xdot = plant.ode_expression(pman, x, p_ref, f_tip, faults=faults)
    extra, names = ([parametric.theta(plant_params)], ["theta"]) if plant_params else ([], [])
    return ca.Function(
        "plant_hand_ode", [x, p_ref, hand, pf, *extra], [xdot], ["x", "p_ref", "hand", "pf", *names], ["xdot"]
    )


def _parametric_plant(man: Manipulator, plant_params: tuple[str, ...]) -> Manipulator:
    """``man`` with the estimates ``plant_params`` as symbols (:func:`pbsm.parametric.symbolic_set`)."""
    if not plant_params:
        return man
    return parametric.symbolic_set(man, plant_params, [r["key"] for r in estimates(man)])


CONTROLLER_KEYS = "controllers."
"""The prefix of a parameter key that names an estimate of the controller settings
(``"controllers.delta_p.mean_pressure_bar"``) among the ``plant_params`` of :func:`closed_loop_step`."""


def split_parameter_keys(keys: tuple[str, ...]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """``(plant keys, controller-settings keys)`` of ``keys``, each in the order given."""
    return (
        tuple(k for k in keys if not k.startswith(CONTROLLER_KEYS)),
        tuple(k for k in keys if k.startswith(CONTROLLER_KEYS)),
    )


TICK_SETTINGS = (
    "delta_p.mean_pressure_bar",
    "delta_p.min_torque_gain_N_m_bar",
    "estimation.velocity_filter_time_constant_s",
)
"""The controller settings the tick itself reads (the rest reach a run through the gains, the model
error or a sweep), the only ones that can be ``controllers.`` parameters of the closed loop."""


def _parametric_controllers(ctl: Controllers, keys: tuple[str, ...]) -> Controllers:
    """``ctl`` with its estimates ``keys`` (each prefixed :data:`CONTROLLER_KEYS`) as symbols; a key of a
    setting the tick does not read (:data:`TICK_SETTINGS`) is refused with ``ValueError``."""
    if not keys:
        return ctl
    known = {r["key"] for r in estimates(ctl)}
    allowed = known & set(TICK_SETTINGS)
    for key in keys:
        name = key[len(CONTROLLER_KEYS) :]
        if name in known and name not in allowed:
            raise ValueError(
                f"parameter {key!r} is not read by the controller's tick (it reaches a run through the gains, the "
                f"model error or a sweep); the tick reads {', '.join(CONTROLLER_KEYS + k for k in TICK_SETTINGS)}"
            )
    return parametric.symbolic_set(ctl, keys, sorted(allowed), prefix=CONTROLLER_KEYS)


def _plant_faults(fault, mu):
    """The plant's fault vector (:data:`PLANT_FAULT`) from the run's fault inputs and the model error."""
    fl = FAULT.split(fault)
    return PLANT_FAULT.pack(
        pressure_offset=mu[MU["pressure_offset"]],
        regulator_time_constant=mu[MU["regulator_time_constant"]],
        valve_open=fl["valve_open"],
        supply_max=fl["supply_max"],
        payload=fl["payload"],
        leak_rate=fl["leak_rate"],
    )


@functools.lru_cache(maxsize=32)
def closed_loop_step(
    man: Manipulator,
    ctl: Controllers,
    controller: Controller,
    payload: bool = False,
    model_man: Manipulator | None = None,
    plant_params: tuple[str, ...] = (),
) -> ca.Function:
    """``closed_loop_step_<name>(xc, ref, hand, fault, params, mu[, theta]) -> (xc_next, y)``: one controller period.

    ``xc``: see :func:`state_layout`.  ``ref`` (8): ``[q_d, dq_d, r_d, dr_d]``.  ``fault`` (13): see
    :func:`nominal_faults`; with the controller off the valves get ``p_m`` and the controller's
    state is held at zero.  ``params``: the controller's parameter vector.  ``y``: see :data:`Y`.
    The controller's model is built from ``model_man`` (default: the plant's ``man``) and ``mu``.
    ``payload=True`` builds in the dynamics of a payload at the tip (``fault[7]`` kg).

    ``plant_params`` (dotted keys of estimates of ``man``, see :func:`pbsm.params.estimates`) makes
    those estimates the last input ``theta``, in the order given, instead of constants: one compiled
    function then runs different arms (the controller's model, when built from the plant, follows
    them).  Keys prefixed :data:`CONTROLLER_KEYS` name estimates of the controller settings ``ctl``
    (the velocity estimate's filter, ``p_m``), drawn alike.  Empty (the default) is the
    constant-folded build of ``man``.  The keys of :data:`pbsm.parametric.FIXED` stay numbers.
    """
    controller = get_controller(controller)
    plant_params = tuple(plant_params)
    plant_keys, ctl_keys = split_parameter_keys(plant_params)
    pman = _parametric_plant(man, plant_keys)
    pctl = _parametric_controllers(ctl, ctl_keys)
    xl = state_layout(controller)
    xc, ref, hand = ca.SX.sym("xc", xl.size), ca.SX.sym("ref", 8), ca.SX.sym("hand", 4)
    fault = ca.SX.sym("fault", N_FAULT)
    params, mu = ca.SX.sym("params", len(controller.param_names)), ca.SX.sym("mu", N_MODEL_ERROR)
    x, tick_state = xc[: plant.N_STATES], xc[plant.N_STATES :]
    T = man.sampling.period_s
    on = fault[FAULT.offset("controller_on")]
    q_m = quantize(man, x[plant.Q] + fault[FAULT["encoder_offset"]])  # the encoder, with its offset fault
    if plant_params:  # the tick on the symbolic arm: its model and valve range follow theta
        p_ref, tick_next, diag = tick_expressions(
            pman, pctl, controller, q_m, ref, tick_state, params, mu, on, model_man
        )
    else:
        tick = controller_tick_with_model_error(man, ctl, controller, model_man)
        p_ref, tick_next, diag = tick(q_m, ref, tick_state, params, mu, on)
    ode = _plant_with_hand(man, payload, plant_keys)
    step = plant.rk4_step(ode, T, man.sampling.plant_substeps, "plant_hand_step")
    theta = [parametric.theta(plant_params)] if plant_params else []
    x_next = step(x, p_ref, hand, _plant_faults(fault, mu), *([parametric.theta(plant_keys)] if plant_keys else []))
    f_tip = trajectories.hand_force(pman.arm, x[plant.Q], x[plant.DQ], hand)
    r = arm.forward_kinematics(pman.arm)(x[plant.Q])
    dr = ca.mtimes(arm.jacobian(pman.arm)(x[plant.Q]), x[plant.DQ])
    xc_next = ca.vertcat(x_next, tick_next)
    d = DIAG.split(diag)
    y = Y.pack(
        dp=d["dp"],
        law=d["law"],
        saturated=d["saturated"],
        f_tip=f_tip,
        r=r,
        dr=dr,
        p_ref=p_ref,
        rejected=d["rejected"],
        sensor_fault=d["sensor_fault"],
    )
    # cse: the RK4 stages repeat many subexpressions (sines of the same angles, muscle geometry)
    return ca.Function(
        f"closed_loop_step_{controller.ident}" + ("_payload" if payload else "") + ("_parametric" if theta else ""),
        [xc, ref, hand, fault, params, mu, *theta],
        [xc_next, y],
        ["xc", "ref", "hand", "fault", "params", "mu", *(["theta"] if theta else [])],
        ["xc_next", "y"],
        {"cse": True},
    )


def closed_loop_parts(man: Manipulator, ctl: Controllers, controller: Controller) -> tuple[ca.Function, ca.Function]:
    """The plant and the controller of :func:`closed_loop_step` (constant-folded, no payload) as two functions.

    ``closed_loop_plant_<name>(xc, p_ref, hand, fault, mu) -> x_next``: the plant's RK4 step over one
    period under the set points ``p_ref``; ``closed_loop_tick_<name>(xc, ref, fault, params, mu) ->
    (p_ref, tick_next, diag)``: the encoder reading and the controller's tick.  Built from the same
    expressions as the step, so that the two called in turn give its ``xc_next``; the step also
    computes its outputs (tip position, velocity and hand force) that neither part does.  The bench
    times each alone to say where a period's time goes.
    """
    controller = get_controller(controller)
    xl = state_layout(controller)
    xc, ref, hand = ca.SX.sym("xc", xl.size), ca.SX.sym("ref", 8), ca.SX.sym("hand", 4)
    fault, p_ref = ca.SX.sym("fault", N_FAULT), ca.SX.sym("p_ref", 4)
    params, mu = ca.SX.sym("params", len(controller.param_names)), ca.SX.sym("mu", N_MODEL_ERROR)
    x, tick_state = xc[: plant.N_STATES], xc[plant.N_STATES :]
    on = fault[FAULT.offset("controller_on")]
    q_m = quantize(man, x[plant.Q] + fault[FAULT["encoder_offset"]])
    tick = controller_tick_with_model_error(man, ctl, controller, None)
    tick_p_ref, tick_next, diag = tick(q_m, ref, tick_state, params, mu, on)
    step = plant.rk4_step(_plant_with_hand(man), man.sampling.period_s, man.sampling.plant_substeps, "plant_hand_step")
    x_next = step(x, p_ref, hand, _plant_faults(fault, mu))
    opts = {"cse": True}
    plant_fn = ca.Function(
        f"closed_loop_plant_{controller.ident}",
        [xc, p_ref, hand, fault, mu],
        [x_next],
        ["xc", "p_ref", "hand", "fault", "mu"],
        ["x_next"],
        opts,
    )
    tick_fn = ca.Function(
        f"closed_loop_tick_{controller.ident}",
        [xc, ref, fault, params, mu],
        [tick_p_ref, tick_next, diag],
        ["xc", "ref", "fault", "params", "mu"],
        ["p_ref", "tick_next", "diag"],
        opts,
    )
    return plant_fn, tick_fn


@functools.lru_cache(maxsize=32)
def closed_loop_chunk(
    man: Manipulator,
    ctl: Controllers,
    controller: Controller,
    n: int = CHUNK,
    payload: bool = False,
    model_man: Manipulator | None = None,
    plant_params: tuple[str, ...] = (),
) -> ca.Function:
    """``n`` closed-loop periods in one function (``mapaccum``): per-sample ``ref``, ``hand`` and
    ``fault``; ``params``, ``mu`` (and ``theta`` with ``plant_params``, see :func:`closed_loop_step`)
    given per sample too (repeat one column to hold them)."""
    step = closed_loop_step(man, ctl, get_controller(controller), payload, model_man, tuple(plant_params))
    return step.mapaccum(chunk_name(step), n, [0], [0])


def chunk_name(step: ca.Function) -> str:
    """The name of the chunk function over ``step`` (``closed_loop_step_X`` -> ``closed_loop_X``), the
    same for the mapaccum and for the compiled loop (:func:`pbsm.compile.loop_source`)."""
    return step.name().replace("closed_loop_step", "closed_loop")


_COMPILED: dict = {}


@dataclass(frozen=True)
class ChunkRunner:
    """The closed loop ready to run (:func:`chunk_runner`): ``fn``, the chunk of :data:`CHUNK` periods
    (the compiled loop, or the VM's ``mapaccum``), and ``steps``, the compiled loop over a run of any
    length in one call (:class:`pbsm.compile.LoopSteps`; ``None`` in the VM).  ``checks_finite``: the
    compiled loop was seen to report outputs that are not finite (:func:`_reports_nonfinite`), so that
    its runs' finiteness need not be checked again, nor their inputs' beforehand (it checks them)."""

    fn: ca.Function
    steps: compile.LoopSteps | None = None
    checks_finite: bool = False


def _reports_nonfinite(steps: compile.LoopSteps | lanes.LaneSteps) -> bool:
    """Whether the compiled loop's status is right on three probes: a NaN initial state (its check of
    what it reads once), a NaN in the first call's reference (its check of what it reads call by call)
    and a finite state so large that the step overflows (the IEEE flags it relies on for what it
    computes); the first and the last must make outputs that are not finite.  A compiler that assumes
    finite maths or ignores the flags would break one; the loop's runs are then checked in NumPy.
    The lanes' loop (:class:`pbsm.lanes.LaneSteps`) is probed alike, on one run beside a healthy one."""
    n = 2
    for value, where in ((np.nan, 0), (np.nan, 1), (1e300, 0)):
        args = [np.zeros((1 if i == 0 else n, size)) for i, size in enumerate(steps.size_in)]
        args[where][0] = value
        res = [np.empty((n, size)) for size in steps.size_out]
        if isinstance(steps, lanes.LaneSteps):  # the probed run in lane 1, a run of zeros in lane 0
            healthy = [np.zeros_like(a) for a in args]
            status = steps(n, [[h, a] for h, a in zip(healthy, args, strict=True)], [[None, r] for r in res])[1]
        else:
            status = steps(n, args, res)
        finite = all(np.all(np.isfinite(r)) for r in res)
        if where == 0 and finite:
            return False  # the probe did not probe
        if status != (compile.LOOP_INPUT_NONFINITE if finite else compile.LOOP_NONFINITE):
            return False
    return True


_LAST_RUNNER: tuple = (None, None)  # the key of the last chunk_runner call (its frozen parameter sets) and its runner


def chunk_runner(
    man: Manipulator,
    ctl: Controllers,
    controller: Controller,
    compiled: bool = True,
    payload: bool = False,
    model_man: Manipulator | None = None,
    plant_params: tuple[str, ...] = (),
) -> ChunkRunner:
    """The closed loop, compiled (or in the VM), ready to be run on NumPy arrays; cached.

    The cache is keyed by everything the function is built from: both parameter sets, the
    controller itself (its build function, declared sizes and defaults), the payload option, the
    plant's parameter inputs ``plant_params`` (see :func:`closed_loop_step`) and whether it is
    compiled; the shared library is named by the hash of its C source.
    """
    controller = get_controller(controller)
    plant_params = tuple(plant_params)
    key = (man, ctl, controller, compiled, payload, model_man, plant_params)
    global _LAST_RUNNER
    last_key, last = _LAST_RUNNER
    if last_key is not None and all(a is b for a, b in zip(last_key, key, strict=True)):
        return last  # the same (immutable) objects as the last call's: no need to hash them again
    if key not in _COMPILED:
        if compiled:  # the step and a plain loop over it (compile.loop_source): the same function as the mapaccum
            step = closed_loop_step(man, ctl, controller, payload, model_man, plant_params)
            name = chunk_name(step)
            tag = ("_payload" if payload else "") + ("_parametric" if plant_params else "")
            fn, steps = compile.compile_loop(step, CHUNK, name, f"pbsm_loop_{controller.ident}{tag}")
            _COMPILED[key] = ChunkRunner(fn, steps, steps is not None and _reports_nonfinite(steps))
        else:
            _COMPILED[key] = ChunkRunner(
                closed_loop_chunk(man, ctl, controller, CHUNK, payload, model_man, plant_params)
            )
    _LAST_RUNNER = (key, _COMPILED[key])
    return _COMPILED[key]


_LANE_RUNNERS: dict = {}


def lane_runner(
    man: Manipulator,
    ctl: Controllers,
    controller: Controller,
    payload: bool = False,
    model_man: Manipulator | None = None,
    plant_params: tuple[str, ...] = (),
) -> tuple[lanes.LaneSteps, bool] | None:
    """The closed-loop step (:func:`closed_loop_step`) on :data:`pbsm.lanes.LANES` runs at a time
    (:func:`pbsm.lanes.compile_lanes`) and whether its statuses can be trusted
    (:func:`_reports_nonfinite`); ``None`` where lanes are not available (then a batch runs the
    single-run loop).  Built once per key, as :func:`chunk_runner`; its statuses are trusted only
    where the single-run loop's are too (:func:`chunk_runner`), so that a run's checks do not depend
    on whether it ran in lanes."""
    controller = get_controller(controller)
    plant_params = tuple(plant_params)
    key = (man, ctl, controller, payload, model_man, plant_params)
    if key not in _LANE_RUNNERS:
        step = closed_loop_step(man, ctl, controller, payload, model_man, plant_params)
        name = chunk_name(step) + "_lanes"
        tag = ("_payload" if payload else "") + ("_parametric" if plant_params else "")
        steps = lanes.compile_lanes(step, name, f"pbsm_lanes_{controller.ident}{tag}")
        single = chunk_runner(man, ctl, controller, True, payload, model_man, plant_params).checks_finite
        if steps is None or (single and not _reports_nonfinite(steps)):
            _LANE_RUNNERS[key] = None  # no lanes, or lanes whose statuses would not hold where the loop's do
        else:
            _LANE_RUNNERS[key] = (steps, single)
    return _LANE_RUNNERS[key]


def initial_state(man: Manipulator, ctl: Controllers, q0, controller: Controller | str = "method2") -> np.ndarray:
    """The arm at rest at ``q0`` on the pressures that hold it there; the controller's state zero."""
    q0 = np.asarray(q0, dtype=float)
    dp = actuation.delta_p_from_torque(man, ctl.delta_p, q0, arm.gravity(man.arm)(q0))
    p_m = ctl.delta_p.mean_pressure_bar
    x0 = plant.initial_state(q0, [p_m + dp[0], p_m - dp[0], p_m + dp[1], p_m - dp[1]])
    return initial_state_from(man, x0, controller)


def initial_state_from(man: Manipulator, x0, controller: Controller | str = "method2") -> np.ndarray:
    """The closed-loop state for plant state ``x0``: the controller's state zero, encoder read."""
    x0 = np.asarray(x0, dtype=float)
    n_state = get_controller(controller).state_size
    return state_layout(get_controller(controller)).pack(
        plant=x0,
        controller=np.zeros(n_state),
        q_prev=quantize(man, x0[plant.Q]),
        dq_prev=np.zeros(2),
        rejected=np.zeros(2),
    )


@dataclass
class Result:
    """Time series of one closed-loop run (rows are the ``N`` samples ``t = k T``) and what produced it.

    Attributes
    ----------
    t : ndarray, (N,)
        Time, s.
    q, dq : ndarray, (N, 2)
        Joint angles (rad) and velocities (rad/s) of the plant (not the encoder's reading).
    p : ndarray, (N, 4)
        Gauge pressures of muscles 1-4 as delivered (bar).
    q_d, dq_d : ndarray, (N, 2)
        Desired joint angles (rad) and velocities (rad/s).
    r, dr : ndarray, (N, 2)
        Tip position (m) and velocity (m/s).
    r_d : ndarray, (N, 2)
        Desired tip position (m).
    dp_cmd : ndarray, (N, 2)
        Delta-p commands of joints 1 and 2 (bar), before the valves' clip.
    p_ref : ndarray, (N, 4)
        Set points sent to the regulators of muscles 1-4 (bar), after the clip.
    f_law : ndarray, (N, 2)
        The law's output (N for Cartesian laws, bar for joint laws; zero if a plug-in records none).
    saturated : ndarray of bool, (N,)
        Whether a set point was clipped to the valve range.
    rejected : ndarray of bool, (N, 2)
        Whether joint 1's / joint 2's encoder reading was implausible and replaced by the prediction.
    sensor_fault : ndarray of bool, (N,)
        Whether a joint's readings had been implausible for more than ``max_rejected_samples`` in a row.
    f_tip : ndarray, (N, 2)
        Force of the hand on the tip (N).
    hand : ndarray, (N, 4)
        Grip point x, y (m), grip stiffness (N/m) and damping (N s/m).
    hand_active : ndarray of bool, (N,)
        Whether the hand holds the tip.
    fault : ndarray, (N, 13)
        Fault inputs of the run (see :func:`nominal_faults`).
    events : tuple of float
        Times of note (s): the step switches, the trajectory switch, the releases, a fault's window.
    meta : dict
        What produced the run: ``controller``, ``gains`` (its parameter vector), ``mu`` (the
        model-error vector), ``backend`` (``"compiled C"`` or ``"CasADi VM"``), ``experiment``, ``seed``,
        ``model_error``, ``period_s``, ``overrides``, ``provenance``
        (:mod:`pbsm.scenarios.provenance`)...
    settings : Experiments or None
        The experiment settings the run was made with (overrides applied), as
        :func:`pbsm.scenarios.experiments.run` sets them: the metrics measure the run against them.

    Notes
    -----
    The flags (``saturated``, ``rejected``, ``sensor_fault``, ``hand_active``) are made from the run's
    outputs when first read (a run whose flags no one reads does not pay for them).
    """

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
    f_tip: np.ndarray
    hand: np.ndarray
    fault: np.ndarray
    events: tuple = ()
    meta: dict = field(default_factory=dict)
    outputs: np.ndarray | None = field(default=None, repr=False, compare=False)  # the loop's (N, N_Y) outputs
    settings: Experiments | None = field(default=None, repr=False, compare=False)

    def _outputs_for(self, name: str) -> np.ndarray:
        if self.outputs is None:
            raise ValueError(f"this Result holds no loop outputs (outputs=None), which its {name} is read from")
        return self.outputs

    @functools.cached_property
    def saturated(self) -> np.ndarray:
        """Whether a set point was clipped to the valve range, (N,) bool."""
        return self._outputs_for("saturated")[:, Y.offset("saturated")] > 0.5

    @functools.cached_property
    def rejected(self) -> np.ndarray:
        """Whether joint 1's / joint 2's encoder reading was implausible and replaced, (N, 2) bool."""
        return self._outputs_for("rejected")[:, Y["rejected"]] > 0.5

    @functools.cached_property
    def sensor_fault(self) -> np.ndarray:
        """Whether a joint's readings had been implausible too long, (N,) bool."""
        return self._outputs_for("sensor_fault")[:, Y.offset("sensor_fault")] > 0.5

    @functools.cached_property
    def hand_active(self) -> np.ndarray:
        """Whether the hand holds the tip, (N,) bool."""
        return self.hand[:, 2] > 0

    @property
    def tip_error(self) -> np.ndarray:
        """``|r_d - r|`` (m)."""
        return np.hypot(*(self.r_d - self.r).T)

    def to_netcdf(self, path, force: bool = False):
        """Save the time series with their units to the netCDF file ``path`` (CF attributes; written
        completely or not at all, never over a file unless ``force``): :mod:`pbsm.scenarios.timeseries`."""
        from pbsm.scenarios import timeseries

        return timeseries.save(self, path, force)

    @classmethod
    def from_netcdf(cls, path) -> Result:
        """The run saved by :meth:`to_netcdf` (or ``pbsm run --save``): the same series, bit for bit, and
        the same ``meta``, ``events`` and ``settings`` (:mod:`pbsm.scenarios.timeseries`)."""
        from pbsm.scenarios import timeseries

        return timeseries.load(path)

    def to_dataset(self):
        """The run as an ``xarray.Dataset`` with CF attributes (:func:`pbsm.scenarios.timeseries.to_dataset`)."""
        from pbsm.scenarios import timeseries

        return timeseries.to_dataset(self)


def _result(controller, ref, st, yb, gains, mu, faults, meta, status: int | None = None) -> Result:
    """One run's :class:`Result` on views of its state rows ``st`` and outputs ``yb`` (:data:`Y`), one a sample;
    :class:`DivergenceError` if it went non-finite (:func:`check_finite`), and ValueError if its
    reference is not finite.  ``status`` is what the compiled loop found (:func:`_iterate`): 0 (all
    finite), :data:`pbsm.compile.LOOP_NONFINITE` or :data:`pbsm.compile.LOOP_INPUT_NONFINITE`; ``None``
    if it did not look (the reference was then checked before the run)."""
    res = Result(
        t=ref.t,
        q=st[:, plant.Q],
        dq=st[:, plant.DQ],
        p=st[:, plant.P],
        q_d=ref.q_d,
        dq_d=ref.dq_d,
        r=yb[:, Y["r"]],
        dr=yb[:, Y["dr"]],
        r_d=ref.r_d,
        dp_cmd=yb[:, Y["dp"]],
        p_ref=yb[:, Y["p_ref"]],
        f_law=yb[:, Y["law"]],
        f_tip=yb[:, Y["f_tip"]],
        hand=ref.hand,
        fault=faults,
        events=ref.events,
        meta={"controller": controller.name, "gains": gains.tolist(), "mu": mu.tolist(), **(meta or {})},
        outputs=yb,
    )
    if status == 0:
        return res
    if status is not None:
        _check_reference(ref, ref.packed())  # the loop checked its inputs: a reference not finite is named as such
        if status == compile.LOOP_INPUT_NONFINITE:
            return res  # outputs finite; an input that is not is a controller's parameter (a law's infinite limit)
    with np.errstate(invalid="ignore", over="ignore"):
        if status is None and np.isfinite(st.sum() + yb.sum()):
            return res  # all finite (the sum of the contiguous blocks; an overflow only sends it to the search)
    check_finite(res)  # names the first non-finite command or plant quantity
    for block, what in ((st, "closed-loop state"), (yb, "loop output")):
        bad = ~np.isfinite(block)
        if bad.any():
            k, col = np.argwhere(bad)[0]
            raise _diverged(res, int(k), f"{what} entry {col + 1}")
    return res  # finite after all: the sum of large finite entries overflowed


@functools.lru_cache(maxsize=8)
def _nominal_rows(man: Manipulator, n: int) -> np.ndarray:
    """:func:`nominal_faults` of ``n`` samples, made once and read-only (runs share it)."""
    rows = nominal_faults(man, n)
    rows.setflags(write=False)
    return rows


@functools.lru_cache(maxsize=64)
def _rest_state(man: Manipulator, ctl: Controllers, q0: tuple, controller: Controller) -> np.ndarray:
    x0 = initial_state(man, ctl, np.array(q0), controller)
    x0.setflags(write=False)
    return x0


def _sample_inputs(
    man: Manipulator, ctl: Controllers, controller: Controller, ref: trajectories.Reference, run: ChunkRunner
):
    """What a run of ``run`` (:func:`chunk_runner`) reads: compiled, the run's samples; in the VM, ``len(ref)``
    rounded up to whole chunks.

    Returns the reference (``[q_d, dq_d, r_d, dr_d]`` of a sample a row), the hand and the fault
    inputs one sample a row (so that, read as column-major ``rows x n``, a call's columns are
    contiguous; the fault inputs of a healthy run are rows that every call reads: one row compiled,
    one chunk's in the VM), the fault rows of the result, and the first closed-loop state.  The
    padding holds the last sample of the reference and the faults and lets go of the hand; it is
    never part of a result.  Laid out once, they are read by every run of a batch.  The reference is
    checked (shapes, and that it is finite unless the compiled loop checks that as it reads it).
    """
    packed = ref.packed()  # the reference's own block, if its parts are still laid out so
    _check_reference(ref, packed, finite=not run.checks_finite)
    n = len(ref)
    n_pad = n if run.steps is not None else n + (-n) % CHUNK
    refs, hands = reference_rows(ref, n_pad, packed)
    if ref.fault is None:
        fault_in, faults = _nominal_rows(man, 1 if run.steps is not None else CHUNK), _nominal_rows(man, n)
    else:
        faults = ref.fault
        fault_in = faults if n == n_pad else np.concatenate([faults, np.repeat(faults[-1:], n_pad - n, axis=0)])
        fault_in = np.ascontiguousarray(fault_in, dtype=float)
    if ref.x0 is None:
        x0 = _rest_state(man, ctl, tuple(ref.q_d[0]), controller)
    else:
        x0 = initial_state_from(man, ref.x0, controller)
    return refs, hands, fault_in, faults, x0


def reference_rows(ref: trajectories.Reference, n_pad: int, packed: np.ndarray | None = None):
    """The reference (``[q_d, dq_d, r_d, dr_d]`` of a sample a row) and the hand, for ``n_pad >= len(ref)``
    samples, as the loop reads them; the padding holds the last sample of the reference and lets go
    of the hand.  ``packed``: :meth:`~pbsm.scenarios.trajectories.Reference.packed`, read as it is
    when there is no padding."""
    n = len(ref)
    if packed is not None and n == n_pad:
        refs = packed  # read as it is: a row a sample is what the loop reads
    else:
        refs = np.empty((n_pad, 8))
        if packed is not None:
            refs[:n] = packed
        else:
            # each (n, 2) part written as one complex column: a strided copy of 16-byte items is about
            # four times faster than NumPy's copy of pairs of doubles into every eighth and ninth place
            pairs = refs.view(np.complex128)
            for i, part in enumerate((ref.q_d, ref.dq_d, ref.r_d, ref.dr_d)):
                pairs[:n, i] = np.ascontiguousarray(part, dtype=float).view(np.complex128)[:, 0]
        refs[n:] = refs[n - 1]
    hands = ref.hand if n == n_pad else np.zeros((n_pad, 4))
    if n != n_pad:
        hands[:n] = ref.hand
    return refs, np.ascontiguousarray(hands, dtype=float)


def _check_reference(ref: trajectories.Reference, packed: np.ndarray | None = None, finite: bool = True) -> None:
    """A one-line ValueError naming the part of ``ref`` that has the wrong shape or (with ``finite``) is
    not finite (``packed``: :meth:`~pbsm.scenarios.trajectories.Reference.packed`, whose four parts are
    summed at once: a finite sum is a finite block, and only a sum that is not leads to the search)."""
    n = len(ref)
    if n < 1:
        raise ValueError("the reference has no samples; it needs at least one")
    widths = {"q_d": 2, "dq_d": 2, "r_d": 2, "dr_d": 2, "hand": 4, "fault": N_FAULT}
    for name, width in widths.items():
        part = getattr(ref, name)
        if part is None and name == "fault":
            continue
        shape = np.shape(part)
        if shape != (n, width):
            raise ValueError(f"reference {name} has shape {shape}; it must be ({n}, {width}), a row per sample of t")
    if ref.x0 is not None:
        shape = np.shape(ref.x0)
        if shape != (plant.N_STATES,):
            raise ValueError(f"reference x0 has shape {shape}; it must be ({plant.N_STATES},), a plant state")
        if not np.all(np.isfinite(ref.x0)):
            raise ValueError("reference x0 is not finite everywhere; it must be")
    if not finite:
        return
    with np.errstate(invalid="ignore", over="ignore"):
        finite_block = packed is not None and bool(np.isfinite(packed.sum()))
    for name in widths:
        part = getattr(ref, name)
        if part is None or (finite_block and name in trajectories.Reference.PARTS):
            continue
        if not np.all(np.isfinite(part)):
            raise ValueError(f"reference {name} is not finite everywhere; it must be")


def _flat(a: np.ndarray) -> memoryview:
    """A C-contiguous block as the flat buffer CasADi reads or writes (no copy: a strided view would be
    copied by the reshape and CasADi would write into the copy)."""
    if not a.flags.c_contiguous:
        raise ValueError("a buffer handed to the compiled loop must be C-contiguous")
    return memoryview(a.reshape(-1))


_LOCAL = threading.local()


def _buffer(fn: ca.Function):
    """This thread's evaluation buffer of ``fn`` (its own work memory: threads run side by side, as
    CasADi's buffer evaluation releases the GIL)."""
    bufs = _LOCAL.__dict__.setdefault("buffers", {})
    if id(fn) not in bufs:
        bufs[id(fn)] = (fn, *fn.buffer())  # the function is kept so that its id is not reused
    return bufs[id(fn)][1:]


def _iterate(
    run: ChunkRunner, refs, hands, fault_in, x0, gains, mu, out=None, theta=None
) -> tuple[np.ndarray, np.ndarray, int | None]:
    """One run of ``run`` (:func:`chunk_runner`) over the inputs of :func:`_sample_inputs`.

    Compiled, the whole run is one call of the loop; in the VM, a call per chunk.  Either reads its
    inputs from the run's arrays and writes its states and outputs straight into the run's result
    arrays (no copies).  Returns the states (row ``k``: the closed-loop state at sample ``k``) and the
    outputs, for the length of the inputs (into ``out``, if given), and the compiled loop's status
    (:class:`pbsm.compile.LoopSteps`: whether its outputs and inputs are finite); ``None`` where it is
    not known (the VM's, or a loop not seen to report it, :func:`_reports_nonfinite`).  ``theta``: the
    plant's parameters of a loop built with ``plant_params`` (held; compiled loops only).
    """
    fn = run.fn
    n_pad = hands.shape[0]
    states, y = out if out is not None else (np.empty((n_pad + 1, x0.size)), np.empty((n_pad, fn.size1_out(1))))
    states[0] = x0
    per_sample_faults = fault_in.shape[0] == n_pad
    if run.steps is not None:
        held = (4, 5) if per_sample_faults else (3, 4, 5)
        args = (states[0], refs, hands, fault_in, gains, mu)
        if theta is not None:
            args, held = (*args, theta), (*held, 6)
        status = run.steps(n_pad, args, (states[1:], y), held)
        return states, y, status if run.checks_finite else None
    if theta is not None:
        raise ValueError("theta is run by a compiled loop only; in the VM, map the chunk (pbsm.scenarios.ensembles)")
    held_gains = np.empty((CHUNK, gains.size))
    held_gains[:] = gains
    held_mu = np.empty((CHUNK, mu.size))
    held_mu[:] = mu
    buf, evaluate = _buffer(fn)
    set_arg, set_res = buf.set_arg, buf.set_res
    set_arg(4, _flat(held_gains))
    set_arg(5, _flat(held_mu))
    if not per_sample_faults:
        set_arg(3, _flat(fault_in))
    for start in range(0, n_pad, CHUNK):
        end = start + CHUNK
        set_arg(0, _flat(states[start]))
        set_arg(1, _flat(refs[start:end]))
        set_arg(2, _flat(hands[start:end]))
        if per_sample_faults:
            set_arg(3, _flat(fault_in[start:end]))
        set_res(0, _flat(states[start + 1 : end + 1]))
        set_res(1, _flat(y[start:end]))
        evaluate()
        if buf.ret() not in (0, compile.LOOP_NONFINITE):  # a compiled chunk's NaN: the run is checked in NumPy
            raise RuntimeError(f"evaluating {fn.name()} failed (status {buf.ret()})")
    return states, y, None


def _iterate_lanes(
    lane_run: tuple[lanes.LaneSteps, bool], refs, hands, fault_in, x0, gains, mu, outs, theta=None
) -> list:
    """Up to :data:`pbsm.lanes.LANES` runs at once through the lanes' loop (:func:`lane_runner`), into the
    state and output arrays ``outs`` (a pair per run), as :func:`_iterate` runs one: ``x0``,
    ``fault_in``, ``gains``, ``mu`` and ``theta`` are each one array that every run reads or a list
    of one per run.  Returns each run's status (``None`` where the loop's are not trusted)."""
    steps, trusted = lane_run
    n_pad = hands.shape[0]
    for k, (states, _) in enumerate(outs):
        states[0] = x0[k] if isinstance(x0, list) else x0
    per_sample_faults = (fault_in[0] if isinstance(fault_in, list) else fault_in).shape[0] == n_pad
    held = (4, 5) if per_sample_faults else (3, 4, 5)
    args = (x0, refs, hands, fault_in, gains, mu)
    if theta is not None:
        args, held = (*args, theta), (*held, 6)
    status = steps(n_pad, args, ([st[1:] for st, _ in outs], [y for _, y in outs]), held)
    return [s if trusted else None for s in status]


def _run(run, man, ctl, controller, ref, gains, mus, meta) -> list[Result]:
    """Iterate ``run`` over the reference, once per column of ``mus``."""
    n = len(ref)
    refs, hands, fault_in, faults, x0 = _sample_inputs(man, ctl, controller, ref, run)
    memory.check_batch(hands.shape[0], 1, x0.size, run.fn.size1_out(1))
    out = []
    for b in range(mus.shape[1]):
        states, y, status = _iterate(run, refs, hands, fault_in, x0, gains, np.ascontiguousarray(mus[:, b]))
        out.append(_result(controller, ref, states[:n], y[:n], gains, mus[:, b], faults, meta, status))
    return out


def _has_payload(ref) -> bool:
    return ref.fault is not None and bool(np.any(ref.fault[:, FAULT.offset("payload")] != 0))


def _check(controller: Controller, gains, mus):
    gains = np.ascontiguousarray(np.asarray(gains, dtype=float).reshape(-1))
    n = len(controller.param_names)
    if gains.shape != (n,) or mus.shape[0] != N_MODEL_ERROR:
        raise ValueError(
            f"controller {controller.name!r} takes {n} parameters and mu {N_MODEL_ERROR} entries; "
            f"got {gains.size} and {mus.shape[0]}"
        )
    if not np.all(np.isfinite(mus)):
        raise ValueError("the model-error vector mu must be finite")
    return gains


def simulate(
    man: Manipulator,
    ctl: Controllers,
    controller: Controller | str,
    ref: trajectories.Reference,
    gains,
    mu,
    compiled: bool = True,
    meta: dict | None = None,
    model_man: Manipulator | None = None,
) -> Result:
    """Run the closed loop over the reference ``ref``.

    Parameters
    ----------
    man, ctl : the plant's and the controllers' parameter sets.
    controller : a :class:`pbsm.control.controllers.Controller` or the name of a registered one.
    ref : the sampled reference (:mod:`pbsm.scenarios.trajectories`).
    gains : the controller's parameter vector (:meth:`Controller.parameters`).
    mu : the model-error vector (N_MODEL_ERROR) that distorts the controller's model and the regulators.
    compiled : compiled C (default) or the CasADi virtual machine.
    meta : extra entries for ``Result.meta``.
    model_man : the parameter set the controller's model is built from (default ``man``).

    Notes
    -----
    The arm starts at rest on ``ref.q_d[0]`` on the pressures that hold it (or at ``ref.x0``).
    """
    controller = get_controller(controller)
    mus = np.asarray(mu, dtype=float).reshape(-1, 1)
    gains = _check(controller, gains, mus)
    run = chunk_runner(man, ctl, controller, compiled, _has_payload(ref), model_man)
    meta = {**(meta or {}), "backend": _backend(run)}
    return _run(run, man, ctl, controller, ref, gains, mus, meta)[0]


def _backend(run: ChunkRunner) -> str:
    """Where ``run`` runs: ``"compiled C"`` (a loaded library) or ``"CasADi VM"``."""
    return "compiled C" if run.fn.class_name() == "External" else "CasADi VM"


_POOLS: dict = {}


def simulate_batch(
    man: Manipulator,
    ctl: Controllers,
    controller: Controller | str,
    ref: trajectories.Reference,
    gains,
    mus,
    threads: int = 1,
    meta: dict | None = None,
    model_man: Manipulator | None = None,
    reduce: Callable[[Result], object] | None = None,
) -> list:
    """Run one closed loop per column of ``mus`` (N_MODEL_ERROR x B), compiled.

    Where the processor has AVX (:func:`pbsm.lanes.available`), the runs go :data:`pbsm.lanes.LANES`
    at a time through the lanes' loop (:func:`lane_runner`), each run's results those of its own run
    bit for bit; elsewhere each run is a call of the single-run loop.  ``threads > 1`` runs that
    many blocks (or runs) at a time on as many threads (the compiled code runs outside the GIL, each
    thread with its own work memory).  The inputs are laid out once for all the runs.  Returns the
    :class:`Result` of every run: views of two arrays of the batch, 40 doubles a sample and run.

    With ``reduce``, returns ``reduce(result)`` of every run instead, and keeps no time series: each
    thread runs its loops in the arrays of one block of runs, reused from block to block (memory per
    thread constant, and in cache), and ``result`` is valid only inside ``reduce``, which must copy
    what it keeps (a returned array that shares the run's memory is refused).
    """
    controller = get_controller(controller)
    mus = np.asarray(mus, dtype=float)
    gains = _check(controller, gains, mus)
    if not (isinstance(threads, int) and threads >= 1):
        raise ValueError(f"threads {threads!r} is not allowed; it must be a positive integer")
    if reduce is not None and not callable(reduce):
        raise ValueError(f"reduce {reduce!r} is not allowed; it must be a function of a Result, or None")
    run = chunk_runner(man, ctl, controller, True, _has_payload(ref), model_man)
    lane_run = None
    if run.steps is not None and mus.shape[1] > 1:
        lane_run = lane_runner(man, ctl, controller, _has_payload(ref), model_man)
    width = lanes.LANES if lane_run is not None else 1  # runs of one call
    n = len(ref)
    refs, hands, fault_in, faults, x0 = _sample_inputs(man, ctl, controller, ref, run)
    n_pad = hands.shape[0]
    shape_x, shape_y = (n_pad + 1, x0.size), (n_pad, run.fn.size1_out(1))
    held = mus.shape[1] if reduce is None else min(threads * width, mus.shape[1])  # runs whose arrays exist at once
    memory.check_batch(n_pad, held, shape_x[1], shape_y[1])
    if reduce is None:
        # one block for all the runs: large enough for transparent huge pages, so that writing the
        # results costs a page fault per 2 MB rather than per 4 kB
        states_all = np.empty((mus.shape[1], *shape_x))
        y_all = np.empty((mus.shape[1], *shape_y))

    def iterate(bs: range, outs) -> list:
        mu = [np.ascontiguousarray(mus[:, b]) for b in bs]
        if lane_run is not None:
            return _iterate_lanes(lane_run, refs, hands, fault_in, x0, gains, mu, outs)
        return [_iterate(run, refs, hands, fault_in, x0, gains, mu[0], outs[0])[2]]

    def one(bs: range) -> list:
        if reduce is None:
            status = iterate(bs, [(states_all[b], y_all[b]) for b in bs])
            return [
                _result(controller, ref, states_all[b][:n], y_all[b][:n], gains, mus[:, b].copy(), faults, meta, st)
                for b, st in zip(bs, status, strict=True)
            ]
        kept = []
        with _run_arrays(shape_x, shape_y, len(bs)) as outs:
            status = iterate(bs, outs)
            for b, (states, y), st in zip(bs, outs, status, strict=True):
                mu = mus[:, b].copy()
                kept.append(reduce(_result(controller, ref, states[:n], y[:n], gains, mu, faults, meta, st)))
                where = _sharing(kept[-1], [a for pair in outs for a in pair])
                if where is not None:
                    raise ValueError(
                        f"reduce returned {type(kept[-1]).__name__} whose "
                        f"{where.removeprefix('the returned value') or 'value'} shares the run's memory, which "
                        "the next run overwrites; return copies (e.g. res.r.copy()) or numbers"
                    )
        return kept

    blocks = [range(b, min(b + width, mus.shape[1])) for b in range(0, mus.shape[1], width)]
    if threads == 1 or len(blocks) == 1:
        return [r for bs in blocks for r in one(bs)]
    if threads not in _POOLS:
        _POOLS[threads] = concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="pbsm-batch")
    return [r for rs in _POOLS[threads].map(one, blocks) for r in rs]


@contextlib.contextmanager
def _run_arrays(shape_x: tuple, shape_y: tuple, count: int = 1):
    """This thread's state and output arrays of ``count`` runs of these shapes (a list of pairs), held
    for the ``with`` and kept for its next block of runs (one set per thread; a batch started inside
    another's ``reduce`` on the same thread finds none free and gets its own)."""
    runs = _LOCAL.__dict__.setdefault("run_arrays", {})
    key = (shape_x, shape_y)
    held = runs.pop(key, None) or []
    held += [(np.empty(shape_x), np.empty(shape_y)) for _ in range(count - len(held))]
    try:
        yield held[:count]
    finally:
        runs.clear()
        runs[key] = held


def _sharing(kept, arrays, path: str = "the returned value", depth: int = 0) -> str | None:
    """Where ``kept`` holds memory of ``arrays`` (a path such as ``the returned value[1].q``), or None.

    Arrays, memoryviews, tuples, lists, sets, dicts, dataclasses (a :class:`Result`) and objects'
    attributes are searched."""
    if depth > 8:
        return None
    if isinstance(kept, np.ndarray | memoryview):
        view = np.asarray(kept)
        return path if any(np.may_share_memory(view, a) for a in arrays) else None
    if isinstance(kept, str | bytes | int | float | complex | bool) or kept is None:
        return None
    if isinstance(kept, dict):
        items = ((f"{path}[{k!r}]", v) for k, v in kept.items())
    elif isinstance(kept, tuple | list):
        items = ((f"{path}[{i}]", v) for i, v in enumerate(kept))
    elif isinstance(kept, set | frozenset):
        items = ((path, v) for v in kept)
    elif hasattr(kept, "__dict__"):
        items = ((f"{path}.{k}", v) for k, v in vars(kept).items())
    else:
        return None
    return next((where for p, v in items if (where := _sharing(v, arrays, p, depth + 1)) is not None), None)


def replay_tip(man: Manipulator, res: Result, substeps: int) -> np.ndarray:
    """The tip path when the plant is driven open-loop by ``res``'s set points and hand, integrated
    with ``substeps`` RK4 sub-steps per period: the integration error of a run, free of the
    feedback (whose encoder quantisation turns rounding-level differences into whole counts)."""
    payload = bool(np.any(res.fault[:, FAULT.offset("payload")] != 0))
    step = plant.rk4_step(_plant_with_hand(man, payload), man.sampling.period_s, substeps, "plant_hand_step")
    x0 = plant.initial_state(res.q[0], res.p[0])
    x0[plant.DQ] = res.dq[0]
    mu = np.asarray(res.meta["mu"])
    n = len(res.t)
    fl = FAULT.split(res.fault.T)
    pf = PLANT_FAULT.pack(
        pressure_offset=np.full((1, n), mu[MU["pressure_offset"]]),
        regulator_time_constant=np.full((1, n), mu[MU["regulator_time_constant"]]),
        **{k: fl[k] for k in ("valve_open", "supply_max", "payload", "leak_rate")},
    )
    xs = plant.rollout(step, x0, [res.p_ref.T, res.hand.T, pf])
    q = xs[: len(res.t), plant.Q]
    return np.asarray(arm.forward_kinematics(man.arm).map(len(res.t))(q.T)).T


class DivergenceError(ValueError):
    """A simulated run went non-finite: an error, never a result (``pbsm`` exits with status 3)."""


_WATCHED = {
    "q": "joint angle q",
    "dq": "joint speed dq",
    "p": "muscle pressure p",
    "dp_cmd": "Delta-p command",
    "f_law": "law output",
    "p_ref": "valve set point",
}


def check_finite(res: Result) -> Result:
    """Return ``res`` if its state and commands are finite everywhere; else raise :class:`DivergenceError`
    naming the first sample that is not, its time and the quantity."""
    first = None
    for name, label in _WATCHED.items():
        bad = ~np.isfinite(getattr(res, name)).all(axis=1)
        if bad.any() and (first is None or int(np.argmax(bad)) < first[0]):
            first = (int(np.argmax(bad)), label, np.flatnonzero(~np.isfinite(getattr(res, name))[np.argmax(bad)]))
    if first is None:
        return res
    k, label, cols = first
    raise _diverged(res, k, f"{label} {', '.join(str(c + 1) for c in cols)}")


def _diverged(res: Result, k: int, what: str) -> DivergenceError:
    """The error of a run whose ``what`` is not finite at sample ``k``."""
    return DivergenceError(
        f"the simulation diverged: {what} is not finite at t = {res.t[k]:.6g} s "
        f"(sample {k} of {len(res.t)}, controller {res.meta.get('controller')}); "
        "check the parameter files (sample period, masses, gains)"
    )
