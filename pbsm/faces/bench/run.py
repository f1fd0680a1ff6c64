"""Run the speed comparison and return the record that ``pbsm bench --json`` writes.

All timings in one process on one machine.  The fast implementations (pbsm compiled, the Numba
peer, the pure C loops) are timed in alternating rounds, so that a busy machine slows them alike;
the JAX peer in rounds of its own (:data:`APART`); every figure is the median of the rounds.
"""

from __future__ import annotations

import importlib
import platform
import statistics
import tempfile
from pathlib import Path

import numpy as np

from pbsm import compile, lanes, opcount, params
from pbsm.faces import cdemo
from pbsm.faces.bench import peers
from pbsm.scenarios import experiments, simulate

NAMES = ("pbsm-compiled", "pbsm-vm", "python-control", "scipy-solve-ivp", "numpy-loop")
OPTIONAL = {"numba": ("pbsm.faces.bench.numba_peer", "numba"), "jax": ("pbsm.faces.bench.jax_peer", "jax")}
"""The peers that need the ``bench`` extra: name -> (module, the package it needs)."""


APART = ("jax",)
"""Peers timed in rounds of their own: XLA's thread pool keeps spinning for a while after each call and
slowed whatever ran next in the same process by a third (measured: pbsm's 10 s run from 7.7 to 11 ms
right after a JAX call, back to 7.5 ms once it stopped), which alternating rounds would charge to the
others."""


WARMUP_RUNS, TIMED_RUNS = 5, 3
"""Single runs: each implementation runs ``WARMUP_RUNS + TIMED_RUNS`` times back to back in a round and
counts with the median of the last ``TIMED_RUNS`` (:func:`_rounds`).  Measured here, ten runs back to
back after another implementation's: pbsm 8.1, 7.5, 7.2, 7.1, then 7.0-7.1 ms; the C loop's 7.7,
7.0, 6.8, 6.9, then 6.5-6.6 ms (with a run at 7.2); both flat from the fifth run on."""


def _ahead(r, peer, what):
    p = r["implementations"].get(peer) if what == "single" else r["batch_peers"].get(peer)
    return None if p is None else r["ratios"][f"{peer}_over_pbsm_{what}"] > 1


RATIO_METHOD = (
    "implementations timed in the same alternating rounds (pbsm, numba and the C loops; the batches of "
    "pbsm and numba): the median over the rounds of the ratio within each round (round_walls_s); a "
    f"single run counts with the median of the last {TIMED_RUNS} of {WARMUP_RUNS + TIMED_RUNS} runs back "
    "to back; jax, timed in rounds of its own: the ratio of the medians"
)

TARGETS = {
    "pbsm-compiled realtime factor >= 1000": lambda r: r["implementations"]["pbsm-compiled"]["realtime_factor"] >= 1000,
    "pbsm-compiled within 1.1x of the C loop (recording, as pbsm)": lambda r: r["ratios"]["pbsm_over_c_loop"] <= 1.1,
    "pbsm-compiled ahead of numba (10 s run)": lambda r: _ahead(r, "numba", "single"),
    "pbsm-compiled ahead of numba (batch)": lambda r: _ahead(r, "numba", "batch"),
    "pbsm-compiled ahead of jax (10 s run)": lambda r: _ahead(r, "jax", "single"),
    "pbsm-compiled ahead of jax (batch)": lambda r: _ahead(r, "jax", "batch"),
    ">= 100x faster than python-control": lambda r: r["speedup"]["python-control"] >= 100,
    ">= 20x faster than numpy-loop": lambda r: r["speedup"]["numpy-loop"] >= 20,
    "batch >= 1000 simulated s per wall s": lambda r: r["batch"]["sim_s_per_wall_s"] >= 1000,
    "law step <= 50 ns": lambda r: r["law_step_ns"] <= 50,
    "compile <= 30 s": lambda r: r["compile_s"] <= 30,
}


def optional_peers(case) -> tuple[dict, dict]:
    """The optional peers that import, built on ``case``, and a one-line reason for each that does not."""
    found, skipped = {}, {}
    for name, (module, package) in OPTIONAL.items():
        try:
            found[name] = peers.CompiledPeer(importlib.import_module(module), case)
        except ImportError:
            skipped[name] = f"{name} peer skipped: {package} is not installed (pip install -e '.[bench]' installs it)"
    return found, skipped


def _median(fn, repeat: int):
    walls, out = [], None
    for _ in range(repeat):
        wall, out = fn()
        walls.append(wall)
    return statistics.median(walls), out


