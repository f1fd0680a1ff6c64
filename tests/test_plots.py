"""The experiment figures: one colour per controller, shared limits from the set points, the periods a
metric leaves out shaded, and bad input refused in one line."""

import dataclasses
import math

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_hex

from pbsm.faces import plots, report, style
from pbsm.scenarios import claims, experiments, metrics

PAPER = ("method1", "method2", "pid-cartesian", "pid-joint")


@pytest.fixture(scope="module")
def results(man, ctl, exp):
    return experiments.run_all(man, ctl, exp)


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _controller_lines(fig):
    """``(label, colour)`` of every line whose label names one of the paper's controllers."""
    names = {style.label(c): c for c in PAPER}
    return [
        (names[ln.get_label()], to_hex(ln.get_color())) for ax in fig.axes for ln in ax.lines if ln.get_label() in names
    ]


def _shaded(ax):
    """``(t0, t1)`` of the shaded periods of ``ax`` (patches in the excluded colour)."""
    out = []
    for p in ax.patches:
        if to_hex(p.get_facecolor()) == to_hex(style.EXCLUDED):
            xs = [p.get_x(), p.get_x() + p.get_width()] if hasattr(p, "get_width") else p.get_xy()[:, 0]
            out.append((float(min(xs)), float(max(xs))))
    return sorted(out)


def test_step_limits_come_from_the_set_points_and_give_both_joints_one_scale(exp):
    (lo1, hi1), (lo2, hi2) = plots.step_limits_deg(exp)
    s = exp.step
    assert lo1 < s.q1_low_deg < s.q1_high_deg < hi1 and lo2 < s.q2_deg < hi2
    assert hi1 - lo1 == pytest.approx(hi2 - lo2) and (lo2 + hi2) / 2 == pytest.approx(s.q2_deg)
    other = dataclasses.replace(exp, step=dataclasses.replace(s, q1_high_deg=50.0, q2_deg=-60.0))
    (_, hi1b), (lo2b, hi2b) = plots.step_limits_deg(other)
    assert hi1b < hi1 and (lo2b + hi2b) / 2 == pytest.approx(-60.0)


def test_every_step_figure_has_the_same_limits_and_the_controllers_colours(results, exp):
    one = plots.fig_step([results[("step", "method1", None)]], exp, "one")
    three = plots.fig_step(
        [results[("step", c, None)] for c in ("pid-cartesian", "pid-joint", "method2")], exp, "three"
    )
    for fig in (one, three):
        assert [ax.get_ylim() for ax in fig.axes] == [pytest.approx(lim) for lim in plots.step_limits_deg(exp)]
        assert all(colour == style.color(c) for c, colour in _controller_lines(fig))
    assert {c for c, _ in _controller_lines(three)} == {"pid-cartesian", "pid-joint", "method2"}
    # q2's panel carries C1's band of a still joint
    band = claims.claim("C1").threshold("held_joint_max_deg")
    labels = [p.get_label() for p in one.axes[1].patches]
    assert any(f"within {band:g}" in lab for lab in labels)


def test_circle_errors_shade_the_first_period_the_rms_leaves_out(results, exp):
    runs = [results[("circle", "method2", p)] for p in (exp.circle.period_slow_s, exp.circle.period_fast_s)]
    fig = plots.fig_tip_errors(runs, "errors", ymax_mm=25.0)
    for ax, period in zip(fig.axes, (exp.circle.period_slow_s, exp.circle.period_fast_s), strict=True):
        assert _shaded(ax) == [pytest.approx((0.0, period))]
        assert ax.get_ylim() == (0.0, 25.0)
        # the dotted level is the metric's rms
        rms = metrics.circle_metrics(runs[0] if period == runs[0].meta["period_s"] else runs[1], period)["rms_error_mm"]
        dotted = [ln for ln in ax.lines if ln.get_linestyle() == ":"]
        assert dotted and dotted[0].get_ydata()[0] == pytest.approx(rms)


