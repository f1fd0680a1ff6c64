"""Figures of the model and the experiments (matplotlib), named after the paper's figures."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

from pbsm.faces import style
from pbsm.params import Experiments, Manipulator
from pbsm.physics import actuation, arm, muscle_points, ppam
from pbsm.scenarios import trajectories

__all__ = [
    "draw_arm",
    "fig03_configuration",
    "fig04_torque_functions",
    "ppam_functions",
    "gravity_delta_p_map",
    "MODEL_FIGURES",
    "fig_joint_tracking",
    "fig_tip_errors",
    "fig_step",
    "fig_switch",
    "fig_push",
    "push_animation",
    "paper_figures",
]


def draw_arm(ax, man: Manipulator, q, color="C0", label=None, alpha=1.0):
    """Draw the two links of the arm at joint angles ``q`` (rad) on ``ax``."""
    elbow = np.asarray(arm.elbow_position(man.arm)(q)).ravel()
    tip = np.asarray(arm.forward_kinematics(man.arm)(q)).ravel()
    xs, ys = [0.0, elbow[0], tip[0]], [0.0, elbow[1], tip[1]]
    ax.plot(xs, ys, "-o", color=color, lw=3, ms=6, label=label, alpha=alpha)
    return tip


def fig03_configuration(man: Manipulator, exp: Experiments):
    """Fig. 3: the inverse elbow configuration with the muscles numbered and the joint angles marked.

    The arm at the two poses of the step test (q1 = 30 and 70 deg, q2 = -80 deg), the 20 cm circle,
    the four muscles at the first pose (:func:`pbsm.physics.muscle_points.muscle_points`: the PPAMs
    thick, the rigid connector thin, muscles 1, 2 on joint 1 and 3, 4 on joint 2, the odd one of a
    pair pulling its angle up), and q1 (from the horizontal) and q2 (from link 1) with their sign:
    both counter-clockwise positive, q2 < 0 in the inverse elbow.
    """

    angle_color = style.SPARE[1]

    def _angle_arc(centre, radius, start, stop, text, at):
        """An arc from ``start`` to ``stop`` (rad) about ``centre``, arrow head at ``stop``, ``text`` at ``at``."""
        th = np.linspace(start, stop, 40)
        xs, ys = centre[0] + radius * np.cos(th), centre[1] + radius * np.sin(th)
        ax.plot(xs, ys, color=angle_color, lw=1.4)
        ax.annotate(
            "", (xs[-1], ys[-1]), (xs[-4], ys[-4]), arrowprops={"arrowstyle": "-|>", "color": angle_color, "lw": 1.4}
        )
        ax.text(
            *at,
            text,
            color=angle_color,
            ha="center",
            va="center",
            fontsize=11,
            bbox={"fc": "white", "ec": "none", "pad": 1},
        )

    s, c = exp.step, exp.circle
    with style.figure_style():
        fig, ax = plt.subplots(figsize=(7.5, 7))
        pts, _ = trajectories.circle_point(c, np.linspace(0.0, 2 * math.pi, 200))
        ax.plot(pts[:, 0], pts[:, 1], "--", color=style.REFERENCE, label=f"circle, {c.diameter_m * 100:.0f} cm")
        q_hi = np.radians([s.q1_high_deg, s.q2_deg])
        draw_arm(ax, man, q_hi, color="0.6", label=f"q = ({s.q1_high_deg:.0f}, {s.q2_deg:.0f}) deg", alpha=0.7)
        q = np.radians([s.q1_low_deg, s.q2_deg])
        draw_arm(ax, man, q, color="0.15", label=f"q = ({s.q1_low_deg:.0f}, {s.q2_deg:.0f}) deg, with its muscles")
        mp = muscle_points.muscle_points(man, q)
        groups = man.muscle_groups
        # the + muscle (p_m + dp) and the - muscle (p_m - dp) of a pair: colours no controller uses
        side_colors = (style.SPARE[0], style.SPARE[3])
        for i in range(4):
            col = side_colors[i % 2]
            a, e, lv = mp.anchor[i], mp.membrane_end[i], mp.lever[i]
            n = groups[i // 2].n_series
            seams = [a + (e - a) * k / n for k in range(n + 1)]
            label = ("muscles 1, 3: p_m + dp (pull q up)", "muscles 2, 4: p_m - dp (pull q down)")[i] if i < 2 else None
            ax.plot([a[0], e[0]], [a[1], e[1]], color=col, lw=6, solid_capstyle="butt", label=label)
            ax.plot([p[0] for p in seams], [p[1] for p in seams], "o", color="white", ms=3, mec=col)
            ax.plot([e[0], lv[0]], [e[1], lv[1]], color=col, lw=1.2)
            ax.plot(*a, "s", color="0.3", ms=4)
            # the number beside the middle of the PPAMs, on the outer side of the pair
            mid = 0.5 * (a + e)
            other = 0.5 * (mp.anchor[i ^ 1] + mp.membrane_end[i ^ 1])
            out = (mid - other) / np.linalg.norm(mid - other)
            ax.text(*(mid + 0.03 * out), str(i + 1), color=col, ha="center", va="center", fontsize=12, weight="bold")
        for j in range(2):  # the levers, on the distal body, through the joint
            ax.plot(mp.lever[2 * j : 2 * j + 2, 0], mp.lever[2 * j : 2 * j + 2, 1], color="0.15", lw=2.5)
        elbow = np.asarray(arm.elbow_position(man.arm)(q)).ravel()
        r1, r2 = 0.05, 0.08
        ax.plot([0.0, 0.13], [0.0, 0.0], ":", color="0.3", lw=1)  # the horizontal, q1's zero
        _angle_arc((0.0, 0.0), r1, 0.0, q[0], "q1 > 0", (0.085, -0.02))
        ext = elbow + 0.14 * np.array([math.cos(q[0]), math.sin(q[0])])  # link 1 extended, q2's zero
        ax.plot([elbow[0], ext[0]], [elbow[1], ext[1]], ":", color="0.3", lw=1)
        mid = q[0] + 0.5 * q[1]
        _angle_arc(elbow, r2, q[0], q[0] + q[1], "q2 < 0", elbow + 1.45 * r2 * np.array([math.cos(mid), math.sin(mid)]))
        ax.text(
            0.02,
            0.98,
            "q1: link 1 from the horizontal\nq2: link 2 from link 1\nboth counter-clockwise positive",
            transform=ax.transAxes,
            va="top",
            fontsize=style.LEGEND_FONTSIZE,
            bbox={"fc": "white", "ec": "0.7"},
        )
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.1)  # room for the note on the angles above the arm
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m, up)")
        ax.set_title("Fig. 3: inverse elbow configuration (q2 < 0), muscles 1-4")
        ax.legend(loc="lower right", fontsize=style.LEGEND_FONTSIZE)
    return fig


def fig04_torque_functions(man: Manipulator, n: int = 201):
    """Fig. 4: the torque functions m_1..m_4 (N m/bar) over the joint ranges."""
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    m = actuation.torque_functions(man)
    joints = (man.arm.joint1, man.arm.joint2)
    for j, ax in enumerate(axes):
        deg = np.linspace(joints[j].min_deg, joints[j].max_deg, n)
        rest = (man.muscles_joint2.neutral_angle_deg, man.muscles_joint1.neutral_angle_deg)[j]
        qs = np.zeros((2, n))
        qs[j] = np.radians(deg)
        qs[1 - j] = math.radians(rest)
        vals = np.asarray(m.map(n)(qs))
        for i in (2 * j, 2 * j + 1):
            ax.plot(deg, vals[i], label=f"m_{i + 1}(q_{j + 1})")
        ax.axhline(0.0, color="0.7", lw=0.8)
        ax.set_xlabel(f"q_{j + 1} (deg)")
        ax.set_ylabel("torque function (N m/bar)")
        ax.legend()
    fig.suptitle("Fig. 4: torque functions")
    fig.tight_layout()
    return fig


def ppam_functions(l0_over_R: float, n: int = 60):
    """``f_t`` and ``f_v``: the exact membrane against the smooth fit, with the fit's relative error."""
    pf = ppam.fit(l0_over_R)
    eps = np.linspace(pf.window[0], pf.window[1], n)
    ft, fv = ppam.force_function(eps, l0_over_R), ppam.volume_function(eps, l0_over_R)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    axes[0].plot(eps, ft, "k.", label="exact")
    axes[0].plot(eps, ppam.force_fit(eps, pf), "C1-", label="fit")
    axes[0].set_ylabel("f_t = F / (p l0^2)")
    axes[1].plot(eps, fv, "k.", label="exact")
    axes[1].plot(eps, ppam.volume_fit(eps, pf), "C1-", label="fit")
    axes[1].set_ylabel("f_v = V / l0^3")
    axes[2].plot(eps, 100 * (ppam.force_fit(eps, pf) / ft - 1), label="f_t")
    axes[2].plot(eps, 100 * (ppam.volume_fit(eps, pf) / fv - 1), label="f_v")
    axes[2].set_ylabel("fit error (%)")
    for ax in axes:
        ax.set_xlabel("contraction eps")
        ax.legend()
    fig.suptitle(f"PPAM, l0/R = {l0_over_R:g}")
    fig.tight_layout()
    return fig


