"""Figures of the model and the experiments (matplotlib), named after the paper's figures."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

from pbsm.faces import style
from pbsm.params import Controllers, Experiments, Manipulator, load_controllers
from pbsm.physics import actuation, arm, muscle_points, ppam
from pbsm.scenarios import claims, experiments, trajectories

__all__ = [
    "draw_arm",
    "fig03_configuration",
    "fig04_torque_functions",
    "ppam_functions",
    "gravity_delta_p_map",
    "MODEL_FIGURES",
    "proxy_situation",
    "fig02_proxy_cartesian",
    "fig11_proxy_joint",
    "fig_joint_tracking",
    "circle_error_ylim_mm",
    "speed_ylim",
    "switch_limits_cm",
    "push_distance_ylim_cm",
    "fig_tip_errors",
    "step_limits_deg",
    "fig_step",
    "fig_switch",
    "push_windows",
    "fig_push",
    "push_filmstrip",
    "fig_overview",
    "OVERVIEW_METRICS",
    "fig_metric_bars",
    "fig_claims_ensemble",
    "fig_tuning_front",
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
    "fig03_configuration": lambda man, ctl, exp: fig03_configuration(man, exp),
    "fig04_torque_functions": lambda man, ctl, exp: fig04_torque_functions(man),
}
"""The figures of the model alone, ``name -> make(man, ctl, exp)`` (the schematics of the proxy are added below)."""


@style.figure_style()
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
    span = float(np.max(np.abs(dp)))  # one symmetric colour scale for both joints, zero in the middle
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    c = exp.circle
    circle_q = arm.inverse_kinematics(man.arm, trajectories.circle_point(c, np.linspace(0, 2 * math.pi, 200))[0])
    for j, ax in enumerate(axes):
        im = ax.pcolormesh(
            np.degrees(g1),
            np.degrees(g2),
            dp[j].reshape(g1.shape),
            cmap="RdBu_r",
            shading="auto",
            vmin=-span,
            vmax=span,
        )
        ax.plot(np.degrees(circle_q[:, 0]), np.degrees(circle_q[:, 1]), "k--", lw=1, label="circle")
        ax.plot([exp.step.q1_low_deg, exp.step.q1_high_deg], [exp.step.q2_deg] * 2, "ko", label="step poses")
        ax.set_xlabel("q1 (deg)")
        ax.set_title(f"gravity-compensation dp_{j + 1} (bar)")
        fig.colorbar(im, ax=ax)
    axes[0].set_ylabel("q2 (deg)")
    axes[0].legend(loc="lower left", fontsize=style.LEGEND_FONTSIZE)
    fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- the proxy (Figs. 2, 11)
def proxy_situation(man: Manipulator, exp: Experiments, seed: int = 0) -> tuple[np.ndarray, ...]:
    """The hold of the push test (``seed``) that takes both joints furthest from the target pose (the
    largest smaller joint error): ``(q, q_d, r, r_d)``, the arm where the hand holds it and the target
    (rad, m)."""
    p = exp.push
    ref = experiments.reference("push", man, exp, seed=seed)
    cycle = p.drag_s + p.hold_s + p.release_s + p.rest_s
    best = None
    for i in range(p.n_pushes):
        k = int(np.searchsorted(ref.t, p.first_push_s + i * cycle + p.drag_s))  # dragged there, and held
        grip = ref.hand[k, 0:2]
        q = arm.inverse_kinematics(man.arm, grip)
        score = float(np.min(np.abs(ref.q_d[k] - q)))
        if best is None or score > best[0]:
            best = (score, q, ref.q_d[k], grip, ref.r_d[k])
    return best[1:]


def _clip_norm(v, limit: float):
    """``v`` shortened to length ``limit`` if longer."""
    n = float(np.linalg.norm(v))
    return v if n <= limit else v * (limit / n)


def _spring(ax, a, b, color, n: int = 8, width: float = 0.008, **kw):
    """A zig-zag spring from point ``a`` to point ``b`` (m)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.linalg.norm(d))
    u, nrm = d / length, np.array([-d[1], d[0]]) / length
    s = np.linspace(0.0, 1.0, 2 * n + 3)
    side = np.zeros_like(s)
    side[1:-1:2], side[2:-1:2] = 1.0, -1.0
    side[[0, 1, -2, -1]] = 0.0
    pts = a + np.outer(s * length, u) + np.outer(side * width, nrm)
    return ax.plot(pts[:, 0], pts[:, 1], color=color, lw=1.5, **kw)


def _arc_spring(ax, centre, radius: float, a0: float, a1: float, color, n: int = 7, amp: float = 0.006, **kw):
    """A zig-zag torsional spring around ``centre`` from angle ``a0`` to ``a1`` (rad)."""
    s = np.linspace(0.0, 1.0, 2 * n + 3)
    side = np.zeros_like(s)
    side[1:-1:2], side[2:-1:2] = 1.0, -1.0
    side[[0, 1, -2, -1]] = 0.0
    ang = a0 + s * (a1 - a0)
    rad = radius + amp * side
    return ax.plot(centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang), color=color, lw=1.5, **kw)


def _arc_arrow(ax, centre, radius: float, a0: float, a1: float, color, text: str):
    """A curved arrow around ``centre`` from angle ``a0`` to ``a1`` (rad), labelled ``text``."""
    from matplotlib.patches import FancyArrowPatch

    p0 = centre + radius * np.array([math.cos(a0), math.sin(a0)])
    p1 = centre + radius * np.array([math.cos(a1), math.sin(a1)])
    rad = 0.25 if a1 > a0 else -0.25
    ax.add_patch(
        FancyArrowPatch(p0, p1, connectionstyle=f"arc3,rad={rad}", arrowstyle="-|>", mutation_scale=14, color=color)
    )
    mid = centre + 1.12 * radius * np.array([math.cos(0.5 * (a0 + a1)), math.sin(0.5 * (a0 + a1))])
    ax.annotate(text, mid, color=color, ha="left", va="center")


