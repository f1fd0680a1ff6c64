"""Figures and the fault table of the robustness study (notebook 06): the model-error sweep and the faults.

Every controller keeps its colour of :mod:`pbsm.faces.style`; a fault's shading is the period in which
the run's own fault inputs differ from a healthy run's (:func:`pbsm.scenarios.faults.active_periods`).
"""

from __future__ import annotations

import textwrap

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from pbsm.control import controllers
from pbsm.faces import style
from pbsm.params import Controllers, Manipulator
from pbsm.scenarios import faults, metrics

__all__ = [
    "largest_static_error",
    "sweep_boxplots",
    "static_error_scatter",
    "fault_rows",
    "fault_time_series",
    "peak_speed_bars",
]

_SHADE_TEXT = {"restart": "controller off", "sensor-glitch": "fault (one sample)"}
_MIN_VISIBLE = 0.01  # a fault shorter than this share of the time axis also gets a line, to be seen


def _tick_label(controller: str) -> str:
    return textwrap.fill(style.label(controller), 11)


def largest_static_error(man: Manipulator, ctl: Controllers, q_path, mus, every: int = 200) -> np.ndarray:
    """Per run (a column of ``mus``), the largest static Delta-p error (bar) of the controller's gravity
    and muscle-spring compensation over the poses ``q_path[::every]`` (rad, ``(N, 2)``), both joints:
    :func:`pbsm.control.controllers.gravity_compensation_error`."""
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every {every!r} is not allowed; it must be a positive integer")
    gc_error = controllers.gravity_compensation_error(man, ctl)
    q = np.asarray(q_path, dtype=float)[::every]
    mus = np.asarray(mus, dtype=float)
    err = gc_error.map(q.shape[0])
    return np.array([np.abs(np.asarray(err(q.T, np.tile(mus[:, [b]], q.shape[0])))).max() for b in range(mus.shape[1])])


@style.figure_style()
def sweep_boxplots(sweeps: dict, names, experiment: str = "circle (10 s)"):
    """Rms tip error on ``experiment`` (log) and the step's peak tip speed over the sweep's runs, one
    box per controller in its colour.  ``sweeps``: controller -> record of
    :func:`pbsm.scenarios.sweep.model_error_sweep`."""
    names = list(names)
    first = sweeps[names[0]]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    panels = (
        (experiment, "rms_error_mm", f"rms tip error (mm), {experiment}"),
        ("step", "peak_tip_speed_m_s", "peak tip speed (m/s), step"),
    )
    for ax, (exp_name, key, ylabel) in zip(axes, panels, strict=True):
        data = [sweeps[c]["per_run"][exp_name][key] for c in names]
        box = ax.boxplot(data, tick_labels=[_tick_label(c) for c in names], patch_artist=True)
        for patch, c in zip(box["boxes"], names, strict=True):
            patch.set_facecolor(style.color(c))
            patch.set_alpha(0.6)
        for med in box["medians"]:
            med.set_color("k")
        ax.set_ylabel(ylabel)
    axes[0].set_yscale("log")
    fig.suptitle(f"{first['runs']} runs with sampled model errors (seed {first['seed']})")
    fig.tight_layout()
    return fig


@style.figure_style()
def static_error_scatter(worst_error_bar, rms_mm, limit_bar: float, lost_mm: float, controller: str = "method2"):
    """Each run's rms tip error against its largest static Delta-p error, with the law's limit
    ``limit_bar`` and the rms error ``lost_mm`` above which the run has lost the circle."""
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.semilogy(worst_error_bar, rms_mm, "o", color=style.color(controller), label=style.label(controller))
    ax.axvline(limit_bar, color="k", ls="--", lw=0.8, label=f"Δp_lm = {limit_bar:g} bar")
    ax.axhline(lost_mm, color="0.5", ls=":", lw=0.8, label=f"lost the circle: rms above {lost_mm:g} mm")
    ax.set_xlabel("largest static Δp_gc error along the circle (bar)")
    ax.set_ylabel("rms tip error, 10 s circle (mm)")
    ax.legend(fontsize=style.LEGEND_FONTSIZE)
    fig.tight_layout()
    return fig


def fault_rows(recs: dict, runs: dict, settle_s: float) -> list[str]:
    """The fault table as lines of text: peak tip speed and largest error from the onset, whether the
    arm recovered (within 5 mm of the reference and slower than 5 mm/s over the last ``settle_s``), the
    recovery time (from the fault's end until within 5 mm for good) only where it recovered, and the
    largest error and tip speed over the last ``settle_s`` ("end", which say why a run did not recover).

    ``recs``: ``(fault, controller) -> metrics`` of :func:`pbsm.scenarios.experiments.report`;
    ``runs``: the same keys -> :class:`pbsm.scenarios.simulate.Result`.
    """
    if set(recs) != set(runs):
        raise ValueError("recs and runs must have the same (fault, controller) keys")
    head = (
        f"{'fault':14s} {'controller':14s} {'peak m/s':>9s} {'max err mm':>10s} {'recovered':>9s} "
        f"{'recovery s':>10s} | {'end err mm':>10s} {'end speed mm/s':>14s}"
    )
    rows = [head]
    for key, m in recs.items():
        res = runs[key]
        last = res.t >= res.t[-1] - settle_s
        err_mm = 1e3 * float(res.tip_error[last].max())
        speed_mm_s = 1e3 * float(np.hypot(*res.dr[last].T).max())
        rt = "—" if not m["recovered"] or m["recovery_time_s"] is None else f"{m['recovery_time_s']:.2f}"
        rows.append(
            f"{key[0]:14s} {key[1]:14s} {m['peak_tip_speed_m_s']:9.3f} {m['max_error_mm']:10.1f} "
            f"{'yes' if m['recovered'] else 'no':>9s} {rt:>10s} | {err_mm:10.1f} {speed_mm_s:14.1f}"
        )
    return rows