MODEL_FIGURES = {
    "fig03_configuration": lambda man, exp: fig03_configuration(man, exp),
    "fig04_torque_functions": lambda man, exp: fig04_torque_functions(man),
}


def gravity_delta_p_map(man: Manipulator, dp_params, exp: Experiments, n: int = 61):
    """Eq. (16) with ``tau = g(q)``: the Delta-p that holds the arm still, over the joint ranges."""
    j1, j2 = man.arm.joint1, man.arm.joint2
    q1 = np.radians(np.linspace(j1.min_deg, j1.max_deg, n))
    q2 = np.radians(np.linspace(j2.min_deg, j2.max_deg, n))
    g1, g2 = np.meshgrid(q1, q2)
    qs = np.vstack([g1.ravel(), g2.ravel()])
    grav = np.asarray(arm.gravity(man.arm).map(qs.shape[1])(qs))
    conv = actuation.torque_to_delta_p(man, dp_params).map(qs.shape[1])
    dp = np.asarray(conv(qs, grav, dp_params.mean_pressure_bar))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    c = exp.circle
    circle_q = arm.inverse_kinematics(man.arm, trajectories.circle_point(c, np.linspace(0, 2 * math.pi, 200))[0])
    for j, ax in enumerate(axes):
        im = ax.pcolormesh(
            np.degrees(g1), np.degrees(g2), dp[j].reshape(g1.shape), cmap="RdBu_r", shading="auto", vmin=-1.2, vmax=1.2
        )
        ax.plot(np.degrees(circle_q[:, 0]), np.degrees(circle_q[:, 1]), "k--", lw=1, label="circle")
        ax.plot([exp.step.q1_low_deg, exp.step.q1_high_deg], [exp.step.q2_deg] * 2, "ko", label="step poses")
        ax.set_xlabel("q1 (deg)")
        ax.set_title(f"gravity-compensation dp_{j + 1} (bar)")
        fig.colorbar(im, ax=ax)
    axes[0].set_ylabel("q2 (deg)")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- experiments
