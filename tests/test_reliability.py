"""Careless and hostile input, broken caches and compilers, divergence, interrupts (issue 13, items 1-11)."""

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
from conftest import assert_one_line_error, run_pbsm
from hypothesis import given, settings
from hypothesis import strategies as st

from pbsm import atomic, compile, params
from pbsm.control.pbsmc import PBSMC, pbsmc_step
from pbsm.faces import cli, codegen
from pbsm.physics import arm
from pbsm.scenarios import experiments, faults, simulate, trajectories
from pbsm.scenarios.simulate import DivergenceError

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"


def _edited(tmp_path, name, pattern, value, count=1):
    """A copy of ``models/<name>`` with the first ``count`` values of keys matching ``pattern`` set to ``value``."""
    text = (MODELS / name).read_text()
    new, n = re.subn(rf"^({pattern} = {{ value = )[^,]+", rf"\g<1>{value}", text, count=count, flags=re.M)
    assert n == count, pattern
    out = tmp_path / name
    out.write_text(new)
    return out


def _main(capsys, *args):
    """``pbsm ARGS`` in this process: exit status and the stderr lines."""
    code = cli.main(list(args))
    return code, capsys.readouterr().err.strip().splitlines()


# ---------------------------------------------------------------- 1. --period
@pytest.mark.parametrize("period", ["1e6", "1e5", "1e308", "1e30", "1e-9", "0.0005", "0.001", "0.002", "0.003"])
def test_extreme_periods_are_refused_on_one_line(capsys, period):
    code, err = _main(capsys, "run", "circle", "--controller", "method2", "--period", period)
    assert code == 2 and len(err) == 1, err
    assert f"period {float(period)!r} s is not allowed" in err[0] and "0.1 s" in err[0] and "100 s" in err[0]


def test_period_bounds_come_from_the_experiment_file(man, exp):
    T = man.sampling.period_s
    lo, hi = exp.circle.min_samples_per_period * T, exp.circle.max_period_s
    assert lo == pytest.approx(0.1) and hi == 100.0
    experiments.reference("circle", man, exp, period_s=lo)  # the bounds themselves are allowed
    experiments.reference("circle", man, exp, period_s=hi)
    for bad in (lo * 0.99, hi * 1.01, math.nan, math.inf):
        with pytest.raises(ValueError, match="period"):
            experiments.reference("circle", man, exp, period_s=bad)
        with pytest.raises(ValueError, match="period"):
            experiments.run("circle", "method2", period_s=bad, man=man, exp=exp)


# ---------------------------------------------------------------- 2 and 5. cache and compiler
_LAW_SCRIPT = """
import warnings, numpy as np
from pbsm import compile
from pbsm.control.pbsmc import pbsmc_step
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    fns = compile.compile_functions([pbsmc_step(2)], "pbsm_law_check")
f, a = fns["pbsmc_step_2d"]([0.2, 0.0], [0, 0], [0, 0], [200, 100, 10, 0.4, 10, 0.001])
print(float(np.hypot(*np.array(f).ravel())), fns["pbsmc_step_2d"].class_name(), len(caught))
for w in caught:
    print("WARNING", w.message)
"""


def _law_in_subprocess(cache, **env):
    full = {**os.environ, "PBSM_CACHE_DIR": str(cache), **env}
    proc = subprocess.run([sys.executable, "-c", _LAW_SCRIPT], capture_output=True, text=True, env=full)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split("\n", 1)[0].split(), proc.stdout


needs_cc = pytest.mark.skipif(compile.c_compiler() is None, reason="no C compiler")


@needs_cc
@pytest.mark.parametrize("damage", ["truncated-4k", "truncated-50k", "garbage", "empty", "group-writable"])
def test_a_damaged_cached_library_is_rebuilt(tmp_path, damage):
    first, _ = _law_in_subprocess(tmp_path)
    (lib,) = tmp_path.glob("pbsm_law_check-*.so")
    good = lib.read_bytes()
    if damage.startswith("truncated"):
        lib.write_bytes(good[: int(damage.split("-")[1][:-1]) * 1024])
    elif damage == "garbage":
        lib.write_bytes(np.random.default_rng(0).bytes(len(good)))
    elif damage == "empty":
        lib.write_bytes(b"")
    else:
        lib.chmod(0o666)
    again, out = _law_in_subprocess(tmp_path)  # a truncated .so loaded would be SIGBUS here
    assert again == first and again[1] == "External" and again[2] == "0", out
    assert lib.read_bytes() == good and not lib.stat().st_mode & 0o022


