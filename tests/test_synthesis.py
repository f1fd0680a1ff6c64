"""Gain synthesis (pbsm tune): the search space, the evaluation of candidates, CMA-ES with its log, resuming
after a kill, the tuned file, a plug-in on a user's arm, and the command's bad input."""

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from pbsm import params
from pbsm.control import controllers
from pbsm.control.controllers import Controller, ControllerOutput
from pbsm.faces.cli import main
from pbsm.scenarios import ensembles
from pbsm.synthesis import evaluation, space, tune


@pytest.fixture(scope="module")
def tun():
    return params.load_tuning()


def _space(name, ctl, tun, chosen=None):
    return space.search_space(controllers.get_controller(name), ctl, tun, 0.001, chosen)


def test_the_paper_controllers_declare_their_bounds_from_the_tuning_file(ctl, tun):
    for name, table in tune.TABLES.items():
        sp = _space(name, ctl, tun)
        assert dict(zip(sp.names, zip(sp.low, sp.high, strict=True), strict=True)) == tun.bounds(table)
        assert all(lo <= x <= hi for x, lo, hi in zip(sp.start, sp.low, sp.high, strict=True))
    sp = _space("method2", ctl, tun)
    assert sp.names == ("kp", "ki", "kd", "lambda_s", "limit") and sp.start == (2.0, 2.0, 0.1, 0.4, 0.2)
    assert _space("pid-joint", ctl, tun).names == ("kp", "ki", "kd")


def test_the_unit_cube_maps_the_bounds_on_a_log_scale(ctl, tun):
    sp = _space("method2", ctl, tun, {"kp": (0.2, 20.0), "ki": None})
    u = sp.to_unit([2.0, 2.0])
    assert u[0] == pytest.approx(0.5)  # 2 is the geometric middle of 0.2 and 20
    assert sp.from_unit(u) == pytest.approx({"kp": 2.0, "ki": 2.0})
    assert sp.from_unit([0.0, 1.0]) == {"kp": 0.2, "ki": 20.0}
    vec = sp.vector({"kp": 3.0, "ki": 1.0})
    assert vec.tolist() == [3.0, 1.0, 0.1, 0.4, 0.2, 0.001]


@pytest.mark.parametrize(
    "chosen, needle",
    [
        ({"lambda": None}, "'lambda' of method2 is not declared tunable"),
        ({"kp": (5.0, 1.0)}, "finite LOW < HIGH"),
        ({"kp": (3.0, 9.0)}, "exclude its start value 2.0"),
        ({"kp": (0.0, 9.0)}, "a log-scaled gain needs LOW > 0"),
        ({"T_s": None}, "not declared tunable"),
    ],
)
def test_bad_bounds_are_one_line_errors(ctl, tun, chosen, needle):
    with pytest.raises(ValueError, match=needle.replace("(", r"\(")):
        _space("method2", ctl, tun, chosen)


def test_a_plug_in_declares_its_bounds_and_they_are_checked():
    def pd(io):
        return ControllerOutput(
            dp=io.model.gravity_delta_p(io.q) + io.param("kp") * (io.q_d - io.q), state_next=io.state
        )

    with pytest.raises(ValueError, match="tunable parameter 'kd' is not declared"):
        Controller("x-pd", pd, state_size=0, param_names=("kp",), defaults=(1.0,), tunable={"kd": (0.1, 1.0)})
    with pytest.raises(ValueError, match="must be finite, low < high"):
        Controller("x-pd", pd, state_size=0, param_names=("kp",), defaults=(1.0,), tunable={"kp": (2.0, 1.0)})
    c = Controller("x-pd", pd, state_size=0, param_names=("kp",), defaults=(1.0,), tunable={"kp": (0.1, 10.0)})
    assert c.tunable_bounds() == {"kp": (0.1, 10.0)}


def test_table_one_on_the_nominal_arm_is_measured_as_the_experiments_measure_it(man, ctl, exp, tun):
    """The evaluation's values are the experiments' own metrics: Table I's method 2 on the nominal arm."""
    from pbsm.scenarios import experiments

    sp = _space("method2", ctl, tun)
    (rec,) = evaluation.evaluate(
        evaluation.nominal_ensemble(man, ctl, exp),
        tun,
        controllers.get_controller("method2"),
        sp,
        [dict(zip(sp.names, sp.start, strict=True))],
    )
    slow = experiments.report(experiments.run("circle", "method2", man=man, ctl=ctl, exp=exp), exp)["metrics"]
    push = experiments.report(experiments.run("push", "method2", man=man, ctl=ctl, exp=exp), exp)["metrics"]
    v = rec["values"]
    assert v["circle_slow_rms_mm"] == pytest.approx(slow["rms_error_mm"], rel=1e-9)
    assert v["peak_speed_push_m_s"] == pytest.approx(push["peak_tip_speed_after_release_m_s"], rel=1e-9)
    assert v["ripple_push"] == pytest.approx(push["tip_speed_ripple_fraction"], rel=1e-9)
    # the push's recovery rings (ripple 0.29 against the claims' 0.1) and is faster than e0 / lambda allows
    assert rec["constraints"]["ripple_push"] > 0 and rec["constraints"]["speed_push"] > 0
    assert not rec["feasible"] and rec["violation"] > 0
    assert 0.1 < v["min_damping"] < 0.25  # the linear zone at the experiments' poses, all poles


