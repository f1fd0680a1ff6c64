"""The ``pbsm`` command: regenerate the C code, run the paper's experiments headless, time the closed loop."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import shutil
import sys
import warnings
from pathlib import Path

from pbsm import atomic

__all__ = ["main"]

_CONTROLLER_HELP = "method1, method2, pid-cartesian, pid-joint, or a registered plug-in's name"
_EXPERIMENTS = ("circle", "step", "switch", "push", "fault")
_FAULTS = ("sensor-glitch", "valve-stuck", "supply-drop", "payload", "restart", "hose-leak")
_REPRODUCE_MANIFEST = ".pbsm-reproduce"
EXIT_USAGE = 2  # a bad argument, parameter file or output path (one line)
EXIT_DIVERGED = 3  # the simulation went non-finite (pbsm.scenarios.simulate.DivergenceError)
EXIT_INTERRUPTED = 130  # Ctrl-C (128 + SIGINT); nothing half-written is left
EXIT_BROKEN_PIPE = 141  # the reader of stdout went away (128 + SIGPIPE), reported by nothing


class UsageError(ValueError):
    """A bad argument: reported on one line with exit status 2."""


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit status 2."""

    def error(self, message: str):
        self.exit(2, f"pbsm: error: {message}\n")


def _positive_float(name: str, allow_zero: bool = False):
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not a number") from None
        ok = math.isfinite(value) and (value >= 0 if allow_zero else value > 0)
        if not ok:
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} is not allowed; it must be a finite number {'>= 0' if allow_zero else '> 0'}"
            )
        return value

    return parse


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed {text!r} is not an integer") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"seed {text!r} is not allowed; it must be >= 0")
    return value


def _refuse_overwrite(path: Path, force: bool) -> None:
    """Fail at once (before any computation) if ``path`` cannot be written."""
    atomic.check_writable(path, force)


def _finite_or_null(obj):
    """``obj`` with every non-finite float replaced by ``None`` (JSON has no NaN or infinity)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_or_null(v) for v in obj]
    return obj


def _json_text(obj) -> str:
    return json.dumps(_finite_or_null(obj), indent=2, allow_nan=False) + "\n"


def _write_json(path: Path, obj, force: bool) -> None:
    """Write ``obj`` as JSON to ``path`` completely or not at all, never over a file unless ``force``."""
    atomic.remove_orphans(path.parent, f".{path.name}")  # the temporary file of a run that was killed
    atomic.write_file(path, _json_text(obj), force=force)


def _codegen(args) -> int:
    from pbsm import params
    from pbsm.faces import codegen

    if args.out is None and not args.force and not (params.MODELS_DIR.parent / "pyproject.toml").is_file():
        raise UsageError(
            f"pbsm codegen would rewrite the C shipped inside the installed package ({codegen.DEFAULT_OUT}); "
            "give --out DIR, or --force to rewrite it there"
        )
    man, ctl = params.load_manipulator(args.model), params.load_controllers(args.controllers)
    written = codegen.generate(args.out, man=man, force=args.force, ctl=ctl)
    print(f"wrote {len(written)} files to {written[0].parent}")
    return 0


def _metrics_table(rec: dict) -> str:
    from pbsm.faces.report import format_value
    from pbsm.scenarios.experiments import run_label

    lines = [f"{run_label(rec)} / {rec['controller']} (seed {rec['seed']}, model error {rec['model_error']:g})"]
    lines += [f"  {key:36s} {format_value(value):>10s}" for key, value in rec["metrics"].items()]
    return "\n".join(lines)


def _controller(text: str) -> str:
    from pbsm.control.controllers import get_controller

    try:
        return get_controller(text).name
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _assignment(text: str):
    from pbsm.params import parse_assignment

    try:
        return parse_assignment(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _overrides(args) -> dict:
    """The ``--set`` values, a plug-in controller's ``NAME.PARAM`` as ``plugins.NAME.PARAM``."""
    given = dict(getattr(args, "set", None) or [])
    if not given:
        return given
    from pbsm.control.controllers import plugin_names

    names = plugin_names()
    return {(f"plugins.{k}" if k.split(".")[0] in names else k): v for k, v in given.items()}


_GEOMETRY_GRID = 25  # poses per joint at which the torque authority of a parameter file is checked


def _check_geometry(man, ctl, file: Path | str, ctl_file: Path | str | None = None) -> None:
    """Raise ``UsageError`` naming ``file`` when a muscle pair has less torque authority than eq. (16)
    needs somewhere in the joint range (the loader already refuses muscles that do not fit); with
    ``ctl_file`` (a controllers file given by the user, which sets that need) the error starts with it."""
    import numpy as np

    from pbsm.physics import actuation

    groups = ("muscles_joint1", "muscles_joint2")
    joints = (man.arm.joint1, man.arm.joint2)
    axes = [np.radians(np.linspace(j.min_deg, j.max_deg, _GEOMETRY_GRID)) for j in joints]
    poses = np.array(np.meshgrid(*axes)).reshape(2, -1)
    m = np.asarray(actuation.torque_functions(man).map(poses.shape[1])(poses))
    need = ctl.delta_p.min_torque_gain_N_m_bar
    for j, key in enumerate(groups):
        gain = np.abs(m[2 * j] - m[2 * j + 1])
        k = int(np.argmin(gain))
        if not gain[k] >= need:
            q = np.round(np.degrees(poses[:, k]), 1).tolist()
            has = f"the pair's torque gain |m_{2 * j + 1} - m_{2 * j + 2}| is {gain[k]:.4g} N m/bar at q = {q} deg"
            if ctl_file is not None:
                raise UsageError(
                    f"{ctl_file}: delta_p.min_torque_gain_N_m_bar: value {need!r} is more than the arm of {file} "
                    f"has over its joint range ({key}: {has}); lower it, or change the arm's lever_m, anchor_*, l0_m"
                )
            raise UsageError(
                f"{file}: {key}: {has}; eq. (16) needs at least {need:g} N m/bar over the joint range "
                "(lever_m, anchor_*, l0_m)"
            )


