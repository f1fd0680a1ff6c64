"""Ensembles of plausible arms: draw them from the estimates' ranges, run the claims' experiments on
all of them through one compiled function per controller, judge every claim per arm, and find the
estimates that drive each claim.

Arms
    Every estimate of the plant (``models/manipulator.toml``) that can be a symbol
    (:func:`plant_parameters`; the rest are :data:`pbsm.parametric.FIXED`) is drawn from its range
    and distribution: a scrambled Sobol sequence (``scipy.stats.qmc``, space-filling) in the unit
    cube, mapped through each estimate's uniform or log-uniform distribution (:func:`draw_arms`).
    Arm ``i`` is point ``i`` of the sequence of the seed, so it is the same whatever the number of
    arms drawn.  Each arm is validated with :func:`pbsm.params.with_values`.  The settings of the
    measurement and command path every controller shares that are estimates of the arm's hardware, the
    velocity estimate's filter and the mean pressure ``p_m`` (:func:`controller_parameters`), are drawn
    alike with each arm (keys prefixed ``controllers.``); the gains, the guard of eq. (16) (a design
    choice of the controller, not an estimate of the arm) and the experiments' settings stay nominal;
    the controller's model follows each arm with the documented model error (its ``[model_error]``), as
    on the nominal arm.

Runs
    The parametric closed loop (:func:`pbsm.scenarios.simulate.closed_loop_step` with ``plant_params``),
    compiled once per controller: a run is one call of its loop over the whole run
    (:class:`pbsm.compile.LoopSteps`, the runs of a block on threads) with its arm (``theta``), its
    controller parameters (gain scale) and its model error held, or, where the processor has AVX,
    four runs a call in lanes (:func:`pbsm.scenarios.simulate.lane_runner`, each run's results its
    own run's bit for bit), the calls of a block on threads.  In the virtual machine (or where the
    library cannot be opened for runs of any length), its chunk
    (:func:`pbsm.scenarios.simulate.closed_loop_chunk`) mapped over a block of runs instead.

Budget per arm (:class:`Budget`)
    Every experiment of the paper for every controller; C8's PID step and 10 s circle at
    ``gain_scales`` gain scales (geometric from 1 to ``[claims] gain_scale_low``); C5's model-error
    sweep with ``sweep_runs`` draws of the model error per PBSMC method (the same draws for both
    methods, each arm its own, seeded by ``[claims] sweep_seed`` and the arm's index, so that the
    pairs of all arms pooled are independent draws of an arm and a model error), the 10 s circle
    only (the one C5 reads).  The default (3
    scales, 16 draws) is 1115 simulated seconds per arm and keeps ``pbsm claims --plants 64``
    within a few minutes on two cores; the nominal arm keeps the full ``[claims]`` budget of
    :func:`pbsm.scenarios.claims.nominal_evidence` (6 scales, ``[claims] sweep_runs`` draws), so its
    verdicts are those of ``pbsm claims`` without ``--plants``.  A few draws per arm cannot decide C5 on
    one arm (its verdict there is mostly ``inconclusive``), so C5 is also judged on the paired draws of all arms pooled
    (:func:`pooled_c5`); ``pbsm claims`` takes the draws per arm from ``[claims] ensemble_sweep_runs``.

Sensitivity
    Per claim and per value its rule reads, the first-order indices of RBD-FAST
    (``SALib.analyze.rbd_fast``, which takes the given sample) over the arms; a parameter's index for
    the claim is its largest over the claim's values.
"""

from __future__ import annotations

import concurrent.futures
import functools
import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats
from scipy.stats import qmc

from pbsm import compile, lanes, parametric
from pbsm.control.controllers import PAPER_CONTROLLERS, get_controller
from pbsm.params import Controllers, Experiments, Manipulator, estimates, with_values
from pbsm.scenarios import claims, experiments, memory, sweep
from pbsm.scenarios.simulate import (
    CHUNK,
    CONTROLLER_KEYS,
    N_Y,
    ChunkRunner,
    DivergenceError,
    _iterate,
    _iterate_lanes,
    _result,
    chunk_runner,
    closed_loop_chunk,
    initial_state,
    initial_state_from,
    lane_runner,
    nominal_faults,
    reference_rows,
    state_layout,
)

__all__ = [
    "Budget",
    "plant_parameters",
    "controller_parameters",
    "arm_settings",
    "unit_design",
    "draw_arms",
    "Job",
    "run_jobs",
    "fault_rows",
    "diverged_run",
    "reduce_run",
    "on_client",
    "ensemble_evidence",
    "wilson_interval",
    "N_DUMMY",
    "drivers",
    "pooled_c5",
    "ensemble_claims",
]