def test_a_fault_reference_runs_over_each_arms_own_healthy_inputs(man, exp):
    from pbsm.scenarios import experiments
    from pbsm.scenarios.simulate import FAULT

    ref = experiments.reference("fault", man, exp, fault="restart")
    _, arms = ensembles.draw_arms(man, 2, 0)
    rows = ensembles.fault_rows(ref, man, arms[1])
    on = FAULT.offset("controller_on")
    assert np.array_equal(rows[:, on], ref.fault[:, on])  # the fault itself
    assert np.all(rows[:, FAULT.offset("supply_max")] == arms[1].pneumatics.max_pressure_bar)  # the arm's supply


_SCRIPT = textwrap.dedent(
    """
    import json, os, signal, sys
    from pbsm import params
    from pbsm.control.controllers import get_controller
    from pbsm.synthesis import evaluation, space, tune
    man, ctl, exp, tun = (params.load_manipulator(), params.load_controllers(), params.load_experiments(),
                          params.load_tuning())
    ctrl = get_controller("method2")
    sp = space.search_space(ctrl, ctl, tun, man.sampling.period_s, {"kp": None, "lambda_s": None})
    ens = evaluation.draw_ensemble(man, ctl, exp, 1, 0)
    log, kill_after = sys.argv[1], int(sys.argv[2])
    resume = os.path.exists(log)

    def progress(n):
        if kill_after and n >= kill_after:
            os.kill(os.getpid(), signal.SIGKILL)  # as a kill from outside: no handler, no flush

    r = tune.tune(ctrl, sp, ens, tun, 12, 3, log=log, resume=resume, progress=progress)
    print(json.dumps({"best": r.best["params"], "i": r.best["i"], "replayed": r.replayed,
                      "history": [h["x"] for h in r.history]}))
    """
)


def _tune_process(log, kill_after=0):
    return subprocess.run([sys.executable, "-c", _SCRIPT, str(log), str(kill_after)], capture_output=True, text=True)


def test_resuming_after_sigkill_reaches_the_result_of_an_uninterrupted_run(tmp_path):
    whole = _tune_process(tmp_path / "whole.log")
    assert whole.returncode == 0, whole.stderr
    killed = _tune_process(tmp_path / "cut.log", kill_after=6)  # killed once its first generation is logged
    assert killed.returncode == -9
    head, entries = tune.read_log(tmp_path / "cut.log")
    assert head["budget"] == 12 and len(entries) == 6
    resumed = _tune_process(tmp_path / "cut.log")
    assert resumed.returncode == 0, resumed.stderr
    a, b = json.loads(whole.stdout), json.loads(resumed.stdout)
    assert b["replayed"] == 6 and a["replayed"] == 0
    assert a["history"] == b["history"] and a["best"] == b["best"] and a["i"] == b["i"]
    assert tune.read_log(tmp_path / "cut.log")[1] == tune.read_log(tmp_path / "whole.log")[1]


