"""The gain explorer: the step and the 10 s circle of a PBSMC controller re-simulated for new gains (the
sliding mode's lambda, the coupling's Kp, Ki, Kd and the limit) and redrawn, with sliders that call it.

The callback is a plain function, :func:`update` (controller and gains in, runs and metrics out), and
:func:`draw` draws its runs on matplotlib axes the caller gives (:func:`figure` makes them); both work
without widgets.  :func:`explorer` wires ipywidgets sliders to them and shows the figure as a PNG image.
The sliders span each Table I value divided and multiplied by :data:`RANGE_FACTOR` on a log scale
(:func:`slider_ranges`).  Each change re-simulates both experiments through the compiled closed loop
(the gains are inputs of the compiled function, so nothing is rebuilt).

Examples
--------
>>> from pbsm.faces import explorer
>>> runs = explorer.update("method2", {"limit": 0.1})        # doctest: +SKIP
>>> runs["metrics"]["step"]["peak_joint_speed_rad_s"]        # doctest: +SKIP
>>> fig, axes = explorer.figure()                            # doctest: +SKIP
>>> explorer.draw(axes, runs)                                # doctest: +SKIP
>>> explorer.explorer("method2")  # in a notebook              # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import html
import io
import math
from collections.abc import Mapping

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pbsm.control.controllers import Controller, get_controller
from pbsm.faces import style
from pbsm.params import Controllers, Experiments, Manipulator, load_controllers, load_experiments, load_manipulator
from pbsm.scenarios.experiments import compute_metrics, run

__all__ = [
    "GAINS",
    "SYMBOLS",
    "RANGE_FACTOR",
    "SLIDER_STEPS",
    "GainRange",
    "slider_ranges",
    "update",
    "summary",
    "figure",
    "draw",
    "Explorer",
    "explorer",
]

GAINS = ("lambda_s", "kp", "ki", "kd", "limit")
"""The gains the sliders set, in their order: the sliding mode's lambda, the coupling's Kp, Ki, Kd, the limit."""

SYMBOLS = {"lambda_s": "λ", "kp": "Kp", "ki": "Ki", "kd": "Kd", "limit": "limit"}

RANGE_FACTOR = 4.0
"""Each slider spans its controller's default (Table I) divided and multiplied by this factor, log scale."""

SLIDER_STEPS = 40
"""Positions of a slider across its range; the default sits in the middle."""

_STEP_KEYS = ("overshoot_deg", "rise_time_s", "settling_time_s", "peak_joint_speed_rad_s", "q2_deviation_deg")
_CIRCLE_KEYS = ("rms_error_mm", "max_error_mm")


@dataclasses.dataclass(frozen=True)
class GainRange:
    """One slider: the gain's name, its default (Table I), its range and its unit."""

    name: str
    default: float
    lo: float
    hi: float
    unit: str

    @property
    def label(self) -> str:
        """``λ (s)``, ``Kp (bar/rad)``: the slider's description."""
        return f"{SYMBOLS[self.name]} ({self.unit})" if self.unit else SYMBOLS[self.name]


def _controller(controller: str | Controller) -> Controller:
    """The controller, if it has the five gains (else a one-line ``ValueError``)."""
    ctrl = get_controller(controller)
    missing = [g for g in GAINS if g not in ctrl.param_names]
    if missing:
        raise ValueError(
            f"controller {ctrl.name!r} is not allowed; the explorer needs the parameters {', '.join(GAINS)} "
            f"and it has no {', '.join(missing)}"
        )
    return ctrl


def _defaults(ctrl: Controller, ctl: Controllers, T: float) -> dict:
    """The controller's default values of :data:`GAINS`."""
    values = dict(zip(ctrl.param_names, ctrl.parameters(ctl, T).tolist(), strict=True))
    return {g: values[g] for g in GAINS}


