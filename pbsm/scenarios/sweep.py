"""The model-error study: many runs with the controller's model and the regulators perturbed.

Per run, every error of :class:`pbsm.params.ModelError` is drawn from the distribution of
``[sweep]`` in ``models/controllers.toml`` (:func:`sample_model_errors`), with run ``i``'s own
generator spawned from the sweep's seed (:func:`run_model_errors`), so that run ``i`` is the same
whatever the number of runs; the 10 s and 5 s circles and the step run in batches of
:data:`BATCH_RUNS` through the compiled closed loop (:func:`pbsm.scenarios.simulate.simulate_batch`),
each run reduced to its metrics as it ends, in arrays of one run that each thread reuses, so that
memory neither grows with the number of runs nor with the batch.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

import numpy as np

from pbsm.control.controllers import (
    CONTROLLERS,
    MU,
    N_MODEL_ERROR,
    PAPER_CONTROLLERS,
    Controller,
    controller_gains,
    get_controller,
)
from pbsm.params import (
    Controllers,
    Experiments,
    Manipulator,
    ModelError,
    load_controllers,
    load_experiments,
    load_manipulator,
)
from pbsm.scenarios import experiments, metrics, results_cache
from pbsm.scenarios.simulate import simulate_batch

__all__ = [
    "SWEEP_EXPERIMENTS",
    "BATCH_RUNS",
    "sample_model_errors",
    "run_model_errors",
    "model_error_sweep",
    "summarize",
]

SWEEP_EXPERIMENTS = ("circle (10 s)", "circle (5 s)", "step")
BATCH_RUNS = 32
"""Runs per task (a Dask task, or a progress step): each thread keeps one run's arrays, 6.4 MB for a 20 s experiment."""
MODEL_ERROR_NAMES = tuple(
    f.name.removesuffix("_deg") + ("_rad" if f.name.endswith("_deg") else "") for f in dataclasses.fields(ModelError)
)
"""The entries of a model-error vector (the torque-function shifts are in rad)."""


def sample_model_errors(ctl: Controllers, runs: int, rng: np.random.Generator) -> np.ndarray:
    """``(N_MODEL_ERROR, runs)`` model-error vectors drawn from ``ctl.sweep`` (see :class:`pbsm.params.ModelError`).

    The draws of the first eleven entries come first, in the order they always had, so a seed keeps
    drawing the same scales, shifts, gravity, offset and time-constant errors; the contraction
    error's slopes and curvatures are drawn after them.
    """
    if not (isinstance(runs, int) and runs >= 1):
        raise ValueError(f"runs {runs!r} is not allowed; it must be a positive integer")
    d = ctl.sweep
    mus = np.zeros((N_MODEL_ERROR, runs))
    mus[MU["torque_scale"]] = rng.normal(0.0, d.torque_scale_sd, (4, runs))
    mus[MU["torque_shift"]] = rng.normal(0.0, math.radians(d.torque_shift_sd_deg), (2, runs))
    mus[MU["gravity"]] = rng.normal(0.0, d.gravity_sd, (3, runs))
    mus[MU.offset("pressure_offset")] = rng.normal(0.0, d.pressure_offset_sd_bar, runs)
    mus[MU.offset("regulator_time_constant")] = rng.uniform(
        -d.regulator_time_constant_range, d.regulator_time_constant_range, runs
    )
    mus[MU["torque_slope"]] = rng.normal(0.0, d.torque_slope_sd, (4, runs))
    mus[MU["torque_curvature"]] = rng.uniform(0.0, d.torque_curvature_max, (4, runs))
    return mus


def run_model_errors(ctl: Controllers, runs: int, seed: int) -> np.ndarray:
    """``(N_MODEL_ERROR, runs)`` model errors of a sweep: run ``i`` drawn by its own generator, child ``i`` of
    ``numpy.random.SeedSequence(seed).spawn``, so that the first runs of a longer sweep are the runs
    of a shorter one."""
    if not (isinstance(runs, int) and runs >= 1):
        raise ValueError(f"runs {runs!r} is not allowed; it must be a positive integer")
    children = np.random.SeedSequence(seed).spawn(runs)
    return np.column_stack([sample_model_errors(ctl, 1, np.random.default_rng(c))[:, 0] for c in children])


def summarize(values) -> dict:
    """Median, 95th percentile and worst (largest) of a metric over the runs."""
    v = np.asarray(values, dtype=float)
    return {"median": float(np.median(v)), "p95": float(np.percentile(v, 95)), "worst": float(v.max())}


def _stored(spec: Controller) -> bool:
    """Whether a sweep of ``spec`` may be kept in the results cache: one of the paper's controllers, whose
    code is the package's (a user's controller is code the cache's key does not see)."""
    return spec.name in PAPER_CONTROLLERS and CONTROLLERS.get(spec.name) is spec


def _batch_metrics(man, ctl, spec, ref, gains, mus, threads, period, after, model_man=None) -> dict:
    """The metrics of the runs of one batch, each reduced as it ends (no time series kept)."""

    def reduce(r):
        if period:
            rms = metrics.circle_metrics(r, period)["rms_error_mm"]
        else:
            rms = 1e3 * float(np.sqrt(np.mean(r.tip_error[after] ** 2)))
        return rms, metrics.common_metrics(r)["peak_tip_speed_m_s"]

    kept = simulate_batch(man, ctl, spec, ref, gains, mus, threads=threads, model_man=model_man, reduce=reduce)
    return {"rms": [k[0] for k in kept], "speed": [k[1] for k in kept]}