def _base(ax):
    ax.plot([-0.04, 0.04], [0.0, 0.0], color="0.3", lw=3)
    ax.plot(0.0, 0.0, "o", color="0.3", ms=8)


def _check_zone(gains, name: str, limit: str):
    """``gains`` if its PID-like zone ``limit / Kp`` is a finite size (Kp > 0, a finite limit)."""
    if not (gains.kp > 0 and math.isfinite(gains.limit)):
        raise ValueError(
            f"{name} with Kp = {gains.kp!r} and {limit} = {gains.limit!r} has no proxy zone to draw; "
            f"the schematic needs Kp > 0 and a finite {limit}"
        )
    return gains


def _finish_schematic(fig, ax, title: str) -> None:
    """A schematic of the arm in the plane: equal axes in m, the legend beside it."""
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m, up)")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    fig.tight_layout()


def fig02_proxy_cartesian(man: Manipulator, exp: Experiments, ctl: Controllers | None = None):
    """Fig. 2: the idea of PBSMC on this arm, Cartesian (method 1): the proxy, a point at the tip's side,
    pulled towards the desired point by the sliding mode ``F_a = F sgn(s)`` (eqs. 1-2) and coupled to the
    tip by the PID coupling ``F_c`` (eq. 3), whose torque ``tau = J^T F_c`` the joints apply.

    Drawn at the hold of the push test of :func:`proxy_situation` (the hand holds the tip away from the
    target); the proxy is where it sits once it slides: ``F / Kp`` (Table I (a)) from the tip towards the
    target, or on the target if that is nearer.
    """
    ctl = ctl if ctl is not None else load_controllers()
    g = _check_zone(ctl.method1, "method1", "F")
    q, _, r, r_d = proxy_situation(man, exp)
    zone = g.limit / g.kp  # |F_c| reaches F when the proxy is F / Kp from the tip (P part alone)
    r_p = r + _clip_norm(r_d - r, zone)
    f_c = g.kp * (r_p - r)
    tau = np.asarray(arm.jacobian(man.arm)(q)).T @ f_c
    col = style.color("method1")
    with style.figure_style():
        fig, ax = plt.subplots(figsize=(11, 5.5))
        _base(ax)
        draw_arm(ax, man, q, color="0.35", label="arm (held by the hand)")
        ax.add_patch(plt.Circle(r, zone, fill=False, ls=":", color=col, lw=1.2, label=f"F/Kp = {100 * zone:.0f} cm"))
        _spring(ax, r, r_p, col, label="PID coupling $F_c$ (eq. 3)")
        ax.plot(*r_p, "o", color=col, ms=11, mec="k", label="proxy $r_p$")
        ax.annotate(
            "", xy=r_d, xytext=r_p, arrowprops={"arrowstyle": "-|>", "color": style.REFERENCE, "lw": 1.5, "ls": "--"}
        )
        mid = 0.5 * (r_p + r_d)
        ax.annotate(
            f"sliding mode $F_a = F\\,\\mathrm{{sgn}}(s)$, F = {g.limit:g} N", mid, xytext=(8, 8),
            textcoords="offset points", color=style.REFERENCE,
        )  # fmt: skip
        ax.plot(*r_d, "x", color=style.REFERENCE, ms=12, mew=2.5, label="desired $r_d$ (the target)")
        ax.annotate(
            "tip $r$", r, xytext=(-10, -16), textcoords="offset points", ha="right"
        )  # fmt: skip
        ax.annotate(
            f"$\\tau = J^T F_c$ = ({tau[0]:.1f}, {tau[1]:.1f}) N m", (0.0, 0.0), xytext=(10, -22),
            textcoords="offset points",
        )  # fmt: skip
        ax.plot(*r, "s", color="0.3", ms=12, mfc="none", mew=1.5, label="the hand's grip")
        ax.annotate("", xy=(0.05, 0.72), xytext=(0.05, 0.9), xycoords="axes fraction",
                    arrowprops={"arrowstyle": "-|>", "color": "0.4"})  # fmt: skip
        ax.annotate("g", (0.06, 0.8), xycoords="axes fraction", color="0.4")
        _finish_schematic(fig, ax, "Fig. 2: the proxy and its virtual coupling (method 1, Cartesian)")
    return fig