def _events(ax, res):
    for ev in res.events:
        ax.axvline(ev, color="0.75", lw=0.8, ls="--")


def fig_joint_tracking(res, title: str):
    """Measured and desired joint angles against time (Figs. 5, 12)."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for j, col in ((0, "C0"), (1, "C1")):
        ax.plot(res.t, np.degrees(res.q_d[:, j]), color=col, ls="--", lw=1, label=f"q{j + 1} desired")
        ax.plot(res.t, np.degrees(res.q[:, j]), color=col, label=f"q{j + 1} measured")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("joint angle (deg)")
    ax.set_title(title)
    ax.legend(ncol=2, fontsize=8)
    fig.tight_layout()
    return fig


def fig_tip_errors(results: dict, title: str, ymax_mm: float | None = None):
    """Tip position error ``|r_d - r|`` against time for several runs (Figs. 6, 13)."""
    fig, ax = plt.subplots(figsize=(8, 3.6))
    for label, res in results.items():
        ax.plot(res.t, 1e3 * res.tip_error, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|r_d - r| (mm)")
    if ymax_mm is not None:
        ax.set_ylim(0, ymax_mm)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def fig_step(results: dict, title: str):
    """Joint angles answering the step of q1 (Figs. 7, 8, 14)."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    first = next(iter(results.values()))
    for j, ax in enumerate(axes):
        ax.plot(first.t, np.degrees(first.q_d[:, j]), "k--", lw=1, label="desired")
        for label, res in results.items():
            ax.plot(res.t, np.degrees(res.q[:, j]), label=label)
        ax.set_ylabel(f"q{j + 1} (deg)")
        _events(ax, first)
    axes[0].legend(fontsize=8)
    axes[1].set_xlabel("t (s)")
    axes[0].set_title(title)
    fig.tight_layout()
    return fig


