import matplotlib.pyplot as plt
import pytest

from pbsm.faces import style


def test_paper_controllers_have_distinct_fixed_colours():
    names = ["method1", "method2", "pid-cartesian", "pid-joint"]
    assert len({style.color(n) for n in names}) == 4
    assert style.color("method2") == style.CONTROLLER_COLORS["method2"]


def test_a_plug_in_keeps_its_colour_and_does_not_take_a_paper_one():
    a, b = style.color("my-controller"), style.color("another-one")
    assert a == style.color("my-controller") and a != b
    assert not {a, b} & set(style.CONTROLLER_COLORS.values())


def test_bad_joint_and_empty_excluded_period_are_refused():
    with pytest.raises(ValueError, match="joint 2 is not allowed"):
        style.joint_style(2)
    fig, ax = plt.subplots()
    with pytest.raises(ValueError, match=r"\[1.0, 1.0\] s is empty"):
        style.shade_excluded(ax, 1.0, 1.0)
    patch = style.shade_excluded(ax, 0.0, 2.0)
    assert patch.get_label() == "not in the metric"
    plt.close(fig)


def test_the_library_figures_draw_in_the_project_style_wherever_they_are_called():
    import matplotlib as mpl
    import numpy as np

    from pbsm import params
    from pbsm.faces import plots, robustness_plots

    man, ctl, exp = params.load_manipulator(), params.load_controllers(), params.load_experiments()
    with mpl.rc_context({"axes.titlesize": 20, "axes.labelsize": 20}):  # a caller's own style
        fig = plots.gravity_delta_p_map(man, ctl.delta_p, exp, n=5)
        assert fig.axes[0].title.get_fontsize() == style.RC["axes.titlesize"]
        plt.close(fig)
        fig = robustness_plots.static_error_scatter(np.array([0.1, 0.2]), np.array([1.0, 2.0]), 0.5, 10.0)
        assert fig.axes[0].xaxis.label.get_fontsize() == style.RC["axes.labelsize"]
        plt.close(fig)
        assert mpl.rcParams["axes.titlesize"] == 20  # the style does not leak out