def fig11_proxy_joint(man: Manipulator, exp: Experiments, ctl: Controllers | None = None):
    """Fig. 11: PBSMC per link (method 2): each joint has a proxy link, pulled towards the desired angle by
    the sliding mode (eq. 17) and coupled to the real link by a torsional PID-type coupling (eq. 18) that
    acts on Delta-p directly (eqs. 19-22).

    Drawn at the hold of the push test of :func:`proxy_situation`, like Fig. 2; each proxy link is where
    it sits once it slides: ``Delta-p_lm / Kp`` (Table I (b)) from its real link towards the desired
    angle, or on the desired angle if that is nearer.  Joint 2's angles are relative to link 1, so its
    desired and proxy links are drawn from the real elbow.
    """
    ctl = ctl if ctl is not None else load_controllers()
    g = _check_zone(ctl.method2, "method2", "dp_lm")
    q, q_d, _, _ = proxy_situation(man, exp)
    zone = g.limit / g.kp  # rad
    q_p = q + np.clip(q_d - q, -zone, zone)
    col = style.color("method2")
    l1, l2 = man.arm.link1.length_m, man.arm.link2.length_m
    elbow = np.asarray(arm.elbow_position(man.arm)(q)).ravel()

    def ray(origin, angle, length, **kw):
        end = origin + length * np.array([math.cos(angle), math.sin(angle)])
        ax.plot([origin[0], end[0]], [origin[1], end[1]], **kw)
        return end

    with style.figure_style():
        fig, ax = plt.subplots(figsize=(11, 5.5))
        _base(ax)
        draw_arm(ax, man, q, color="0.35", label="real links (held by the hand)")
        for j, (origin, base_angle, length) in enumerate(((np.zeros(2), 0.0, l1), (elbow, q[0], l2))):
            ls = style.joint_style(j)
            ray(origin, base_angle + q_d[j], length, color=style.REFERENCE, ls=":", lw=2,
                label="desired links $q_d$" if j == 0 else None)  # fmt: skip
            ray(origin, base_angle + q_p[j], 0.8 * length, color=col, ls=ls, lw=4, alpha=0.8,
                label=f"proxy link {j + 1}" + (" (joint 2 dashed)" if j == 1 else ""))  # fmt: skip
            rad = 0.6 * length
            _arc_spring(ax, origin, rad, base_angle + q[j], base_angle + q_p[j], col, n=3, amp=0.01,
                        label="torsional PID coupling (eq. 18)" if j == 0 else None)  # fmt: skip
            if not math.isclose(q_d[j], q_p[j]):
                law = "$\\Delta p_{lm}\\,\\mathrm{sgn}(\\sigma_p)$ (eq. 17)"
                a0, a1 = base_angle + q_p[j], base_angle + q_d[j]
                _arc_arrow(ax, origin, 0.9 * length, a0, a1, style.REFERENCE, f"sliding mode, joint {j + 1}:\n{law}")
        ax.annotate(
            f"proxy $\\Delta p_{{lm}}$/Kp = {math.degrees(zone):.1f}° ahead of its link; "
            f"errors ({math.degrees(q_d[0] - q[0]):.0f}°, {math.degrees(q_d[1] - q[1]):.0f}°)",
            (0.02, 0.02), xycoords="axes fraction",
        )  # fmt: skip
        _finish_schematic(fig, ax, "Fig. 11: a proxy link per joint (method 2, on $\\Delta p$)")
    return fig


MODEL_FIGURES["fig02_proxy_cartesian"] = lambda man, ctl, exp: fig02_proxy_cartesian(man, exp, ctl)
MODEL_FIGURES["fig11_proxy_joint"] = lambda man, ctl, exp: fig11_proxy_joint(man, exp, ctl)


# --------------------------------------------------------------------------- experiments
def _name(res) -> str:
    return res.meta["controller"]


def _check_runs(runs, experiment: str) -> list:
    runs = list(runs.values()) if isinstance(runs, dict) else list(runs)
    if not runs:
        raise ValueError(f"no runs given; a figure of the {experiment} experiment needs at least one")
    for res in runs:
        got = res.meta.get("experiment")
        if got != experiment:
            raise ValueError(f"a run of the {got!r} experiment is not allowed here; this figure draws {experiment!r}")
    return runs


def _events(ax, res, text: str | None = None):
    for k, ev in enumerate(res.events):
        ax.axvline(ev, color="0.5", lw=0.8, ls="--", label=text if k == 0 else None)


def _legend(ax, **kw):
    handles, labels = ax.get_legend_handles_labels()
    seen = {}
    for h, lab in zip(handles, labels, strict=True):
        seen.setdefault(lab, h)
    return ax.legend(seen.values(), seen.keys(), fontsize=style.LEGEND_FONTSIZE, **kw)


def _figure_legend(fig, axes, ncol: int = 3):
    """One legend under the figure for every labelled line of ``axes``."""
    seen = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            seen.setdefault(lab, h)
    rows = math.ceil(len(seen) / ncol)
    fig.legend(seen.values(), seen.keys(), loc="lower center", ncol=ncol, fontsize=style.LEGEND_FONTSIZE)
    return 0.035 * rows + 0.01  # the share of the figure's height it takes


def _order(k: int, n: int) -> float:
    """The z-order of the ``k``-th of ``n`` runs: the first one given is drawn on top."""
    return 2.0 + (n - k) / n


def fig_joint_tracking(res, title: str):
    """Measured and desired joint angles against time, one panel a joint (Figs. 5, 12); the first period,
    which the circle's error metrics leave out, shaded."""
    (res,) = _check_runs([res], "circle")
    col = style.color(_name(res))
    with style.figure_style():
        fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
        for j, ax in enumerate(axes):
            style.shade_excluded(ax, res.t[0], res.meta["period_s"], "first period: not in the error metrics")
            ax.plot(res.t, np.degrees(res.q_d[:, j]), color=style.REFERENCE, ls="--", lw=1.2, label="desired")
            ax.plot(res.t, np.degrees(res.q[:, j]), color=col, ls=style.joint_style(j),
                    label=f"{style.label(_name(res))}, measured (q2 dashed)" if j else
                    f"{style.label(_name(res))}, measured")  # fmt: skip
            ax.set_ylabel(f"q{j + 1} (deg)")
        axes[-1].set_xlabel("t (s)")
        axes[0].set_title(title)
        axes[-1].set_xlim(res.t[0], res.t[-1])
        bottom = _figure_legend(fig, axes)
        fig.tight_layout(rect=(0, bottom, 1, 1))
    return fig


def circle_error_ylim_mm(runs) -> float:
    """The error scale of Figs. 6 and 13 (mm): the largest tip error of ``runs`` (method 1's, for the
    paper's 'the same scale was used as in fig. 6') with a quarter of room, rounded up to 5 mm."""
    runs = _check_runs(runs, "circle")
    top = 1.25e3 * max(float(res.tip_error.max()) for res in runs)
    return 5.0 * math.ceil(top / 5.0)


