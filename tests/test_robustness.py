"""The fault study's statics, the valve-stuck lowering, the healthy twin, and the robustness figures (headless)."""

import math

import matplotlib
import numpy as np
import pytest
from matplotlib.colors import to_hex

from pbsm.faces import robustness_plots as rp
from pbsm.faces import style
from pbsm.physics import actuation, arm
from pbsm.scenarios import experiments, faults, metrics
from pbsm.scenarios.simulate import nominal_faults

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

NAMES = ("method2", "pid-joint")


@pytest.fixture(scope="module")
def fault_runs(man, ctl, exp):
    kinds = ("sensor-glitch", "valve-stuck", "restart")
    runs = {(k, c): experiments.run("fault", c, fault=k, man=man, ctl=ctl, exp=exp) for k in kinds for c in NAMES}
    recs = {key: experiments.report(res, exp)["metrics"] for key, res in runs.items()}
    healthy = {("valve-stuck", c): faults.run_healthy("valve-stuck", c, man, ctl, exp) for c in NAMES}
    return kinds, runs, recs, healthy


def test_lowering_goes_down_by_the_radius_at_the_circles_tip_speed(man, exp):
    T = man.sampling.period_s
    t = T * np.arange(int(round(10.0 / T)))
    start = exp.faults.onset_s
    r_d, dr_d = faults.lowering(man, exp, t, start)
    target = np.array([exp.push.target_x_m, exp.push.target_y_m])
    radius, period = exp.circle.diameter_m / 2, exp.circle.period_slow_s
    assert np.array_equal(r_d[t < start], np.tile(target, (np.sum(t < start), 1)))
    after = t >= start + period / 4
    assert np.allclose(r_d[after], target - [0.0, radius], atol=1e-15) and np.all(dr_d[after] == 0)
    assert np.all(r_d[:, 0] == target[0]) and np.all(np.diff(r_d[:, 1]) <= 0)  # straight down
    speed = np.abs(dr_d[:, 1]).max()
    assert speed == pytest.approx(2 * math.pi * radius / period, rel=1e-5)  # the 10 s circle's tip speed
    assert np.allclose(np.gradient(r_d[:, 1], T), dr_d[:, 1], atol=speed * 1e-3)


def test_valve_stuck_reference_and_its_healthy_twin(man, exp):
    ref = faults.fault_reference("valve-stuck", man, exp)
    twin = faults.healthy_reference("valve-stuck", man, exp)
    assert np.array_equal(ref.r_d, twin.r_d) and np.array_equal(ref.q_d, twin.q_d)
    assert np.array_equal(twin.fault, nominal_faults(man, len(twin.t)))
    assert not np.array_equal(ref.fault, twin.fault)
    fk = np.asarray(arm.forward_kinematics(man.arm).map(len(ref.t))(ref.q_d.T)).T
    assert np.allclose(fk, ref.r_d, atol=1e-12)
    jac = np.asarray(arm.jacobian(man.arm).map(len(ref.t))(ref.q_d.T)).reshape(2, -1, 2).transpose(1, 0, 2)
    assert np.allclose(np.einsum("nij,nj->ni", jac, ref.dq_d), ref.dr_d, atol=1e-12)
    held = faults.fault_reference("payload", man, exp)  # the other faults still hold the push target
    assert np.all(held.r_d == [exp.push.target_x_m, exp.push.target_y_m]) and np.all(held.dq_d == 0)
    with pytest.raises(ValueError, match="fault 'meteor' is not known"):
        faults.healthy_reference("meteor", man, exp)