def _load_params(args):
    """The parameter files (defaults or the user's, partial files merged), with ``--set`` checked."""
    from pbsm import params

    man = params.load_manipulator(args.model)
    ctl = params.load_controllers(args.controllers)
    exp = params.load_experiments(args.experiments)
    from pbsm.control.controllers import check_model_overrides

    check_model_overrides(_overrides(args), origin="--set")
    sets = params.apply_overrides(_overrides(args), man, ctl, exp, origin="--set")  # refuse a bad --set before running
    from pbsm.control.controllers import check_plugin_tables

    try:
        check_plugin_tables(sets.ctl)
    except ValueError as err:
        where = args.controllers if args.controllers is not None else "--set"
        raise UsageError(f"{where}: {err}") from None
    file = args.model if args.model is not None else params.MODELS_DIR / "manipulator.toml"
    default_need = params.load_controllers().delta_p.min_torque_gain_N_m_bar
    ctl_file = args.controllers if sets.ctl.delta_p.min_torque_gain_N_m_bar != default_need else None
    if ctl_file is not None and _overrides(args):
        ctl_file = f"{ctl_file} with --set"
    elif ctl_file is None and sets.ctl.delta_p.min_torque_gain_N_m_bar != default_need:
        ctl_file = "--set"  # the need was raised on the command line
    for m in (sets.man, sets.model_man):
        if m is not None:
            _check_geometry(m, sets.ctl, f"{file} with --set" if _overrides(args) else file, ctl_file)
    return man, ctl, exp


def _provenance(files, args, command: list[str], backend: str | None = None) -> dict:
    """The provenance record (:mod:`pbsm.scenarios.provenance`) of an output of ``command`` on the parameter
    sets ``files`` as read (:func:`_load_params`), with the ``--set`` values of ``args``."""
    from pbsm.scenarios import provenance

    tail = provenance.parameter_arguments(provenance.parameters(*files), _overrides(args))
    return provenance.record(*files, _overrides(args), None if tail is None else [*command, *tail], backend)


def _run(args) -> int:
    from pbsm import params
    from pbsm.scenarios import experiments

    if args.json is not None:
        _refuse_overwrite(args.json, args.force)
    if args.save is not None:
        if args.json is not None and args.save.resolve() == args.json.resolve():
            raise UsageError(f"--save {args.save} and --json {args.json} are the same file; give two files")
        _refuse_overwrite(args.save, args.force)
    if (args.experiment == "fault") != (args.fault is not None):
        raise UsageError(
            "--fault KIND goes with the fault experiment, and the fault experiment needs it "
            f"(KIND: {', '.join(_FAULTS)})"
        )
    if (args.experiment == "reference") != (args.reference is not None):
        raise UsageError("--reference FILE goes with the reference experiment, and the reference experiment needs it")
    man, ctl, exp = _load_params(args)
    experiment = args.experiment
    if args.reference is not None:
        from pbsm.scenarios import trajectories

        experiment = trajectories.read_joint_path(args.reference, man)
    res = experiments.run(
        experiment,
        args.controller,
        period_s=args.period,
        seed=args.seed,
        model_error=args.model_error,
        fault=args.fault,
        overrides=_overrides(args),
        man=man,
        ctl=ctl,
        exp=exp,
    )
    rec = experiments.report(res, params.apply_overrides(_overrides(args), man, ctl, exp).exp)
    print(_metrics_table(rec))
    if args.json is not None:
        _write_json(args.json, rec, args.force)
    if args.save is not None:
        res.to_netcdf(args.save, args.force)
    return 0


def _reproduce(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from tqdm import tqdm

    from pbsm import params
    from pbsm.faces import plots, report
    from pbsm.scenarios import claims, experiments
    from pbsm.synthesis import front

    out = Path(args.out)
    manifest = out / _REPRODUCE_MANIFEST
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out} is not a folder")
    if out.is_dir() and any(_own_entries(out)) and not manifest.exists() and not args.force:
        raise UsageError(f"{out} holds files pbsm reproduce did not write; use --force to write there anyway")
    files = _load_params(args)
    man, ctl, exp = files
    tun = params.load_tuning(args.tuning)
    made = [] if out.is_dir() else [p for p in (out, *out.parents) if not p.exists()]  # removed again on failure
    out.mkdir(parents=True, exist_ok=True)
    atomic.remove_orphans(out)  # the staging folder of a run that was killed
    stage = atomic.temp_dir(out, ".reproduce")  # everything is made here, then moved in complete
    done = False
    try:
        written = []

        def save(name, fig):
            fig.savefig(stage / f"{name}.png", dpi=110)
            plt.close(fig)
            written.append(f"{name}.png")

        sets = params.apply_overrides(_overrides(args), man, ctl, exp)  # the files with every --set
        for name, make in plots.MODEL_FIGURES.items():
            save(name, make(sets.man, sets.ctl, sets.exp))
        results = experiments.run_all(
            man, ctl, exp, progress=lambda it: tqdm(it, desc="experiments", unit="run"), overrides=_overrides(args)
        )
        exp = sets.exp
        for name, fig in plots.paper_figures(results, exp, sets.man).items():
            save(name, fig)
        records = [experiments.report(res, exp) for res in results.values()]
        backend = next(iter(results.values())).meta.get("backend")
        tuning = [] if args.tuning is None else ["--tuning", str(args.tuning)]
        prov = _provenance(files, args, ["pbsm", "reproduce", *tuning], backend)
        atomic.write_file(stage / "metrics.json", _json_text(records))
        atomic.write_file(stage / "summary.md", report.summary_markdown(records, provenance=prov))
        written += ["metrics.json", "summary.md"]
        # the claims on the nominal arm, these sets
        evidence = claims.nominal_evidence(
            *files,
            progress=lambda it: tqdm(it, desc="claims", unit="run"),
            paper_records=records,
            overrides=_overrides(args),
        )
        doc = claims.claims_json(claims.evaluate(*evidence, margin=exp.claims.threshold_margin))
        doc["provenance"] = prov
        atomic.write_file(stage / "claims.json", _json_text(doc))
        atomic.write_file(stage / "claims.md", report.claims_markdown(doc))
        written += ["claims.json", "claims.md"]
        # the trade-off of tracking against safe recovery, each controller tuned on the nominal arm
        fronts = front.paper_fronts(sets.man, sets.ctl, sets.exp, tun, progress=_front_progress())
        save("fig_tuning_front", plots.fig_tuning_front(fronts))
        front_prov = {**prov, "tuning": [dict(src) for src in tun.sources]}  # the [front] settings read
        atomic.write_file(stage / "front.json", _json_text({"fronts": fronts, "provenance": front_prov}))
        written.append("front.json")
        # the manifest first: a folder interrupted while the files move in stays one reproduce may rewrite
        atomic.write_file(manifest, "\n".join(sorted(written)) + "\n", force=True)
        for name in written:
            (stage / name).replace(out / name)
        done = True
    finally:
        shutil.rmtree(stage, ignore_errors=True)
        for folder in made if not done else ():  # the folders this run made, if nothing was left in them
            with contextlib.suppress(OSError):
                folder.rmdir()
    print(f"wrote {len(written)} files to {out}")
    return 0