def fig_tip_errors(runs, title: str, ymax_mm: float | None = None):
    """Tip error ``|r_d - r|`` against time, a panel per circle period, a line per controller (Figs. 6, 13).

    The first period, which ``rms_error_mm`` and ``max_error_mm`` leave out
    (:func:`pbsm.scenarios.metrics.circle_metrics`), is shaded; a dotted line is each run's rms over the
    rest.  ``ymax_mm``: the error scale (default :func:`circle_error_ylim_mm` of ``runs``).
    """
    runs = _check_runs(runs, "circle")
    periods = sorted({res.meta["period_s"] for res in runs}, reverse=True)
    ymax_mm = circle_error_ylim_mm(runs) if ymax_mm is None else ymax_mm
    if not (math.isfinite(ymax_mm) and ymax_mm > 0):
        raise ValueError(f"ymax_mm {ymax_mm!r} is not allowed; it must be a finite number > 0 (mm)")
    with style.figure_style():
        fig, axes = plt.subplots(len(periods), 1, figsize=(9, 2.6 + 1.7 * len(periods)), sharex=True, squeeze=False)
        for ax, period in zip(axes[:, 0], periods, strict=True):
            style.shade_excluded(ax, 0.0, period, "first period: not in the rms")
            for res in (r for r in runs if r.meta["period_s"] == period):
                c = _name(res)
                err = 1e3 * res.tip_error
                ax.plot(res.t, err, color=style.color(c), lw=1.2, label=style.label(c))
                later = res.t >= period
                rms = float(np.sqrt(np.mean(err[later] ** 2)))
                ax.plot(res.t[later][[0, -1]], [rms, rms], color=style.color(c), ls=":", lw=1.5,
                        label=f"rms {rms:.1f} mm")  # fmt: skip
            ax.set_ylim(0.0, ymax_mm)
            ax.set_ylabel("|r_d - r| (mm)")
            ax.set_title(f"period {period:g} s", loc="left")
            _legend(ax, loc="upper right", ncol=2)
        axes[-1, 0].set_xlabel("t (s)")
        fig.suptitle(title)
        fig.tight_layout()
    return fig


def speed_ylim(runs) -> float:
    """The tip-speed scale (m/s) that the figures of one experiment share (Figs. 9 and 15, 10 and 16): the
    largest tip speed of ``runs`` (those of every controller, so that both notebooks draw to one scale)
    with a quarter of room, rounded up to 0.5 m/s."""
    runs = list(runs.values()) if isinstance(runs, dict) else list(runs)
    if not runs:
        raise ValueError("no runs given; a speed scale needs at least one")
    runs = _check_runs(runs, runs[0].meta.get("experiment"))  # all of one experiment
    top = 1.25 * max(float(np.hypot(*res.dr.T).max()) for res in runs)
    return 0.5 * math.ceil(top / 0.5)


def switch_limits_cm(exp: Experiments) -> tuple[tuple[float, float], tuple[float, float]]:
    """The tip's x and y limits (cm) of every switch figure (Figs. 9, 15), from the circle: its centre plus
    and minus the radius and a quarter of it, for the time panels and the path alike."""
    c = exp.circle
    half = 100 * 1.25 * c.diameter_m / 2
    return (100 * c.centre_x_m - half, 100 * c.centre_x_m + half), (
        100 * c.centre_y_m - half,
        100 * c.centre_y_m + half,
    )


def push_distance_ylim_cm(exp: Experiments) -> tuple[float, float]:
    """The distance limits (cm) of every push figure (Figs. 10, 16): from the target to the farthest push
    of the experiment and a quarter of it."""
    return 0.0, 100 * 1.25 * exp.push.distance_max_m


def step_limits_deg(exp: Experiments) -> tuple[tuple[float, float], tuple[float, float]]:
    """The angle limits (deg) of every step figure (Figs. 7, 8, 14), from the step's set points: q1 from a
    quarter of the step below the low set point to a quarter above the high one; q2 the same span
    centred on its held set point, so both joints are drawn to one scale."""
    s = exp.step
    pad = 0.25 * abs(s.q1_high_deg - s.q1_low_deg)
    lo, hi = min(s.q1_low_deg, s.q1_high_deg) - pad, max(s.q1_low_deg, s.q1_high_deg) + pad
    half = 0.5 * (hi - lo)
    return (lo, hi), (s.q2_deg - half, s.q2_deg + half)


def fig_step(runs, exp: Experiments, title: str):
    """Both joints answering the steps of q1 (Figs. 7, 8, 14), every run on the same axes, the limits of
    :func:`step_limits_deg` (the same for every controller and notebook); on q2's panel the band within
    which claim C1 counts the held joint as still."""
    runs = _check_runs(runs, "step")
    held = claims.claim("C1").threshold("held_joint_max_deg")
    first = runs[0]
    with style.figure_style():
        fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
        for j, (ax, lim) in enumerate(zip(axes, step_limits_deg(exp), strict=True)):
            ax.plot(first.t, np.degrees(first.q_d[:, j]), color=style.REFERENCE, ls="--", lw=1.2, label="desired")
            for k, res in enumerate(runs):
                ax.plot(res.t, np.degrees(res.q[:, j]), color=style.color(_name(res)), ls=style.joint_style(j),
                        lw=1.5, zorder=_order(k, len(runs)), label=style.label(_name(res)))  # fmt: skip
            _events(ax, first, "step of q1")
            ax.set_ylim(*lim)
            ax.set_ylabel(f"q{j + 1} (deg)")
        q2 = exp.step.q2_deg
        band = axes[1].axhspan(q2 - held, q2 + held, color=style.EXCLUDED, alpha=0.35, lw=0,
                               label=f"C1: q2 within {held:g}° of its set point")  # fmt: skip
        _legend(axes[0], loc="upper right")
        # q2's runs are those of q1's legend (dashed): only the band here, at the top, clear of the curves
        axes[1].legend(handles=[band], loc="upper right", fontsize=style.LEGEND_FONTSIZE)
        axes[1].set_xlabel("t (s)")
        axes[1].set_xlim(0.0, first.t[-1])
        axes[0].set_title(title)
        fig.tight_layout()
    return fig