def _units(ctrl: Controller, ctl: Controllers) -> dict:
    """The units of :data:`GAINS`: those of the controller's table in ``models/controllers.toml`` (``method1``
    for the Cartesian law, ``method2`` for the joint law), from the parameter files' declarations."""
    table = getattr(ctl, ctrl.name, None)
    if not dataclasses.is_dataclass(table):
        table = ctl.method1 if ctrl.law == "cartesian" else ctl.method2 if ctrl.law == "joint" else None
    fields = {f.name: f.metadata.get("unit", "") for f in dataclasses.fields(table)} if table is not None else {}
    return {g: fields.get(g, "") for g in GAINS}


def slider_ranges(
    controller: str | Controller = "method2", ctl: Controllers | None = None, man: Manipulator | None = None
) -> dict:
    """The sliders of ``controller``: for each of :data:`GAINS` a :class:`GainRange` from its default over
    :data:`RANGE_FACTOR` to its default times :data:`RANGE_FACTOR` (defaults from ``ctl``, the sample
    period from ``man``; both default to the files of ``models/``).

    Raises
    ------
    ValueError
        For a controller without the five gains, or one whose default of a gain is not a positive finite
        number (the PID baselines: lambda = 0 and no limit, around which no factor spans a range).
    """
    ctrl = _controller(controller)
    ctl = ctl if ctl is not None else load_controllers()
    man = man if man is not None else load_manipulator()
    defaults, units = _defaults(ctrl, ctl, man.sampling.period_s), _units(ctrl, ctl)
    out = {}
    for name, value in defaults.items():
        if not (math.isfinite(value) and value > 0):
            raise ValueError(
                f"controller {ctrl.name!r} is not allowed; its default {name} = {value!r} is not a positive finite "
                f"number, so no factor around it spans a slider (method1 and method2 have five)"
            )
        out[name] = GainRange(name, value, value / RANGE_FACTOR, value * RANGE_FACTOR, units[name])
    return out


def update(
    controller: str | Controller = "method2",
    gains: Mapping[str, float] | None = None,
    *,
    man: Manipulator | None = None,
    ctl: Controllers | None = None,
    exp: Experiments | None = None,
) -> dict:
    """The explorer's callback: the step (Figs. 7, 14) and the 10 s circle (Figs. 5, 12) with ``gains``.

    Parameters
    ----------
    controller : str or Controller
        A controller with the parameters :data:`GAINS` (``method1``, ``method2``).
    gains : mapping, optional
        Values of :data:`GAINS` by name, over the controller's defaults (Table I).
    man, ctl, exp : parameter sets (default: the files of ``models/``; pass them to save re-reading).

    Returns
    -------
    dict
        ``controller`` (its name), ``gains`` (all five, as simulated), ``step`` and ``circle`` (the
        :class:`pbsm.Result` of each), ``metrics``: ``{"step": {...}, "circle": {...}}`` with the design's
        step metrics and ``q2_deviation_deg``, the circle's ``rms_error_mm`` and ``max_error_mm``, and for
        each ``peak_law_output`` (the largest law output from t = 0, eq. 12 or 21: a norm for the Cartesian
        law, per joint for the joint law; the limit's unit).

    Raises
    ------
    ValueError
        One line naming a gain that is not one of :data:`GAINS` or a value the law refuses (for example
        a negative gain or a limit <= 0); a run that diverges (:class:`pbsm.scenarios.simulate.DivergenceError`).
    """
    ctrl = _controller(controller)
    if gains is None:
        gains = {}
    if not isinstance(gains, Mapping):
        raise ValueError(f"gains {gains!r} are not allowed; they must be a mapping of {', '.join(GAINS)} to numbers")
    for key in gains:
        if key not in GAINS:
            raise ValueError(f"gain {key!r} is not allowed; the explorer sets {', '.join(GAINS)}")
    man = man if man is not None else load_manipulator()
    ctl = ctl if ctl is not None else load_controllers()
    exp = exp if exp is not None else load_experiments()
    T = man.sampling.period_s
    values = dict(zip(ctrl.param_names, ctrl.parameters(ctl, T, dict(gains)).tolist(), strict=True))  # validates
    chosen = {g: values[g] for g in GAINS}
    sets = {"man": man, "ctl": ctl, "exp": exp}
    step = run("step", ctrl, gains=chosen, **sets)
    circle = run("circle", ctrl, period_s=exp.circle.period_slow_s, gains=chosen, **sets)  # Figs. 5, 12: 10 s
    ms, mc = compute_metrics(step, exp), compute_metrics(circle, exp)
    metrics = {
        "step": {k: ms[k] for k in _STEP_KEYS} | {"peak_law_output": _peak_law(ctrl, step)},
        "circle": {k: mc[k] for k in _CIRCLE_KEYS} | {"peak_law_output": _peak_law(ctrl, circle)},
    }
    return {"controller": ctrl.name, "gains": chosen, "step": step, "circle": circle, "metrics": metrics}