@dataclass(frozen=True)
class Budget:
    """What runs on each arm: C8's number of PID gain scales (1 included) and C5's model-error draws
    per PBSMC method; ``width`` runs per block (a task on Dask; one compiled call in the VM), run on
    ``threads`` threads."""

    gain_scales: int = 3
    sweep_runs: int = 16
    width: int = 64
    threads: int = 2

    def __post_init__(self):
        for name in ("gain_scales", "sweep_runs", "width", "threads"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < (2 if name == "gain_scales" else 1):
                raise ValueError(f"budget {name} {value!r} is not allowed; it must be an integer >= 1 (2 for scales)")


def plant_parameters(man: Manipulator) -> tuple[str, ...]:
    """The plant's estimates that the ensemble draws (file order): all but :data:`pbsm.parametric.FIXED`."""
    return tuple(r["key"] for r in estimates(man) if r["key"] not in parametric.FIXED)


CONTROLLER_SETTINGS = ("delta_p.mean_pressure_bar", "estimation.velocity_filter_time_constant_s")
"""The controller settings the ensemble draws: the measurement path and the co-contraction every
controller shares (``models/controllers.toml``), estimates with ranges like the plant's."""


def controller_parameters(ctl: Controllers) -> tuple[str, ...]:
    """The estimates of the controller settings that the ensemble draws with each arm, as keys
    prefixed :data:`pbsm.scenarios.simulate.CONTROLLER_KEYS` (``"controllers.delta_p.mean_pressure_bar"``)."""
    known = {r["key"] for r in estimates(ctl)}
    missing = [k for k in CONTROLLER_SETTINGS if k not in known]
    if missing:
        raise ValueError(
            f"controller setting {missing[0]!r} is not an estimate with a range in the controller settings"
        )
    return tuple(CONTROLLER_KEYS + k for k in CONTROLLER_SETTINGS)


def arm_settings(ctl: Controllers, theta: np.ndarray, keys: Sequence[str]) -> list[Controllers]:
    """Per row of ``theta`` (columns in the order of ``keys``), the controller settings with that row's
    drawn ``controllers.`` values (:func:`pbsm.params.with_values`); ``ctl`` itself where none is drawn."""
    cols = [(j, k[len(CONTROLLER_KEYS) :]) for j, k in enumerate(keys) if k.startswith(CONTROLLER_KEYS)]
    if not cols:
        return [ctl] * len(theta)
    return [with_values(ctl, {name: float(row[j]) for j, name in cols}) for row in np.asarray(theta, dtype=float)]


def unit_design(n: int, d: int, seed: int) -> np.ndarray:
    """``(n, d)`` points of the scrambled Sobol sequence of ``seed`` in the unit cube.

    The first ``n`` points do not depend on how many are drawn, so arm ``i`` is the same for any
    ``n > i``.  (A power of two keeps the sequence's balance properties; other ``n`` are its prefix.)
    """
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"number of arms {n!r} is not allowed; it must be a positive integer")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"seed {seed!r} is not allowed; it must be a non-negative integer")
    sobol = qmc.Sobol(d, scramble=True, seed=np.random.default_rng(np.random.SeedSequence(int(seed))))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # the balance warning for n not a power of two
        return sobol.random(int(n))


def _map(u: np.ndarray, rows: list[dict]) -> np.ndarray:
    out = np.empty_like(u)
    for j, r in enumerate(rows):
        lo, hi = r["range"]
        if r["distribution"] == "log-uniform":
            out[:, j] = np.exp(math.log(lo) + u[:, j] * (math.log(hi) - math.log(lo)))
        else:
            out[:, j] = lo + u[:, j] * (hi - lo)
    return np.clip(out, [r["range"][0] for r in rows], [r["range"][1] for r in rows])


def draw_arms(
    man: Manipulator, n: int, seed: int = 0, keys: Sequence[str] | None = None, ctl: Controllers | None = None
) -> tuple[np.ndarray, list[Manipulator]]:
    """``n`` arms drawn from the ranges of the estimates ``keys`` (default :func:`plant_parameters`, and
    :func:`controller_parameters` of ``ctl`` when it is given).

    Returns ``(theta, arms)``: ``theta`` ``(n, len(keys))`` the drawn values in the order of
    ``keys``, ``arms`` the validated parameter sets of the plant (:func:`pbsm.params.with_values`);
    the controller settings of each arm are :func:`arm_settings` of its row.

    Raises
    ------
    ValueError
        Naming the arm (index and seed) whose draw breaks a check of the parameter file.
    """
    if keys is None:
        keys = plant_parameters(man) + (controller_parameters(ctl) if ctl is not None else ())
    keys = tuple(keys)
    rows = {r["key"]: r for r in estimates(man)}
    if ctl is not None:
        rows.update({CONTROLLER_KEYS + r["key"]: r for r in estimates(ctl)})
    missing = [k for k in keys if k not in rows]
    if missing:
        where = "the controller settings (pass ctl)" if missing[0].startswith(CONTROLLER_KEYS) else "the plant"
        raise ValueError(f"{missing[0]!r} is not an estimate of {where}")
    values = _map(unit_design(n, len(keys), seed), [rows[k] for k in keys])
    plant_keys = [(j, k) for j, k in enumerate(keys) if not k.startswith(CONTROLLER_KEYS)]
    arms = []
    for i, row in enumerate(values):
        try:
            arms.append(with_values(man, {k: float(row[j]) for j, k in plant_keys}))
            if ctl is not None:
                arm_settings(ctl, row[None, :], keys)
        except ValueError as err:
            raise ValueError(f"arm {i} of seed {seed}: {err}") from None
    return values, arms