def model_error_sweep(
    controller: str,
    runs: int = 32,
    seed: int = 0,
    man: Manipulator | None = None,
    ctl: Controllers | None = None,
    exp: Experiments | None = None,
    threads: int = 2,
    progress: Callable[[int], None] | None = None,
    model_man: Manipulator | None = None,
    client=None,
    experiments_run: Sequence[str] = SWEEP_EXPERIMENTS,
) -> dict:
    """RMS tip error and peak tip speed of ``runs`` perturbed runs of each sweep experiment.

    ``experiments_run``: the sweep experiments to run (:data:`SWEEP_EXPERIMENTS`, all by default; claim
    C5 reads the 10 s circle alone), in that order.

    ``progress``, if given, is called with the number of runs just finished (per experiment and
    batch; ``3 x runs`` in all).  ``threads`` evaluates each batch on that many threads.  ``client``, a
    ``distributed.Client`` (see :func:`pbsm.scenarios.distributed.cluster`), runs the batches as tasks
    on its workers instead of here, with results identical run by run.

    Run here, each experiment's runs of one of the paper's controllers are kept in the results cache
    (:mod:`pbsm.scenarios.results_cache`: keyed by the parameter sets, the controller, its gains, the
    model errors, the batch size, the threads and the package's code), so that the same sweep asked
    again (a second ``pbsm reproduce``, the claims and notebook 06's sweep) is read, not run again.

    Returns ``{"sweep", "controller", "runs", "seed", "distribution", "experiments": {name:
    {"rms_error_mm": summary, "peak_tip_speed_m_s": summary}}, "model_error_names",
    "per_run": {"model_error": [N_MODEL_ERROR values per run], name: {"rms_error_mm": [...], ...}}}``.
    """
    spec = get_controller(controller)
    if not (isinstance(seed, int) and seed >= 0):
        raise ValueError(f"seed {seed!r} is not allowed; it must be a non-negative integer")
    if not (isinstance(threads, int) and threads >= 1):
        raise ValueError(f"threads {threads!r} is not allowed; it must be a positive integer")
    man = man if man is not None else load_manipulator()
    ctl = ctl if ctl is not None else load_controllers()
    exp = exp if exp is not None else load_experiments()
    unknown = [e for e in experiments_run if e not in SWEEP_EXPERIMENTS]
    if unknown or not experiments_run:
        raise ValueError(
            f"sweep experiments {list(experiments_run)!r} are not allowed; choose from {', '.join(SWEEP_EXPERIMENTS)}"
        )
    mus = run_model_errors(ctl, runs, seed)
    gains = controller_gains(spec, ctl, man.sampling.period_s)
    size = min(runs, BATCH_RUNS)
    contexts, jobs = [], []
    for name in experiments_run:
        period = {"circle (10 s)": exp.circle.period_slow_s, "circle (5 s)": exp.circle.period_fast_s}.get(name)
        ref = experiments.reference("circle" if period else "step", man, exp, period)
        after = ref.t >= exp.step.first_switch_s
        contexts.append((ref, period, after))
        for start in range(0, runs, size):
            jobs.append((len(contexts) - 1, mus[:, start : start + size]))
    if client is None:
        results = []
        for i, name in enumerate(experiments_run):
            ref, period, after = contexts[i]
            batches = [batch for j, batch in jobs if j == i]
            ran = []

            def compute(ref=ref, period=period, after=after, batches=batches, ran=ran):
                out = []
                for batch in batches:
                    out.append(_batch_metrics(man, ctl, spec, ref, gains, batch, threads, period, after, model_man))
                    if progress is not None:
                        progress(batch.shape[1])
                ran.append(True)
                return out

            if _stored(spec):  # the runs of one experiment: a function of these inputs and the code alone
                inputs = {"experiment": name, "controller": spec.name, "gains": gains, "model_errors": mus}
                inputs |= {"batch_runs": size, "threads": threads, "man": man, "ctl": ctl, "exp": exp}
                inputs |= {"model_man": model_man}
                got = results_cache.cached("model-error-sweep", inputs, compute)
            else:
                got = compute()
            if not ran and progress is not None:  # read from the cache: the same progress as if run
                for batch in batches:
                    progress(batch.shape[1])
            results += got
    else:
        from pbsm.scenarios import distributed

        common = distributed.SweepInputs(man, ctl, spec, gains, threads, model_man)
        each = [distributed.ExperimentInputs(*c) for c in contexts]
        results = distributed.map_batches(client, common, each, jobs, progress)
    out: dict = {}
    per_run: dict = {"model_error": mus.T.tolist()}
    for i, name in enumerate(experiments_run):
        ms = [m for (j, _), m in zip(jobs, results, strict=True) if j == i]
        rms = [v for m in ms for v in m["rms"]]
        speed = [v for m in ms for v in m["speed"]]
        out[name] = {"rms_error_mm": summarize(rms), "peak_tip_speed_m_s": summarize(speed)}
        per_run[name] = {"rms_error_mm": rms, "peak_tip_speed_m_s": speed}
    return {
        "sweep": "model-error",
        "controller": spec.name,
        "runs": runs,
        "seed": seed,
        "distribution": dict(ctl.sweep.__dict__),
        "experiments": out,
        "model_error_names": list(MODEL_ERROR_NAMES),
        "per_run": per_run,
    }
