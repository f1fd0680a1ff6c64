"""Edges of the inputs: runs too long for the memory, schedulers that are not Dask, broken plug-ins, cache stamps."""

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import threading
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import assert_one_line_error, install_plugin

from pbsm import atomic, compile, lanes, params
from pbsm.control import controllers
from pbsm.control.controllers import get_controller
from pbsm.control.pbsmc import pbsmc_step
from pbsm.faces import cli, codegen, plots
from pbsm.scenarios import ensembles, experiments, memory, simulate


def _main(capsys, *args):
    """``pbsm ARGS`` in this process: exit status and the stderr lines."""
    code = cli.main(list(args))
    return code, capsys.readouterr().err.strip().splitlines()


_GIB = 2**30


# ---------------------------------------------------------------- runs bounded by the memory they need
@pytest.mark.parametrize(
    ("args", "samples", "hint"),
    [
        (
            ["circle", "--period", "1e4", "--set", "circle.max_period_s=1e4", "--set", "circle.n_periods=100"],
            1e9,
            "n_periods",
        ),
        (["step", "--set", "step.hold_s=1000", "--set", "step.n_switches=100"], 1.00011e8, "step.hold_s"),
        (["step", "--set", "sampling.period_s=1e-7"], 2.1e8, "sampling.period_s"),
    ],
)
def test_a_run_longer_than_the_memory_is_refused_before_allocating(capsys, monkeypatch, args, samples, hint):
    monkeypatch.setattr(memory, "available_bytes", lambda: 16 * _GIB)
    code, err = _main(capsys, "run", *args, "--controller", "method2")
    assert code == 2 and len(err) == 1, err
    need = samples * memory.doubles_per_sample() * 8 / _GIB
    assert f"of {samples:.3g} samples" in err[0] and f"needs {need:.3g} GiB" in err[0], err
    assert "16 GiB of memory is available" in err[0] and hint in err[0]


def _roots(*arrays):
    """The arrays that own the memory of ``arrays``, by identity."""
    out = {}
    for a in arrays:
        while a.base is not None:
            a = a.base
        out[id(a)] = a
    return out.values()


def test_the_count_of_a_sample_is_what_a_run_keeps():
    res = experiments.run("step", "method2", overrides={"step.n_switches": 1})
    fields = [getattr(res, f.name) for f in dataclasses.fields(res)]
    kept = sum(a.nbytes for a in _roots(*(f for f in fields if isinstance(f, np.ndarray))))
    n = len(res.t)
    assert kept == pytest.approx(n * memory.doubles_per_sample() * 8, rel=1e-3)


def _last_time(res):
    return float(res.t[-1])


@pytest.mark.parametrize(("threads", "reduce"), [(1, None), (2, _last_time), (1, _last_time)])
def test_a_batch_larger_than_the_memory_is_refused_before_allocating(man, ctl, exp, monkeypatch, threads, reduce):
    # all the runs' arrays, or a reduced batch's: a block of runs per thread (LANES runs a call in lanes)
    width = lanes.LANES if lanes.available() else 1
    held = 5 if reduce is None else min(threads * width, 5)
    ref = experiments.reference("step", man, exp)
    ctrl = get_controller("method2")
    gains = ctrl.parameters(ctl, man.sampling.period_s)
    mus = np.repeat(np.asarray(ctl.model_error.vector(1.0))[:, None], 5, axis=1)
    n_x = simulate.state_layout(ctrl).size
    need = len(ref) * held * (n_x + simulate.N_Y) * 8
    monkeypatch.setattr(memory, "available_bytes", lambda: need - 1)
    with pytest.raises(ValueError, match="^" + re.escape(f"a batch of {held} runs of {len(ref):.3g} samples needs")):
        simulate.simulate_batch(man, ctl, ctrl, ref, gains, mus, threads=threads, reduce=reduce)
    monkeypatch.setattr(memory, "available_bytes", lambda: need)
    assert (
        len(simulate.simulate_batch(man, ctl, ctrl, ref, gains, mus[:, :held], threads=threads, reduce=reduce)) == held
    )