def _rounds(fns: dict, rounds: int, timed: int = 3, warmup: int = 0, warmed: tuple = ()) -> dict:
    """``{name: (median wall, last output, wall of each round)}`` of ``fns`` timed in ``rounds``
    alternating rounds; in each round each runs ``warmup + timed`` times back to back and counts
    with the median of its last ``timed`` runs (its code and data in cache, as in a loop of runs: the
    first runs after another implementation's are slower, pbsm's first three by 0.7, 0.3 and 0.15 ms
    on this machine even after nothing but 25 ms of sleep or of a Python busy loop, the C loop's
    first in its process by 1 ms, see :data:`WARMUP_RUNS`).  The names in ``warmed`` are called once
    a round: they repeat their runs themselves and return the median of their last ``timed`` (the
    C loops, which repeat inside their own process).  Each round runs them in an order of its own
    (drawn from a fixed seed), so that none always runs right after the same other one."""
    walls: dict = {k: [] for k in fns}
    outs: dict = {}
    names, shuffle = list(fns), np.random.default_rng(0)
    for _ in range(rounds):
        for k in shuffle.permutation(names):
            inner = []
            for _ in range(1 if k in warmed else warmup + timed):
                wall, outs[k] = fns[k]()
                inner.append(wall)
            walls[k].append(statistics.median(inner[-timed:]))
    return {k: (statistics.median(walls[k]), outs[k], walls[k]) for k in fns}


def _paired(timed: dict, a: str, b: str) -> float:
    """``a``'s time over ``b``'s: the median over the rounds of the ratio within each round.

    This machine's speed changes by a third for seconds at a time (the same C loop took 6.9 or 8.6 ms
    in consecutive runs); the two runs of a round see the same machine, so the ratio within a round
    cancels that, where a ratio of the two medians would not."""
    return statistics.median(x / y for x, y in zip(timed[a][2], timed[b][2], strict=True))


def per_period(periods: int, operations: dict, walls: dict, part_walls: list) -> dict:
    """Where a period of the run goes: the operations of one call of the step and its parts, the
    nanoseconds per period, and the shares of the plant, the controller and the loop.

    ``operations``: ``{"step", "plant", "controller"}`` -> :func:`pbsm.opcount.count_operations` of the
    closed-loop step and of its parts (:func:`pbsm.scenarios.simulate.closed_loop_parts`); the pure
    C loop calls the same step, so its counts are the step's.  ``walls``: ``{name: (median wall,
    _, wall of each round)}`` of ``"pbsm-compiled"``, ``"c-loop"`` and ``"c-kernel"`` (:func:`_rounds`);
    ``part_walls``: ``(plant wall, controller wall)`` of each of the same rounds.  A share is the
    median over the rounds of the part's time over the whole run's in that round; the loop's is what
    is left (the step's outputs, the copies of the state, and the loop around the step).
    """
    ns = {name: 1e9 * walls[name][0] / periods for name in ("pbsm-compiled", "c-loop", "c-kernel")}
    ns["plant"] = 1e9 * statistics.median(p for p, _ in part_walls) / periods
    ns["controller"] = 1e9 * statistics.median(c for _, c in part_walls) / periods
    share = {}
    for name in ("pbsm-compiled", "c-loop"):
        rounds = walls[name][2]
        plant = statistics.median(p / w for (p, _), w in zip(part_walls, rounds, strict=True))
        controller = statistics.median(c / w for (_, c), w in zip(part_walls, rounds, strict=True))
        share[name] = {"plant": plant, "controller": controller, "loop": 1.0 - plant - controller}
    return {
        "periods": periods,
        "operations": {k: dict(v) for k, v in operations.items()},
        "operations_of": "one call of the closed-loop step (the same step in pbsm and in the pure C loop), "
        "of its plant (the RK4 step over one period) and of its controller (the encoder and the tick)",
        "ns": ns,
        "share": share,
        "share_method": "per round: the plant's and the controller's time alone in C over the run's own "
        "periods, over the run's time; the median over the rounds; the loop's is what is left",
    }