def fig_switch(runs, exp: Experiments, title: str, speed_max: float | None = None):
    """The discontinuous change of circle (Figs. 9, 15), every run on the same axes: the tip's x and y
    against time, its speed, and its path from the switch on.  Drawn from one revolution of the first
    circle before the switch; that time, which the switch metrics leave out, is shaded.  The positions on
    the limits of :func:`switch_limits_cm`, the speed up to ``speed_max`` (m/s; default
    :func:`speed_ylim` of ``runs``; pass that of every controller's run to draw Figs. 9 and 15 to one
    scale)."""
    runs = _check_runs(runs, "switch")
    first = runs[0]
    t_sw = exp.switch.switch_time_s
    t_from = max(float(first.t[0]), t_sw - exp.switch.period_first_s)
    after = first.t >= t_sw
    with style.figure_style():
        fig = plt.figure(figsize=(12, 7))
        grid = fig.add_gridspec(3, 2, width_ratios=(1.6, 1.0))
        left = [fig.add_subplot(grid[0, 0])]
        left += [fig.add_subplot(grid[i, 0], sharex=left[0]) for i in (1, 2)]
        path = fig.add_subplot(grid[:, 1])
        for i, ax in enumerate(left[:2]):
            ax.plot(first.t, 100 * first.r_d[:, i], color=style.REFERENCE, ls="--", lw=1.2, label="desired")
            ax.set_ylabel(f"tip {'xy'[i]} (cm)")
        for k, res in enumerate(runs):
            c, z = _name(res), _order(k, len(runs))
            kw = {"color": style.color(c), "lw": 1.4, "zorder": z, "label": style.label(c)}
            for i, ax in enumerate(left[:2]):
                ax.plot(res.t, 100 * res.r[:, i], **kw)
            left[2].plot(res.t, np.hypot(*res.dr.T), **kw)
            win = res.t >= t_sw
            path.plot(100 * res.r[win, 0], 100 * res.r[win, 1], **kw)
            path.plot(100 * res.r[win][0, 0], 100 * res.r[win][0, 1], "o", color=style.color(c), ms=7, zorder=z + 1)
        for ax in left:
            style.shade_excluded(ax, t_from, t_sw, "before the switch: not in the metrics")
            _events(ax, first, "switch")
        left[2].set_ylabel("tip speed (m/s)")
        left[2].set_xlabel("t (s)")
        left[2].set_xlim(t_from, first.t[-1])
        xlim, ylim = switch_limits_cm(exp)
        left[0].set_ylim(*xlim)
        left[1].set_ylim(*ylim)
        left[2].set_ylim(0.0, speed_ylim(runs) if speed_max is None else speed_max)
        path.plot(100 * first.r_d[after, 0], 100 * first.r_d[after, 1], color=style.REFERENCE, ls="--", lw=1)
        path.plot(100 * first.r_d[after][0, 0], 100 * first.r_d[after][0, 1], "x", color=style.REFERENCE, ms=11,
                  mew=2.5, label="desired point just after the switch")  # fmt: skip
        path.set_xlim(*xlim)
        path.set_ylim(*ylim)
        path.set_aspect("equal")
        path.set_xlabel("x (cm)")
        path.set_ylabel("y (cm)")
        path.set_title("the tip's path from the switch on (o: at the switch)", fontsize=style.LEGEND_FONTSIZE + 1)
        fig.suptitle(title)
        bottom = _figure_legend(fig, [*left, path])
        fig.tight_layout(rect=(0, bottom, 1, 1))
    return fig


def push_windows(res) -> list[tuple[float, float]]:
    """The periods ``(start, end)`` (s) the push metrics read: from each release (``res.events``) to the
    next push (:func:`pbsm.scenarios.metrics.push_metrics`), the last one to the end of the run."""
    starts = res.t[np.nonzero(np.diff(res.hand_active.astype(int)) == 1)[0] + 1]
    out = []
    for tr in res.events:
        later = starts[starts > tr]
        out.append((float(tr), float(later[0]) if later.size else float(res.t[-1])))
    return out


def fig_push(runs, exp: Experiments, title: str, speed_max: float | None = None):
    """Pushed away and released (Figs. 10, 16), every run on the same axes: the tip's distance from the
    target and its speed.  The periods the push metrics leave out (the rest before the first push and
    every drag and hold, up to the release) are shaded.  The distance on the limits of
    :func:`push_distance_ylim_cm`, the speed up to ``speed_max`` (m/s; default :func:`speed_ylim` of
    ``runs``; that of every controller's run draws Figs. 10 and 16 to one scale)."""
    runs = _check_runs(runs, "push")
    first = runs[0]
    target = np.array([exp.push.target_x_m, exp.push.target_y_m])
    windows = push_windows(first)
    gaps = [(float(first.t[0]), windows[0][0])] + [(a[1], b[0]) for a, b in zip(windows, windows[1:], strict=False)]
    with style.figure_style():
        fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
        for ax in axes:
            for k, (a, b) in enumerate(gaps):
                style.shade_excluded(ax, a, b, "at rest or held by the hand: not in the metrics" if k == 0 else None)
            _events(ax, first, "release")
        held = np.where(first.hand_active, 100 * np.hypot(*(first.hand[:, 0:2] - target).T), np.nan)
        axes[0].plot(first.t, held, color="0.3", ls=":", lw=1.5, label="the hand's grip point")
        for k, res in enumerate(runs):
            c = _name(res)
            kw = {"color": style.color(c), "lw": 1.4, "zorder": _order(k, len(runs)), "label": style.label(c)}
            axes[0].plot(res.t, 100 * np.hypot(*(res.r - target).T), **kw)
            axes[1].plot(res.t, np.hypot(*res.dr.T), **kw)
        axes[0].set_ylabel("distance to target (cm)")
        axes[0].set_ylim(*push_distance_ylim_cm(exp))
        axes[1].set_ylabel("tip speed (m/s)")
        axes[1].set_ylim(0.0, speed_ylim(runs) if speed_max is None else speed_max)
        axes[1].set_xlabel("t (s)")
        axes[1].set_xlim(first.t[0], first.t[-1])
        axes[0].set_title(title)
        bottom = _figure_legend(fig, axes)
        fig.tight_layout(rect=(0, bottom, 1, 1))
    return fig