# --------------------------------------------------------------------------- batched runs
@dataclass(frozen=True)
class Job:
    """One run: the arm (its index, parameter set and ``theta``), the controller's parameter vector,
    the model error ``mu``, what goes into ``Result.meta`` and the arm's controller settings (``None``:
    the nominal ones)."""

    arm: int
    man: Manipulator
    theta: np.ndarray
    gains: np.ndarray
    mu: np.ndarray
    meta: dict
    ctl: Controllers | None = None


_RUNNERS: dict = {}


def _runner(man: Manipulator, ctl: Controllers, controller, keys: tuple[str, ...], width: int, threads: int):
    """The parametric closed loop of ``controller``: compiled, the loop over a whole run (a
    :class:`pbsm.scenarios.simulate.ChunkRunner`, cached by :func:`~pbsm.scenarios.simulate.chunk_runner`);
    in the VM, its chunk mapped over ``width`` runs (cached by all of it)."""
    loop = chunk_runner(man, ctl, controller, True, False, None, keys)
    if loop.steps is not None:
        return loop
    key = (man, ctl, controller, keys, width, threads)
    if key not in _RUNNERS:
        chunk = closed_loop_chunk(man, ctl, controller, plant_params=keys)
        fn = chunk.map(width, "thread", threads) if threads > 1 else chunk.map(width)
        lib = compile.compile_functions([fn], f"pbsm_ensemble_{controller.ident}_{width}_{threads}")[fn.name()]
        _RUNNERS[key] = compile.BufferedCall(lib)
    return _RUNNERS[key]


def _width(width: int, jobs: int, threads: int) -> int:
    """The runs per block: ``width``, at most ``jobs``, a multiple of ``threads`` (the VM's mapped chunk
    splits a block between its threads)."""
    width = max(1, min(width, jobs))
    return threads * math.ceil(width / threads) if threads > 1 else width


def _padded_inputs(ref):
    """The reference and the hand, ``(8, n_pad)`` and ``(4, n_pad)``, padded to whole chunks."""
    pad = (-len(ref)) % CHUNK
    stacked = ref.stacked()
    refs = np.concatenate([stacked, np.repeat(stacked[:, -1:], pad, axis=1)], axis=1)
    hands = np.concatenate([ref.hand.T, np.zeros((4, pad))], axis=1)
    return refs, hands


def run_jobs(
    man: Manipulator,
    ctl: Controllers,
    controller,
    ref,
    jobs: Sequence[Job],
    keys: tuple[str, ...],
    width: int = 64,
    threads: int = 2,
    reduce: Callable | None = None,
    diverged: Callable | None = None,
) -> list:
    """Run every job over the reference ``ref`` through the parametric closed loop, in blocks of ``width``.

    ``man`` is the nominal set the function is built from (its estimates ``keys`` become
    ``theta``); each job's arm gives its own initial state (at rest on ``ref.q_d[0]`` on the
    pressures that hold it, or ``ref.x0``) and its own supply limit.  A reference with a fault schedule
    (:func:`pbsm.scenarios.faults.fault_reference`) runs its fault over each arm's healthy inputs
    (:func:`fault_rows`; compiled loops only).  Returns one :class:`pbsm.scenarios.simulate.Result` per
    job, or ``reduce(job, result)`` when given (so that the time series of a block are dropped once
    reduced); a run that goes non-finite raises, or gives ``diverged(job)`` in its place when given
    (the gain synthesis, for which a diverging candidate is an answer, not an error).

    Raises
    ------
    ValueError
        If a run goes non-finite (naming its arm) and ``diverged`` is not given, or a reference with
        faults meets the virtual machine's mapped chunk.
    """
    controller = get_controller(controller)
    width = _width(width, len(jobs), threads)
    run = _runner(man, ctl, controller, tuple(keys), width, threads)
    if ref.fault is not None and not isinstance(run, ChunkRunner):
        raise ValueError("a fault reference runs in the ensembles through the compiled loop only, not the VM's chunk")
    whole = isinstance(run, ChunkRunner)
    lane_run = _lanes(man, ctl, controller, tuple(keys), whole, len(jobs))
    # the runs whose time series exist at once: every one kept, else those on the threads (a block of
    # lanes each), or a VM block
    per_call = lanes.LANES if lane_run is not None else 1
    held = len(jobs) if reduce is None else (min(threads * per_call, width, len(jobs)) if whole else width)
    memory.check_batch(len(ref), held, state_layout(controller).size, N_Y)
    refs, hands = (None, None) if whole else _padded_inputs(ref)
    out = []
    for start in range(0, len(jobs), width):
        out += _run_block(
            run,
            ctl,
            controller,
            ref,
            refs,
            hands,
            list(jobs[start : start + width]),
            width,
            reduce,
            threads,
            diverged,
            man,
            lane_run,
        )
    return out