def test_the_error_scale_is_method_1s_largest_error_with_room(results, exp):
    runs = [results[("circle", "method1", p)] for p in (exp.circle.period_slow_s, exp.circle.period_fast_s)]
    top = plots.circle_error_ylim_mm(runs)
    largest = 1e3 * max(r.tip_error.max() for r in runs)
    assert largest < top <= 1.25 * largest + 5.0 and top % 5 == 0


def test_push_windows_are_those_of_the_push_metric_and_the_rest_is_shaded(results, exp):
    res = results[("push", "method2", None)]
    windows = plots.push_windows(res)
    assert [a for a, _ in windows] == list(res.events)
    assert all(a < b for a, b in windows)
    # the metric reads nothing outside the windows: the hand is released in each, and holds in no gap
    for (_, b), (a_next, _) in zip(windows, windows[1:], strict=False):
        gap = (res.t >= b) & (res.t < a_next)
        assert np.all(res.hand_active[gap][res.t[gap] > b])
    fig = plots.fig_push([res, results[("push", "pid-joint", None)]], exp, "push")
    gaps = [(res.t[0], windows[0][0])] + [(a[1], b[0]) for a, b in zip(windows, windows[1:], strict=False)]
    for ax in fig.axes:
        assert _shaded(ax) == [pytest.approx(g, abs=1e-9) for g in gaps]
    assert {c for c, _ in _controller_lines(fig)} == {"method2", "pid-joint"}
    assert all(colour == style.color(c) for c, colour in _controller_lines(fig))


def test_switch_figure_overlays_both_controllers_and_shades_before_the_switch(results, exp):
    fig = plots.fig_switch([results[("switch", c, None)] for c in ("method1", "pid-cartesian")], exp, "switch")
    t_sw = exp.switch.switch_time_s
    time_axes = fig.axes[:3]
    for ax in time_axes:
        (shade,) = _shaded(ax)
        assert shade[1] == pytest.approx(t_sw)
    assert {c for c, _ in _controller_lines(fig)} == {"method1", "pid-cartesian"}
    assert all(colour == style.color(c) for c, colour in _controller_lines(fig))


def test_the_switch_and_push_figures_of_both_methods_share_their_limits(results, exp):
    """Figs. 9 and 15, 10 and 16 are read against each other: positions from the circle or the push, the
    speed from every controller's run, whichever pair a figure draws."""
    for experiment, draw in (("switch", plots.fig_switch), ("push", plots.fig_push)):
        every = [results[(experiment, c, None)] for c in PAPER]
        top = plots.speed_ylim(every)
        peak = max(float(np.hypot(*r.dr.T).max()) for r in every)
        assert peak < top <= 1.25 * peak + 0.5 and top % 0.5 == 0
        pairs = [[results[(experiment, k, None)] for k in pair] for pair in (PAPER[0::2], PAPER[1::2])]
        figs = [draw(pair, exp, experiment, speed_max=top) for pair in pairs]
        limits = [[ax.get_ylim() for ax in fig.axes] for fig in figs]
        assert limits[0] == limits[1]
        assert all(fig.axes[2 if experiment == "switch" else 1].get_ylim() == (0.0, top) for fig in figs)
    (x0, x1), (y0, y1) = plots.switch_limits_cm(exp)
    c = exp.circle
    assert x0 < 100 * (c.centre_x_m - c.diameter_m / 2) and 100 * (c.centre_x_m + c.diameter_m / 2) < x1
    assert x1 - x0 == pytest.approx(y1 - y0)
    assert plots.push_distance_ylim_cm(exp)[1] > 100 * exp.push.distance_max_m
    with pytest.raises(ValueError, match="no runs given"):
        plots.speed_ylim([])