def _law_output(ctrl: Controller, res) -> np.ndarray:
    """The law's output as the limit bounds it: the norm of the Cartesian force (eq. 12), else per joint (eq. 21)."""
    f = res.f_law
    return np.hypot(f[:, 0], f[:, 1])[:, None] if ctrl.law == "cartesian" else np.abs(f)


def _peak_law(ctrl: Controller, res) -> float:
    return float(_law_output(ctrl, res)[res.t >= 0].max())


def _fmt(value, spec: str, unit: str) -> str:
    return "never" if value is None else f"{value:{spec}} {unit}"


def summary(runs: dict, ctl: Controllers | None = None) -> str:
    """Two lines for people: the gains of ``runs`` (:func:`update`) with their units, and their metrics."""
    ctl = ctl if ctl is not None else load_controllers()
    units = _units(get_controller(runs["controller"]), ctl)
    gains = ", ".join(f"{SYMBOLS[g]} = {v:.3g} {units[g]}".rstrip() for g, v in runs["gains"].items())
    s, c = runs["metrics"]["step"], runs["metrics"]["circle"]
    law, period = units["limit"], runs["circle"].meta["period_s"]
    return (
        f"{style.label(runs['controller'])}: {gains}\n"
        f"step: overshoot {s['overshoot_deg']:.2f} deg, rise {_fmt(s['rise_time_s'], '.2f', 's')}, "
        f"settling {_fmt(s['settling_time_s'], '.2f', 's')}, peak joint speed {s['peak_joint_speed_rad_s']:.2f} rad/s, "
        f"q2 off by {s['q2_deviation_deg']:.1f} deg, peak law output {s['peak_law_output']:.3g} {law}; "
        f"{period:g} s circle: rms {c['rms_error_mm']:.1f} mm, max {c['max_error_mm']:.1f} mm"
    )


def figure(figsize=(11.0, 6.5)):
    """A figure (not registered with pyplot, so nothing shows it unasked) and its four axes for :func:`draw`:
    ``{"step_q1", "step_q2", "step_law", "circle_error"}``."""
    with style.figure_style():
        fig = Figure(figsize=figsize, layout="constrained")
        axes = fig.subplot_mosaic([["step_q1", "step_law"], ["step_q2", "circle_error"]])
    return fig, axes