def push_filmstrip(man: Manipulator, runs, exp: Experiments, times=None):
    """The first push as a filmstrip: a row of frames per run, around the target (the arm, the tip's
    trail, the target, the hand while it holds, the time), axes in m.  ``times`` (s): the frames
    (default from the push's timing: half-way through the drag, the release, five moments of the rest)."""
    runs = _check_runs(runs, "push")
    p = exp.push
    if times is None:
        tr = runs[0].events[0]
        times = [p.first_push_s + 0.5 * p.drag_s, tr] + [tr + f * p.rest_s for f in (0.04, 0.1, 0.2, 0.4, 0.9)]
    times = [float(x) for x in times]
    t0, t1 = float(runs[0].t[0]), float(runs[0].t[-1])
    bad = [x for x in times if not t0 <= x <= t1]
    if not times or bad:
        raise ValueError(f"frame times {bad or times!r} are not allowed; they must lie in the run, {t0:g} to {t1:g} s")
    target = np.array([p.target_x_m, p.target_y_m])
    half = p.distance_max_m + 0.03  # the farthest push and a margin
    trail_s = 0.3  # the length of the tip's trail drawn in each frame (s)
    with style.figure_style():
        fig, axes = plt.subplots(len(runs), len(times), figsize=(1.9 * len(times), 2.1 * len(runs) + 0.9),
                                 sharex=True, sharey=True, squeeze=False)  # fmt: skip
        for row, res in zip(axes, runs, strict=True):
            c = _name(res)
            elbow = np.asarray(arm.elbow_position(man.arm).map(res.t.size)(res.q.T)).T
            for ax, x in zip(row, times, strict=True):
                k = min(int(np.searchsorted(res.t, x)), res.t.size - 1)
                trail = slice(max(0, k - int(round(trail_s / (res.t[1] - res.t[0])))), k + 1)
                ax.plot(res.r[trail, 0], res.r[trail, 1], color=style.color(c), lw=1, alpha=0.7)
                ax.plot([0, elbow[k, 0], res.r[k, 0]], [0, elbow[k, 1], res.r[k, 1]], "-o", color=style.color(c),
                        lw=3, ms=5)  # fmt: skip
                ax.plot(*target, "+", color=style.REFERENCE, ms=14, mew=2)
                if res.hand_active[k]:
                    ax.plot(*res.hand[k, 0:2], "s", color="0.3", ms=10, mfc="none", mew=1.5)
                ax.set_title(f"t = {res.t[k]:.2f} s", fontsize=style.LEGEND_FONTSIZE)
                ax.set_aspect("equal")
            row[0].set_ylabel(f"{style.label(c)}\ny (m)", fontsize=style.LEGEND_FONTSIZE)
        for ax in axes[-1]:
            ax.set_xlabel("x (m)")
        axes[0, 0].set_xlim(target[0] - half, target[0] + half)
        axes[0, 0].set_ylim(target[1] - half, target[1] + half)
        fig.suptitle("The first push, around the target (+); square: the hand's grip while it holds; "
                     f"thin line: the tip's last {trail_s:g} s")  # fmt: skip
        fig.tight_layout()
    return fig


# --------------------------------------------------------------------------- all four side by side
def fig_overview(results: dict, exp: Experiments):
    """Every controller on every experiment of the paper, one panel an experiment: the tip error on both
    circles, q1 and q2 through the steps (the limits of :func:`step_limits_deg`), the tip speed through
    the trajectory switch and the push test.  ``results``: ``{(experiment, controller, period_s): Result}``
    (:func:`pbsm.scenarios.experiments.run_all`)."""
    ctrls = list(dict.fromkeys(k[1] for k in results))
    slow, fast = exp.circle.period_slow_s, exp.circle.period_fast_s
    lims = step_limits_deg(exp)
    with style.figure_style():
        fig, axes = plt.subplots(3, 2, figsize=(12, 10))
        panels = [
            (axes[0, 0], ("circle", slow), lambda r: 1e3 * r.tip_error, f"circle {slow:g} s: |r_d - r| (mm)"),
            (axes[0, 1], ("circle", fast), lambda r: 1e3 * r.tip_error, f"circle {fast:g} s: |r_d - r| (mm)"),
            (axes[1, 0], ("step", None), lambda r: np.degrees(r.q[:, 0]), "step: q1 (deg)"),
            (axes[1, 1], ("step", None), lambda r: np.degrees(r.q[:, 1]), "step: q2 (deg)"),
            (axes[2, 0], ("switch", None), lambda r: np.hypot(*r.dr.T), "switch: tip speed (m/s)"),
            (axes[2, 1], ("push", None), lambda r: np.hypot(*r.dr.T), "push: tip speed (m/s)"),
        ]
        for ax, (e, p), value, ylabel in panels:
            for k, c in enumerate(ctrls):
                res = results[(e, c, p)]
                ax.plot(res.t, value(res), color=style.color(c), lw=1.1, zorder=_order(k, len(ctrls)))
            ax.set_ylabel(ylabel)
            ax.set_xlabel("t (s)")
        for ax, period in ((axes[0, 0], slow), (axes[0, 1], fast)):
            style.shade_excluded(ax, 0.0, period, "not in the rms")
            ax.set_ylim(0.0, circle_error_ylim_mm([results[("circle", c, period)] for c in ctrls]))
        step = results[("step", ctrls[0], None)]
        for j, ax in enumerate(axes[1]):
            ax.plot(step.t, np.degrees(step.q_d[:, j]), color=style.REFERENCE, ls="--", lw=1.2, label="desired")
            ax.set_ylim(*lims[j])
            ax.set_xlim(0.0, step.t[-1])
        t_sw = exp.switch.switch_time_s
        axes[2, 0].set_xlim(t_sw - exp.switch.period_first_s, results[("switch", ctrls[0], None)].t[-1])
        style.shade_excluded(axes[2, 0], t_sw - exp.switch.period_first_s, t_sw, "before the switch")
        windows = push_windows(results[("push", ctrls[0], None)])
        gaps = [(0.0, windows[0][0])] + [(a[1], b[0]) for a, b in zip(windows, windows[1:], strict=False)]
        for k, (a, b) in enumerate(gaps):
            style.shade_excluded(axes[2, 1], a, b, "held by the hand" if k == 0 else None)
        handles = [plt.Line2D([], [], color=style.color(c), lw=2) for c in ctrls]
        handles += [
            plt.Line2D([], [], color=style.REFERENCE, ls="--"),
            plt.Rectangle((0, 0), 1, 1, color=style.EXCLUDED),
        ]
        names = [style.label(c) for c in ctrls] + ["desired", "not in the metrics"]
        fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=style.LEGEND_FONTSIZE)
        fig.suptitle("All four controllers on every experiment")
        fig.tight_layout(rect=(0, 0.04, 1, 1))
    return fig