# ---------------------------------------------------------------- plug-ins
def _plugin_env(tmp_path, bodies: dict) -> dict:
    """Plug-ins ``name -> module source`` installed as packages would be, beside a working one ``ep-good``."""
    env = install_plugin(tmp_path, "good_pbsm_pd", "ep-good")
    for name, body in bodies.items():
        module = name.replace("-", "_")
        (tmp_path / f"{module}.py").write_text(body)
        dist = tmp_path / f"{module}-1.0.dist-info"
        dist.mkdir()
        (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {module}\nVersion: 1.0\n")
        (dist / "entry_points.txt").write_text(f"[pbsm.control.controllers]\n{name} = {module}:controller\n")
    return env


def _pbsm(env, *args):
    return subprocess.run([sys.executable, "-m", "pbsm", *args], capture_output=True, text=True, env=env)


def test_a_broken_plug_in_is_a_warning_naming_it_and_the_others_load(tmp_path):
    env = _plugin_env(tmp_path, {"ep-broken": "import no_such_module_anywhere\n", "ep-wrong": "controller = 3\n"})
    proc = _pbsm(env, "run", "step", "--controller", "ep-good", "--period", "-1")  # stops before running
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    warned = sorted(line for line in lines if line.startswith("pbsm: warning: "))
    assert len(warned) == 2 and len(lines) == 3, lines
    assert "'ep-broken' (ep_broken:controller) could not be loaded: ModuleNotFoundError" in warned[0]
    assert "'ep-wrong' (ep_wrong:controller) could not be loaded" in warned[1]
    assert "period '-1' is not allowed" in lines[-1]
    proc = _pbsm(env, "run", "step", "--controller", "ep-broken")
    assert (
        proc.returncode == 2
        and "'ep-broken' (ep_broken:controller) could not be loaded" in proc.stderr.splitlines()[-1]
    )


def test_a_plug_in_that_exits_at_import_is_an_error_naming_it(tmp_path):
    env = _plugin_env(tmp_path, {"ep-exit": "import sys\nsys.exit(0)\n"})
    assert_one_line_error(
        _pbsm(env, "run", "step", "--controller", "ep-good"), "'ep-exit' (ep_exit:controller) called sys.exit(0)"
    )


def test_a_closed_stdout_ends_quietly_with_the_sigpipe_status():
    read, write = os.pipe()
    os.close(read)  # the reader went away before anything was printed
    proc = subprocess.run(
        [sys.executable, "-m", "pbsm", "run", "step", "--controller", "method2", "--set", "step.n_switches=1"],
        stdout=write,
        stderr=subprocess.PIPE,
        text=True,
    )
    os.close(write)
    assert proc.returncode == cli.EXIT_BROKEN_PIPE == 141 and proc.stderr == "", proc.stderr


# ---------------------------------------------------------------- claims on drawn arms
def test_claims_on_drawn_arms_keep_a_divergence_one_for_the_exit_status(man, ctl, exp, monkeypatch):
    def diverging(*args, **kwargs):
        raise simulate.DivergenceError("the simulation diverged: arm 1 of the ensemble went non-finite")

    monkeypatch.setattr(ensembles, "ensemble_evidence", diverging)
    with pytest.raises(simulate.DivergenceError, match="^draw of seed 4: the simulation diverged: arm 1"):
        ensembles.ensemble_claims(man, ctl, exp, 2, seed=4, nominal=[])


# ---------------------------------------------------------------- parameter files and values
@pytest.mark.parametrize(
    "nested", ["x = " + "[" * 100_000 + "]" * 100_000, "x = " + "{a = " * 100_000 + "1" + "}" * 100_000]
)
def test_a_parameter_file_nested_very_deep_is_one_line_naming_it(tmp_path, capsys, nested):
    deep = tmp_path / "deep.toml"
    deep.write_text(nested)
    code, err = _main(capsys, "run", "step", "--controller", "method2", "--model", str(deep))
    assert code == 2 and err == [
        f"pbsm: error: {deep}: values nested too deeply to parse; a parameter file holds numbers in tables"
    ]


def test_a_parameter_file_with_a_byte_order_mark_is_read(tmp_path):
    bom = tmp_path / "controllers.toml"
    bom.write_bytes(b"\xef\xbb\xbf" + (params.MODELS_DIR / "controllers.toml").read_bytes())
    assert params.load_controllers(bom).method2 == params.load_controllers().method2


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (
            ["switch", "--set", "switch.after_s=1e-300"],
            "switch.after_s 1e-300 s is not allowed; the run must go on for at least 2 samples after the switch",
        ),
        (
            ["fault", "--fault", "payload", "--set", "faults.observe_s=1e-300"],
            "faults.observe_s 1e-300 s is not allowed for the payload fault",
        ),
        (
            ["fault", "--fault", "payload", "--set", "faults.observe_s=2.5"],
            "after the fault ends, 2.5 s after faults.onset_s",
        ),
    ],
)
def test_windows_too_short_to_measure_are_one_line(capsys, args, needle):
    code, err = _main(capsys, "run", *args, "--controller", "method2")
    assert code == 2 and len(err) == 1 and needle in err[0], err