def fig_switch(results: dict, title: str):
    """Tip coordinates through the discontinuous change of circle (Figs. 9, 15)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [2, 1]})
    first = next(iter(results.values()))
    for i in range(2):
        axes[0].plot(first.t, 100 * first.r_d[:, i], "k--", lw=1, label="desired" if i == 0 else None)
    for label, res in results.items():
        for i, name in enumerate("xy"):
            axes[0].plot(res.t, 100 * res.r[:, i], label=f"{name}, {label}")
        axes[1].plot(100 * res.r[:, 0], 100 * res.r[:, 1], lw=1, label=label)
    axes[1].plot(100 * first.r_d[:, 0], 100 * first.r_d[:, 1], "k--", lw=0.8)
    _events(axes[0], first)
    axes[0].set_xlabel("t (s)")
    axes[0].set_ylabel("tip position (cm)")
    axes[0].legend(fontsize=7, ncol=2)
    axes[1].set_aspect("equal")
    axes[1].set_xlabel("x (cm)")
    axes[1].set_ylabel("y (cm)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def fig_push(results: dict, title: str):
    """Tip distance from the target while pushed and released (Figs. 10, 16)."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    first = next(iter(results.values()))
    for label, res in results.items():
        axes[0].plot(res.t, 100 * np.hypot(*(res.r - res.r_d).T), label=label)
        axes[1].plot(res.t, np.hypot(*res.dr.T), label=label)
    for ax in axes:
        _events(ax, first)
        held = first.hand_active
        ax.fill_between(first.t, 0, 1, where=held, transform=ax.get_xaxis_transform(), color="0.92", lw=0)
    axes[0].set_ylabel("distance to target (cm)")
    axes[1].set_ylabel("tip speed (m/s)")
    axes[1].set_xlabel("t (s)   (grey: hand holding; dashed: release)")
    axes[0].legend(fontsize=8)
    axes[0].set_title(title)
    fig.tight_layout()
    return fig


def push_animation(man: Manipulator, res, every: int = 40):
    """The push test as a matplotlib animation: the arm, the target (+) and the hand (square) while it holds."""
    from matplotlib import animation

    fig, ax = plt.subplots(figsize=(4.5, 4), dpi=60)
    elbow = np.asarray(arm.elbow_position(man.arm).map(res.t.size)(res.q.T)).T
    (links,) = ax.plot([], [], "-o", lw=3, color="C0")
    (grip,) = ax.plot([], [], "s", color="C3", ms=6)
    ax.plot(*res.r_d[0], "k+", ms=14)
    label = ax.text(0.02, 0.95, "", transform=ax.transAxes)
    ax.set_xlim(-0.05, 0.65)
    ax.set_ylim(-0.25, 0.4)
    ax.set_aspect("equal")
    frames = range(0, res.t.size, every)

    def draw(k):
        links.set_data([0, elbow[k, 0], res.r[k, 0]], [0, elbow[k, 1], res.r[k, 1]])
        grip.set_data([res.r[k, 0]], [res.r[k, 1]])
        grip.set_visible(bool(res.hand_active[k]))  # the hand holds the tip
        label.set_text(f"t = {res.t[k]:.1f} s")
        return links, grip, label

    anim = animation.FuncAnimation(fig, draw, frames=frames, interval=every, blit=True)
    plt.close(fig)
    return anim


def paper_figures(results: dict, exp: Experiments) -> dict:
    """Figures 5-16 from a ``{(experiment, controller, period_s): Result}`` mapping (see
    :func:`pbsm.scenarios.experiments.run_all`); names follow the paper's figure numbers."""
    slow, fast = exp.circle.period_slow_s, exp.circle.period_fast_s
    figs = {}
    err_max = (
        1e3 * 1.1 * max(results[("circle", c, p)].tip_error.max() for c in ("method1", "method2") for p in (slow, fast))
    )
    for c, (f_joint, f_err, f_step, f_switch, f_push) in {
        "method1": ("fig05", "fig06", "fig07", "fig09", "fig10"),
        "method2": ("fig12", "fig13", "fig14", "fig15", "fig16"),
    }.items():
        figs[f"{f_joint}_{c}_circle_joints"] = fig_joint_tracking(
            results[("circle", c, slow)], f"Fig. {f_joint[3:]}: {c}, circle of period {slow:g} s"
        )
        figs[f"{f_err}_{c}_circle_errors"] = fig_tip_errors(
            {f"period {p:g} s": results[("circle", c, p)] for p in (slow, fast)},
            f"Fig. {f_err[3:]}: {c}, tip error on the circle",
            ymax_mm=err_max,
        )
        figs[f"{f_step}_{c}_step"] = fig_step({c: results[("step", c, None)]}, f"Fig. {f_step[3:]}: {c}, step of q1")
        figs[f"{f_switch}_{c}_switch"] = fig_switch(
            {c: results[("switch", c, None)]}, f"Fig. {f_switch[3:]}: {c}, discontinuous change of circle"
        )
        figs[f"{f_push}_{c}_push"] = fig_push(
            {c: results[("push", c, None)]}, f"Fig. {f_push[3:]}: {c}, pushed and released"
        )
    figs["fig08_pid_step"] = fig_step(
        {c: results[("step", c, None)] for c in ("pid-cartesian", "pid-joint")},
        "Fig. 8: PID + gravity compensation, step of q1",
    )
    return figs