def _lanes(man: Manipulator, ctl: Controllers, controller, keys: tuple[str, ...], whole: bool, jobs: int):
    """The parametric closed loop on :data:`pbsm.lanes.LANES` runs at a time
    (:func:`pbsm.scenarios.simulate.lane_runner`) where the runs go through the compiled loop and there
    are several; else ``None`` (one run a call)."""
    return lane_runner(man, ctl, controller, False, None, keys) if whole and jobs > 1 else None


def fault_rows(ref, nominal: Manipulator, arm: Manipulator) -> np.ndarray:
    """The fault inputs of ``ref`` on ``arm``: the arm's healthy inputs
    (:func:`pbsm.scenarios.simulate.nominal_faults`), with the columns where the schedule of ``ref``
    (built on ``nominal``) departs from ``nominal``'s healthy inputs taken from the schedule: the fault
    itself, on the arm's own supply limit and the rest of its healthy inputs."""
    healthy = nominal_faults(nominal, 1)[0]
    faulted = np.any(ref.fault != healthy, axis=0)
    rows = np.tile(nominal_faults(arm, 1)[0], (len(ref), 1))
    rows[:, faulted] = ref.fault[:, faulted]
    return np.ascontiguousarray(rows)


def _diverged(controller, job) -> DivergenceError:
    """The error of a job whose run went non-finite: its arm, controller and run, in words (``pbsm``'s exit 3)."""
    m = job.meta
    what = [f"{k.replace('_', ' ')} {m[k]}" for k in ("kind",) if m.get(k)]
    what += [f"model error {m['model_error']:g}"] if m.get("model_error") is not None else []
    what += [f"gains x {m['gain_scale']:g}"] if m.get("gain_scale", 1.0) != 1.0 else []
    label = experiments.run_label(m) if m.get("experiment") else "its run"
    return DivergenceError(
        f"the simulation diverged: arm {job.arm} of the ensemble went non-finite with {controller.name} in "
        f"{label}{' (' + ', '.join(what) + ')' if what else ''}; check the estimates' ranges and the gains"
    )


def _run_whole(
    run: ChunkRunner,
    ctl,
    controller,
    ref,
    block: list,
    threads: int,
    reduce,
    diverged=None,
    nominal=None,
    lane_run=None,
) -> list:
    """The results (or ``reduce(job, result)``) of the jobs of a block, each one call of the compiled loop
    over the whole run (its arm, gains and model error held), ``threads`` at a time, or with
    ``lane_run`` (:func:`pbsm.scenarios.simulate.lane_runner`) :data:`pbsm.lanes.LANES` jobs a call
    (``diverged``: see :func:`run_jobs`; ``nominal``: the parameter set ``ref`` was built on, for a
    fault schedule)."""
    n = len(ref)
    refs, hands = reference_rows(ref, n, ref.packed())
    # each arm's first state and supply limit here, not on the threads: their builders share caches
    # (pbsm.parametric.cache) that are not made for threads
    starts = [
        (
            initial_state(job.man, job.ctl or ctl, ref.q_d[0], controller)
            if ref.x0 is None
            else initial_state_from(job.man, ref.x0, controller),
            nominal_faults(job.man, 1) if ref.fault is None else fault_rows(ref, nominal or job.man, job.man),
        )
        for job in block
    ]

    def finish(k: int, states, y, status):
        job, fault = block[k], starts[k][1]
        if status != 0 and not (np.all(np.isfinite(states)) and np.all(np.isfinite(y))):
            if diverged is not None:
                return diverged(job)
            raise _diverged(controller, job)
        meta = {**job.meta, "arm": job.arm}
        rows = fault if len(fault) == n else np.tile(fault[0], (n, 1))
        res = _result(controller, ref, states[:n], y, job.gains, job.mu, rows, meta, status)
        return res if reduce is None else reduce(job, res)

    def inputs(k: int):
        job = block[k]
        return tuple(np.ascontiguousarray(v, dtype=float) for v in (job.gains, job.mu, job.theta))

    def one(k: int) -> list:
        x0, fault = starts[k]
        gains, mu, theta = inputs(k)
        return [finish(k, *_iterate(run, refs, hands, fault, x0, gains, mu, theta=theta))]

    def group(ks: range) -> list:
        outs = [(np.empty((n + 1, starts[k][0].size)), np.empty((n, N_Y))) for k in ks]
        gains, mu, theta = (list(v) for v in zip(*(inputs(k) for k in ks), strict=True))
        x0, fault = [starts[k][0] for k in ks], [starts[k][1] for k in ks]
        status = _iterate_lanes(lane_run, refs, hands, fault, x0, gains, mu, outs, theta)
        return [finish(k, st, y, s) for k, (st, y), s in zip(ks, outs, status, strict=True)]

    if lane_run is not None:
        tasks, work = [range(k, min(k + lanes.LANES, len(block))) for k in range(0, len(block), lanes.LANES)], group
    else:
        tasks, work = list(range(len(block))), one
    if threads == 1 or len(tasks) == 1:
        return [r for t in tasks for r in work(t)]
    with concurrent.futures.ThreadPoolExecutor(threads, thread_name_prefix="pbsm-ensemble") as pool:
        return [r for rs in pool.map(work, tasks) for r in rs]


