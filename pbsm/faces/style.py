"""One look for every figure of the notebooks and of ``pbsm reproduce``: a colour per controller, the
reference's colour, line styles per joint, legend and figure sizes, and the shading of the periods a
metric leaves out.

A controller keeps its colour in every figure (the bar charts, the time series, the tables' plots);
a controller that is not one of the paper's (a plug-in) takes the next colour of :data:`SPARE` by
the order it is first drawn, so it too keeps its colour within a session.
"""

from __future__ import annotations

import contextlib
import itertools

import matplotlib as mpl

__all__ = [
    "CONTROLLER_COLORS",
    "SPARE",
    "REFERENCE",
    "EXCLUDED",
    "JOINT_STYLES",
    "LEGEND_FONTSIZE",
    "RC",
    "color",
    "label",
    "joint_style",
    "shade_excluded",
    "figure_style",
]

CONTROLLER_COLORS = {
    "method1": "#1f77b4",  # PBSMC in Cartesian space: blue
    "method2": "#2ca02c",  # PBSMC per joint: green
    "pid-cartesian": "#d62728",  # the PID baselines: red and orange
    "pid-joint": "#ff7f0e",
}
"""The paper's four controllers: the two PBSMC methods in cool colours, the PID baselines in warm ones."""

SPARE = ("#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")
"""Colours for other controllers (plug-ins), taken in turn."""

REFERENCE = "0.15"
"""The desired trajectory (dashed, near black)."""

EXCLUDED = "0.85"
"""The shading of a period a metric leaves out (a start-up transient, a fault's window)."""

JOINT_STYLES = ("-", "--")
"""Joint 1 solid, joint 2 dashed."""

LEGEND_FONTSIZE = 9

RC = {
    "figure.dpi": 100,
    "savefig.dpi": 150,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "legend.fontsize": LEGEND_FONTSIZE,
    "axes.titlesize": 11,
    "axes.labelsize": 10,
}
"""The rcParams every figure is drawn with (:func:`figure_style`)."""

_LABELS = {
    "method1": "method 1 (PBSMC, Cartesian)",
    "method2": "method 2 (PBSMC, per joint)",
    "pid-cartesian": "PID + gc, Cartesian",
    "pid-joint": "PID + gc, per joint",
}

_spare: dict[str, str] = {}
_next_spare = itertools.cycle(SPARE)


def color(controller: str) -> str:
    """The colour of ``controller`` (a registered controller's name) in every figure."""
    if controller in CONTROLLER_COLORS:
        return CONTROLLER_COLORS[controller]
    if controller not in _spare:
        _spare[controller] = next(_next_spare)
    return _spare[controller]


def label(controller: str) -> str:
    """The legend's name of ``controller``: what it is, for the paper's four; its name otherwise."""
    return _LABELS.get(controller, controller)


def joint_style(joint: int) -> str:
    """The line style of joint ``joint`` (0 or 1)."""
    if joint not in (0, 1):
        raise ValueError(f"joint {joint!r} is not allowed; the arm has joints 0 and 1")
    return JOINT_STYLES[joint]


def shade_excluded(ax, t0: float, t1: float, text: str = "not in the metric"):
    """Shade ``[t0, t1]`` (s) on ``ax`` as a period the metric leaves out, labelled ``text`` for the legend."""
    if not t1 > t0:
        raise ValueError(f"the excluded period [{t0!r}, {t1!r}] s is empty; it needs t1 > t0")
    return ax.axvspan(t0, t1, color=EXCLUDED, alpha=0.6, lw=0, label=text, zorder=0)


@contextlib.contextmanager
def figure_style():
    """Draw inside ``with figure_style():`` to get :data:`RC`."""
    with mpl.rc_context(RC):
        yield