@needs_cc
def test_a_library_is_stamped_and_orphan_build_folders_are_removed(tmp_path):
    orphan = tmp_path / f".build-x{atomic.TEMP_MARK}999999999-abc"  # no such process
    orphan.mkdir()
    (orphan / "half.c").write_text("int")
    _law_in_subprocess(tmp_path)
    (lib,) = tmp_path.glob("pbsm_law_check-*.so")
    size, digest = Path(str(lib) + ".sha256").read_text().split()
    assert int(size) == lib.stat().st_size and len(digest) == 64
    assert not orphan.exists()


@needs_cc
@pytest.mark.parametrize("where", ["file", "empty", "uncreatable"])
def test_an_unusable_cache_gives_a_temporary_one_with_one_warning(tmp_path, where):
    if where == "file":
        cache = tmp_path / "cache"
        cache.write_text("not a folder")
    elif where == "empty":
        cache = ""
    else:
        cache = "/proc/version/pbsm-cache"
    proc = subprocess.run(
        [sys.executable, "-c", _LAW_SCRIPT],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env={**os.environ, "PBSM_CACHE_DIR": str(cache)},
    )
    assert proc.returncode == 0, proc.stderr
    head, *warns = proc.stdout.strip().splitlines()
    assert head.split()[1:] == ["External", "1"], proc.stdout
    assert len(warns) == 1 and "temporary cache" in warns[0]
    assert not list(tmp_path.glob("*.so"))  # nothing written into the working directory


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
@needs_cc
def test_a_read_only_cache_gives_a_temporary_one(tmp_path):
    tmp_path.chmod(0o500)
    try:
        head, out = _law_in_subprocess(tmp_path)
    finally:
        tmp_path.chmod(0o700)
    assert head[1:] == ["External", "1"] and "temporary cache" in out


@pytest.mark.parametrize(("env", "needle"), [({"CC": "false"}, "false failed"), ({"PBSM_NO_COMPILE": "1"}, "no C")])
def test_a_failing_or_missing_compiler_runs_in_the_vm_with_one_warning_line(tmp_path, env, needle):
    full = {**os.environ, "PBSM_CACHE_DIR": str(tmp_path), **env}
    cmd = [sys.executable, "-m", "pbsm", "run", "step", "--controller", "pid-joint", "--json", "m.json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=full, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pbsm: warning: ") and needle in lines[0], proc.stderr
    assert "virtual machine" in lines[0]
    assert json.loads((tmp_path / "m.json").read_text())["metrics"]["overshoot_deg"] > 0


# ---------------------------------------------------------------- 3. divergence
def _no_nan_json(path):
    def refuse(name):
        raise AssertionError(f"{name} in {path}")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.mark.parametrize(("key", "value"), [("period_s", "0.1"), ("inertia_kg_m2", "1e-12")])
def test_the_issue_files_are_refused_before_running_naming_the_file_and_key(tmp_path, key, value):
    f = _edited(tmp_path, "manipulator.toml", key, value)
    out = tmp_path / "m.json"
    proc = run_pbsm("run", "circle", "--controller", "method1", "--model", str(f), "--json", str(out))
    assert_one_line_error(proc, f"{f}: ")
    assert key in proc.stderr and not out.exists()


def test_a_diverging_run_is_an_error_with_exit_3(tmp_path):
    out = tmp_path / "m.json"
    proc = run_pbsm("run", "circle", "--controller", "method1", "--set", "sampling.period_s=0.1", "--json", str(out))
    assert proc.returncode == 3, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "diverged" in lines[0] and re.search(r"not finite at t = [0-9.e+-]+ s", lines[0])
    assert not out.exists()


def test_zero_gains_for_method1_are_refused_before_running(tmp_path):
    f = _edited(tmp_path, "controllers.toml", "k[pid]", "0.0", count=3)  # method 1's kp, ki, kd come first
    out = tmp_path / "m.json"
    proc = run_pbsm("run", "circle", "--controller", "method1", "--controllers", str(f), "--json", str(out))
    assert_one_line_error(proc, "Kd + Kp T + Ki T^2 = 0.0 is not allowed")
    assert not out.exists()