def _front_progress():
    """A progress bar of the front's controllers (tqdm), advanced by :func:`pbsm.synthesis.front.paper_fronts`."""
    from tqdm import tqdm

    from pbsm.control.controllers import PAPER_CONTROLLERS

    bar = tqdm(total=len(PAPER_CONTROLLERS), desc="front", unit="controller")

    def advance(k: int) -> None:
        bar.update(k - bar.n)
        if k == bar.total:
            bar.close()

    return advance


def _own_entries(folder: Path):
    """Entries of ``folder`` other than pbsm's temporary ones."""
    return (p for p in folder.iterdir() if atomic.TEMP_MARK not in p.name)


def _on_dask(args) -> bool:
    return args.dask or args.workers is not None or args.scheduler is not None


def _client(args, stack):
    """The Dask client that ``--dask``, ``--workers`` or ``--scheduler`` ask for (closed with ``stack``), or None."""
    if not _on_dask(args):
        return None
    from pbsm.scenarios import distributed

    if args.scheduler is None:  # a local cluster: its worker processes must fit in the memory
        distributed.check_workers(args.workers if args.workers is not None else os.cpu_count() or 1)
    return stack.enter_context(distributed.cluster(args.scheduler, args.workers))


def _sweep(args) -> int:
    import contextlib

    from pbsm import params
    from pbsm.faces import report
    from pbsm.scenarios import sweep

    if args.json is not None:
        _refuse_overwrite(args.json, args.force)
    from tqdm import tqdm

    files = _load_params(args)
    sets = params.apply_overrides(_overrides(args), *files, origin="--set")
    total = args.runs * len(sweep.SWEEP_EXPERIMENTS)
    on_dask = _on_dask(args)
    threads = args.threads if args.threads is not None else (1 if on_dask else 2)
    with contextlib.ExitStack() as stack:
        client = _client(args, stack)
        bar = stack.enter_context(tqdm(total=total, desc="sweep", unit="run"))
        rec = sweep.model_error_sweep(
            args.controller,
            runs=args.runs,
            seed=args.seed,
            man=sets.man,
            ctl=sets.ctl,
            exp=sets.exp,
            threads=threads,
            progress=bar.update,
            model_man=sets.model_man,
            client=client,
        )
    command = ["pbsm", "sweep", "model-error", "--controller", args.controller, "--runs", str(args.runs)]
    rec["provenance"] = _provenance(files, args, [*command, "--seed", str(args.seed)])
    print(f"model-error sweep, {rec['controller']}: {rec['runs']} runs (seed {rec['seed']})")
    print(f"  {'experiment':14s} {'metric':20s} {'median':>9s} {'p95':>9s} {'worst':>9s}")
    for name, ms in rec["experiments"].items():
        for key, summary in ms.items():
            vals = " ".join(f"{report.format_value(summary[k]):>9s}" for k in ("median", "p95", "worst"))
            print(f"  {name:14s} {key:20s} {vals}")
    if args.json is not None:
        _write_json(args.json, rec, args.force)
    return 0


def _positive_int(name: str, low: int = 1, high: int = 1024, what: str = ""):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not an integer") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{name} {text!r} is not allowed; it must be from {low}{what} to {high}")
        return value

    return parse


def _cluster_options(p, what: str) -> None:
    p.add_argument("--dask", action="store_true", help=f"run {what} on a local Dask cluster, a worker per core")
    p.add_argument("--workers", type=_positive_int("workers"), help="worker processes of the local Dask cluster")
    p.add_argument(
        "--scheduler", metavar="ADDRESS", help=f"run {what} on the Dask cluster at ADDRESS (tcp://HOST:PORT)"
    )


def _json_file(p, what: str) -> None:
    p.add_argument("--json", type=Path, default=None, help=f"also write the {what} to this JSON file")
    p.add_argument("--force", action="store_true", help="overwrite an existing --json file")


def _param_files(p) -> None:
    p.add_argument(
        "--model", type=Path, default=None, help="plant file, whole or partial (default models/manipulator.toml)"
    )
    p.add_argument(
        "--controllers",
        type=Path,
        default=None,
        help="controller parameter file, whole or partial (default models/controllers.toml)",
    )
    p.add_argument(
        "--experiments",
        type=Path,
        default=None,
        help="experiment file, whole or partial (default models/experiments.toml)",
    )
    p.add_argument(
        "--set",
        action="append",
        type=_assignment,
        default=[],
        metavar="KEY=VALUE",
        help="change one parameter (repeatable): method2.kp=4, arm.link2.mass_kg=0.6; "
        "plant.KEY or model.KEY changes only the plant or only the controller's model",
    )


