"""Ensembles of arms: the parametric closed loop, the design of the draws, the statistics, the CLI."""

import itertools
import math

import numpy as np
import pytest
from conftest import assert_one_line_error, run_pbsm
from scipy.stats import qmc

from pbsm import parametric, params
from pbsm.control.controllers import get_controller
from pbsm.faces import report
from pbsm.scenarios import claims, ensembles, experiments, simulate


@pytest.fixture(scope="module")
def keys(man):
    return ensembles.plant_parameters(man)


def _job(arm, man, theta, ctl, ctrl):
    gains = np.asarray(ctrl.parameters(ctl, man.sampling.period_s, None, 1.0), dtype=float)
    mu = np.asarray(ctl.model_error.vector(1.0), dtype=float)
    return ensembles.Job(arm, man, np.asarray(theta, dtype=float), gains, mu, {"experiment": "step"})


def _nominal_theta(man, keys):
    rows = {r["key"]: r["nominal"] for r in params.estimates(man)}
    return np.array([rows[k] for k in keys], dtype=float)


def test_plant_parameters_leave_out_what_cannot_be_a_symbol(man, keys):
    assert not set(keys) & set(parametric.FIXED)
    assert "muscles_joint1.hysteresis_fraction" in keys and "arm.link2.mass_kg" in keys
    with pytest.raises(ValueError, match="cannot be a symbol"):
        simulate.closed_loop_step(
            man, params.load_controllers(), get_controller("method2"), plant_params=("sampling.period_s",)
        )


def test_the_parametric_loop_at_the_nominal_theta_is_the_constant_folded_one(man, ctl, exp, keys):
    ctrl = get_controller("method2")
    ref = experiments.reference("step", man, exp).head(1500)
    job = _job(0, man, _nominal_theta(man, keys), ctl, ctrl)
    par = ensembles.run_jobs(man, ctl, ctrl, ref, [job], keys, width=1, threads=1)[0]
    nom = simulate.simulate(man, ctl, ctrl, ref, job.gains, job.mu)
    assert np.max(np.abs(par.r - nom.r)) < 1e-9
    assert np.max(np.abs(par.p - nom.p)) < 1e-9


def test_two_arms_from_different_ranges_differ_through_one_compiled_function(man, ctl, exp, keys):
    ctrl = get_controller("method1")
    ref = experiments.reference("step", man, exp).head(2500)
    low = {"muscles_joint1.hysteresis_fraction": 0.0, "arm.link1.mass_kg": 0.7, "muscles_joint1.lever_m": 0.022}
    high = {"muscles_joint1.hysteresis_fraction": 0.03, "arm.link1.mass_kg": 1.3, "muscles_joint1.lever_m": 0.038}
    arms = [params.with_values(man, v) for v in (low, high)]
    jobs = [_job(i, a, _nominal_theta(a, keys), ctl, ctrl) for i, a in enumerate(arms)]
    before = len(ensembles._RUNNERS) + len(simulate._COMPILED)
    out = ensembles.run_jobs(man, ctl, ctrl, ref, jobs, keys, width=2, threads=1)
    assert len(ensembles._RUNNERS) + len(simulate._COMPILED) <= before + 1  # one compiled function ran both arms
    assert np.max(np.abs(out[0].q - out[1].q)) > math.radians(0.5)
    for arm, res, job in zip(arms, out, jobs, strict=True):  # each is its own constant-folded build
        own = simulate.simulate(arm, ctl, ctrl, ref, job.gains, job.mu)
        assert np.max(np.abs(res.r - own.r)) < 1e-9


def test_the_whole_run_loop_on_threads_is_the_mapped_chunk_bit_for_bit(man, ctl, exp, keys, monkeypatch):
    """A block's runs, each one call of the compiled loop over the whole run on two threads, are those
    of the parametric chunk mapped over the block (what the virtual machine runs, here compiled)."""
    ctrl = get_controller("method2")
    ref = experiments.reference("circle", man, exp).head(2300)  # not whole chunks
    theta, arms = ensembles.draw_arms(man, 3, seed=5)
    jobs = [_job(i, a, theta[i], ctl, ctrl) for i, a in enumerate(arms)]
    whole = ensembles.run_jobs(man, ctl, ctrl, ref, jobs, keys, width=3, threads=2)
    assert isinstance(ensembles._runner(man, ctl, ctrl, keys, 3, 2), simulate.ChunkRunner)
    real = simulate.chunk_runner
    monkeypatch.setattr(ensembles, "chunk_runner", lambda *a: simulate.ChunkRunner(real(*a).fn))  # no whole-run entry
    mapped = ensembles.run_jobs(man, ctl, ctrl, ref, jobs, keys, width=2, threads=1)
    assert not isinstance(ensembles._runner(man, ctl, ctrl, keys, 2, 1), simulate.ChunkRunner)
    for a, b in zip(whole, mapped, strict=True):
        assert np.array_equal(a.outputs, b.outputs) and np.array_equal(a.q, b.q) and np.array_equal(a.p, b.p)
        assert a.meta == b.meta