def test_holding_delta_p_balances_gravity_and_payload(man, ctl, exp):
    r = np.array([exp.push.target_x_m, exp.push.target_y_m])
    q = arm.inverse_kinematics(man.arm, r)
    p_m = ctl.delta_p.mean_pressure_bar
    jac = np.asarray(arm.jacobian(man.arm)(q))
    for payload in (0.0, 0.7):
        dp = faults.holding_delta_p(man, ctl, r, payload)
        p = np.array([p_m + dp[0], p_m - dp[0], p_m + dp[1], p_m - dp[1]])
        tau = np.asarray(actuation.joint_torque(man)(q, p)).ravel()
        want = np.asarray(arm.gravity(man.arm)(q)).ravel() + payload * man.arm.gravity_m_s2 * jac.T @ [0, 1]
        assert np.allclose(tau, want, atol=1e-9)
    assert np.all(faults.holding_delta_p(man, ctl, r, 0.5) > faults.holding_delta_p(man, ctl, r))  # a load needs more
    with pytest.raises(ValueError, match="payload -1.0 kg is not allowed"):
        faults.holding_delta_p(man, ctl, r, -1.0)


def test_trapped_pressure_keeps_the_air(man):
    q0, q1 = np.radians([55.0, -89.0]), np.radians([35.0, -70.0])
    pn = man.pneumatics
    vol = actuation.muscle_volumes(man)
    for muscle in (1, 2, 3, 4):
        assert faults.trapped_pressure(man, muscle, 1.7, q0, q0) == pytest.approx(1.7, abs=1e-12)
        p1 = faults.trapped_pressure(man, muscle, 1.7, q0, q1)
        v0, v1 = (float(np.asarray(vol(q)).ravel()[muscle - 1]) for q in (q0, q1))
        assert (p1 + pn.atmospheric_pressure_bar) * v1**pn.polytropic_index == pytest.approx(
            (1.7 + pn.atmospheric_pressure_bar) * v0**pn.polytropic_index, rel=1e-12
        )
        assert (p1 > 1.7) == (v1 < v0)  # squeezed air gains pressure
    with pytest.raises(ValueError, match="muscle 5 is not allowed"):
        faults.trapped_pressure(man, 5, 1.7, q0, q1)


def test_stuck_valve_run_follows_the_statics(man, ctl, exp, fault_runs):
    _, runs, _, healthy = fault_runs
    start, end = faults.fault_window("valve-stuck", exp)
    i = exp.faults.stuck_muscle - 1
    demand = faults.stuck_valve_demand(man, ctl, exp)
    assert demand["p_end_bar"] < demand["p_start_bar"] < demand["p_trapped_bar"]
    for c in NAMES:
        res = runs[("valve-stuck", c)]
        k0, k1 = np.searchsorted(res.t, start), np.searchsorted(res.t, end) - 1
        # the closed loop's shut muscle obeys the polytropic law of trapped_pressure along the arm's own path
        want = faults.trapped_pressure(man, i + 1, res.p[k0, i], res.q[k0], res.q[k1])
        assert res.p[k1, i] == pytest.approx(want, abs=1e-3)
        twin = healthy[("valve-stuck", c)]
        assert twin.p[k0, i] - twin.p[k1, i] > 0.5 * (demand["p_start_bar"] - demand["p_end_bar"])
        assert 1e3 * np.abs(res.r - twin.r).max() > 1e3 * metrics.TIP_BAND_M  # the fault is seen
    assert twin.meta["healthy"] and twin.meta["fault"] == "valve-stuck"
    with pytest.raises(ValueError, match="model error -1 is not allowed"):
        faults.run_healthy("valve-stuck", "method2", man, ctl, exp, model_error=-1)


def test_active_periods_are_the_schedules(man, exp, fault_runs):
    _, runs, _, _ = fault_runs
    T = man.sampling.period_s
    f = exp.faults
    ((t0, t1),) = faults.active_periods(runs[("restart", "method2")], man)
    assert t0 == 0.0 and t1 == pytest.approx(f.onset_s + f.restart_off_s, abs=T / 2)  # off from the start
    ((t0, t1),) = faults.active_periods(runs[("sensor-glitch", "method2")], man)
    assert t0 == pytest.approx(f.onset_s, abs=T / 2) and t1 - t0 == pytest.approx(T)
    ((t0, t1),) = faults.active_periods(runs[("valve-stuck", "method2")], man)
    assert (t0, t1) == pytest.approx(faults.fault_window("valve-stuck", exp), abs=T / 2)


