"""System identification: a synthetic log's estimates recovered inside their intervals, what a log does not
identify said so, the identified file loaded with --model, and every bad input refused in one line."""

import dataclasses
import json
import math

import numpy as np
import pytest
from conftest import assert_one_line_error, run_pbsm

import pbsm
from pbsm.identification import fit, logs, problem
from pbsm.params import load_identification, load_manipulator
from pbsm.scenarios.simulate import quantize

FITTED = ("arm.link1.mass_kg", "arm.link2.mass_kg", "muscles_joint1.lever_m", "pneumatics.time_constant_s")
START = {"arm.link1.mass_kg": 1.2, "arm.link2.mass_kg": 0.3, "muscles_joint1.lever_m": 0.033}
SECONDS = 2.0


@pytest.fixture(scope="module")
def man():
    return load_manipulator()


@pytest.fixture(scope="module")
def log(man, tmp_path_factory):
    """2 s of method 2's circle on the nominal arm (no model error, so the plant is the nominal one), read
    as an encoder would have read it, as a CSV log."""
    res = pbsm.run("circle", "method2", model_error=0.0, man=man)
    folder = tmp_path_factory.mktemp("ident")
    full = logs.read_log(res.to_netcdf(folder / "circle.nc"))
    k = int(round(SECONDS / man.sampling.period_s))
    cut = dataclasses.replace(full, t=full.t[:k], q=quantize(man, full.q[:k]), p_ref=full.p_ref[:k], p=None, f_tip=None)
    return logs.read_log(logs.write_csv(cut, folder / "circle.csv"))


@pytest.fixture(scope="module")
def result(man, log):
    return fit.identify(log, man, FITTED, START)


def test_a_fit_from_a_start_20_percent_off_recovers_the_arm_inside_its_intervals(man, result):
    assert result.status == "Objective_Settled"
    nominal = {e.key: e.value for e in problem.fittable(man)}
    for key in FITTED:
        lo, hi = result.intervals_data[key]
        assert lo <= nominal[key] <= hi, (key, nominal[key], (lo, hi))
        assert lo <= result.values[key] <= hi
        # the log alone pins each well inside its prior range
        span = problem.fittable(man)[[e.key for e in problem.fittable(man)].index(key)]
        assert hi - lo < 0.2 * (span.hi - span.lo), key
        # the held estimates' ranges only widen an interval
        clo, chi = result.intervals[key]
        assert clo <= lo and chi >= hi
    # the rounding of the encoder alone: 1/sqrt(12) = 0.289 counts
    assert result.residual_counts == pytest.approx(1 / math.sqrt(12), rel=0.1)
    assert result.rank == len(FITTED)


def test_the_correlation_of_link_1_mass_and_lever_is_reported(result):
    # the same torque about joint 1 comes from a heavier link or a shorter lever: the circle barely tells them apart
    pairs = {(a, b) for a, b, _ in result.cannot_separate}
    assert ("arm.link1.mass_kg", "muscles_joint1.lever_m") in pairs
    c = result.correlation
    assert np.allclose(c, c.T) and np.allclose(np.diag(c), 1.0)


def test_a_log_identifies_what_it_excites_and_not_the_end_stops_it_never_touches(man, log):
    sel = fit.identifiable(log, man)
    assert "muscles_joint1.lever_m" in sel.identified
    for key in ("arm.joint1.stop_stiffness_N_m_rad1_5", "arm.joint2.stop_damping_s_rad", "pneumatics.max_pressure_bar"):
        assert key not in sel.identified
        assert sel.shrinkage[key] == pytest.approx(1.0, abs=1e-3)
    assert all(0.0 <= v <= 1.0 + 1e-9 for v in sel.shrinkage.values())


def test_the_identified_file_is_a_partial_manipulator_file_with_provenance_identified(man, result, tmp_path):
    path = tmp_path / "arm.toml"
    path.write_text(fit.identified_toml(result))
    loaded = load_manipulator(path)
    rows = {r["key"]: r for r in pbsm.params.provenance_table(loaded)}
    for key in FITTED:
        assert rows[key]["source"] == "identified"
        assert rows[key]["value"] == result.values[key]
        assert result.log_sha256[:12] in rows[key]["note"]
    # what was not fitted stays the default file's
    assert loaded.arm.link1.com_m == man.arm.link1.com_m


def test_the_estimate_coordinates_round_trip(man):
    for e in problem.fittable(man):
        u = e.to_unit(e.value)
        assert 0.0 <= u <= 1.0
        assert float(e.from_unit(u)) == pytest.approx(e.value, rel=1e-12, abs=1e-15)
        h = 1e-7
        slope = (float(e.from_unit(u + h)) - float(e.from_unit(u - h))) / (2 * h)
        assert float(e.slope(u)) == pytest.approx(slope, rel=1e-5)