def test_divergence_names_the_time_and_the_quantity_in_python():
    # the quantity that overflows first (a joint angle, a muscle pressure) and when
    with pytest.raises(
        DivergenceError, match=r"diverged: [a-z ]+ \w+ [\d, ]+ is not finite at t = [0-9.e+-]+ s"
    ) as info:
        experiments.run("circle", "method1", overrides={"sampling.period_s": 0.1})
    assert isinstance(info.value, ValueError)


def test_json_never_holds_nan():
    text = cli._json_text({"a": math.nan, "b": [math.inf, 1.5], "c": {"d": -math.inf}})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": {"d": None}}


# ---------------------------------------------------------------- 4. atomic JSON
def test_an_existing_or_unwritable_json_is_refused_before_the_simulation(tmp_path, capsys, monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("simulated although the output cannot be written")

    monkeypatch.setattr(experiments, "run", never)
    (tmp_path / "m.json").write_text("{}")
    for target, needle in ((tmp_path / "m.json", "exists"), (tmp_path / "no" / "m.json", "does not exist")):
        code, err = _main(capsys, "run", "step", "--controller", "method2", "--json", str(target))
        assert code == 2 and len(err) == 1 and needle in err[0], err
    assert (tmp_path / "m.json").read_text() == "{}"


def test_a_full_disk_leaves_no_file_and_the_rerun_succeeds(tmp_path, monkeypatch):
    target = tmp_path / "m.json"
    real = os.fsync

    def full(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic.os, "fsync", full)
    with pytest.raises(OSError, match="No space"):
        atomic.write_file(target, "x" * 100_000)
    monkeypatch.setattr(atomic.os, "fsync", real)
    assert list(tmp_path.iterdir()) == []
    atomic.write_file(target, "complete")
    assert target.read_text() == "complete"


def test_of_two_concurrent_writers_the_second_is_refused(tmp_path):
    target = tmp_path / "m.json"
    atomic.write_file(target, "first")
    with pytest.raises(FileExistsError, match="--force"):
        atomic.write_file(target, "second")
    assert target.read_text() == "first" and [p.name for p in tmp_path.iterdir()] == ["m.json"]
    atomic.write_file(target, "second", force=True)
    assert target.read_text() == "second"


def test_two_concurrent_runs_with_the_same_json_one_wins_the_other_is_refused(tmp_path):
    cmd = [sys.executable, "-m", "pbsm", "run", "step", "--controller", "pid-joint", "--json", "m.json"]
    procs = [subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    procs.append(subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
    errs = [p.communicate(timeout=120)[1] for p in procs]
    assert sorted(p.returncode for p in procs) == [0, 2], errs
    loser = errs[[p.returncode for p in procs].index(2)].strip().splitlines()
    assert len(loser) == 1 and "m.json exists" in loser[0]
    assert json.loads((tmp_path / "m.json").read_text())["experiment"] == "step"
    assert [p.name for p in tmp_path.iterdir()] == ["m.json"]


def test_without_hard_links_the_file_is_still_never_replaced(tmp_path, monkeypatch):
    def no_links(src, dst):
        raise OSError(1, "Operation not permitted")

    monkeypatch.setattr(atomic.os, "link", no_links)
    atomic.write_file(tmp_path / "a.txt", "one")
    with pytest.raises(FileExistsError):
        atomic.write_file(tmp_path / "a.txt", "two")
    assert (tmp_path / "a.txt").read_text() == "one" and len(list(tmp_path.iterdir())) == 1


# ---------------------------------------------------------------- 6. overflow-safe saturation
_huge = st.floats(-1e308, 1e308, allow_nan=False, allow_infinity=False)


@settings(max_examples=500, deadline=None)
@given(st.lists(st.tuples(_huge, _huge), min_size=1, max_size=5), st.floats(1e-3, 1e3))
def test_the_2d_law_saturates_radially_up_to_1e308(sigmas, limit):
    law = PBSMC(200, 100, 10, 0.4, limit, 0.001, dim=2)
    for s in sigmas:
        f = law.step(s)
        assert np.all(np.isfinite(f)) and np.all(np.isfinite(law.a1))
        assert np.hypot(*f) <= limit * (1 + 1e-12)
        big = max(abs(s[0]), abs(s[1]))
        if big > 1e200:  # f* is sigma times 25 plus a bounded state: f is at the limit, along sigma
            assert np.hypot(*f) == pytest.approx(limit, rel=1e-9)
            if big < 1e306:  # beyond, 25 sigma itself overflows: an infinite entry gives the direction alone
                assert np.allclose(f / limit, np.array(s) / np.hypot(s[0] / big, s[1] / big) / big, atol=1e-9)


def test_the_issue_cases_of_the_2d_law():
    law = PBSMC(200, 100, 10, 0.4, 10, 0.001, dim=2)
    assert law.step([1e153, 0]).tolist() == pytest.approx([10.0, 0.0])
    f = law.step([1e308, -1e308])
    assert f.tolist() == pytest.approx([10 / math.sqrt(2), -10 / math.sqrt(2)])
    assert np.all(np.isfinite(law.a1)) and np.all(np.isfinite(law.step([0.0, 0.0])))


@needs_cc
def test_the_generated_c_saturates_without_overflow(tmp_path, monkeypatch):
    monkeypatch.setenv("PBSM_CACHE_DIR", str(tmp_path))
    fn = compile.compile_functions([pbsmc_step(2)], "pbsm_pbsmc")["pbsmc_step_2d"]
    assert fn.class_name() == "External"
    gains = [200, 100, 10, 0.4, 10, 0.001]
    for sigma in ([1e153, 0], [1e308, -1e308], [math.inf, 1.0], [0.0, 0.0], [0.01, -0.02]):
        c = np.array(fn(sigma, [0, 0], [0, 0], gains)[0]).ravel()
        vm = np.array(pbsmc_step(2)(sigma, [0, 0], [0, 0], gains)[0]).ravel()
        assert np.all(np.isfinite(c)) and np.array_equal(c, vm), sigma
    inf_limit = [200, 100, 10, 0.4, math.inf, 0.001]
    assert np.array(fn([1e308, 0], [0, 0], [0, 0], inf_limit)[0]).ravel()[0] == math.inf  # the PID: f = f*


# ---------------------------------------------------------------- 7. codegen
def test_a_stale_manifest_does_not_make_a_foreign_file_ours(tmp_path, capsys):
    out = tmp_path / "gen"
    codegen.generate(out)
    (out / "keep.c").write_text("mine")
    manifest = (out / codegen.MANIFEST).read_text()
    (out / codegen.MANIFEST).write_text(manifest + f"{'0' * 64}  keep.c\n")
    code, err = _main(capsys, "codegen", "--out", str(out))
    assert code == 2 and "keep.c" in err[0]
    (out / "pbsm_model.c").write_text("edited by hand")  # a listed name with other content is not ours either
    (out / "keep.c").unlink()
    code, err = _main(capsys, "codegen", "--out", str(out))
    assert code == 2 and "pbsm_model.c" in err[0]


def test_force_removes_codegen_temporaries_and_keeps_other_files(tmp_path):
    out = tmp_path / "gen"
    out.mkdir()
    (out / ".pbsm_model.c.a1b2c3d4").write_text("")  # an earlier version's temporary file
    (out / "pbsm_plant.c").write_text("half")  # a set without its manifest
    (out / "notes.txt").write_text("mine")
    sibling = tmp_path / f".gen{atomic.TEMP_MARK}999999999-xyz"  # this version's, of a killed run
    sibling.mkdir()
    with pytest.raises(FileExistsError):
        codegen.generate(out)
    codegen.generate(out, force=True)
    names = sorted(p.name for p in out.iterdir())
    assert names == sorted({p.name for p in codegen.DEFAULT_OUT.iterdir()} | {"notes.txt"})
    assert (out / "notes.txt").read_text() == "mine" and not sibling.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["gen"]


# ---------------------------------------------------------------- 8. parameter files
def test_bad_parameter_files_are_refused_at_once_naming_the_file(tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes((MODELS / "manipulator.toml").read_bytes().replace(b"uniform", b"unif\xf6rm"))
    big = tmp_path / "big.toml"
    with open(big, "wb") as fh:
        fh.truncate(50 * 1024 * 1024)  # 50 MB (sparse)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    for f, needle in ((bad, "not UTF-8"), (big, "at most"), ("/dev/zero", "not a regular file"), (fifo, "regular")):
        with pytest.raises(ValueError, match=needle) as info:
            params.load_manipulator(f)
        assert str(info.value).startswith(f"{f}: ")
        code, err = _main(capsys, "run", "step", "--controller", "method2", "--model", str(f))
        assert code == 2 and len(err) == 1 and str(f) in err[0]


# ---------------------------------------------------------------- 9. --model-error
def test_the_model_error_is_bounded_where_a_scaled_error_leaves_its_range(ctl, capsys):
    assert ctl.model_error.torque_slope_muscle1 == 0.8  # allowed up to 5: the bound is 5 / 0.8
    assert experiments.max_model_error(ctl) == pytest.approx(6.25)
    for value in ("1e308", "6.5"):
        code, err = _main(capsys, "run", "step", "--controller", "method2", "--model-error", value)
        assert code == 2 and len(err) == 1 and f"model error {float(value)!r}" in err[0] and "to 6.25" in err[0]
        assert "torque_slope_muscle1" in err[0]
    with pytest.raises(ValueError, match="model error 10"):
        experiments.run("step", "method2", model_error=10, ctl=ctl)


# ---------------------------------------------------------------- 10. Ctrl-C
# the command, which says "working" on stdout once its first closed loop is built and about to run (or, for
# reproduce, once it has saved its first figure into its staging folder)
_READY = """
import sys
from pbsm.faces import cli
from pbsm.scenarios import simulate
def announce(fn):
    def wrapped(*args, **kwargs):
        out = fn(*args, **kwargs)
        print("working", flush=True)
        return out
    return wrapped
simulate.chunk_runner = announce(simulate.chunk_runner)
if sys.argv[1] == "reproduce":
    from matplotlib.figure import Figure
    Figure.savefig = announce(Figure.savefig)
sys.exit(cli.main(sys.argv[1:]))
"""


def _interrupt(args, cwd):
    """SIGINT as soon as the command is at work (its first closed loop built, or reproduce's first figure
    saved: an event, not a delay, however busy the machine); stored results are not read, so that there is
    work to interrupt."""
    env = {**os.environ, "PBSM_NO_RESULT_CACHE": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", _READY, *args],
        cwd=cwd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    for line in proc.stdout:
        if line == "working\n":
            break
    else:  # the command ended without running a loop: nothing was interrupted
        proc.wait()
        raise AssertionError(f"{args} ran no closed loop (exit {proc.returncode}): {proc.stderr.read()}")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate()
    return proc.returncode, err


@pytest.mark.parametrize(
    "args",
    [
        ["run", "circle", "--controller", "method2", "--period", "100", "--json", "m.json"],
        ["sweep", "model-error", "--controller", "method2", "--runs", "8", "--json", "m.json"],
        ["reproduce", "--out", "results"],
    ],
    ids=["run", "sweep", "reproduce"],
)
def test_ctrl_c_is_one_line_exit_130_and_leaves_nothing(tmp_path, args):
    for _ in range(3):  # an interrupt inside a weakref callback is ignored by Python (the run then ends
        code, err = _interrupt(args, tmp_path)  # normally): try again
        if code != 0:
            break
        shutil.rmtree(tmp_path / "results", ignore_errors=True)
        (tmp_path / "m.json").unlink(missing_ok=True)
    # 130, or death by SIGINT right after the message (seen when the interrupt lands while the loop is
    # being built, not while it runs): the shell reports both as status 130
    assert code in (130, -signal.SIGINT), err
    lines = [ln for ln in err.strip().splitlines() if "experiments:" not in ln and "\r" not in ln]
    assert lines[-1] == "pbsm: interrupted" and "Traceback" not in err, err
    left = [p.relative_to(tmp_path) for p in tmp_path.rglob("*")]
    assert left in ([], [Path("results")]), left


# ---------------------------------------------------------------- 11. names in errors
def test_an_overflowing_sample_period_names_t():
    with pytest.raises(ValueError, match=r"T = 1e\+300"):
        PBSMC(kp=200, ki=100, kd=10, lam=0.4, limit=10, T=1e300)


@pytest.mark.parametrize(("key", "value"), [("lever_m", "1e-6"), ("l0_m", "1.0")])
def test_geometry_errors_name_the_file(tmp_path, key, value):
    f = _edited(tmp_path, "manipulator.toml", key, value)
    proc = run_pbsm("run", "step", "--controller", "method2", "--model", str(f))
    assert_one_line_error(proc, f"{f}: muscles_joint1.{key}: ")


def test_a_lever_set_on_the_command_line_without_torque_authority_names_the_file():
    proc = run_pbsm("run", "step", "--controller", "method2", "--set", "muscles_joint1.lever_m=1e-6")
    assert_one_line_error(proc, "manipulator.toml with --set: muscles_joint1: the pair's torque gain")


def test_warnings_do_not_leak_from_the_vm_fallback_into_later_tests():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert compile.c_compiler() is None or isinstance(compile.c_compiler(), str)


# ---------------------------------------------------------------- the exit codes of docs/cli.md
def _docs_error_block():
    text = (ROOT / "docs" / "cli.md").read_text()
    section = text.split("## Errors and exit codes", 1)[1].split("\n## ", 1)[0]
    (block,) = re.findall(r"^```sh\n(.*?)^```", section, flags=re.S | re.M)
    return block


def test_the_documented_error_commands_give_the_exit_status_they_show():
    block = _docs_error_block()
    expected = re.findall(r"\|\| test \$\? -eq (\d)$", block, flags=re.M)
    assert sorted(set(expected)) == ["2", "3"]
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", block], cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr  # every `|| test $? -eq N` held
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == len(expected) and all(ln.startswith("pbsm: error: ") for ln in lines), proc.stderr
    assert "diverged" in lines[-1]


@pytest.mark.parametrize("wrapper", [SystemError, ImportError])
def test_a_ctrl_c_that_surfaces_as_another_error_is_an_interrupt(monkeypatch, capsys, wrapper):
    """A Ctrl-C inside CasADi's NumPy conversion comes back as a SystemError, one inside an extension
    module's initialisation (seen: SciPy's HiGHS, imported while the arguments were parsed) as an
    ImportError, each caused by the KeyboardInterrupt: the CLI says interrupted, in one line."""
    import argparse

    from pbsm.faces import cli

    def parser_running(func):
        class Parser:
            def parse_args(self, argv):
                return argparse.Namespace(func=func)

        return Parser

    def interrupted(_args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as err:
            raise wrapper("initialization failed") from err

    monkeypatch.setattr(cli, "_parser", parser_running(interrupted))
    assert cli.main([]) == cli.EXIT_INTERRUPTED
    assert capsys.readouterr().err == "pbsm: interrupted\n"

    def other(_args):
        raise wrapper("not an interrupt")

    monkeypatch.setattr(cli, "_parser", parser_running(other))
    with pytest.raises(wrapper, match="not an interrupt"):
        cli.main([])


def test_a_long_run_in_slices_is_the_run_in_one_piece_to_the_bit(monkeypatch):
    """The compiled loop runs a long run in slices (so that a Ctrl-C is seen between them): slices of 7
    calls give the same series bit for bit, and a diverging run the same error at the same sample."""
    whole = experiments.run("step", "method2")
    with pytest.raises(DivergenceError) as one:
        experiments.run("circle", "method1", overrides={"sampling.period_s": 0.1})
    monkeypatch.setattr(compile, "LOOP_SLICE_STEPS", 7)
    sliced = experiments.run("step", "method2")
    for name in ("q", "dq", "p", "r", "dp_cmd", "f_law"):
        assert np.array_equal(getattr(sliced, name), getattr(whole, name)), name
    with pytest.raises(DivergenceError) as many:
        experiments.run("circle", "method1", overrides={"sampling.period_s": 0.1})
    assert str(many.value) == str(one.value)


def _every_reference(man, exp):
    """A reference of every kind the package builds: the experiments, the faults' and their healthy
    twins, and a user's joint and tip paths (as functions and as samples)."""
    refs = {e: experiments.reference(e, man, exp) for e in experiments.EXPERIMENTS}
    for kind in faults.FAULTS:
        refs[kind] = experiments.reference("fault", man, exp, fault=kind)
        refs[f"healthy {kind}"] = faults.healthy_reference(kind, man, exp)
    Reference = trajectories.Reference
    joint = np.column_stack([np.linspace(0.5, 1.0, 500), np.linspace(-1.5, -1.0, 500)])
    refs["joint path"] = Reference.from_joint_path(lambda t: [0.9 + 0.2 * np.sin(t), -1.4 + 0 * t], duration_s=3)
    refs["joint samples"] = Reference.from_joint_path(joint)
    refs["tip path"] = Reference.from_tip_path(lambda t: [0.35 + 0.05 * np.cos(t), 0.1 + 0 * t], duration_s=3)
    refs["tip samples"] = Reference.from_tip_path(trajectories.evaluate_samples(arm.forward_kinematics(man.arm), joint))
    return refs


def _bits(ref) -> list[bytes]:
    parts = (ref.t, ref.packed(), ref.hand, ref.fault, np.array(ref.events, dtype=float))
    return [b"" if p is None else p.dtype.str.encode() + str(p.shape).encode() + p.tobytes() for p in parts]


def test_a_reference_built_in_slices_is_the_one_built_in_one_piece_to_the_bit(man, exp, monkeypatch):
    """Every reference is built in slices of samples (so that a Ctrl-C is seen between them): slices of 7
    give every array of every kind of reference bit for bit, no CasADi function is mapped over more than
    a slice, and the one-piece evaluation is that of one call of the map over all samples."""
    whole = _every_reference(man, exp)
    assert all(len(r) <= trajectories.REFERENCE_SLICE_SAMPLES for r in whole.values())  # one slice each
    q, fk, jac = whole["circle"].q_d, arm.forward_kinematics(man.arm), arm.jacobian(man.arm)
    assert np.asarray(fk.map(len(q))(q.T)).T.tobytes() == trajectories.evaluate_samples(fk, q).tobytes()
    one_call = np.asarray(jac.map(len(q))(q.T)).reshape(2, len(q), 2).transpose(1, 0, 2)  # the (2, 2N) matrix
    assert one_call.tobytes() == trajectories._matrices(trajectories.evaluate_samples(jac, q), 2).tobytes()
    widths = []
    mapped = ca.Function.map
    monkeypatch.setattr(ca.Function, "map", lambda fn, n, *a: widths.append(n) or mapped(fn, n, *a))
    monkeypatch.setattr(trajectories, "REFERENCE_SLICE_SAMPLES", 7)
    trajectories._mapped.cache_clear()  # made again, at the widths of the slices
    sliced = _every_reference(man, exp)
    monkeypatch.undo()
    trajectories._mapped.cache_clear()
    assert widths and max(widths) <= 7, sorted(set(widths))
    for name, ref in whole.items():
        assert _bits(sliced[name]) == _bits(ref), name
        assert sliced[name].packed() is not None, name  # laid out as the loop reads it
    assert np.array_equal(simulate.nominal_faults(man, 20), np.tile(simulate.nominal_faults(man, 1), (20, 1)))


# the command, which says "building" on stdout once the first slice of its reference is built, and waits
# for a line on stdin (sent after the SIGINT) before it builds the next; and says "built" if the reference
# is ever complete
_BUILDING = """
import sys
from pbsm.faces import cli
from pbsm.scenarios import experiments, trajectories
evaluate, calls = trajectories.evaluate_samples, []
def announced(*args):
    calls.append(None)
    if len(calls) == 2:
        print("building", flush=True)
        sys.stdin.readline()
    return evaluate(*args)
trajectories.evaluate_samples = announced
reference = experiments.reference
def built(*args, **kwargs):
    ref = reference(*args, **kwargs)
    print("built", len(ref), flush=True)
    return ref
experiments.reference = built
sys.exit(cli.main(sys.argv[1:]))
"""


def test_a_ctrl_c_while_a_long_reference_is_built_stops_it_at_the_next_slice(tmp_path, exp):
    """``run circle`` at a 10 us sample period builds a reference of 2 million samples in slices: a SIGINT
    sent once the first is built (an event, however busy the machine) ends the command before the next,
    as a Ctrl-C does (one line, exit 130), and the reference is never complete."""
    samples = round(exp.circle.n_periods * exp.circle.period_slow_s / 1e-5)
    assert samples > trajectories.REFERENCE_SLICE_SAMPLES
    args = ["run", "circle", "--controller", "method2", "--set", "sampling.period_s=1e-5", "--json", "m.json"]
    proc = subprocess.Popen(
        [sys.executable, "-c", _BUILDING, *args],
        cwd=tmp_path,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PBSM_NO_RESULT_CACHE": "1"},
    )
    for line in proc.stdout:
        if line == "building\n":
            break
    else:
        proc.wait()
        raise AssertionError(f"built no second slice (exit {proc.returncode}): {proc.stderr.read()}")
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate("go on\n")  # the slice waits for it: the interrupt was sent before
    assert proc.returncode in (130, -signal.SIGINT), err
    assert err.strip().splitlines()[-1] == "pbsm: interrupted" and "Traceback" not in err, err
    assert "built" not in out and list(tmp_path.iterdir()) == [], out