def _print_per_period(pp: dict) -> None:
    """The per-period table of ``pbsm bench`` (:func:`pbsm.faces.bench.run.per_period`)."""
    kinds = ("division", "sqrt", "sin", "cos", "pow", "exp", "log", "call")
    print(f"per period ({pp['periods']} periods): operations of one call, nanoseconds, shares of the time")
    print(f"  {'':18s} " + " ".join(f"{k:>8s}" for k in kinds))
    for part, label in (("step", "step (pbsm, C)"), ("plant", "  its plant"), ("controller", "  its controller")):
        print(f"  {label:18s} " + " ".join(f"{pp['operations'][part][k]:8d}" for k in kinds))
    ns = pp["ns"]
    print(f"  {'':18s} {'ns':>8s} {'plant':>8s} {'control':>8s} {'loop':>8s}")
    for name, label in (("pbsm-compiled", "pbsm-compiled"), ("c-loop", "pure C loop")):
        sh = pp["share"][name]
        print(f"  {label:18s} {ns[name]:8.0f} {sh['plant']:8.1%} {sh['controller']:8.1%} {sh['loop']:8.1%}")
    print(
        f"  (alone in C over the run's periods: plant {ns['plant']:.0f} ns, controller {ns['controller']:.0f} ns; "
        f"the C loop keeping the last state only {ns['c-kernel']:.0f} ns; the loop's share is what is left: "
        "the step's outputs, the copies and the loop)"
    )


def _bench(args) -> int:
    from pbsm.faces.bench import run as bench

    if args.json is not None:
        _refuse_overwrite(args.json, args.force)
    rec = bench.run(quick=args.quick, progress=lambda msg: print(f"timing {msg} ...", file=sys.stderr, flush=True))
    for msg in rec["skipped"].values():
        print(msg)
    print(f"10 s circle, method 2, T = 1 ms (median of several runs{', quick' if args.quick else ''})")
    print(
        f"  {'implementation':18s} {'simulated s':>11s} {'wall s':>10s} {'x real time':>12s} {'vs compiled':>12s} "
        f"{'max dev mm':>11s} {'JIT s':>7s}"
    )
    for name, v in rec["implementations"].items():
        jit = f"{v['jit_s']:7.2f}" if "jit_s" in v else ""
        print(
            f"  {name:18s} {v['sim_duration_s']:11.1f} {v['wall_s']:10.4g} {v['realtime_factor']:12.4g} "
            f"{rec['speedup'][name]:11.4g}x {v['max_tip_deviation_mm']:11.2g} {jit}"
        )
    for key, name in (("c_loop", "pure C loop"), ("c_kernel", "C, last state only")):
        c = rec[key]
        print(
            f"  {name:18s} {c['sim_duration_s']:11.1f} {c['wall_s']:10.4g} {c['realtime_factor']:12.4g} "
            f"{c['wall_s'] / rec['implementations']['pbsm-compiled']['wall_s']:11.4g}x"
        )
    print(
        "  (the pure C loop stores every step's state and outputs, as pbsm's Result holds them; "
        "the last row only the final state)"
    )
    _print_per_period(rec["per_period"])
    b = rec["batch"]
    print(f"law step in C: {rec['law_step_ns']:.1f} ns; compile of the closed loop: {rec['compile_s']:.1f} s")
    print(f"batch: {b['runs']} runs x {b['sim_duration_s']:g} s, simulated s per wall s (best thread count)")
    per_call = (
        f"{b['runs_per_call']} runs a call in AVX lanes"
        if b.get("runs_per_call", 1) > 1
        else "the single run's library"
    )
    print(
        f"  {'pbsm-compiled':18s} {b['sim_s_per_wall_s']:8.0f}  ({b['wall_s']:.3g} s, {b['threads']} thread(s), "
        f"{per_call}, each run reduced to its tip path as it ends)"
    )
    for name, p in rec["batch_peers"].items():
        print(
            f"  {name:18s} {p['sim_s_per_wall_s']:8.0f}  ({p['wall_s']:.3g} s, {p['threads']} thread(s), "
            f"JIT {p['jit_s']:.1f} s, max final tip dev {p['max_final_tip_deviation_mm']:.2g} mm)"
        )
    print("ratios: " + ", ".join(f"{k} {v:.3f}" for k, v in rec["ratios"].items()))
    for name, ok in rec["targets"].items():
        print(f"  [{'x' if ok else ' '}] {name}")
    if args.json is not None:
        _write_json(args.json, rec, args.force)
    return 0