def test_pbsm_identify_writes_the_file_and_json_and_the_file_runs(log, tmp_path):
    out, js = tmp_path / "arm.toml", tmp_path / "fit.json"
    args = ["identify", str(log.source), "--params", *FITTED[:2], "--out", str(out), "--json", str(js)]
    proc = run_pbsm(*args)
    assert proc.returncode == 0, proc.stderr
    assert "iteration 0, objective" in proc.stderr
    doc = json.loads(js.read_text())
    assert doc["keys"] == list(FITTED[:2]) and doc["log"]["sha256"] == log.sha256
    assert doc["provenance"]["command"][:2] == ["pbsm", "identify"]
    again = run_pbsm(*args)  # nothing a user wrote is overwritten without --force
    assert_one_line_error(again, str(out))
    ran = run_pbsm("run", "step", "--controller", "pid-joint", "--model", str(out))
    assert ran.returncode == 0, ran.stderr


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--params", "arm.link1.length_m"], "is not an estimate"),
        (["--params", "muscles_joint1.n_series"], "cannot be fitted"),
        (["--params", "arm.link1.mass_kg", "--start", "arm.link1.mass_kg=5"], "outside its range"),
        (["--params", "arm.link1.mass_kg", "--start", "arm.link2.mass_kg=0.4"], "which is not fitted"),
    ],
)
def test_bad_parameters_are_refused_in_one_line(log, args, needle):
    assert_one_line_error(run_pbsm("identify", str(log.source), *args), needle)


def test_a_log_of_another_layout_is_refused(log, tmp_path):
    flipped = dataclasses.replace(log, q=log.q * np.array([1.0, -1.0]))  # the elbow bent the other way
    path = logs.write_csv(flipped, tmp_path / "flipped.csv")
    assert_one_line_error(run_pbsm("identify", str(path), "--params", "arm.link1.mass_kg"), "another arm layout")


def test_ipopt_at_its_iteration_limit_exits_3_and_keeps_its_log(log, tmp_path):
    settings = tmp_path / "ident.toml"
    settings.write_text("[fit]\nmax_iterations = 1\n")
    out = tmp_path / "arm.toml"
    proc = run_pbsm(
        "identify", str(log.source), "--params", "arm.link1.mass_kg", "--start", "arm.link1.mass_kg=1.25",
        "--identification", str(settings), "--out", str(out),
    )  # fmt: skip
    assert proc.returncode == 3, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert "Maximum_Iterations_Exceeded" in last and "log of iterations" in last
    assert not out.exists()
    assert out.with_suffix(".ipopt.log").is_file()


def test_the_settings_file_is_validated(tmp_path):
    bad = tmp_path / "ident.toml"
    bad.write_text("[fit]\nshooting_interval_s = -1\n")
    with pytest.raises(ValueError, match="shooting_interval_s"):
        load_identification(bad)


def test_the_correlation_time_is_one_for_independent_readings_and_the_run_length_for_repeated_ones():
    rng = np.random.default_rng(1)
    assert fit.correlation_time(rng.standard_normal(20000)) == pytest.approx(1.0, abs=0.15)
    # an encoder read ten times a count: each error repeated ten times
    assert fit.correlation_time(np.repeat(rng.standard_normal(2000), 10)) == pytest.approx(10.0, rel=0.25)
    assert fit.correlation_time(np.zeros(100)) == 1.0


def test_the_fit_records_its_residuals_correlation_time(result):
    assert 1.0 <= result.correlation_time < 20.0


@pytest.fixture(scope="module")
def short_design(tmp_path_factory):
    path = tmp_path_factory.mktemp("design") / "ident.toml"
    path.write_text("[design]\nduration_s = 2.0\ncandidates = 2\n")
    return load_identification(path)


def test_the_design_stays_inside_the_stops_and_the_tip_speed_limit_and_runs(man, short_design, tmp_path):
    from pbsm.identification import design

    keys = ("arm.link2.mass_kg", "pneumatics.time_constant_s")
    d = design.design(man, keys, settings=short_design, seed=3)
    s = short_design.design
    lo1, hi1 = (math.radians(v) for v in (5.0 + s.stop_margin_deg, 90.0 - s.stop_margin_deg))  # joint 1's narrowest
    assert lo1 <= d.q_d[:, 0].min() and d.q_d[:, 0].max() <= hi1
    assert d.peak_tip_speed_m_s <= s.tip_speed_max_m_s
    assert d.saturation <= s.saturation_max_fraction
    assert d.criterion == max(c for c in d.candidates if c is not None)
    path = design.write_path(d, tmp_path / "exc.csv", man.sampling.period_s)
    ref = pbsm.scenarios.trajectories.read_joint_path(path, man)
    assert np.allclose(ref.q_d, d.q_d, atol=1e-9)
    # the same seed, the same design; and the run of the file through the CLI
    assert np.array_equal(design.design(man, keys, settings=short_design, seed=3).q_d, d.q_d)
    proc = run_pbsm("run", "reference", "--reference", str(path), "--controller", "pid-joint", "--model-error", "0")
    assert proc.returncode == 0, proc.stderr