def _shade(ax, kind: str, res, man: Manipulator):
    span = res.t[-1] - res.t[0]
    text = _SHADE_TEXT.get(kind, "fault active")
    for t0, t1 in faults.active_periods(res, man):
        style.shade_excluded(ax, t0, t1, text)
        if t1 - t0 < _MIN_VISIBLE * span:
            ax.axvline(t0, color="0.5", lw=1.5, zorder=0)


@style.figure_style()
def fault_time_series(runs: dict, kinds, names, man: Manipulator, healthy: dict | None = None):
    """One panel per fault: the tip error of every controller (its colour), the fault's active period
    shaded; ``healthy`` (``(fault, controller) -> Result`` of
    :func:`pbsm.scenarios.faults.run_healthy`) adds the same reference without the fault, dashed."""
    kinds, names = list(kinds), list(names)
    healthy = healthy or {}
    ncol = 3
    nrow = -(-len(kinds) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(14, 3.4 * nrow + 0.8), sharex=True, squeeze=False)
    for ax, kind in zip(axes.ravel(), kinds, strict=False):
        _shade(ax, kind, runs[(kind, names[0])], man)
        for c in names:
            res = runs[(kind, c)]
            ax.plot(res.t, 1e3 * res.tip_error, color=style.color(c), lw=1.1, label=style.label(c))
            if (kind, c) in healthy:
                h = healthy[(kind, c)]
                ax.plot(h.t, 1e3 * h.tip_error, color=style.color(c), lw=0.9, ls="--", alpha=0.8)
        ax.axhline(1e3 * metrics.TIP_BAND_M, color="0.3", lw=0.6, ls=":")
        ax.set_title(kind)
        ax.set_ylabel("tip error |r_d − r| (mm)")
    for ax in axes.ravel()[len(kinds) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    handles = [Line2D([], [], color=style.color(c), lw=1.5, label=style.label(c)) for c in names]
    handles.append(plt.Rectangle((0, 0), 1, 1, color=style.EXCLUDED, alpha=0.6, label="fault active / controller off"))
    handles.append(
        Line2D([], [], color="0.3", lw=0.6, ls=":", label=f"{1e3 * metrics.TIP_BAND_M:g} mm (recovered band)")
    )
    if healthy:
        handles.append(Line2D([], [], color="0.3", lw=0.9, ls="--", label="same reference, no fault"))
    fig.legend(handles=handles, loc="lower center", ncol=4, fontsize=style.LEGEND_FONTSIZE, frameon=False)
    fig.tight_layout(rect=(0, 0.09, 1, 1))
    return fig


@style.figure_style()
def peak_speed_bars(recs: dict, kinds, names, healthy_recs: dict | None = None):
    """Peak tip speed from each fault's onset, one bar per controller in its colour (log scale);
    ``healthy_recs`` (``(fault, controller) -> metrics`` of the healthy twins) marks the same reference
    without the fault with a black tick."""
    kinds, names = list(kinds), list(names)
    healthy_recs = healthy_recs or {}
    fig, ax = plt.subplots(figsize=(11, 4))
    width = 0.8 / len(names)
    x = np.arange(len(kinds))
    marks = []
    for i, c in enumerate(names):
        pos = x + (i - (len(names) - 1) / 2) * width
        ax.bar(
            pos, [recs[(k, c)]["peak_tip_speed_m_s"] for k in kinds], width, color=style.color(c), label=style.label(c)
        )
        marks += [
            (p, healthy_recs[(k, c)]["peak_tip_speed_m_s"])
            for p, k in zip(pos, kinds, strict=True)
            if (k, c) in healthy_recs
        ]
    if marks:
        px, py = zip(*marks, strict=True)
        ax.plot(px, py, "k_", ms=12, mew=2, ls="none", label="same reference, no fault")
    ax.set_xticks(x, kinds)
    ax.set_yscale("log")
    tallest = max(recs[(k, c)]["peak_tip_speed_m_s"] for k in kinds for c in names)
    ax.set_ylim(top=10.0 * max(tallest, 1.0))  # a decade above the tallest bar: room for the legend
    ax.set_ylabel("peak tip speed from the onset (m/s)")
    ax.legend(fontsize=style.LEGEND_FONTSIZE, ncol=3, loc="upper left")
    fig.tight_layout()
    return fig