def test_the_step_figures_q2_legend_names_only_the_band_and_sits_clear_of_the_curves(results, exp):
    fig = plots.fig_step([results[("step", c, None)] for c in ("pid-cartesian", "pid-joint", "method1")], exp, "8")
    legend = fig.axes[1].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == [legend.get_texts()[0].get_text()]
    assert legend.get_texts()[0].get_text().startswith("C1: q2 within")
    fig.canvas.draw()
    box = legend.get_window_extent().transformed(fig.axes[1].transData.inverted())
    for line in fig.axes[1].lines:  # no run's q2 passes under the legend after the steps' transients
        t, q = line.get_xdata(), line.get_ydata()
        inside = (t >= box.x0) & (t <= box.x1) & (q >= box.y0) & (q <= box.y1)
        assert not inside.any(), line.get_label()


def test_legends_are_never_below_the_style_size(results, exp, man):
    figs = [plots.fig_joint_tracking(results[("circle", "method1", exp.circle.period_slow_s)], "j")]
    figs += [plots.fig02_proxy_cartesian(man, exp), plots.fig11_proxy_joint(man, exp)]
    figs += [plots.fig_switch([results[("switch", "method2", None)]], exp, "s"), plots.fig_overview(results, exp)]
    for fig in figs:
        legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + list(fig.legends)
        assert legends
        for leg in legends:
            assert all(t.get_fontsize() >= style.LEGEND_FONTSIZE for t in leg.get_texts())


def test_the_proxy_sits_at_the_edge_of_its_pid_like_zone(man, ctl, exp):
    q, q_d, r, r_d = plots.proxy_situation(man, exp)
    assert np.linalg.norm(r_d - r) > ctl.method1.limit / ctl.method1.kp  # the hold is beyond the zone: it slides
    assert np.all(np.abs(q_d - q) > ctl.method2.limit / ctl.method2.kp)  # both joints' proxies slide
    fig = plots.fig02_proxy_cartesian(man, exp, ctl)
    (proxy,) = [ln for ax in fig.axes for ln in ax.lines if ln.get_label() == "proxy $r_p$"]
    r_p = np.array([proxy.get_xdata()[0], proxy.get_ydata()[0]])
    assert np.linalg.norm(r_p - r) == pytest.approx(ctl.method1.limit / ctl.method1.kp)
    (ux, uy), (vx, vy) = r_p - r, r_d - r
    assert ux * vy - uy * vx == pytest.approx(0.0, abs=1e-12)  # on the line to the target


def test_paper_figures_and_the_model_figures_cover_the_paper(results, exp):
    figs = plots.paper_figures(results, exp)
    numbers = {int(name[3:5]) for name in figs if name.startswith("fig")}
    numbers |= {int(name[3:5]) for name in plots.MODEL_FIGURES}
    assert numbers >= {2, *range(3, 17)}
    assert {"comparison_all_controllers", "comparison_metrics"} <= set(figs)
    # Figs. 6 and 13 on one scale, Figs. 7, 8 and 14 on one set of limits
    assert (
        figs["fig06_method1_circle_errors"].axes[0].get_ylim() == figs["fig13_method2_circle_errors"].axes[0].get_ylim()
    )
    lims = {
        tuple(ax.get_ylim() for ax in figs[k].axes)
        for k in ("fig07_method1_step", "fig08_pid_step", "fig14_method2_step")
    }
    assert len(lims) == 1


def test_filmstrip_has_a_row_per_run_and_refuses_times_outside_the_run(results, exp, man):
    runs = [results[("push", c, None)] for c in ("method2", "pid-joint")]
    fig = plots.push_filmstrip(man, runs, exp, times=[1.0, 2.0, 3.0])
    assert len(fig.axes) == 6 and all(ax.get_xlabel() == "x (m)" for ax in fig.axes[3:])
    with pytest.raises(ValueError, match=r"frame times \[99.0\] are not allowed"):
        plots.push_filmstrip(man, runs, exp, times=[1.0, 99.0])


def test_a_run_of_another_experiment_is_refused(results, exp):
    with pytest.raises(ValueError, match="a run of the 'circle' experiment is not allowed here"):
        plots.fig_step([results[("circle", "method1", exp.circle.period_slow_s)]], exp, "x")
    with pytest.raises(ValueError, match="no runs given"):
        plots.fig_push([], exp, "x")
    with pytest.raises(ValueError, match="ymax_mm -1"):
        plots.fig_tip_errors([results[("circle", "method1", exp.circle.period_slow_s)]], "x", ymax_mm=-1)