def _claims(args) -> int:
    import contextlib
    import os

    from tqdm import tqdm

    from pbsm.faces import report
    from pbsm.scenarios import claims

    if args.json is not None:
        _refuse_overwrite(args.json, args.force)
        folder = args.json.parent
        if not folder.is_dir() or not os.access(folder, os.W_OK):
            raise UsageError(f"--json {args.json}: cannot be written (no writable folder {folder})")
    on_dask = _on_dask(args)
    if args.plants is None and on_dask:
        raise UsageError("--dask, --workers and --scheduler spread the drawn arms' runs; they need --plants")
    from pbsm import params

    files = _load_params(args)
    sets = params.apply_overrides(_overrides(args), *files, origin="--set")
    if sets.model_man is not None and args.plants is not None:
        raise UsageError(
            "--set with plant. or model. gives the plant and the controller's model different values, which "
            "the drawn arms do not run (each builds the controller's model from its own arm); "
            "set the key without a scope, or leave out --plants"
        )
    with contextlib.ExitStack() as stack:
        client = _client(args, stack)  # connected (or started) first: a bad scheduler fails before any run
        verdicts = claims.nominal_claims(
            *files, progress=lambda jobs: tqdm(jobs, desc="claims", unit="run"), overrides=_overrides(args)
        )
        man, ctl, exp = sets.man, sets.ctl, sets.exp
        doc = claims.claims_json(verdicts)
        if args.plants is not None:
            from pbsm.scenarios import ensembles

            doc = ensembles.ensemble_claims(
                man,
                ctl,
                exp,
                args.plants,
                args.seed,
                # on Dask a block of runs per worker process, one thread each
                budget=ensembles.Budget(sweep_runs=exp.claims.ensemble_sweep_runs, threads=1 if on_dask else 2),
                nominal=verdicts,
                progress=lambda jobs: tqdm(jobs, desc=f"{args.plants} arms", unit="batch"),
                client=client,
            )
    drawn = [] if args.plants is None else ["--plants", str(args.plants), "--seed", str(args.seed)]
    command = ["pbsm", "claims", *drawn]
    doc["provenance"] = _provenance(files, args, command)
    quotes = {c.id: c.quote for c in claims.CLAIMS}
    print(f"{'claim':5s}  {'the paper':50s}  verdict (nominal arm)")
    for v in verdicts:
        quote = quotes[v.id] if len(quotes[v.id]) <= 50 else quotes[v.id][:49] + "\u2026"
        print(f"{v.id:5s}  {quote:50s}  {v.state}")
        for path, value in v.values.items():
            print(f"         {path:62s} {report.format_value(value):>10s}")
        if not v.holds:
            print(f"         {'fails' if v.state == 'does not hold' else v.state}: {v.detail}")
    tally = ", ".join(f"{sum(v.state == s for v in verdicts)} {s}" for s in claims.STATES)
    print(f"{len(verdicts)} claims on the nominal arm: {tally}")
    if args.plants is not None:
        print(f"across {args.plants} arms drawn from the estimates' ranges (seed {args.seed}):")
        for c in doc["claims"]:
            e = c["ensemble"]
            shares = ", ".join(f"{s} {e['states'][s]}" for s in claims.STATES if e["states"][s])
            share = "undecided" if e["holds_fraction"] is None else f"{e['holds_fraction']:.2f}"
            ci = "" if e["ci95"] is None else f" [{e['ci95'][0]:.2f}, {e['ci95'][1]:.2f}]"
            top = ", ".join(f"{d['parameter']} {d['index']:.2f}" for d in c["drivers"][:3] if d["above_noise"])
            noise = f" (noise {c['drivers'][0]['noise']:.2f})" if c["drivers"] and c["drivers"][0]["noise"] else ""
            print(
                f"{c['id']:5s}  {shares or 'no arm decided'} of {e['n']}; holds {share}{ci}; "
                f"drivers{noise}: {top or 'none'}"
            )
            if "pooled" in e:
                pooled = e["pooled"]
                head = f"pooled over the arms' {pooled['pairs']} paired draws"
                print(f"         {head}: {pooled['state']} ({pooled['detail']})")
    if args.json is not None:
        _write_json(args.json, doc, args.force)
    return 0


def _tune(args) -> int:
    import contextlib

    from tqdm import tqdm

    from pbsm import params
    from pbsm.control.controllers import get_controller
    from pbsm.faces import report
    from pbsm.scenarios import claims, ensembles
    from pbsm.synthesis import evaluation, space, tune

    if args.resume is not None and args.log is not None and args.resume.resolve() != args.log.resolve():
        raise UsageError(f"--resume {args.resume} continues that log; leave out --log {args.log} (or give the same)")
    log = args.resume if args.resume is not None else args.log
    if log is None and args.out is not None:
        log = args.out.with_name(args.out.name + ".log")
    outputs = [p for p in (args.out, args.json, args.report) if p is not None]
    named = outputs + ([log] if log is not None else [])
    if len({p.resolve() for p in named}) < len(named):
        raise UsageError("--out, --json, --report and the log must be different files")
    for path in outputs:
        _refuse_overwrite(path, args.force)
    if args.resume is None and log is not None and log.exists():
        raise UsageError(f"--log {log} exists; continue it with --resume {log}, or remove it")
    if args.resume is not None and not args.resume.is_file():
        raise UsageError(f"--resume {args.resume}: no such log")
    files = _load_params(args)
    sets = params.apply_overrides(_overrides(args), *files, origin="--set")
    if sets.model_man is not None:
        raise UsageError(
            "--set with plant. or model. gives the plant and the controller's model different values, which "
            "the drawn arms do not run (each builds the controller's model from its own arm); "
            "set the key without a scope"
        )
    man, ctl, exp = sets.man, sets.ctl, sets.exp
    tun = params.load_tuning(args.tuning)
    plants = args.plants if args.plants is not None else tun.ensemble.plants
    budget = args.budget if args.budget is not None else tun.optimiser.budget
    seed = args.seed if args.seed is not None else tun.ensemble.seed
    chosen: dict = {}
    for text in args.param:
        name, bounds = space.parse_bounds(text)
        if name in chosen:
            raise UsageError(f"--param {name} is given twice; give each parameter once")
        chosen[name] = bounds
    ctrl = get_controller(args.controller)
    sp = space.search_space(ctrl, ctl, tun, man.sampling.period_s, chosen)
    tune.check_budget(sp, budget)
    ens = evaluation.draw_ensemble(man, ctl, exp, plants, seed)
    on_dask = _on_dask(args)

    def estimate(seconds: float) -> None:
        if seconds > 3600 * tun.optimiser.max_hours:
            tqdm.write(f"pbsm: estimated wall time of the budget: {seconds / 3600:.1f} h (from the first generation)")

    with contextlib.ExitStack() as stack:
        client = _client(args, stack)  # connected (or started) first: a bad scheduler fails before any run
        total = tune.evaluations(sp, budget)
        bar = stack.enter_context(tqdm(total=total, desc=f"tune {ctrl.name}", unit="candidate"))
        result = tune.tune(
            ctrl,
            sp,
            ens,
            tun,
            budget,
            seed,
            log=log,
            resume=args.resume is not None,
            threads=1 if on_dask else 2,
            client=client,
            progress=lambda n: bar.update(n - bar.n),
            on_estimate=estimate,
            speed_factor=args.speed_factor,
            objective=args.objective,
        )
        best = result.best
        rec = best["record"] if best else None
        print(
            f"{ctrl.name}: {result.evaluations} candidates on {plants} arms (seed {seed}), "
            f"{result.replayed} from the log"
        )
        if rec is not None:
            state = "feasible" if rec["feasible"] else f"infeasible, violation {report.format_value(rec['violation'])}"
            print(f"  best ({state}): objective {report.format_value(rec['objective'])} mm")
            for name, value in best["params"].items():
                print(f"    {name:12s} {report.format_value(value):>10s}")
            for name, g in rec["constraints"].items():
                print(f"    g {name:18s} {report.format_value(g):>10s}")
        share = result.optimiser_s / result.wall_s if result.wall_s > 0 else 0.0
        print(f"  optimiser's share of the wall time: {100 * share:.2g} %")
        c = tun.constraints
        ripple = claims.claim("C6").threshold("ripple_max_fraction")
        what = (
            f"objective ({args.objective}): {evaluation.OBJECTIVES[args.objective]} at p{tun.objective.percentile:g} "
            f"over {plants} arms "
            f"(seed {seed}); constraints on every arm ({args.tuning or 'models/tuning.toml'}): recovery speeds "
            f"below {result.header['speed_factor']:g} e0/lambda_0 with lambda_0 = {c.recovery_time_constant_s:g} s, "
            f"tip-speed ripple below {ripple:g}, valves clipped in at most {c.saturation_max_fraction:g} of the "
            f"samples, linear zone damped at least {c.damping_min:g}; CMA-ES (cma), {result.evaluations} "
            f"candidates of budget {budget}, seed {seed}"
        )
        written = args.out is not None and result.feasible
        if written:
            atomic.write_file(args.out, tune.tuned_toml(result, ctl, what), args.force)
        if (args.json is not None or args.report is not None) and rec is not None:
            doc = {"controller": ctrl.name, "tuning": result.header, "best": best, "what": what}
            doc["provenance"] = _provenance(files, args, _tune_command(args, ctrl.name, plants, budget, seed))
            if not result.interrupted:
                held = args.held_out if args.held_out is not None else tun.ensemble.held_out_plants
                doc["comparison"] = evaluation.compare(
                    ens,
                    tun,
                    ctrl,
                    sp,
                    best["params"],
                    held,
                    ensembles.Budget(threads=1 if on_dask else 2),
                    client,
                    args.speed_factor,
                    args.objective,
                )
            if args.json is not None:
                _write_json(args.json, doc, args.force)
            if args.report is not None:
                atomic.write_file(args.report, report.tune_markdown(doc), args.force)
    if result.interrupted:
        where = f" and in {args.out}" if written else ""
        print(f"pbsm: interrupted; the best point so far is above{where}", file=sys.stderr)
        return EXIT_INTERRUPTED
    if not result.feasible:
        worst = report.format_value(rec["violation"]) if rec is not None else "none"
        print(
            f"pbsm: no candidate met every constraint; the least violation found is {worst}"
            + (f" (log: {log})" if log is not None else ""),
            file=sys.stderr,
        )
        return EXIT_DIVERGED
    return 0