def _run_block(
    run,
    ctl,
    controller,
    ref,
    refs,
    hands,
    block: list,
    width: int,
    reduce,
    threads: int = 1,
    diverged=None,
    nominal=None,
    lane_run=None,
) -> list:
    """The results (or ``reduce(job, result)``) of the jobs of one block of at most ``width`` runs
    (``lane_run``: see :func:`_run_whole`)."""
    if isinstance(run, ChunkRunner):
        return _run_whole(run, ctl, controller, ref, block, threads, reduce, diverged, nominal, lane_run)
    n = len(ref)
    n_pad = refs.shape[1]
    count = len(block)
    block = block + [block[-1]] * (width - count)  # pad the last block with copies of its last run
    x0 = np.column_stack(
        [
            initial_state(j.man, j.ctl or ctl, ref.q_d[0], controller)
            if ref.x0 is None
            else initial_state_from(j.man, ref.x0, controller)
            for j in block
        ]
    )
    faults = [nominal_faults(j.man, 1)[0] for j in block]
    n_xc = x0.shape[0]
    states = np.empty((width, n_xc, n_pad + 1))
    y = np.empty((width, N_Y, n_pad))
    states[:, :, 0] = x0.T
    g = np.repeat(np.column_stack([j.gains for j in block]), CHUNK, axis=1)
    mu = np.repeat(np.column_stack([j.mu for j in block]), CHUNK, axis=1)
    th = np.repeat(np.column_stack([j.theta for j in block]), CHUNK, axis=1)
    ft = np.repeat(np.column_stack(faults), CHUNK, axis=1)
    for s in range(0, n_pad, CHUNK):
        sl = slice(s, s + CHUNK)
        held = (ft, g, mu, th) if s == 0 else (None, None, None, None)
        xs, ys = run(states[:, :, s].T, np.tile(refs[:, sl], (1, width)), np.tile(hands[:, sl], (1, width)), *held)
        states[:, :, s + 1 : s + CHUNK + 1] = xs.reshape(n_xc, width, CHUNK).transpose(1, 0, 2)
        y[:, :, sl] = ys.reshape(N_Y, width, CHUNK).transpose(1, 0, 2)
    out = []
    for b, job in enumerate(block[:count]):
        if not (np.all(np.isfinite(states[b, :, : n + 1])) and np.all(np.isfinite(y[b, :, :n]))):
            if diverged is not None:
                out.append(diverged(job))
                continue
            raise _diverged(controller, job)
        res = _result(
            controller,
            ref,
            states[b, :, :n].T,
            y[b, :, :n].T,
            job.gains,
            job.mu,
            np.tile(faults[b], (n, 1)),
            {**job.meta, "arm": job.arm},
        )
        out.append(res if reduce is None else reduce(job, res))
    return out


@dataclass(frozen=True, eq=False)
class _Shared:
    """What every block of an ensemble on Dask shares: sent to each worker once."""

    man: Manipulator
    ctl: Controllers
    exp: Experiments
    keys: tuple[str, ...]
    threads: int


def reduce_run(exp: Experiments, job: Job, res) -> object:
    """A run's record (a paper run; with ``recoveries`` in its meta, also the recoveries from a large error of
    :func:`pbsm.scenarios.experiments.recoveries`) or its RMS tip error (a draw of C5's model-error sweep)."""
    if job.meta["kind"] == "run":
        rec = experiments.report(res, exp)
        if job.meta.get("recoveries"):
            rec["recoveries"] = experiments.recoveries(res, exp)
        return rec
    return experiments.compute_metrics(res, exp)["rms_error_mm"]


def diverged_run(job: Job) -> None:
    """What :func:`run_jobs` gives for a run that went non-finite when asked not to raise: ``None``."""
    return None


def _block_task(shared: _Shared, ref, controller: str, block: list, width: int, diverged=None) -> list:
    """One Dask task: a block of runs of one controller and experiment, reduced (runs on a worker,
    whose compiled loop for the controller is built or loaded once)."""
    ctrl = get_controller(controller)
    run = _runner(shared.man, shared.ctl, ctrl, shared.keys, width, shared.threads)
    whole = isinstance(run, ChunkRunner)
    refs, hands = (None, None) if whole else _padded_inputs(ref)
    reduce = functools.partial(reduce_run, shared.exp)
    lane_run = _lanes(shared.man, shared.ctl, ctrl, shared.keys, whole, len(block))
    return _run_block(
        run, shared.ctl, ctrl, ref, refs, hands, block, width, reduce, shared.threads, diverged, shared.man, lane_run
    )


def _meta(experiment: str, period_s, gain_scale: float = 1.0, model_error: float = 1.0) -> dict:
    return {
        "experiment": experiment,
        "seed": 0,
        "model_error": model_error,
        "period_s": period_s,
        "gain_scale": float(gain_scale),
        "fault": None,
        "overrides": {},
    }