OVERVIEW_METRICS = (
    ("circle (10 s)", "rms_error_mm", "circle 10 s: rms error (mm)"),
    ("circle (5 s)", "rms_error_mm", "circle 5 s: rms error (mm)"),
    ("step", "overshoot_deg", "step 30→70°: overshoot (deg)"),
    ("step", "peak_joint_speed_rad_s", "step: peak joint speed (rad/s)"),
    ("step", "q2_deviation_down_deg", "step 70→30°: q2 deviation (deg)"),
    ("switch", "peak_tip_speed_after_switch_m_s", "switch: peak tip speed (m/s)"),
    ("push", "peak_tip_speed_after_release_m_s", "push: peak speed after release (m/s)"),
    ("push", "overshoot_mm", "push: overshoot past the target (mm)"),
)
"""The metrics of :func:`fig_metric_bars`: ``(run label, metric key, title)``."""


def fig_metric_bars(records, metrics=OVERVIEW_METRICS):
    """A bar per controller for each metric of ``metrics`` (``(run label, key, title)``, run labels as
    :func:`pbsm.scenarios.experiments.run_label` writes them), from the records of
    :func:`pbsm.scenarios.experiments.report`; a time or value never reached is drawn as a hatched gap."""
    by = {(experiments.run_label(r), r["controller"]): r["metrics"] for r in records}
    ctrls = list(dict.fromkeys(r["controller"] for r in records))
    cols = 4
    rows = math.ceil(len(metrics) / cols)
    with style.figure_style():
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.9 * rows), squeeze=False)
        for ax, (run, key, title) in zip(axes.flat, metrics, strict=False):
            for i, c in enumerate(ctrls):
                if (run, c) not in by:
                    raise ValueError(f"no record of {run} / {c}; the metric {key!r} needs one per controller")
                v = by[(run, c)][key]
                if v is None:
                    ax.bar(i, 0.0, color="none", edgecolor=style.color(c), hatch="//")
                    ax.annotate("never", (i, 0.0), ha="center", va="bottom", rotation=90)
                else:
                    ax.bar(i, v, color=style.color(c), label=style.label(c))
            ax.set_title(title, fontsize=style.LEGEND_FONTSIZE + 1)
            ax.set_xticks(range(len(ctrls)), [c.replace("pid-", "PID ") for c in ctrls], rotation=30, ha="right")
        for ax in list(axes.flat)[len(metrics) :]:
            ax.set_visible(False)
        handles = [plt.Rectangle((0, 0), 1, 1, color=style.color(c)) for c in ctrls]
        fig.legend(handles, [style.label(c) for c in ctrls], loc="lower center", ncol=len(ctrls),
                   fontsize=style.LEGEND_FONTSIZE)  # fmt: skip
        fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


_STATE_GREYS = {"holds": "0.25", "marginal": "0.55", "inconclusive": "0.8", "does not hold": "1.0"}
"""The verdict states in the ensemble figure, darkest for holds (greys: no controller's colour)."""


def fig_claims_ensemble(rows, n_arms: int):
    """Per claim, the shares of ``n_arms`` drawn arms in each verdict state (holds, marginal, inconclusive,
    does not hold, stacked from the bottom), the 95 % interval of the share that holds, the claim's state
    on the nominal arm below its name and the two leading estimates above the noise floor (``rows``: the
    ``claims`` of :func:`pbsm.scenarios.ensembles.ensemble_claims`)."""
    ci = np.array([r["ensemble"]["ci95"] for r in rows], dtype=float)
    with style.figure_style():
        fig, ax = plt.subplots(figsize=(12, 5.5))
        x = np.arange(len(rows))
        bottom = np.zeros(len(rows))
        for state, grey in _STATE_GREYS.items():
            share = np.array([r["ensemble"]["shares"].get(state) or 0.0 for r in rows], dtype=float)
            ax.bar(x, share, bottom=bottom, color=grey, edgecolor="0.2", label=state)
            bottom += share
        held = np.array([r["ensemble"]["shares"].get("holds") or 0.0 for r in rows], dtype=float)
        ax.errorbar(x, held, yerr=[held - ci[:, 0], ci[:, 1] - held], fmt="none", ecolor="k", capsize=3)
        for k, r in enumerate(rows):
            top = [".".join(d["parameter"].split(".")[-2:]) for d in r["drivers"][:2] if d["above_noise"]]
            ax.text(k, 1.02, "\n".join(top), ha="center", va="bottom", fontsize=style.LEGEND_FONTSIZE,
                    rotation=90)  # fmt: skip
        ax.set_xticks(x, [f"{r['id']}\n{r['nominal']['state']}" for r in rows], fontsize=style.LEGEND_FONTSIZE)
        ax.set_ylim(0, 2.4)
        ax.set_yticks(np.linspace(0, 1, 6))
        ax.set_ylabel(f"share of {n_arms} arms")
        ax.set_title("below each claim: its verdict on the nominal arm; above: the leading estimates")
        handles, labels = ax.get_legend_handles_labels()
        fig.legend(handles, [f"{lab} on a drawn arm" for lab in labels], loc="lower center", ncol=4,
                   fontsize=style.LEGEND_FONTSIZE)  # fmt: skip
        fig.tight_layout(rect=(0, 0.06, 1, 1))
    return fig