def draw(
    axes: Mapping,
    runs: dict,
    baseline: dict | None = None,
    ctl: Controllers | None = None,
    baseline_label: str = "Table I",
) -> None:
    """Draw ``runs`` (:func:`update`) on ``axes`` (as :func:`figure` gives them), clearing what they held;
    ``baseline`` (another :func:`update`, by default Table I's) is drawn thin and pale beside it, labelled
    ``baseline_label``.

    The step from the settled arm (t >= 0) with q1 and the held q2 against the reference, the law's
    output on the step against the limit, and the tip error of the 10 s circle with the first period,
    which the rms leaves out, shaded.
    """
    need = ("step_q1", "step_q2", "step_law", "circle_error")
    missing = [k for k in need if k not in axes]
    if missing:
        raise ValueError(f"axes {', '.join(missing)} are missing; draw needs {', '.join(need)} (see figure())")
    ctl = ctl if ctl is not None else load_controllers()
    ctrl = get_controller(runs["controller"])
    units = _units(ctrl, ctl)
    colour = style.color(ctrl.name)
    with style.figure_style():
        for ax in axes.values():
            ax.clear()  # inside figure_style: the axes take its grid again
        shown = [("these gains", runs, 1.6, 1.0)] + ([(baseline_label, baseline, 1.0, 0.4)] if baseline else [])
        step = runs["step"]
        on = step.t >= 0
        for j, key in ((0, "step_q1"), (1, "step_q2")):
            ax = axes[key]
            ax.plot(step.t[on], np.degrees(step.q_d[on, j]), ls="--", color=style.REFERENCE, lw=1, label="desired")
            for text, r, lw, alpha in shown:
                s_on = r["step"].t >= 0
                q = np.degrees(r["step"].q[s_on, j])
                ax.plot(r["step"].t[s_on], q, ls=style.joint_style(j), color=colour, lw=lw, alpha=alpha, label=text)
            ax.set_ylabel(f"q{j + 1} (deg)")
            ax.set_xlim(0.0, step.t[-1])
        axes["step_q2"].set_xlabel("t (s)")
        m = runs["metrics"]["step"]
        axes["step_q1"].set_title(
            f"step: overshoot {m['overshoot_deg']:.2f} deg, rise {_fmt(m['rise_time_s'], '.2f', 's')}, "
            f"peak {m['peak_joint_speed_rad_s']:.2f} rad/s"
        )
        axes["step_q2"].set_title(f"the held joint: q2 off by up to {m['q2_deviation_deg']:.1f} deg")

        ax = axes["step_law"]
        signed = ctrl.law != "cartesian"  # the joint law's output per joint, the Cartesian force's norm
        law = step.f_law if signed else _law_output(ctrl, step)
        for j, name in enumerate(["joint 1", "joint 2"] if signed else ["|f|"]):
            ax.plot(step.t[on], law[on, j], ls=style.joint_style(j), color=colour, label=name)
        limit = runs["gains"]["limit"]
        if math.isfinite(limit):
            for sign in (1, -1) if signed else (1,):
                ax.axhline(sign * limit, color=style.REFERENCE, lw=0.8, ls=":", label="limit" if sign == 1 else None)
        ax.set_ylabel(f"law output ({units['limit']})")
        ax.set_xlim(0.0, step.t[-1])
        ax.set_xlabel("t (s)")
        ax.set_title(f"step: the law's output, peak {m['peak_law_output']:.3g} {units['limit']}")

        ax = axes["circle_error"]
        circle = runs["circle"]
        period = circle.meta["period_s"]
        style.shade_excluded(ax, 0.0, period, "first period: not in the rms")
        for text, r, lw, alpha in shown:
            ax.plot(r["circle"].t, 1e3 * r["circle"].tip_error, color=colour, lw=lw, alpha=alpha, label=text)
        c = runs["metrics"]["circle"]
        ax.set_title(f"{period:g} s circle: rms {c['rms_error_mm']:.1f} mm, max {c['max_error_mm']:.1f} mm")
        ax.set_ylabel("|r_d - r| (mm)")
        ax.set_xlabel("t (s)")
        ax.set_xlim(0.0, circle.t[-1])
        _figure_legend(axes["step_q1"].figure, axes.values())
        gains = ", ".join(f"{SYMBOLS[g]} = {v:.3g} {units[g]}".rstrip() for g, v in runs["gains"].items())
        axes["step_q1"].figure.suptitle(f"{style.label(ctrl.name)}: {gains}", fontsize=style.RC["axes.titlesize"])


def _figure_legend(fig, axes) -> None:
    """One legend for the four panels, below them, so that it covers no curve whatever the gains draw (a
    legend inside a panel hid the oscillation of a stiff Kp); the one of the previous draw is replaced."""
    for old in list(fig.legends):
        old.remove()
    entries: dict = {}
    for ax in axes:
        for handle, label in zip(*ax.get_legend_handles_labels(), strict=True):
            entries.setdefault(label, handle)
    fig.legend(
        entries.values(), entries.keys(), loc="outside lower center", ncol=len(entries), fontsize=style.LEGEND_FONTSIZE
    )