def ensemble_evidence(
    man: Manipulator,
    ctl: Controllers,
    exp: Experiments,
    theta: np.ndarray,
    arms: Sequence[Manipulator],
    budget: Budget = Budget(),
    keys: Sequence[str] | None = None,
    progress: Callable | None = None,
    client=None,
) -> list[tuple[list[dict], list[dict]]]:
    """``(records, sweeps)`` of every arm for :func:`pbsm.scenarios.claims.evaluate` (see the module's budget).

    ``progress`` wraps the list of batched tasks (one per controller and experiment; on Dask one per
    block of ``budget.width`` runs).  With a ``distributed.Client`` (:func:`pbsm.scenarios.distributed.cluster`)
    every block of runs is a task on its workers: the parameter sets go to each worker once, and a
    worker builds or loads each controller's compiled function once; the results are the local ones.
    """
    keys = tuple(plant_parameters(man) + controller_parameters(ctl) if keys is None else keys)
    theta = np.asarray(theta, dtype=float)
    if theta.ndim != 2 or theta.shape != (len(arms), len(keys)):
        raise ValueError(
            f"theta of shape {theta.shape} is not allowed; it needs one row per arm ({len(arms)}) and one column "
            f"per key ({len(keys)}: draw_arms with the same keys, or with ctl for the default ones)"
        )
    ctls = arm_settings(ctl, theta, keys)
    scales = np.geomspace(1.0, exp.claims.gain_scale_low, budget.gain_scales)
    # each arm its own model-error draws (the same for both methods): the pairs of all arms pooled are then
    # independent draws of an arm and a model error (pooled_c5)
    arm_mus = [
        sweep.sample_model_errors(
            ctl, budget.sweep_runs, np.random.default_rng(np.random.SeedSequence([exp.claims.sweep_seed, i]))
        )
        for i in range(len(arms))
    ]
    mu_nominal = np.asarray(ctl.model_error.vector(1.0), dtype=float)
    T = man.sampling.period_s
    tasks = []
    for c in PAPER_CONTROLLERS:
        for e, _, p in (r for r in experiments.runs_of_the_paper(exp) if r[1] == c):
            ctrl = get_controller(c)
            jobs = []
            variants = [("run", 1.0, mu_nominal)]
            if c in claims.PID and (e == "step" or (e == "circle" and p == exp.circle.period_slow_s)):
                variants += [("run", float(g), mu_nominal) for g in scales[1:]]
            draws = c in claims.PBSMC and e == "circle" and p == exp.circle.period_slow_s
            for i, arm in enumerate(arms):
                mine = [("sweep", 1.0, arm_mus[i][:, k]) for k in range(budget.sweep_runs)] if draws else []
                for kind, g, mu in variants + mine:
                    gains = np.asarray(ctrl.parameters(ctl, T, None, g), dtype=float)
                    meta = {**_meta(e, p, g), "kind": kind}
                    jobs.append(
                        Job(
                            i, arm, np.asarray(theta[i], dtype=float), gains, np.asarray(mu, dtype=float), meta, ctls[i]
                        )
                    )
            tasks.append((ctrl, e, p, jobs))
    if client is None:
        reduce = functools.partial(reduce_run, exp)
        results = {}
        for ctrl, e, p, jobs in progress(tasks) if progress is not None else tasks:
            ref = experiments.reference(e, man, exp, p)
            results[(ctrl.name, e, p)] = run_jobs(man, ctl, ctrl, ref, jobs, keys, budget.width, budget.threads, reduce)
    else:
        results = on_client(client, man, ctl, exp, keys, budget, tasks, progress)
    records: list[list[dict]] = [[] for _ in arms]
    sweeps: list[list[dict]] = [[] for _ in arms]
    for ctrl, e, p, jobs in tasks:
        per_arm_sweep: dict[int, list[float]] = {}
        for job, value in zip(jobs, results[(ctrl.name, e, p)], strict=True):
            if job.meta["kind"] == "run":
                records[job.arm].append(value)
            else:
                per_arm_sweep.setdefault(job.arm, []).append(value)
        for i, rms in per_arm_sweep.items():
            sweeps[i].append(
                {
                    "sweep": "model-error",
                    "controller": ctrl.name,
                    "runs": len(rms),
                    "seed": exp.claims.sweep_seed,
                    "per_run": {"model_error": arm_mus[i].T.tolist(), claims.SLOW: {"rms_error_mm": rms}},
                }
            )
    return list(zip(records, sweeps, strict=True))