def test_a_run_that_goes_non_finite_is_an_error_naming_its_arm(man, ctl, exp, keys):
    ctrl = get_controller("method2")
    ref = experiments.reference("step", man, exp).head(1000)
    theta = _nominal_theta(man, keys)
    theta[keys.index("arm.link2.mass_kg")] = np.nan
    with pytest.raises(simulate.DivergenceError) as err:  # pbsm's exit 3
        ensembles.run_jobs(man, ctl, ctrl, ref, [_job(7, man, theta, ctl, ctrl)], keys, width=1, threads=1)
    text = str(err.value)  # in words, not a Python dict
    assert text.startswith("the simulation diverged: arm 7 of the ensemble went non-finite with method2 in step")
    assert "{" not in text and "\n" not in text


def test_the_design_is_space_filling_deterministic_and_extends(man, keys):
    d = len(keys)
    u = ensembles.unit_design(64, d, 3)
    assert np.array_equal(u, ensembles.unit_design(64, d, 3))
    assert np.array_equal(ensembles.unit_design(8, d, 3), u[:8])  # arm i does not depend on N
    assert not np.array_equal(u, ensembles.unit_design(64, d, 4))
    # a scrambled Sobol set of 64 points puts one point in each 1/64 of every axis
    for j in range(d):
        assert np.array_equal(np.sort(np.floor(u[:, j] * 64)), np.arange(64))
    # and covers every plane of two estimates far more evenly than independent draws
    iid = np.random.default_rng(0).random((64, d))
    pairs = list(itertools.combinations(range(d), 2))
    assert np.mean([qmc.discrepancy(u[:, list(p)]) for p in pairs]) < 0.2 * np.mean(
        [qmc.discrepancy(iid[:, list(p)]) for p in pairs]
    )
    theta, arms = ensembles.draw_arms(man, 16, 3, keys)
    assert np.array_equal(ensembles.draw_arms(man, 4, 3, keys)[0], theta[:4])
    rows = {r["key"]: r for r in params.estimates(man)}
    for j, k in enumerate(keys):
        lo, hi = rows[k]["range"]
        assert np.all((theta[:, j] >= lo) & (theta[:, j] <= hi))
    assert arms[5].arm.link2.mass_kg == theta[5, keys.index("arm.link2.mass_kg")]
    # a log-uniform estimate is uniform in its logarithm
    k = keys.index("pneumatics.flow_limit_l_min")
    lo, hi = rows["pneumatics.flow_limit_l_min"]["range"]
    np.testing.assert_allclose(np.log(theta[:, k] / lo) / math.log(hi / lo), ensembles.unit_design(16, d, 3)[:, k])


def test_wilson_interval():
    lo, hi = ensembles.wilson_interval(5, 10)
    assert lo == pytest.approx(0.2366, abs=1e-4) and hi == pytest.approx(0.7634, abs=1e-4)
    assert ensembles.wilson_interval(0, 64)[0] == 0.0 and ensembles.wilson_interval(0, 64)[1] == pytest.approx(
        1.959964**2 / (64 + 1.959964**2), abs=1e-6
    )
    with pytest.raises(ValueError, match="not allowed"):
        ensembles.wilson_interval(3, 0)


def test_drivers_find_the_parameter_a_metric_depends_on():
    u = ensembles.unit_design(64, 5, 0)
    y = np.sin(2 * u[:, 3]) + 0.05 * u[:, 0]
    top = ensembles.drivers(u, {"m": y}, ["a", "b", "c", "d", "e"])
    assert top[0]["parameter"] == "d" and top[0]["index"] > 0.5 and top[0]["metric"] == "m"
    assert ensembles.drivers(u[:8], {"m": y[:8]}, list("abcde")) == []