def test_a_log_of_another_tuning_is_refused(tmp_path, man, ctl, exp, tun):
    log = tmp_path / "t.log"
    log.write_text(json.dumps({"format": tune.LOG_FORMAT, "controller": "method1"}) + "\n")
    ctrl = controllers.get_controller("method2")
    sp = _space("method2", ctl, tun, {"kp": None, "ki": None})
    ens = evaluation.draw_ensemble(man, ctl, exp, 1, 0)
    with pytest.raises(ValueError, match="its tuning differs from this one in"):
        tune.tune(ctrl, sp, ens, tun, 6, 0, log=log, resume=True)
    log.write_text("not a log\n")
    with pytest.raises(ValueError, match="not a log of pbsm tune"):
        tune.tune(ctrl, sp, ens, tun, 6, 0, log=log, resume=True)
    with pytest.raises(FileExistsError, match="resume it"):
        tune.tune(ctrl, sp, ens, tun, 6, 0, log=log)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--controller", "nope"], "controller 'nope' is not known"),
        (["--controller", "method2", "--param", "kq"], "'kq' of method2 is not declared tunable"),
        (["--controller", "method2", "--param", "kp=8:1"], "finite LOW < HIGH"),
        (["--controller", "method2", "--param", "kp=3:9", "--param", "ki"], "exclude its start value"),
        (["--controller", "method2", "--param", "kp=x"], "NAME=LOW:HIGH"),
        (["--controller", "method2", "--param", "kp", "--param", "kp"], "given twice"),
        (["--controller", "method2", "--param", "kp"], "CMA-ES needs two or more"),
        (["--controller", "method2", "--budget", "0"], "budget '0' is not allowed"),
        (["--controller", "method2", "--plants", "0"], "plants '0' is not allowed"),
        (["--controller", "method2", "--resume", "/nonexistent.log"], "no such log"),
    ],
)
def test_bad_tune_arguments_exit_2_with_one_line(args, needle, capsys):
    try:
        status = main(["tune", *args])
    except SystemExit as stop:  # argparse's own refusals
        status = stop.code
    assert status == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_a_plug_in_is_tuned_on_a_users_heavier_arm_and_an_infeasible_tuning_exits_3(tmp_path, capsys):
    """The same command for a user's partial --model file and a plug-in of a few lines; with a damping
    no loop can have, exit 3 naming the least violation, the log written and no tuned file."""

    def pd(io):
        kp, kd = io.param("kp"), io.param("kd")
        dp = io.model.gravity_delta_p(io.q) + kp * (io.q_d - io.q) + kd * (io.dq_d - io.dq)
        return ControllerOutput(dp=dp, state_next=io.state)

    ctrl = Controller(
        "tune-pd",
        pd,
        state_size=0,
        param_names=("kp", "kd"),
        defaults=(2.0, 0.1),
        tunable={"kp": (0.5, 8), "kd": (0.02, 0.5)},
    )
    controllers.register(ctrl)
    try:
        heavy = tmp_path / "heavy.toml"
        heavy.write_text("[arm.link2]\nmass_kg = 0.5\n")
        out, report = tmp_path / "pd.toml", tmp_path / "pd.json"
        common = ["tune", "--controller", "tune-pd", "--model", str(heavy), "--plants", "1", "--budget", "6"]
        assert main([*common, "--out", str(out), "--json", str(report)]) in (0, 3)
        text = capsys.readouterr().out
        assert "tune-pd: 6 candidates on 1 arms" in text and "optimiser's share" in text
        doc = json.loads(report.read_text())
        assert doc["best"]["record"]["values"]["min_damping_at"].startswith("not checked")  # no law of the paper
        assert set(doc["comparison"]) == {"nominal", "tuning", "held_out"}
        strict = tmp_path / "strict.toml"
        strict.write_text("[constraints]\nsaturation_max_fraction = 0.0\nrecovery_time_constant_s = 100.0\n")
        out2 = tmp_path / "never.toml"
        assert main([*common, "--tuning", str(strict), "--out", str(out2)]) == 3
        err = capsys.readouterr().err
        assert "no candidate met every constraint; the least violation found is" in err
        assert not out2.exists() and len(tune.read_log(tmp_path / "never.toml.log")[1]) == 6
    finally:
        controllers.unregister("tune-pd")


def test_the_tuned_file_is_a_partial_controllers_file_that_run_accepts(tmp_path, man, ctl, exp, tun):
    sp = _space("method2", ctl, tun, {"kp": None, "ki": None})
    history = [
        {"i": 0, "params": {"kp": 2.5, "ki": 1.5}, "record": {"feasible": True, "objective": 3.0, "violation": 0.0}}
    ]
    result = tune.TuneResult(sp, {}, history, best=history[0])
    path = tmp_path / "tuned.toml"
    path.write_text(tune.tuned_toml(result, ctl, "a test"))
    loaded = params.load_controllers(path)
    assert (loaded.method2.kp, loaded.method2.ki, loaded.method2.kd) == (2.5, 1.5, 0.1)
    rows = {r["key"]: r for r in params.provenance_table(loaded)}
    assert rows["method2.kp"]["source"] == "tuned" and rows["method2.kp"]["unit"] == "bar/rad"
    assert rows["method2.kd"]["source"] == "paper"
    js = tmp_path / "run.json"
    assert main(["run", "step", "--controller", "method2", "--controllers", str(path), "--json", str(js)]) == 0
    assert json.loads(js.read_text())["metrics"]["rise_time_s"] is not None