def test_a_fault_at_the_first_instant_runs(capsys):
    args = ["--set", "faults.onset_s=1e-300", "--set", "faults.observe_s=1"]
    code, err = _main(capsys, "run", "fault", "--fault", "sensor-glitch", "--controller", "method2", *args)
    assert code == 0, err


# ---------------------------------------------------------------- output files
def test_json_through_a_symlink_with_force_writes_the_target_and_keeps_the_link(tmp_path, capsys):
    target, link = tmp_path / "real.json", tmp_path / "link.json"
    target.write_text("{}")
    link.symlink_to(target.name)
    code, err = _main(
        capsys,
        "run",
        "switch",
        "--controller",
        "method2",
        "--json",
        str(link),
        "--force",
        "--set",
        "switch.after_s=0.5",
    )
    assert code == 0, err
    assert link.is_symlink() and os.readlink(link) == "real.json"
    assert json.loads(target.read_text())["experiment"] == "switch"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["link.json", "real.json"]


@pytest.mark.parametrize(
    ("where", "errno_", "text"), [("fsync", 28, "No space left on device"), ("mkstemp", 30, "Read-only file system")]
)
def test_file_system_errors_name_the_path(tmp_path, monkeypatch, where, errno_, text):
    def fail(*args, **kwargs):
        raise OSError(errno_, text)

    monkeypatch.setattr(atomic.os if where == "fsync" else atomic.tempfile, where, fail)
    target = tmp_path / "m.json"
    with pytest.raises(OSError, match=re.escape(f"{target} cannot be written ({text})")) as err:
        atomic.write_file(target, "x")
    assert err.value.errno == errno_ and list(tmp_path.iterdir()) == []


def test_a_failed_reproduce_leaves_no_folder_it_made(tmp_path, capsys, monkeypatch):
    def failing(*args, **kwargs):
        raise ValueError("the simulation diverged: a run that fails")

    monkeypatch.setattr(experiments, "run_all", failing)
    monkeypatch.setattr(plots, "MODEL_FIGURES", {})  # straight to the runs
    out = tmp_path / "new" / "results"
    code, err = _main(capsys, "reproduce", "--out", str(out))
    assert code == 2 and err == ["pbsm: error: the simulation diverged: a run that fails"]
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / ".pbsm-reproduce").write_text("")
    assert _main(capsys, "reproduce", "--out", str(tmp_path / "mine"))[0] == 2
    assert [p.name for p in (tmp_path / "mine").iterdir()] == [".pbsm-reproduce"]  # a folder it did not make stays