def _identify(args) -> int:
    import shutil
    import tempfile
    import time

    from pbsm import params
    from pbsm.faces import report
    from pbsm.identification import fit as ident
    from pbsm.identification import logs
    from pbsm.scenarios import provenance

    outputs = [p for p in (args.out, args.json) if p is not None]
    if len({p.resolve() for p in outputs}) < len(outputs):
        raise UsageError("--out and --json must be different files")
    for path in outputs:
        _refuse_overwrite(path, args.force)
    if args.design:
        return _identify_design(args)
    if args.log is None:
        raise UsageError("identify needs a LOG (or --design to propose an excitation)")
    man = params.load_manipulator(args.model)
    settings = params.load_identification(args.identification)
    log = logs.read_log(args.log, period_s=man.sampling.period_s)
    start = {}
    for text in args.start:
        key, value = params.parse_assignment(text)
        start[key] = value
    keys = args.params or None
    if keys is None:
        sel = ident.identifiable(log, man, settings)
        print(
            f"{len(sel.identified)} of {len(sel.shrinkage)} estimates identified by {args.log} (posterior/prior width "
            f"at most {sel.max_shrinkage:g}); fitting them"
        )
        keys = list(sel.identified)
    seconds = ident.estimate_seconds(log, man, keys, settings)
    if seconds > 60 * settings.fit.max_minutes:
        print(f"pbsm: estimated wall time of the fit: {seconds / 60:.0f} min", file=sys.stderr)
    t0 = time.monotonic()

    def progress(k: int, f: float) -> None:
        print(f"pbsm identify: iteration {k}, objective {f:.6g}", file=sys.stderr, flush=True)

    tmp = Path(tempfile.mkdtemp(prefix="pbsm-identify-"))
    try:
        try:
            result = ident.identify(
                log, man, keys, start, settings, progress=progress, iterations_log=tmp / "ipopt.log"
            )
        except ident.FitError as err:
            kept = (args.out or Path("identified.toml")).with_suffix(".ipopt.log")
            if (tmp / "ipopt.log").is_file() and not kept.exists():
                shutil.move(str(tmp / "ipopt.log"), kept)
                where = f"; IPOPT's log of iterations: {kept}"
            else:
                where = ""
            print(f"pbsm: error: {err}{where}", file=sys.stderr)
            return EXIT_DIVERGED
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    wall = time.monotonic() - t0
    print(
        f"{args.log}: {result.samples} samples, {result.iterations} iterations ({result.status}), angle residual "
        f"{result.residual_counts:.3g} counts RMS; {result.rank} of {len(result.keys)} combinations identified"
    )
    level = f"{100 * result.level:.0f} %"
    head = f"  {'estimate':44s} {'start':>11s} {'fit':>11s}  {level} interval"
    print(head + " (from the log alone; with the held estimates)")
    for key in result.keys:
        lo, hi = result.intervals[key]
        dlo, dhi = result.intervals_data[key]
        print(
            f"  {key:44s} {report.format_value(result.start[key]):>11s} {report.format_value(result.values[key]):>11s}"
            f"  [{report.format_value(dlo)}, {report.format_value(dhi)}]; [{report.format_value(lo)}, "
            f"{report.format_value(hi)}] {result.units[key]}"
        )
    for a, b, c in result.cannot_separate:
        print(f"  not separated: {a} and {b} (correlation {c:+.2f})")
    if args.out is not None:
        atomic.write_file(args.out, ident.identified_toml(result), args.force)
    if args.json is not None:
        doc = result.to_dict()
        doc["wall_s"] = round(wall, 1)
        doc["provenance"] = {
            "versions": provenance.versions(),
            "manipulator": [dict(x) for x in man.sources],
            "identification": [dict(x) for x in settings.sources],
            "command": ["pbsm", "identify", str(args.log), "--params", *result.keys]
            + (["--model", str(args.model)] if args.model is not None else []),
        }
        _write_json(args.json, doc, args.force)
    return 0