def _png(fig) -> bytes:
    buf = io.BytesIO()
    FigureCanvasAgg(fig).print_png(buf)
    return buf.getvalue()


class Explorer:
    """The state behind the widget: the controller and parameter sets, the Table I runs, the figure and
    the last runs drawn.  :meth:`set_gains` is the sliders' callback."""

    def __init__(
        self,
        controller: str | Controller = "method2",
        *,
        man: Manipulator | None = None,
        ctl: Controllers | None = None,
        exp: Experiments | None = None,
    ):
        self.ctl = ctl if ctl is not None else load_controllers()
        self.sets = {
            "man": man if man is not None else load_manipulator(),
            "ctl": self.ctl,
            "exp": exp if exp is not None else load_experiments(),
        }
        self.ranges = slider_ranges(controller, self.ctl, self.sets["man"])
        self.controller = get_controller(controller).name
        self.baseline = update(self.controller, **self.sets)
        self.fig, self.axes = figure()
        self.last = self.baseline
        draw(self.axes, self.last, None, self.ctl)
        # lay the figure out once and keep it: the constrained layout costs as much as a draw, and what
        # changes with the gains (the curves, numbers in the titles) needs no new margins
        FigureCanvasAgg(self.fig).draw()
        self.fig.set_layout_engine("none")

    def set_gains(self, gains: Mapping[str, float]) -> dict:
        """Re-simulate with ``gains`` (:func:`update`) and redraw, with Table I beside; the runs."""
        self.last = update(self.controller, gains, **self.sets)
        draw(self.axes, self.last, self.baseline, self.ctl)
        return self.last

    def png(self) -> bytes:
        """The figure as PNG bytes (drawn by Agg, whatever backend pyplot uses)."""
        return _png(self.fig)


def explorer(
    controller: str | Controller = "method2",
    *,
    man: Manipulator | None = None,
    ctl: Controllers | None = None,
    exp: Experiments | None = None,
):
    """Sliders for the five gains of ``controller`` over the figure of :func:`draw`, in an ipywidgets box.

    A slider's release calls :meth:`Explorer.set_gains` with every slider's value and shows the new
    figure and :func:`summary`; a refused value or a diverging run shows its one-line message instead.
    The box's children: a box of the sliders and a reset button (back to Table I), the summary
    (``HTML``), the figure (``Image``, PNG).
    """
    import ipywidgets as widgets  # only the widget needs it; update() and draw() do not

    state = Explorer(controller, man=man, ctl=ctl, exp=exp)
    sliders = {}
    for name, rng in state.ranges.items():
        lo, hi = math.log10(rng.lo), math.log10(rng.hi)
        sliders[name] = widgets.FloatLogSlider(
            value=rng.default,
            base=10,
            min=lo,
            max=hi,
            step=(hi - lo) / SLIDER_STEPS,
            description=rng.label,
            readout_format=".3g",
            continuous_update=False,
            style={"description_width": "initial"},
            layout=widgets.Layout(width="460px"),
        )
    status = widgets.HTML(_status(summary(state.last, state.ctl)))
    image = widgets.Image(value=state.png(), format="png")
    reset = widgets.Button(description="Table I", tooltip="back to the controller's defaults")
    resetting = False

    def refresh(_change=None):
        if resetting:  # one re-simulation for the reset, not one per slider
            return
        try:
            state.set_gains({name: s.value for name, s in sliders.items()})
        except ValueError as err:
            status.value = f"<b>{html.escape(str(err))}</b>"
            return
        image.value = state.png()
        status.value = _status(summary(state.last, state.ctl))

    def to_defaults(_button=None):
        nonlocal resetting
        resetting = True
        try:
            for name, s in sliders.items():
                s.value = state.ranges[name].default
        finally:
            resetting = False
        refresh()

    for s in sliders.values():
        s.observe(refresh, names="value")
    reset.on_click(to_defaults)
    controls = widgets.HBox([widgets.VBox(list(sliders.values())), reset])
    return widgets.VBox([controls, status, image])


def _status(text: str) -> str:
    return "<br>".join(html.escape(line) for line in text.splitlines())
