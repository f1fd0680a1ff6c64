"""The gain explorer: its callback re-simulates with the sliders' gains, its drawing shows them, the sliders
span Table I, bad gains are one-line errors, and the widget redraws when a slider moves."""

import html
import math

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg

from pbsm.faces import explorer


@pytest.fixture(scope="module")
def sets():
    from pbsm import params

    return {"man": params.load_manipulator(), "ctl": params.load_controllers(), "exp": params.load_experiments()}


@pytest.fixture(scope="module")
def table_i(sets):
    return explorer.update("method2", **sets)


@pytest.fixture(scope="module")
def low_limit(sets):
    return explorer.update("method2", {"limit": 0.1}, **sets)


@pytest.mark.parametrize("name", ["method1", "method2"])
def test_the_sliders_span_table_i_by_the_range_factor(name, ctl):
    ranges = explorer.slider_ranges(name, ctl)
    table = getattr(ctl, name)
    assert tuple(ranges) == explorer.GAINS
    for g, rng in ranges.items():
        assert rng.default == getattr(table, g)
        assert rng.lo == pytest.approx(rng.default / explorer.RANGE_FACTOR)
        assert rng.hi == pytest.approx(rng.default * explorer.RANGE_FACTOR)
    assert ranges["limit"].unit == ("N" if name == "method1" else "bar")
    assert ranges["kp"].label == ("Kp (N/m)" if name == "method1" else "Kp (bar/rad)")


def test_the_pid_baselines_have_no_sliders(ctl):
    with pytest.raises(ValueError, match="the explorer needs the parameters .* it has no lambda_s, limit") as err:
        explorer.slider_ranges("pid-joint", ctl)
    assert "\n" not in str(err.value)


def test_the_callback_simulates_the_gains_it_is_given(table_i, low_limit, ctl):
    assert table_i["gains"] == {g: getattr(ctl.method2, g) for g in explorer.GAINS}
    assert low_limit["gains"] == {**table_i["gains"], "limit": 0.1}
    for key in ("step", "circle"):
        assert low_limit[key].meta["controller"] == "method2"
    assert low_limit["circle"].meta["period_s"] == 10.0 and low_limit["step"].meta["experiment"] == "step"


def test_a_lower_limit_bounds_the_law_and_slows_the_step(table_i, low_limit):
    # eq. (21): the law's output never exceeds the limit; Table I's step asks more than 0.1 bar, so the
    # lower limit bites, and a smaller Delta-p accelerates the arm less (paper, II and IV-E)
    assert table_i["metrics"]["step"]["peak_law_output"] > 0.1
    assert np.abs(low_limit["step"].f_law).max() <= 0.1 + 1e-12
    assert np.abs(low_limit["circle"].f_law).max() <= 0.1 + 1e-12
    assert low_limit["metrics"]["step"]["peak_joint_speed_rad_s"] < table_i["metrics"]["step"]["peak_joint_speed_rad_s"]
    # the 10 s circle asks more than 0.1 bar of joint 2's law too: clipped, it tracks worse
    assert table_i["metrics"]["circle"]["peak_law_output"] > 0.1
    assert low_limit["metrics"]["circle"]["rms_error_mm"] > table_i["metrics"]["circle"]["rms_error_mm"]


def test_a_limit_the_circle_never_reaches_changes_nothing_on_it(table_i, sets):
    # the law clips only what exceeds the limit (eq. 21): below both limits the runs are the same, bit for bit
    assert table_i["metrics"]["circle"]["peak_law_output"] < table_i["gains"]["limit"]
    higher = explorer.update("method2", {"limit": 0.4}, **sets)
    assert np.array_equal(higher["circle"].q, table_i["circle"].q)
    assert higher["metrics"]["circle"] == table_i["metrics"]["circle"]


@pytest.mark.parametrize("lam", [0.2, 0.8])
def test_lambda_sets_the_rise_time_of_the_step(lam, sets):
    # on the sliding surface sigma = 0 the error decays as exp(-t / lambda) (eq. 2): 10-90 % in lambda ln 9;
    # the arm lags its proxy a little, so within 25 %
    runs = explorer.update("method2", {"lambda_s": lam}, **sets)
    assert runs["metrics"]["step"]["rise_time_s"] == pytest.approx(lam * math.log(9), rel=0.25)