def test_metric_bars_draw_every_controller_and_mark_a_value_never_reached(results, exp):
    records = [experiments.report(res, exp) for res in results.values()]
    fig = plots.fig_metric_bars(records)
    first = fig.axes[0]
    heights = [b.get_height() for b in first.patches]
    rms = [next(r for r in records if r["controller"] == c and r.get("period_s") == 10.0) for c in PAPER]
    assert heights == pytest.approx([r["metrics"]["rms_error_mm"] for r in rms])
    gone = [dict(r, metrics=dict(r["metrics"], recovery_time_s=None)) for r in records]
    fig = plots.fig_metric_bars(gone, [("push", "recovery_time_s", "push: recovery (s)")])
    assert sum(t.get_text() == "never" for t in fig.axes[0].texts) == 4


@pytest.mark.parametrize(
    ("key", "value", "text"),
    [
        ("overshoot_deg", 0.004, "< 0.01"),
        ("overshoot_deg", 3.056, "3.06"),
        ("error_rebound_mm", 5.266, "5.3"),
        ("error_rebound_mm", 3.2e-5, "< 0.1"),
        ("peak_tip_accel_m_s2", 18.93, "18.9"),
        ("peak_joint_speed_rad_s", 2.0991, "2.10"),
        ("recovery_time_s", None, "never"),
        ("recovered", True, "yes"),
        ("tip_speed_hf_fraction", 0.0251, "0.025"),
    ],
)
def test_metrics_print_at_their_units_resolution(key, value, text):
    assert report.format_metric(key, value) == text


def test_a_metric_without_a_unit_is_refused_and_a_missing_key_named():
    with pytest.raises(ValueError, match="metric 'speed' has no known unit suffix"):
        report.format_metric("speed", 1.0)
    rec = {"experiment": "step", "controller": "method1", "metrics": {"overshoot_deg": 0.0}}
    assert report.metrics_line(rec) == "step / method1: overshoot_deg < 0.01"
    with pytest.raises(ValueError, match="'rise_time_s' is not in the record of step"):
        report.metrics_line(rec, ["rise_time_s"])
    assert math.isfinite(report.RESOLUTION[0][1])


def test_a_schematic_of_a_law_without_a_proxy_zone_is_refused(man, ctl, exp):
    pid_like = dataclasses.replace(ctl, method2=dataclasses.replace(ctl.method2, limit=math.inf))
    with pytest.raises(ValueError, match="method2 with Kp = 2.0 and dp_lm = inf has no proxy zone to draw"):
        plots.fig11_proxy_joint(man, exp, pid_like)


def test_the_markdown_tables_print_metrics_at_their_units_resolution():
    """No rounding-level digits in a compared output: a metric to its unit's resolution, a count or a
    statistic without a unit to four significant digits; the claims' values grouped by the run they read."""
    recs = [
        {"experiment": "step", "controller": c, "metrics": {"overshoot_deg": v, "peak_tip_speed_m_s": 0.96049}}
        for c, v in (("method1", 0.003893), ("method2", 8.3512))
    ]
    table = report.summary_markdown(recs)
    assert "| overshoot_deg | < 0.01 | 8.35 |" in table and "| peak_tip_speed_m_s | 0.96 | 0.96 |" in table
    values = {"step/method1/overshoot_deg": 0.0005687, "step/method1/rise_time_s": 1.0123, "sweep/paired_draws": 512}
    doc = {
        "claims": [
            {
                "id": "C1",
                "quote": "q",
                "where": "w",
                "rule": "r",
                "nominal": {"state": "holds", "holds": True, "values": values, "detail": ""},
            }
        ]
    }
    row = next(line for line in report.claims_markdown(doc).splitlines() if line.startswith("| C1 "))
    assert "step/method1: overshoot_deg < 0.01, rise_time_s 1.01<br>sweep: paired_draws 512" in row