def on_client(client, man, ctl, exp, keys, budget: Budget, tasks, progress, references=None, diverged=None) -> dict:
    """The reduced results of every task's jobs, ``{(controller, experiment, period): [...]}``, computed
    as one Dask task per block of runs (the blocks of :func:`run_jobs`, so the results are its own).
    ``references`` maps a task's ``(experiment, period)`` to its reference where it is not
    :func:`pbsm.scenarios.experiments.reference` of them (a fault's); ``diverged`` as for :func:`run_jobs`
    (a function Dask can send: :func:`diverged_run`)."""
    shared = client.scatter(_Shared(man, ctl, exp, keys, budget.threads), broadcast=True)
    futures, where = [], []
    for ctrl, e, p, jobs in tasks:
        given = (references or {}).get((e, p))
        ref = client.scatter(experiments.reference(e, man, exp, p) if given is None else given, broadcast=True)
        width = _width(budget.width, len(jobs), budget.threads)
        for start in range(0, len(jobs), width):
            block = list(jobs[start : start + width])
            futures.append(client.submit(_block_task, shared, ref, ctrl.name, block, width, diverged, pure=False))
            where.append((ctrl.name, e, p))
    from pbsm.scenarios.distributed import Completed

    done = Completed(futures)
    for _ in progress(done) if progress is not None else done:
        pass
    results: dict = {key: [] for key in dict.fromkeys(where)}
    for key, part in zip(where, client.gather(futures), strict=True):
        results[key] += part
    return results