def test_ensemble_claims_document(monkeypatch, man, ctl, exp):
    from test_claims import _metrics, _records, _sweeps

    nominal = claims.evaluate(_records(_metrics()), _sweeps())
    n = 24

    def evidence(man, ctl, exp, theta, arms, budget, keys, progress, client=None):
        out = []
        for i in range(len(arms)):
            m = _metrics()
            m[("circle (10 s)", "method2", 1.0)]["rms_error_mm"] = (
                2.0 + 5.0 * (theta[i, keys.index("arm.link1.mass_kg")] - 0.7) / 0.6
            )
            out.append((_records(m), _sweeps(4, 1, runs=16)))  # 3/0 discordant per arm: inconclusive
        return out

    monkeypatch.setattr(ensembles, "ensemble_evidence", evidence)
    doc = ensembles.ensemble_claims(man, ctl, exp, n, seed=1, nominal=nominal)
    c4 = next(c for c in doc["claims"] if c["id"] == "C4")
    assert set(c4) >= {"id", "quote", "metric", "rule", "nominal", "ensemble", "drivers"}
    assert set(c4["ensemble"]) >= {"n", "holds_fraction", "ci95"} and c4["ensemble"]["n"] == n
    assert 0 < c4["ensemble"]["holds_fraction"] < 1  # method 2 loses C4 on heavy links 1
    assert c4["ensemble"]["ci95"][0] <= c4["ensemble"]["holds_fraction"] <= c4["ensemble"]["ci95"][1]
    assert c4["drivers"][0]["parameter"] == "arm.link1.mass_kg", (c4["ensemble"]["state_per_arm"], c4["drivers"][:2])
    c9 = next(c for c in doc["claims"] if c["id"] == "C9")
    assert c9["nominal"]["holds"] is True
    for c in doc["claims"]:  # each claim an ensemble share per state
        e = c["ensemble"]
        assert set(e["states"]) == set(claims.STATES) and sum(e["states"].values()) == e["n"]
        assert e["states"]["holds"] == e["holds"] and len(e["state_per_arm"]) == n
    assert c4["ensemble"]["states"]["holds"] + c4["ensemble"]["states"]["does not hold"] < n  # some marginal
    c5 = next(c for c in doc["claims"] if c["id"] == "C5")
    assert c5["ensemble"]["states"]["inconclusive"] == n  # 3/0 of 16 decides nothing on one arm
    pooled = c5["ensemble"]["pooled"]  # 72/0 of 384 pooled does
    assert (
        pooled["pairs"] == 16 * n
        and pooled["state"] == "holds"
        and pooled["values"]["sweep/lost_by_method1_only"] == 72
    )
    text = report.claims_markdown(doc)
    assert "pooled (384 paired draws): holds" in text and "inconclusive 24 of 24" in text


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--plants", "0"], "plants '0' is not allowed"),
        (["--plants", "-3"], "plants '-3' is not allowed"),
        (["--plants", "many"], "plants 'many' is not an integer"),
        (["--plants", "2", "--seed", "-1"], "seed '-1' is not allowed"),
        (["--workers", "2"], "--dask, --workers and --scheduler spread the drawn arms' runs; they need --plants"),
        (["--plants", "2", "--workers", "0"], "workers '0' is not allowed"),
        (["--plants", "2", "--scheduler", "nowhere"], "scheduler address 'nowhere' is not allowed"),
        (
            ["--plants", "2", "--scheduler", "tcp://127.0.0.1:9"],
            "scheduler 'tcp://127.0.0.1:9' is not reachable within",
        ),
    ],
)
def test_cli_claims_refuses_bad_plants(args, needle):
    assert_one_line_error(run_pbsm("claims", *args), needle)


def test_cli_claims_refuses_an_unwritable_json_before_running(tmp_path):
    proc = run_pbsm("claims", "--plants", "2", "--json", str(tmp_path / "no" / "such" / "c.json"))
    assert_one_line_error(proc, "cannot be written")


def test_each_arm_draws_its_own_model_errors_for_both_methods(monkeypatch, man, ctl, exp):
    """C5's pooled pairs are independent: each arm its own draws, the same for method 1 and method 2."""
    seen = {}

    def run_jobs(man, ctl, controller, ref, jobs, keys, width, threads, reduce):
        for j in jobs:
            if j.meta["kind"] == "sweep":
                seen.setdefault((controller.name, j.arm), []).append(np.asarray(j.mu))
        return [{"experiment": "x", "controller": controller.name} if j.meta["kind"] == "run" else 1.0 for j in jobs]

    monkeypatch.setattr(ensembles, "run_jobs", run_jobs)
    theta, arms = ensembles.draw_arms(man, 2, seed=0, ctl=ctl)  # the default keys: the plant and its settings
    out = ensembles.ensemble_evidence(man, ctl, exp, theta, arms, ensembles.Budget(gain_scales=2, sweep_runs=3))
    for arm in range(2):
        assert np.array_equal(np.array(seen[("method1", arm)]), np.array(seen[("method2", arm)]))
        sweeps = out[arm][1]
        assert [s["per_run"]["model_error"] for s in sweeps][0] == [m.tolist() for m in seen[("method1", arm)]]
    assert not np.allclose(np.array(seen[("method1", 0)]), np.array(seen[("method1", 1)]))


def test_a_block_in_lanes_reports_the_run_that_goes_non_finite_and_keeps_the_others(man, ctl, exp, keys):
    ctrl = get_controller("method2")
    ref = experiments.reference("step", man, exp).head(1200)
    theta, arms = ensembles.draw_arms(man, 3, seed=2)
    bad = theta[1].copy()
    bad[keys.index("arm.link2.mass_kg")] = np.nan
    jobs = [
        _job(0, arms[0], theta[0], ctl, ctrl),
        _job(1, arms[1], bad, ctl, ctrl),
        _job(2, arms[2], theta[2], ctl, ctrl),
    ]
    out = ensembles.run_jobs(man, ctl, ctrl, ref, jobs, keys, width=3, threads=1, diverged=ensembles.diverged_run)
    assert out[1] is None
    for k in (0, 2):  # each as run alone (one run a call, no lanes)
        alone = ensembles.run_jobs(man, ctl, ctrl, ref, [jobs[k]], keys, width=1, threads=1)[0]
        assert np.array_equal(out[k].outputs, alone.outputs) and np.array_equal(out[k].q, alone.q)