def test_a_designed_excitation_informs_more_than_holding_still(man, short_design, log):
    from pbsm.identification import design

    keys = ("arm.link2.mass_kg", "muscles_joint2.lever_m")
    d = design.design(man, keys, settings=short_design)
    held = dataclasses.replace(
        log, q=np.repeat(log.q[:1], len(log.q), axis=0), p_ref=np.repeat(log.p_ref[:1], len(log.q), axis=0)
    )
    assert d.criterion > fit.information(held, man, keys) + 5.0


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("t [s], q1 [deg]\n0, 1\n", "the header must have"),
        ("t [s], q1 [deg], q2 [m]\n0, 1, 2\n", "column 3"),
        ("t [s], q1 [deg], q2 [deg]\n0, 50, -80\n0.001, 50, nan\n0.002, 50, -80\n", "row 2"),
        ("t [s], q1 [deg], q2 [deg]\n0, 50, -80\n0.002, 50, -80\n0.003, 50, -80\n", "row 2"),
    ],
)
def test_a_bad_joint_path_file_is_refused_in_one_line(tmp_path, text, needle):
    path = tmp_path / "path.csv"
    path.write_text(text)
    proc = run_pbsm("run", "reference", "--reference", str(path), "--controller", "pid-joint")
    assert_one_line_error(proc, needle)


def test_design_and_reference_arguments_are_checked(log, tmp_path):
    assert_one_line_error(run_pbsm("run", "reference", "--controller", "pid-joint"), "--reference FILE")
    assert_one_line_error(run_pbsm("identify", "--design", "--out", str(tmp_path / "x.csv")), "--params")
    assert_one_line_error(run_pbsm("identify"), "needs a LOG")


def test_coverage_over_drawn_arms_of_a_designed_excitation(man, short_design):
    """Arms whose fitted estimates are drawn from their ranges (the others at the file's values) play the
    real arm; the excitation designed on the model is run on each with the encoder's rounding, the
    regulators and the hysteresis; the fit starts at the model's values.  The count of intervals that
    hold the drawn value must reach the 5 % quantile of Binomial(n, level): calibrated intervals fail
    this one time in twenty at most."""
    from scipy.stats import binom

    from pbsm.identification import design
    from pbsm.scenarios import ensembles

    keys = ("arm.link2.mass_kg", "muscles_joint1.lever_m", "pneumatics.time_constant_s")
    d = design.design(man, keys, settings=short_design, seed=0)
    theta, arms = ensembles.draw_arms(man, 3, seed=11, keys=keys)
    inside, total = 0, 0
    for row, arm in zip(theta, arms, strict=True):
        log, _ = design.simulated_log(arm, d.q_d)
        res = fit.identify(log, man, keys)
        for key, truth in zip(keys, row, strict=True):
            lo, hi = res.intervals_data[key]
            inside += lo <= truth <= hi
            total += 1
    level = load_identification().fit.interval_level
    assert inside >= binom.ppf(0.05, total, level), (inside, total)


def test_a_fit_estimated_longer_than_its_limit_says_so_before_it_starts(log, tmp_path):
    settings = tmp_path / "ident.toml"
    settings.write_text("[fit]\nmax_minutes = 1e-6\nmax_iterations = 1\n")  # any fit is longer; stop after one
    proc = run_pbsm(
        "identify", str(log.source), "--params", "arm.link1.mass_kg", "--identification", str(settings),
        "--out", str(tmp_path / "arm.toml"),
    )  # fmt: skip
    lines = proc.stderr.splitlines()
    warned = next(i for i, ln in enumerate(lines) if ln.startswith("pbsm: estimated wall time of the fit"))
    first = next(i for i, ln in enumerate(lines) if "iteration 0," in ln)
    assert warned < first


@pytest.mark.parametrize(
    "command",
    [
        ("claims",),
        ("tune", "--controller", "pid-joint", "--plants", "1", "--budget", "2", "--held-out", "1"),
    ],
    ids=["claims", "tune"],
)
def test_claims_and_tune_take_an_identified_model(result, tmp_path, command):
    path = tmp_path / "arm.toml"
    path.write_text(fit.identified_toml(result))
    proc = run_pbsm(*command, "--model", str(path))
    # tune's exit 3 is its own verdict (no candidate of a budget of 2 meets every constraint), not a refusal
    assert proc.returncode in ((0,) if command[0] == "claims" else (0, 3)), proc.stderr
    assert "error" not in proc.stderr