# --------------------------------------------------------------------------- pbsm reproduce
def paper_figures(results: dict, exp: Experiments, man: Manipulator | None = None) -> dict:
    """Figures 5-16 from a ``{(experiment, controller, period_s): Result}`` mapping (see
    :func:`pbsm.scenarios.experiments.run_all`), named after the paper's figure numbers; each PBSMC
    method's step, switch and push figure beside the PID of its space (Fig. 14 also beside method 1),
    the overview of all four controllers (``comparison_all_controllers``), their metrics as bars, and,
    given the arm ``man`` the runs were made on, the first push of all four as a filmstrip
    (``comparison_push_filmstrip``)."""
    slow, fast = exp.circle.period_slow_s, exp.circle.period_fast_s
    figs = {}
    ymax = circle_error_ylim_mm([results[("circle", "method1", p)] for p in (slow, fast)])  # Fig. 6's scale
    every = ("method1", "method2", "pid-cartesian", "pid-joint")  # Figs. 9/15 and 10/16 on one speed scale
    speeds = {e: speed_ylim([results[(e, k, None)] for k in every]) for e in ("switch", "push")}
    for c, pid, (f_joint, f_err, f_step, f_switch, f_push) in (
        ("method1", "pid-cartesian", ("fig05", "fig06", "fig07", "fig09", "fig10")),
        ("method2", "pid-joint", ("fig12", "fig13", "fig14", "fig15", "fig16")),
    ):
        n = {k: int(v[3:]) for k, v in zip("jestp", (f_joint, f_err, f_step, f_switch, f_push), strict=True)}
        figs[f"{f_joint}_{c}_circle_joints"] = fig_joint_tracking(
            results[("circle", c, slow)], f"Fig. {n['j']}: {style.label(c)}, circle of period {slow:g} s"
        )
        figs[f"{f_err}_{c}_circle_errors"] = fig_tip_errors(
            [results[("circle", c, p)] for p in (slow, fast)],
            f"Fig. {n['e']}: {style.label(c)}, tip error (scale of Fig. 6)",
            ymax_mm=ymax,
        )
        step_runs = [results[("step", c, None)]] + ([results[("step", "method1", None)]] if c == "method2" else [])
        figs[f"{f_step}_{c}_step"] = fig_step(step_runs, exp, f"Fig. {n['s']}: {style.label(c)}, step of q1")
        figs[f"{f_switch}_{c}_switch"] = fig_switch(
            [results[("switch", k, None)] for k in (c, pid)],
            exp,
            f"Fig. {n['t']}: discontinuous change of circle",
            speed_max=speeds["switch"],
        )
        figs[f"{f_push}_{c}_push"] = fig_push(
            [results[("push", k, None)] for k in (c, pid)],
            exp,
            f"Fig. {n['p']}: pushed and released",
            speed_max=speeds["push"],
        )
    figs["fig08_pid_step"] = fig_step(
        [results[("step", c, None)] for c in ("pid-cartesian", "pid-joint", "method1")],
        exp,
        "Fig. 8: PID + gravity compensation, step of q1 (method 1 for comparison)",
    )
    figs["comparison_all_controllers"] = fig_overview(results, exp)
    figs["comparison_metrics"] = fig_metric_bars([experiments.report(res, exp) for res in results.values()])
    if man is not None:
        pushes = [results[("push", c, None)] for c in ("method1", "method2", "pid-cartesian", "pid-joint")]
        figs["comparison_push_filmstrip"] = push_filmstrip(man, pushes, exp)
    return figs


def fig_tuning_front(fronts):
    """The trade-off of tracking against safe recovery (:func:`pbsm.synthesis.front.pareto_front`, one per
    controller): the objective (mm, log scale) of the best tuning for each bound of the recovery speed
    against its worst recovery speed (in units of the ideal sliding-mode recovery's ``e0 / lambda_0``),
    the feasible front joined, infeasible bests hollow, and each controller's start (Table I) as a star,
    filled where it meets every constraint."""
    with style.figure_style():
        fig, ax = plt.subplots(figsize=(8, 5))
        for doc in fronts:
            c = doc["controller"]
            colour = style.color(c)
            pts = doc["points"]
            front = [pts[i] for i in doc["front"]]
            if front:
                ax.plot([p["recovery_speed_ratio"] for p in front], [p["objective"] for p in front], "-o",
                        color=colour, label=f"{style.label(c)}, tuned")  # fmt: skip
            other = [p for p in pts if not p["feasible"] and p["objective"] is not None]
            if other:
                ax.plot([p["recovery_speed_ratio"] for p in other], [p["objective"] for p in other], "o",
                        mfc="none", color=colour)  # fmt: skip
            s = doc["start"]
            if s["objective"] is not None:
                ax.plot(s["recovery_speed_ratio"], s["objective"], "*", ms=14, color=colour,
                        mfc=colour if s["feasible"] else "none", label=f"{style.label(c)}, Table I")  # fmt: skip
        ax.axvline(1.0, color=style.REFERENCE, lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("worst recovery: peak tip speed / (e0 / lambda_0)")
        ax.set_ylabel("tracking: circles' RMS tip error at the percentile (mm)")
        ax.set_title("tuned under the same constraints; hollow: no point met them all")
        ax.legend(fontsize=style.LEGEND_FONTSIZE, loc="best")
        fig.tight_layout()
    return fig