def test_draw_redraws_with_the_new_gains(table_i, low_limit, ctl):
    fig, axes = explorer.figure()
    explorer.draw(axes, table_i, ctl=ctl)
    explorer.draw(axes, low_limit, baseline=table_i, ctl=ctl)
    on = low_limit["step"].t >= 0
    q1 = [ln for ln in axes["step_q1"].get_lines() if ln.get_label() == "these gains"]
    assert len(q1) == 1, "the first drawing was cleared"
    assert np.array_equal(q1[0].get_ydata(), np.degrees(low_limit["step"].q[on, 0]))
    base = [ln for ln in axes["step_q1"].get_lines() if ln.get_label() == "Table I"]
    assert len(base) == 1 and np.array_equal(base[0].get_ydata(), np.degrees(table_i["step"].q[on, 0]))
    limits = sorted(ln.get_ydata()[0] for ln in axes["step_law"].get_lines() if ln.get_linestyle() == ":")
    assert limits == [-0.1, 0.1]
    err = [ln for ln in axes["circle_error"].get_lines() if ln.get_label() == "these gains"][0]
    assert np.array_equal(err.get_ydata(), 1e3 * low_limit["circle"].tip_error)
    assert "limit = 0.1 bar" in fig.get_suptitle()
    assert f"rms {low_limit['metrics']['circle']['rms_error_mm']:.1f} mm" in axes["circle_error"].get_title()
    with pytest.raises(ValueError, match="axes step_law are missing"):
        explorer.draw({k: v for k, v in axes.items() if k != "step_law"}, low_limit)


def test_the_figure_has_one_legend_below_its_panels_whatever_is_redrawn(table_i, low_limit, ctl):
    """No legend inside a panel, where a stiff gain's oscillation ran under it: one for the figure, below
    the four panels, replaced (not added to) by each redraw, naming every line once."""
    fig, axes = explorer.figure()
    explorer.draw(axes, table_i, ctl=ctl)
    explorer.draw(axes, low_limit, baseline=table_i, ctl=ctl)
    assert [ax.get_legend() for ax in axes.values()] == [None] * 4
    (legend,) = fig.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert len(labels) == len(set(labels)) and {"these gains", "Table I", "joint 1", "limit"} <= set(labels)
    FigureCanvasAgg(fig).draw()
    top = legend.get_window_extent().y1
    assert all(top <= ax.get_window_extent().y0 for ax in (axes["step_q2"], axes["circle_error"]))


@pytest.mark.parametrize(
    "gains, needle",
    [
        ({"kp": -1.0}, "kp = -1.0 is not allowed"),
        ({"limit": 0.0}, "limit = 0.0 is not allowed"),
        ({"lambda_s": math.nan}, "lambda_s = nan is not allowed"),
        ({"kd": "0.1"}, "method2.kd = '0.1' is not allowed"),
        ({"T_s": 0.002}, "gain 'T_s' is not allowed"),
        ({"kq": 1.0}, "gain 'kq' is not allowed"),
        ([("kp", 1.0)], "must be a mapping"),
    ],
)
def test_bad_gains_are_one_line_errors(gains, needle, sets):
    with pytest.raises(ValueError) as err:
        explorer.update("method2", gains, **sets)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_an_unknown_controller_is_a_one_line_error():
    with pytest.raises(ValueError, match="controller 'nope' is not known") as err:
        explorer.update("nope")
    assert "\n" not in str(err.value)


def test_the_widget_re_simulates_when_a_slider_moves(sets, low_limit):
    pytest.importorskip("ipywidgets")
    box = explorer.explorer("method2", **sets)
    controls, status, image = box.children
    sliders = {s.description: s for s in controls.children[0].children}
    reset = controls.children[1]
    assert list(sliders) == [r.label for r in explorer.slider_ranges("method2", sets["ctl"]).values()]
    first_png, first_text = image.value, status.value
    sliders["limit (bar)"].value = 0.1
    assert image.value != first_png and image.value[:8] == b"\x89PNG\r\n\x1a\n"
    expected = explorer.summary(low_limit, sets["ctl"])
    assert status.value == "<br>".join(html.escape(line) for line in expected.splitlines()) != first_text
    reset.click()
    assert sliders["limit (bar)"].value == 0.2 and status.value == first_text


def test_the_widget_shows_a_refused_run_as_its_message(sets, monkeypatch):
    pytest.importorskip("ipywidgets")
    box = explorer.explorer("method2", **sets)
    controls, status, image = box.children
    kp = next(s for s in controls.children[0].children if s.description.startswith("Kp"))
    png = image.value

    def diverges(*args, **kwargs):
        raise ValueError("the simulation diverged: joint angle q 1 is not finite at t = 1 s")

    monkeypatch.setattr(explorer, "update", diverges)
    kp.value = 4.0
    assert status.value == "<b>the simulation diverged: joint angle q 1 is not finite at t = 1 s</b>"
    assert image.value == png, "the figure keeps the last run that worked"