# ---------------------------------------------------------------- the compiled-library cache
needs_cc = pytest.mark.skipif(compile.c_compiler() is None, reason="no C compiler")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh build cache (and temporary caches under ``tmp_path``), its warnings recorded: ``build()``
    compiles the 2-D law and returns its class name, the library's path and the warnings' texts."""
    home = tmp_path / "cache"
    monkeypatch.setenv("PBSM_CACHE_DIR", str(home))
    monkeypatch.setattr(compile, "_warned", set())
    monkeypatch.setattr(compile, "_temp_cache", None)
    monkeypatch.setattr(compile.tempfile, "tempdir", str(tmp_path))

    def build():
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fns, lib = compile._load([pbsmc_step(2)], "pbsm_edge_law", None)
        f, _ = fns["pbsmc_step_2d"]([0.2, 0.0], [0, 0], [0, 0], [200, 100, 10, 0.4, 10, 0.001])
        assert float(np.hypot(*np.array(f).ravel())) == pytest.approx(5.087331670822942)
        return fns["pbsmc_step_2d"].class_name(), lib, [str(w.message) for w in caught]

    return home, build


def _in_thread(fn):
    """``fn()`` on a thread, waited for as an event (a hang fails the test instead of stalling it)."""
    done, out = threading.Event(), []
    threading.Thread(target=lambda: (out.append(fn()), done.set()), daemon=True).start()
    assert done.wait(120), f"{fn} did not return"
    return out[0]


@needs_cc
@pytest.mark.parametrize("stamp", ["fifo", "dev-zero", "huge"])
def test_a_stamp_that_is_not_a_small_regular_file_is_rebuilt_without_hanging(cache, stamp):
    home, build = cache
    _, lib, _ = build()
    path = Path(str(lib) + ".sha256")
    path.unlink()
    if stamp == "fifo":
        os.mkfifo(path)
    elif stamp == "dev-zero":
        path.symlink_to("/dev/zero")
    else:
        path.write_text("1 " + "0" * 10_000)
    assert _in_thread(lambda: compile._verified(lib)) is False
    kind, again, warned = _in_thread(build)
    assert (kind, again, warned) == ("External", lib, [])
    assert path.is_file() and not path.is_symlink() and compile._verified(lib)


@needs_cc
def test_a_valid_library_in_a_cache_that_cannot_be_written_is_used(cache, monkeypatch):
    home, build = cache
    _, lib, _ = build()
    monkeypatch.setattr(compile, "_writable_dir", lambda folder: "is not writable")  # a read-only cache
    assert build() == ("External", lib, [])


@needs_cc
def test_a_stamped_library_that_will_not_load_is_rebuilt_in_a_temporary_cache(cache):
    home, build = cache
    _, lib, _ = build()
    lib.write_bytes(b"\x7fELF not a library")
    lib.chmod(0o755)
    Path(str(lib) + ".sha256").write_text("{} {}\n".format(*compile._digest_file(lib)))  # stamped as it is
    kind, again, warned = build()
    assert kind == "External" and again.parent == compile._temp_cache and again.name == lib.name
    assert len(warned) == 1 and f"{lib} is stamped but cannot be loaded" in warned[0] and "temporary cache" in warned[0]


@needs_cc
def test_the_temporary_caches_of_killed_processes_are_removed(cache, tmp_path, monkeypatch):
    home, build = cache
    orphan = tmp_path / f"pbsm-cache{atomic.TEMP_MARK}999999999-abc"  # no such process
    orphan.mkdir()
    (orphan / "pbsm_edge_law-x.so").write_text("left by a SIGKILL")
    alive = tmp_path / f"pbsm-cache{atomic.TEMP_MARK}1-abc"  # init's: a running process
    alive.mkdir()
    monkeypatch.setattr(compile, "_writable_dir", lambda folder: "is not writable")
    kind, lib, warned = build()
    assert kind == "External" and lib.parent == compile._temp_cache and len(warned) == 1
    assert compile._temp_cache.name.startswith(f"pbsm-cache{atomic.TEMP_MARK}{os.getpid()}-")
    assert not orphan.exists() and alive.exists()


def _fake_cc(tmp_path, body: str) -> str:
    cc = tmp_path / "fake-cc"
    cc.write_text("#!/bin/sh\n" + body)
    cc.chmod(0o755)
    return str(cc)


@needs_cc
def test_a_full_disk_at_link_time_builds_in_a_temporary_cache(cache, tmp_path, monkeypatch):
    home, build = cache
    gcc = shutil.which(compile.c_compiler())
    body = (
        f'case "$*" in *"{home}"*) echo "/usr/bin/ld: final link failed: No space left on device" >&2; exit 1;; esac\n'
    )
    monkeypatch.setenv("CC", _fake_cc(tmp_path, body + f'exec {gcc} "$@"\n'))
    kind, lib, warned = build()
    assert kind == "External" and lib.parent == compile._temp_cache, warned
    assert len(warned) == 1 and f"the build cache {home} cannot be written (No space left on device)" in warned[0]


@needs_cc
def test_a_missing_or_hanging_compiler_is_reported(cache, tmp_path, monkeypatch):
    home, build = cache
    monkeypatch.setenv("CC", "/nonexistent")
    kind, _, warned = build()
    assert kind == "External" and len(warned) == 1 and warned[0].startswith("CC=/nonexistent is not a command"), warned
    monkeypatch.setattr(compile, "_warned", set())
    monkeypatch.setenv("CC", _fake_cc(tmp_path, "exec sleep 1000\n"))
    monkeypatch.setenv("PBSM_COMPILE_TIMEOUT_S", "0.5")
    kind, _, warned = build()
    assert kind == "SXFunction" and len(warned) == 1, warned
    assert "did not finish pbsm_edge_law within 0.5 s (PBSM_COMPILE_TIMEOUT_S)" in warned[0]


# ---------------------------------------------------------------- the files a problem is blamed on
def test_a_torque_guard_of_the_controllers_file_names_that_file(tmp_path, capsys):
    ctl = tmp_path / "mine.toml"
    ctl.write_text(
        "[delta_p]\nmin_torque_gain_N_m_bar = "
        '{ value = 50.0, unit = "N m/bar", source = "estimate", range = [10.0, 60.0], distribution = "uniform" }\n'
    )
    code, err = _main(capsys, "run", "step", "--controller", "method2", "--controllers", str(ctl))
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"pbsm: error: {ctl}: delta_p.min_torque_gain_N_m_bar: value 50.0 is more than the arm")
    assert "manipulator.toml" in err[0] and "|m_1 - m_2| is" in err[0]


def _leaves(obj, prefix=""):
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.metadata.get("internal"):
            continue
        if dataclasses.is_dataclass(value):
            yield from _leaves(value, f"{prefix}{f.name}.")
        elif isinstance(value, int | float) and not isinstance(value, bool):
            yield f"{prefix}{f.name}", value


def test_the_model_keys_are_those_that_change_the_controllers_model(man, ctl):
    mu = np.zeros(controllers.N_MODEL_ERROR)
    poses = [np.radians([30, 40]), np.radians([100, -60])]

    def model(m):
        cm = controllers.ControllerModel(m, ctl, mu)
        parts = (cm.torque_functions, cm.gravity, cm.tip, cm.jacobian, cm.gravity_delta_p)
        return np.concatenate([np.asarray(f(q), dtype=float).ravel() for q in poses for f in parts])

    base, read = model(man), set()
    for key, value in _leaves(man):
        for new in (value + 1, value - 1) if isinstance(value, int) else (value * 1.05 + 1e-3, value * 0.95):
            try:
                changed = params.override(man, {key: new}, "probe")
            except ValueError:
                continue
            if np.any(model(changed) != base):
                read.add(key)
            break
        else:
            raise AssertionError(f"no allowed value probes {key}")
    assert read == set(controllers.MODEL_KEYS)


def test_a_model_key_the_model_never_reads_is_refused(capsys):
    code, err = _main(
        capsys, "run", "step", "--controller", "method2", "--set", "model.pneumatics.time_constant_s=0.05"
    )
    assert (
        code == 2 and len(err) == 1 and "model.pneumatics.time_constant_s: the controller's model never reads" in err[0]
    )
    with pytest.raises(ValueError, match="model.sensor.encoder_counts_per_rev: the controller's model never reads"):
        experiments.run("step", "method2", overrides={"model.sensor.encoder_counts_per_rev": 1000})


def test_an_ensemble_larger_than_the_memory_is_refused_before_running(man, ctl, exp, monkeypatch):
    ctrl = get_controller("method2")
    keys = ensembles.plant_parameters(man)
    ref = experiments.reference("step", man, exp)
    theta = np.array([{r["key"]: r["nominal"] for r in params.estimates(man)}[k] for k in keys], dtype=float)
    gains = np.asarray(ctrl.parameters(ctl, man.sampling.period_s), dtype=float)
    mu = np.asarray(ctl.model_error.vector(1.0), dtype=float)
    jobs = [ensembles.Job(i, man, theta, gains, mu, {"experiment": "step"}) for i in range(10)]
    need = len(ref) * 10 * (simulate.state_layout(ctrl).size + simulate.N_Y) * 8
    monkeypatch.setattr(memory, "available_bytes", lambda: need - 1)
    with pytest.raises(ValueError, match="^" + re.escape(f"a batch of 10 runs of {len(ref):.3g} samples needs")):
        ensembles.run_jobs(man, ctl, ctrl, ref, jobs, keys, width=4, threads=2)


def test_codegen_into_a_folder_that_cannot_be_written_names_it(tmp_path, monkeypatch):
    def read_only(*args, **kwargs):
        raise OSError(30, "Read-only file system")

    monkeypatch.setattr(atomic, "temp_dir", read_only)  # the folder beside the output cannot be made
    out = tmp_path / "generated"
    with pytest.raises(OSError, match="^" + re.escape(f"{out} cannot be written (Read-only file system)")):
        codegen.generate(out)
    assert list(tmp_path.iterdir()) == []
