"""The paper's experiments: references, metrics, the JSON record and the CLI."""

import json
import math

import numpy as np
import pytest
from conftest import assert_one_line_error, run_pbsm

from pbsm.faces import cli
from pbsm.physics import arm
from pbsm.scenarios import experiments, metrics, trajectories

REQUIRED = {
    "circle": {"rms_error_mm", "max_error_mm"},
    "step": {"overshoot_deg", "rise_time_s", "settling_time_s", "peak_joint_speed_rad_s"},
    "switch": {"peak_tip_accel_m_s2", "transition_time_s"},
    "push": {"peak_tip_speed_after_release_m_s", "overshoot_mm", "recovery_time_s"},
}
COMMON = {"max_abs_dp_bar", "pressure_saturation_fraction", "peak_tip_speed_m_s"}


def test_circle_reference(man, exp):
    ref = trajectories.circle(man.arm, exp.circle, 10.0, man.sampling.period_s)
    centre = np.array([exp.circle.centre_x_m, exp.circle.centre_y_m])
    assert np.allclose(np.hypot(*(ref.r_d - centre).T), 0.1)
    assert np.allclose(np.hypot(*ref.dr_d.T), 2 * math.pi * 0.1 / 10.0)
    assert np.all(ref.q_d[:, 1] < 0)
    fk = np.asarray(arm.forward_kinematics(man.arm).map(len(ref))(ref.q_d.T)).T
    assert np.allclose(fk, ref.r_d, atol=1e-12)
    jac = np.asarray(arm.jacobian(man.arm)(ref.q_d[100]))
    assert np.allclose(jac @ ref.dq_d[100], ref.dr_d[100])
    assert ref.t[-1] == pytest.approx(20.0 - man.sampling.period_s)


def test_switch_jumps_across_the_circle(man, exp):
    ref = trajectories.switch(man.arm, exp.circle, exp.switch, man.sampling.period_s)
    k = np.searchsorted(ref.t, exp.switch.switch_time_s)
    assert np.hypot(*(ref.r_d[k] - ref.r_d[k - 1])) == pytest.approx(0.2, abs=1e-3)


def test_step_reference(man, exp):
    ref = trajectories.step(man.arm, exp.step, man.sampling.period_s)
    q1 = np.degrees(ref.q_d[:, 0])
    assert set(np.round(q1, 9)) == {30.0, 70.0}
    assert np.all(np.degrees(ref.q_d[:, 1]) == pytest.approx(-80.0))
    assert ref.events == (1.0, 6.0)


def test_push_reference_is_seeded_and_stays_reachable(man, exp):
    a = trajectories.push(man.arm, exp.push, man.sampling.period_s, np.random.default_rng(1))
    b = trajectories.push(man.arm, exp.push, man.sampling.period_s, np.random.default_rng(1))
    assert np.array_equal(a.hand, b.hand) and len(a.events) == exp.push.n_pushes
    held = a.hand[:, 2] == exp.push.hand_stiffness_N_m
    dist = np.hypot(*(a.hand[held, :2] - a.r_d[held]).T)
    assert dist.max() <= exp.push.distance_max_m + 1e-12
    arm.inverse_kinematics(man.arm, a.hand[held, :2])  # every grip point is reachable


@pytest.mark.parametrize("experiment", experiments.EXPERIMENTS)
def test_every_experiment_has_its_metrics(experiment):
    rec = experiments.report(experiments.run(experiment, "method2"))
    assert set(rec) >= {"experiment", "controller", "seed", "model_error", "metrics"}
    assert set(rec["metrics"]) >= COMMON | REQUIRED[experiment]
    json.dumps(rec, allow_nan=False)