def run(quick: bool = False, progress=None, seed: int = 0) -> dict:
    """Time the five implementations, the C loop, the law step, a batch and the scaling."""
    say = progress or (lambda msg: None)
    man, ctl, exp = params.load_manipulator(), params.load_controllers(), params.load_experiments()
    duration = exp.circle.period_slow_s  # the 10 s circle, one revolution
    ref = experiments.reference("circle", man, exp)
    case = peers.Case(man, ctl, ref, ctl.model_error.vector(1.0))
    n_full = case.steps(duration)
    slow_s = 1.0 if quick else duration  # the slow peers may simulate less; real-time factors compare
    n_slow = case.steps(slow_s)
    rec: dict = {"sim_duration_s": duration, "quick": quick, "machine": platform.processor() or platform.machine()}

    say("compile time")
    rec["compile_s"] = peers.compile_time(case)
    fast, skipped = optional_peers(case)
    rec["skipped"] = skipped
    for msg in skipped.values():
        say(msg)
    peers.pbsm_run(case, n_full, True)  # warm: compiled and loaded once
    tmp = tempfile.TemporaryDirectory()
    exe = peers.c_loop_build(case, Path(tmp.name))
    alternating = {k: p for k, p in fast.items() if k not in APART}
    say("pbsm-compiled, " + "".join(f"{k}, " for k in alternating) + "C loop (alternating rounds)")
    single = {"pbsm-compiled": lambda: peers.pbsm_run(case, n_full, True)}
    single.update({name: (lambda p=p: p.run(n_full)) for name, p in alternating.items()})
    warmup, counted = WARMUP_RUNS, TIMED_RUNS
    single["c-loop"] = lambda: peers.c_loop_run(case, n_full, exe, True, warmup + counted, False, warmup)
    single["c-kernel"] = lambda: peers.c_loop_run(case, n_full, exe, repeat=warmup + counted, skip=warmup)
    parts_exe = peers.c_parts_build(case, Path(tmp.name))
    _, _, states, ys = peers.c_loop_run(case, n_full, exe, True)
    parts_input = peers.c_parts_input(case, states, ys)
    part_walls: list = []

    def parts():
        plant_s, tick_s, x_next, p_ref = peers.c_parts_run(parts_exe, parts_input, warmup + counted, warmup)
        part_walls.append((plant_s, tick_s))
        return plant_s + tick_s, (x_next, p_ref)

    single["c-parts"] = parts
    timed = _rounds(single, 3 if quick else 15, counted, warmup, warmed=("c-loop", "c-kernel", "c-parts"))
    x_next, p_ref = timed.pop("c-parts")[1]
    step = simulate.closed_loop_step(man, ctl, case.spec)
    plant_fn, tick_fn = simulate.closed_loop_parts(man, ctl, case.spec)
    counts = {k: opcount.count_operations(f) for k, f in (("step", step), ("plant", plant_fn), ("controller", tick_fn))}
    rec["per_period"] = per_period(n_full, counts, timed, part_walls)
    rec["per_period"]["parts_reproduce_the_step"] = bool(
        np.array_equal(x_next, states[-1, :12]) and np.array_equal(p_ref, ys[-1, simulate.Y["p_ref"]])
    )
    paired = dict(timed)  # the rounds shared by pbsm, numba and the C loops
    for name in (k for k in fast if k in APART):
        say(f"{name} (its own rounds)")
        timed.update(_rounds({name: lambda p=fast[name]: p.run(n_full)}, 3, counted, warmup))
    tips_ref = timed["pbsm-compiled"][1]
    impl = {"pbsm-compiled": (timed["pbsm-compiled"][0], duration, tips_ref)}
    say("pbsm-vm")
    peers.pbsm_run(case, case.steps(0.1), False)
    vm_s = 2.0 if quick else duration
    wall, tips = _median(lambda: peers.pbsm_run(case, case.steps(vm_s), False), 3)
    impl["pbsm-vm"] = (wall, vm_s, tips)
    for name, fn in (
        ("python-control", peers.python_control),
        ("scipy-solve-ivp", peers.scipy_solve_ivp),
        ("numpy-loop", peers.numpy_loop),
    ):
        say(name)
        wall, tips = _median(lambda fn=fn: fn(case, n_slow), 1 if not quick else 3)
        impl[name] = (wall, slow_s, tips)
    for name in fast:
        impl[name] = (timed[name][0], duration, timed[name][1])
    rec["implementations"] = {}
    for name in (*NAMES, *fast):
        wall, sim, tips = impl[name]
        dev = np.hypot(*(tips - tips_ref[: len(tips)]).T).max()
        rec["implementations"][name] = {
            "wall_s": wall,
            "sim_duration_s": sim,
            "realtime_factor": sim / wall,
            "max_tip_deviation_mm": 1e3 * float(dev),
        }
        if name in fast:
            rec["implementations"][name]["jit_s"] = fast[name].jit_s[("run", n_full)]
    rtf = {k: v["realtime_factor"] for k, v in rec["implementations"].items()}
    rec["speedup"] = {k: rtf["pbsm-compiled"] / v for k, v in rtf.items()}
    rec["agree_within_0_1_mm"] = all(v["max_tip_deviation_mm"] < 0.1 for v in rec["implementations"].values())

    # the C loop's state after n steps is the Python loop's sample n
    # the C loop's state after n steps is the Python loop's sample n; "c_loop" records every step's
    # state and outputs, as pbsm's Result holds them (the like-for-like loop), "c_kernel" keeps only
    # the last state (the generated step alone)
    tip_after = peers.pbsm_run(case, n_full + 1, True)[1][n_full]
    for key, name in (("c_loop", "c-loop"), ("c_kernel", "c-kernel")):
        c_wall, final, _ = timed[name]
        rec[key] = {
            "wall_s": c_wall,
            "sim_duration_s": duration,
            "realtime_factor": duration / c_wall,
            "records_every_step": key == "c_loop",
            "final_tip_deviation_mm": 1e3 * float(np.hypot(*(case.numpy.tip(final[:12])[0] - tip_after))),
        }
    say("law step in C")
    law_exe = cdemo.build(Path(tmp.name) / "pbsmc_demo")
    rec["law_step_ns"] = statistics.median(cdemo.bench(law_exe, 1, 2_000_000) for _ in range(5))
    tmp.cleanup()

    runs = 16 if quick else 64
    say(f"batch of {runs} (alternating rounds)")

    def rng():
        return np.random.default_rng(seed)  # the same sampled model errors for every implementation

    batch = {f"pbsm-compiled/{t}": (lambda t=t: peers.batched(case, runs, n_full, rng(), t)) for t in (1, 2)}
    apart = {}
    for name, p in fast.items():
        for t in (1, 2) if name == "numba" else (1,):
            (apart if name in APART else batch)[f"{name}/{t}"] = lambda p=p, t=t: p.batch(runs, n_full, rng(), t)
    for fn in (*batch.values(), *apart.values()):
        fn()  # compiled (and JIT-compiled) once before the rounds
    timed = _rounds(batch, 2 if quick else 7, 1 if quick else 2)
    batch_rounds = dict(timed)
    if apart:
        timed.update(_rounds(apart, 2 if quick else 3, 1 if quick else 2))
    rec["batch_threads"] = {k.split("/")[1]: v[0] for k, v in timed.items() if k.startswith("pbsm-compiled/")}

    def best(name):
        options = [(v[0], int(k.split("/")[1]), v[1]) for k, v in timed.items() if k.split("/")[0] == name]
        return min(options, key=lambda o: o[0])

    wall, threads, final_ref = best("pbsm-compiled")
    tips_ref = np.array([case.numpy.tip(final_ref[:, b])[0] for b in range(runs)])
    sim = runs * duration
    rec["batch"] = {
        "runs": runs,
        "sim_duration_s": duration,
        "wall_s": wall,
        "threads": threads,
        "sim_s_per_wall_s": sim / wall,
        "runs_per_call": lanes.LANES if simulate.lane_runner(case.man, case.ctl, case.spec) is not None else 1,
    }
    rec["batch_peers"] = {}
    for name, p in fast.items():
        wall, threads, tips = best(name)
        rec["batch_peers"][name] = {
            "wall_s": wall,
            "threads": threads,
            "sim_s_per_wall_s": sim / wall,
            "jit_s": p.jit_s[("batch", runs, n_full)],
            "max_final_tip_deviation_mm": 1e3 * float(np.hypot(*(tips - tips_ref).T).max()),
        }
    pbsm_single = rec["implementations"]["pbsm-compiled"]["wall_s"]
    rec["ratios"] = {
        "pbsm_over_c_loop": _paired(paired, "pbsm-compiled", "c-loop"),
        "pbsm_over_c_kernel": _paired(paired, "pbsm-compiled", "c-kernel"),
    }
    pbsm_batch = f"pbsm-compiled/{rec['batch']['threads']}"
    for name in fast:
        peer_batch = f"{name}/{rec['batch_peers'][name]['threads']}"
        rec["ratios"][f"{name}_over_pbsm_single"] = (
            _paired(paired, name, "pbsm-compiled")
            if name in paired
            else rec["implementations"][name]["wall_s"] / pbsm_single
        )
        rec["ratios"][f"{name}_over_pbsm_batch"] = (
            _paired(batch_rounds, peer_batch, pbsm_batch)
            if peer_batch in batch_rounds
            else rec["batch_peers"][name]["wall_s"] / rec["batch"]["wall_s"]
        )
    rec["ratio_method"] = RATIO_METHOD
    rec["round_walls_s"] = {k: list(v[2]) for k, v in (*paired.items(), *batch_rounds.items())}

    say("scaling")
    durations = (1.0, 2.0, 5.0, 10.0, 20.0)
    rec["scaling_duration"] = [
        {"sim_duration_s": d, "wall_s": _median(lambda d=d: peers.pbsm_run(case, case.steps(d), True), 5)[0]}
        for d in durations
    ]
    sizes = (1, 4, 16) if quick else (1, 4, 16, 64)
    rec["scaling_batch"] = [
        {
            "runs": b,
            "wall_s": _median(lambda b=b: peers.batched(case, b, case.steps(2.0), rng(), 1), 3)[0],
            "sim_duration_s": 2.0,
        }
        for b in sizes
    ]
    rec["targets"] = {name: bool(ok) for name, check in TARGETS.items() if (ok := check(rec)) is not None}
    rec["cflags"] = " ".join(compile.CFLAGS)
    return rec