# --------------------------------------------------------------------------- statistics
N_DUMMY = 8
"""Dummy inputs beside the drawn estimates in :func:`drivers`: their largest index is the noise floor."""


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of the proportion ``k / n`` (``scipy.stats.binomtest``)."""
    if not (isinstance(n, int | np.integer) and n >= 1 and isinstance(k, int | np.integer) and 0 <= k <= n):
        raise ValueError(f"counts {k!r} of {n!r} are not allowed; they need 0 <= k <= n and n >= 1")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence {confidence!r} is not allowed; it must lie in (0, 1)")
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence, "wilson")
    return float(ci.low), float(ci.high)


def drivers(theta: np.ndarray, values: dict[str, np.ndarray], keys: Sequence[str], top: int | None = None) -> list:
    """The estimates that drive a claim: ``[{"parameter", "index", "metric"}]``, largest index first.

    ``values`` maps each value the claim's rule reads to its value on every arm (rows of
    ``theta``); a parameter's ``index`` is its largest RBD-FAST first-order index over them
    (``metric``: the value it is largest for).  Each row also gives ``noise``: the same largest
    index taken over :data:`N_DUMMY` dummy inputs that no value depends on (independent uniform
    columns), the level an index must clear to mean anything with this many arms, and
    ``above_noise``.  Values constant over the arms are skipped; with fewer than 2 x 10 + 1 arms
    (10 harmonics) there is no index.
    """
    from SALib.analyze import rbd_fast

    theta = np.asarray(theta, dtype=float)
    n, d = theta.shape
    if n < 21:
        return []
    dummy = np.random.default_rng(np.random.SeedSequence(n)).random((n, N_DUMMY))
    x = np.hstack([theta, dummy])
    m = d + N_DUMMY
    best = np.full(m, -np.inf)
    where = [""] * m
    names = [*keys, *(f"dummy{i}" for i in range(N_DUMMY))]
    problem = {"num_vars": m, "names": names, "bounds": [[0.0, 1.0]] * m}
    for path, v in values.items():
        v = np.asarray(v, dtype=float)
        if v.shape != (n,) or not np.all(np.isfinite(v)) or np.ptp(v) == 0:
            continue
        with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            # the index itself does not depend on the bootstrap, whose intervals are not used: two resamples
            res = rbd_fast.analyze(problem, x, v, M=10, num_resamples=2, print_to_console=False, seed=0)
        s1 = np.asarray(res["S1"], dtype=float)
        for j in range(m):
            if np.isfinite(s1[j]) and s1[j] > best[j]:
                best[j], where[j] = s1[j], path
    noise = float(np.max(best[d:])) if np.all(np.isfinite(best[d:])) else None
    order = [j for j in np.argsort(-best[:d]) if np.isfinite(best[j])]
    rows = [
        {
            "parameter": keys[j],
            "index": float(best[j]),
            "metric": where[j],
            "noise": noise,
            "above_noise": noise is not None and bool(best[j] > noise),
        }
        for j in order
    ]
    return rows[:top] if top is not None else rows


_SCORE = {"holds": 1.0, "marginal": 0.5, "inconclusive": 0.5, "does not hold": 0.0}
"""The verdict as a number for :func:`drivers`: a marginal or inconclusive arm lies between."""


def pooled_c5(evidence: Sequence[tuple[list[dict], list[dict]]], margin: float) -> dict:
    """C5 judged once on the paired model-error draws of every arm pooled: ``{"state", "detail",
    "values", "pairs"}``.

    A few draws per arm cannot decide C5 on one arm; each arm's draws are paired (the same model
    errors for both methods) and its own (:func:`ensemble_evidence`), so the pairs of all arms
    together are one larger sample of independent pairs for the question "across plausible arms and
    model errors, does method 1 lose the circle more often?", judged by C5's own rule
    (:func:`pbsm.scenarios.claims.evaluate`).
    """
    rms: dict[str, list[float]] = {c: [] for c in claims.PBSMC}
    for _, sweeps in evidence:
        for rec in sweeps:
            if rec["controller"] in rms:
                rms[rec["controller"]] += list(rec["per_run"][claims.SLOW]["rms_error_mm"])
    pooled = [
        {"sweep": "model-error", "controller": c, "runs": len(v), "per_run": {claims.SLOW: {"rms_error_mm": v}}}
        for c, v in rms.items()
    ]
    (v,) = claims.evaluate([], pooled, [claims.claim("C5")], margin)
    return {"state": v.state, "detail": v.detail, "values": v.values, "pairs": len(rms["method1"])}


def ensemble_claims(
    man: Manipulator,
    ctl: Controllers,
    exp: Experiments,
    n: int,
    seed: int = 0,
    budget: Budget = Budget(),
    nominal: Sequence[claims.Verdict] | None = None,
    progress: Callable | None = None,
    top: int = 5,
    client=None,
) -> dict:
    """Judge every claim on ``n`` drawn arms: the document of :func:`pbsm.scenarios.claims.claims_json` with,
    per claim, ``ensemble`` ``{"n", "states", "shares", "holds", "undecided", "holds_fraction", "ci95",
    "holds_per_arm", "state_per_arm", "arms", "values"}`` (``states``/``shares``: the arms in each
    state of :data:`pbsm.scenarios.claims.STATES`; arms whose rule could not be applied, a metric
    never reached, are counted apart and left out of ``n``; ``values``: every value the rule read, on
    each of ``arms``, and ``verdict``, the state as a number: 1 holds, 1/2 marginal or inconclusive, 0
    does not hold), for C5 also ``pooled`` (:func:`pooled_c5`: the paired draws of all arms in one
    test, since a few draws per arm cannot decide it) and
    ``drivers`` (the ``top`` ones of :func:`drivers`), and a top-level ``ensemble`` record of the
    draw (parameters, seed, budget).  ``nominal`` (default: :func:`pbsm.scenarios.claims.nominal_claims`) gives
    the nominal arm's values and verdicts.  With ``client`` the arms' runs are tasks on its Dask
    workers (:func:`ensemble_evidence`)."""
    keys = plant_parameters(man) + controller_parameters(ctl)
    theta, arms = draw_arms(man, n, seed, keys, ctl)
    if nominal is None:
        nominal = claims.nominal_claims(man, ctl, exp, progress)
    try:
        evidence = ensemble_evidence(man, ctl, exp, theta, arms, budget, keys, progress, client)
    except ValueError as err:  # a run that went non-finite (a DivergenceError, still one): name the draw
        raise type(err)(f"draw of seed {seed}: {err}") from None
    margin = exp.claims.threshold_margin
    per_arm = []
    for records, sweeps in evidence:
        verdicts = {}
        for c in claims.CLAIMS:
            try:
                verdicts[c.id] = claims.evaluate(records, sweeps, [c], margin)[0]
            except ValueError:
                verdicts[c.id] = None
        per_arm.append(verdicts)
    doc = claims.claims_json(nominal)
    for entry in doc["claims"]:
        cid = entry["id"]
        decided = [v[cid] for v in per_arm if v[cid] is not None]
        k, m = sum(v.holds for v in decided), len(decided)
        lo, hi = wilson_interval(k, m) if m else (float("nan"), float("nan"))
        counts = {state: sum(v.state == state for v in decided) for state in claims.STATES}
        entry["ensemble"] = {
            "n": m,
            "states": counts,
            "shares": {state: (n_state / m if m else None) for state, n_state in counts.items()},
            "holds": int(k),
            "undecided": len(per_arm) - m,
            "holds_fraction": k / m if m else None,
            "ci95": [lo, hi] if m else None,
            "holds_per_arm": [None if v[cid] is None else bool(v[cid].holds) for v in per_arm],
            "state_per_arm": [None if v[cid] is None else v[cid].state for v in per_arm],
        }
        paths = sorted({p for v in decided for p in v.values})
        idx = [i for i, v in enumerate(per_arm) if v[cid] is not None]
        values = {p: np.array([per_arm[i][cid].values.get(p, np.nan) for i in idx]) for p in paths}
        values["verdict"] = np.array([_SCORE[per_arm[i][cid].state] for i in idx])
        entry["drivers"] = drivers(theta[idx], values, keys, top) if idx else []
        entry["ensemble"]["arms"] = idx
        entry["ensemble"]["values"] = {p: [None if math.isnan(x) else float(x) for x in v] for p, v in values.items()}
        if cid == "C5":
            entry["ensemble"]["pooled"] = pooled_c5(evidence, margin)
    doc["ensemble"] = {
        "plants": int(n),
        "seed": int(seed),
        "design": "scrambled Sobol (scipy.stats.qmc), mapped through each estimate's uniform or log-uniform range",
        "parameters": list(keys),
        "fixed": dict(parametric.FIXED),
        "budget": {"gain_scales": budget.gain_scales, "sweep_runs": budget.sweep_runs},
        "c5": "per arm: its own paired draws (mostly inconclusive with a few draws); pooled: the paired draws of "
        "all arms in one exact McNemar test",
        "sensitivity": "SALib RBD-FAST first-order index, largest over the values the claim's rule reads",
        "theta": theta.tolist(),
    }
    return doc