def test_metric_helpers_on_known_signals():
    t = np.linspace(0, 10, 10001)
    y = 1 - np.exp(-t)
    assert metrics.settling_time(t, y, 1.0, 0.02) == pytest.approx(-np.log(0.02), abs=2e-3)
    assert math.isinf(metrics.settling_time(t, t, 1.0, 0.02))
    assert metrics.first_time_within(t, y, 1.0, 0.5) == pytest.approx(np.log(2), abs=2e-3)

    class R:
        pass

    r = R()
    r.t, r.q = t, np.column_stack([0.5 + 0.4 * (1 - np.exp(-t) * np.cos(3 * t)), np.zeros_like(t)])
    r.dq = np.gradient(r.q, t, axis=0)
    m = metrics.step_metrics(r, 0.0, 10.0, 0.5, 0.9)
    t_peak = (np.pi - np.arctan(1 / 3)) / 3  # first maximum: tan(3t) = -1/3
    peak = -0.4 * np.exp(-t_peak) * np.cos(3 * t_peak)
    assert m["overshoot_deg"] == pytest.approx(math.degrees(peak), rel=1e-2)
    assert m["rise_time_s"] > 0 and m["settling_time_s"] > m["rise_time_s"]


@pytest.mark.parametrize(
    ("call", "needle"),
    [
        (lambda: experiments.run("spiral", "method1"), "experiment 'spiral' is not known"),
        (lambda: experiments.run("circle", "lqr"), "controller 'lqr' is not known"),
        (lambda: experiments.run("circle", "method1", seed=-1), "seed -1"),
        (lambda: experiments.run("circle", "method1", model_error=math.inf), "model error inf"),
        (lambda: experiments.run("circle", "method1", period_s=0.0), "period 0.0"),
        (lambda: experiments.run("push", "method1", period_s=5.0), "applies to the circle experiment only"),
    ],
)
def test_bad_experiment_arguments(call, needle):
    with pytest.raises(ValueError, match=needle):
        call()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["run", "spiral", "--controller", "method1"], "invalid choice: 'spiral'"),
        (["run", "circle"], "required: --controller"),
        (["run", "circle", "--controller", "lqr"], "controller 'lqr' is not known"),
        (["run", "circle", "--controller", "method1", "--period", "fast"], "period 'fast' is not a number"),
        (["run", "circle", "--controller", "method1", "--period", "-5"], "period '-5' is not allowed"),
        (["run", "circle", "--controller", "method1", "--seed", "1.5"], "seed '1.5' is not an integer"),
        (["run", "circle", "--controller", "method1", "--model-error", "nan"], "model error 'nan' is not allowed"),
        (["run", "step", "--controller", "method1", "--period", "5"], "applies to the circle experiment only"),
    ],
)
def test_cli_run_refuses_bad_input(args, needle):
    assert_one_line_error(run_pbsm(*args), needle)


def test_cli_run_writes_json_and_keeps_existing_files(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert cli.main(["run", "step", "--controller", "method2", "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    assert rec["experiment"] == "step" and rec["controller"] == "method2" and rec["model_error"] == 1.0
    assert "overshoot_deg" in capsys.readouterr().out
    out.write_text("mine")
    assert cli.main(["run", "step", "--controller", "method2", "--json", str(out)]) == 2
    assert out.read_text() == "mine"
    assert cli.main(["run", "step", "--controller", "method2", "--json", str(out), "--force"]) == 0


def test_cli_reproduce_refuses_a_foreign_folder(tmp_path):
    (tmp_path / "thesis.tex").write_text("mine")
    assert cli.main(["reproduce", "--out", str(tmp_path)]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["thesis.tex"]


def test_a_runs_metrics_measure_it_against_the_settings_it_was_run_with():
    """pbsm.report(pbsm.run(...)) with overrides: the step to 60 deg is measured as a step to 60 deg (the
    defaults' 70 deg is never reached, so measured against them its rise time would be None)."""
    import pbsm
    from pbsm import params

    res = pbsm.run("step", "method2", overrides={"step.q1_high_deg": 60.0})
    assert res.settings.step.q1_high_deg == 60.0
    own = pbsm.report(res)["metrics"]
    given = experiments.report(res, params.apply_overrides({"step.q1_high_deg": 60.0}).exp)["metrics"]
    default = experiments.report(res, params.load_experiments())["metrics"]
    assert own == given and own["rise_time_s"] is not None
    assert default["rise_time_s"] is None