def _identify_design(args) -> int:
    from pbsm import params
    from pbsm.identification import design

    if args.log is not None:
        raise UsageError("--design proposes an excitation; it takes no LOG")
    if not args.params or args.out is None:
        raise UsageError("--design needs the estimates to excite (--params KEY ...) and the file to write (--out)")
    if args.start:
        raise UsageError("--start goes with a fit, not with --design")
    man = params.load_manipulator(args.model)
    settings = params.load_identification(args.identification)
    d = design.design(man, args.params, settings=settings, seed=args.seed)
    design.write_path(d, args.out, man.sampling.period_s, args.force)
    shown = ", ".join("refused" if c is None else f"{c:.4g}" for c in d.candidates)
    print(
        f"{args.out}: {len(d.q_d)} samples, multisine at {d.scale:.3g} of [design] amplitude_deg; information "
        f"(log-det) {d.criterion:.4g} (candidates: {shown}); on the model: valves clipped {100 * d.saturation:.2g} %, "
        f"peak tip speed {d.peak_tip_speed_m_s:.3g} m/s"
    )
    if args.json is not None:
        doc = {k: v for k, v in dataclasses.asdict(d).items() if k != "q_d"}
        _write_json(args.json, doc, args.force)
    return 0


def _tune_command(args, controller: str, plants: int, budget: int, seed: int) -> list[str]:
    """The ``pbsm tune`` arguments of this tuning (the parameter files and ``--set`` are added by
    :func:`_provenance`); the defaults taken from the tuning settings are written out."""
    cmd = ["pbsm", "tune", "--controller", controller, "--plants", str(plants), "--budget", str(budget)]
    cmd += ["--seed", str(seed), "--objective", args.objective]
    for text in args.param:
        cmd += ["--param", text]
    for flag, value in (
        ("--speed-factor", args.speed_factor),
        ("--held-out", args.held_out),
        ("--tuning", args.tuning),
    ):
        if value is not None:
            cmd += [flag, str(value)]
    return cmd