def test_fault_time_series_colours_and_shading(man, exp, fault_runs):
    kinds, runs, _, healthy = fault_runs
    fig = rp.fault_time_series(runs, kinds, NAMES, man, healthy)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == list(kinds)
    for ax, kind in zip(axes, kinds, strict=True):
        solid = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-" and ln.get_label() in map(style.label, NAMES)]
        assert [to_hex(ln.get_color()) for ln in solid] == [style.color(c) for c in NAMES]
        (span,) = [p for p in ax.patches]
        x = span.get_x()
        (t0, t1) = faults.active_periods(runs[(kind, NAMES[0])], man)[0]
        assert x == pytest.approx(t0) and span.get_width() == pytest.approx(t1 - t0)
    restart = axes[kinds.index("restart")]
    assert restart.patches[0].get_label() == "controller off" and restart.patches[0].get_x() == 0.0
    dashed = [ln for ln in axes[kinds.index("valve-stuck")].get_lines() if ln.get_linestyle() == "--"]
    assert len(dashed) == len(NAMES)
    assert fig.legends and all(t.get_fontsize() >= 9 for t in fig.legends[0].get_texts())
    plt.close(fig)


def test_peak_speed_bars_and_table(exp, fault_runs):
    kinds, runs, recs, healthy = fault_runs
    hrecs = {key: experiments.compute_metrics(res, exp) for key, res in healthy.items()}
    fig = rp.peak_speed_bars(recs, kinds, NAMES, hrecs)
    (ax,) = fig.axes
    bars = ax.patches
    assert len(bars) == len(kinds) * len(NAMES)
    for i, c in enumerate(NAMES):
        mine = bars[i * len(kinds) : (i + 1) * len(kinds)]
        assert {to_hex(b.get_facecolor()) for b in mine} == {style.color(c)}
        assert [b.get_height() for b in mine] == [recs[(k, c)]["peak_tip_speed_m_s"] for k in kinds]
    assert "same reference, no fault" in [t.get_text() for t in ax.get_legend().get_texts()]
    plt.close(fig)
    rows = rp.fault_rows(recs, runs, exp.faults.settle_s)
    assert len(rows) == 1 + len(recs)
    for row, m in zip(rows[1:], recs.values(), strict=True):
        cells = row.split("|")[0].split()
        assert cells[4] == ("yes" if m["recovered"] else "no")
        assert (cells[5] == "—") == (not m["recovered"])  # a recovery time only where it recovered
    with pytest.raises(ValueError, match="same"):
        rp.fault_rows(recs, {}, exp.faults.settle_s)


def test_sweep_figures_colour_each_controller(man, ctl):
    rng = np.random.default_rng(3)
    sweeps = {
        c: {
            "runs": 5,
            "seed": 3,
            "per_run": {
                "circle (10 s)": {"rms_error_mm": list(rng.uniform(1, 100, 5))},
                "step": {"peak_tip_speed_m_s": list(rng.uniform(0.5, 5, 5))},
            },
        }
        for c in ("method1", "method2", "pid-cartesian", "pid-joint")
    }
    fig = rp.sweep_boxplots(sweeps, list(sweeps))
    for ax in fig.axes:
        faces = [to_hex(p.get_facecolor()) for p in ax.patches]
        assert faces == [style.color(c) for c in sweeps]
    assert fig.axes[0].get_yscale() == "log"
    plt.close(fig)
    mus = np.column_stack([ctl.model_error.vector(0.0), ctl.model_error.vector(1.0)])
    q_path = np.tile(np.radians([55.0, -89.0]), (3, 1))
    worst = rp.largest_static_error(man, ctl, q_path, mus, every=1)
    assert worst[0] == pytest.approx(0.0, abs=1e-12) and worst[1] > 0  # a perfect model makes no static error
    with pytest.raises(ValueError, match="every 0 is not allowed"):
        rp.largest_static_error(man, ctl, q_path, mus, every=0)
    fig = rp.static_error_scatter(worst, [3.0, 80.0], ctl.method2.limit, 50.0)
    assert to_hex(fig.axes[0].get_lines()[0].get_color()) == style.color("method2")
    plt.close(fig)