def _parser() -> _Parser:
    from pbsm import __version__

    parser = _Parser(prog="pbsm", description=__doc__)
    parser.add_argument("--version", action="version", version=f"pbsm {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    p = sub.add_parser("codegen", help="regenerate the C sources and headers")
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (default models/generated of a source checkout)"
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="write into a folder that holds other files, or into the installed package's models/generated",
    )
    p.add_argument(
        "--model", type=Path, default=None, help="the arm's file, whole or partial (default models/manipulator.toml)"
    )
    p.add_argument(
        "--controllers",
        type=Path,
        default=None,
        help="controller settings, whole or partial (default models/controllers.toml)",
    )
    p.set_defaults(func=_codegen)
    p = sub.add_parser("run", help="run one experiment with one controller and print its metrics")
    p.add_argument("experiment", choices=(*_EXPERIMENTS, "reference"))
    p.add_argument("--controller", required=True, type=_controller, help=_CONTROLLER_HELP)
    p.add_argument("--period", type=_positive_float("period"), default=None, help="circle period, s (circle only)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the push positions (default 0)")
    p.add_argument(
        "--model-error",
        type=_positive_float("model error", allow_zero=True),
        default=1.0,
        help="scale of the controller's model error: 0 perfect, 1 the documented default",
    )
    p.add_argument("--fault", choices=_FAULTS, default=None, help="the kind of fault (fault experiment only)")
    p.add_argument(
        "--reference",
        type=Path,
        default=None,
        metavar="FILE",
        help="the joint path to follow (reference experiment only): t [s], q1 [deg], q2 [deg] (identify --design)",
    )
    _json_file(p, "metrics")
    p.add_argument(
        "--save",
        type=Path,
        default=None,
        metavar="FILE",
        help="also save the time series with their units to this netCDF file (CF attributes; --force overwrites)",
    )
    _param_files(p)
    p.set_defaults(func=_run)
    p = sub.add_parser(
        "reproduce", help="every experiment for every controller: figures, metrics.json, summary.md, claims, front"
    )
    p.add_argument("--out", default="results", help="output folder (default results)")
    p.add_argument("--force", action="store_true", help="write into a folder that holds other files")
    p.add_argument(
        "--tuning",
        type=Path,
        default=None,
        help="tuning settings of the trade-off front, whole or partial (default models/tuning.toml)",
    )
    _param_files(p)
    p.set_defaults(func=_reproduce)
    p = sub.add_parser("sweep", help="the model-error study: many runs with sampled model errors")
    p.add_argument("study", choices=("model-error",))
    p.add_argument("--controller", required=True, type=_controller, help=_CONTROLLER_HELP)
    p.add_argument("--runs", type=_positive_int("runs"), default=32, help="number of sampled runs (default 32)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the sampled errors (default 0)")
    p.add_argument(
        "--threads",
        type=_positive_int("threads"),
        default=None,
        help="threads that run each batch of runs (default 2; 1 on Dask, a batch per worker process)",
    )
    _cluster_options(p, "the batches")
    _json_file(p, "results")
    _param_files(p)
    p.set_defaults(func=_sweep)
    p = sub.add_parser(
        "claims",
        help="judge the paper's claims on the nominal arm (and on --plants drawn arms): quote, values, verdict",
    )
    p.add_argument(
        "--plants",
        type=_positive_int("plants"),
        default=None,
        help="also judge them on this many arms drawn from the estimates' ranges, with the drivers of each",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the drawn arms (default 0)")
    _cluster_options(p, "the drawn arms' runs")
    _json_file(p, "claims and verdicts")
    _param_files(p)
    p.set_defaults(func=_claims)
    p = sub.add_parser(
        "tune",
        help="tune a controller's parameters for tracking under safety constraints on every arm of an ensemble",
    )
    p.add_argument("--controller", required=True, type=_controller, help=_CONTROLLER_HELP)
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME[=LOW:HIGH]",
        help="tune only these parameters (repeatable), with their declared bounds or LOW:HIGH (default: all declared)",
    )
    p.add_argument("--plants", type=_positive_int("plants"), default=None, help="arms to tune on (models/tuning.toml)")
    p.add_argument(
        "--budget",
        type=_positive_int("budget", 2, 10**6, " (a generation of CMA-ES)"),
        default=None,
        help="candidate evaluations (models/tuning.toml)",
    )
    p.add_argument("--seed", type=_seed, default=None, help="seed of the arms and the optimiser (models/tuning.toml)")
    p.add_argument(
        "--speed-factor",
        type=_positive_float("speed factor"),
        default=None,
        help="bound of the peak tip speed after a large error, in units of the ideal recovery's e0/lambda_0 "
        "(default 1 + the claims' threshold margin: 1.1)",
    )
    p.add_argument(
        "--objective",
        choices=("circles", "slow-circle", "fast-circle"),
        default="circles",
        help="what is minimised: the mean of the 10 s and 5 s circles' RMS tip error (circles, the default) "
        "or one circle's, each at [objective] percentile over the arms",
    )
    p.add_argument("--out", type=Path, default=None, help="write the tuned values as a partial controllers file")
    p.add_argument("--log", type=Path, default=None, help="the evaluations' log (default OUT.log)")
    p.add_argument("--resume", type=Path, default=None, metavar="LOG", help="continue the tuning of this log")
    p.add_argument(
        "--tuning", type=Path, default=None, help="tuning settings, whole or partial (default models/tuning.toml)"
    )
    p.add_argument(
        "--held-out",
        type=_positive_int("held-out"),
        default=None,
        help="arms never used in tuning that the report checks both points on (models/tuning.toml)",
    )
    p.add_argument("--report", type=Path, default=None, help="also write the report as markdown to this file")
    _cluster_options(p, "the candidates' runs")
    _json_file(p, "report (the best point; Table I's and the tuned values on nominal, tuning and held-out arms)")
    _param_files(p)
    p.set_defaults(func=_tune)
    p = sub.add_parser(
        "identify", help="fit the plant's estimates to a logged experiment (maximum a posteriori, IPOPT)"
    )
    p.add_argument(
        "log",
        type=Path,
        nargs="?",
        default=None,
        help="the log: CSV with units in its header, or a netCDF file of pbsm run --save (not with --design)",
    )
    p.add_argument(
        "--design",
        action="store_true",
        help="propose an excitation for the --params instead: a joint path (--out) that pbsm run reference runs",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the design's candidate phases (default 0)")
    p.add_argument(
        "--params",
        nargs="+",
        default=None,
        metavar="KEY",
        help="the estimates to fit (dotted keys of the manipulator file); default: those the log identifies",
    )
    p.add_argument("--start", action="append", default=[], metavar="KEY=VALUE", help="start value of a fitted estimate")
    p.add_argument(
        "--model", type=Path, default=None, help="plant file, whole or partial (default models/manipulator.toml)"
    )
    p.add_argument(
        "--identification",
        type=Path,
        default=None,
        help="identification settings, whole or partial (default models/identification.toml)",
    )
    p.add_argument("--out", type=Path, default=None, help="write the fitted values as a partial manipulator file")
    _json_file(p, "fit (values, intervals, correlation, rank, residual)")
    p.set_defaults(func=_identify)
    p = sub.add_parser(
        "bench", help="time the compiled closed loop against Numba, JAX, python-control, SciPy, NumPy and C"
    )
    p.add_argument("--quick", action="store_true", help="shorter simulated time for the slow implementations")
    _json_file(p, "timings")
    p.set_defaults(func=_bench)
    return parser


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"pbsm: warning: {' '.join(str(message).split())}", file=sys.stderr if file is None else file)


def _diverged(err: BaseException) -> bool:
    sim = sys.modules.get("pbsm.scenarios.simulate")  # not imported: nothing was simulated
    return sim is not None and isinstance(err, sim.DivergenceError)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``pbsm`` console script.

    Exit status: 0 success, 2 a bad argument, parameter file or output path, 3 a simulation that
    went non-finite, 130 interrupted (Ctrl-C), 141 stdout closed by its reader (quietly, as with
    SIGPIPE); each failure is one line on stderr, and no output file is left half-written.
    """
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _one_line_warning
            args = _parser().parse_args(argv)  # a plug-in's warning, found by --controller, is one line too
            return args.func(args)
    except KeyboardInterrupt:
        print("pbsm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader of stdout stopped (``pbsm run ... | head``): end quietly, as a
        # command killed by SIGPIPE does, with nothing more to write to the closed pipe at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_BROKEN_PIPE
    except (SystemError, ImportError) as err:  # a Ctrl-C inside CasADi's NumPy conversion surfaces as a
        # SystemError, one inside the initialisation of an extension module (SciPy's, say) as an ImportError
        if not atomic.caused_by_interrupt(err):
            raise
        print("pbsm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ValueError, OSError) as err:  # bad values, bad files and paths (FileExistsError included)
        print(f"pbsm: error: {' '.join(str(err).split())}", file=sys.stderr)
        return EXIT_DIVERGED if _diverged(err) else EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
