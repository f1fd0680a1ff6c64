"""Figures of the model and the experiments (matplotlib), named after the paper's figures."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np

from pbsm import actuation, arm, ppam
from pbsm.params import Experiments, Manipulator

__all__ = ["draw_arm", "fig03_configuration", "fig04_torque_functions", "ppam_functions", "MODEL_FIGURES"]


def draw_arm(ax, man: Manipulator, q, color="C0", label=None, alpha=1.0):
    """Draw the two links of the arm at joint angles ``q`` (rad) on ``ax``."""
    elbow = np.asarray(arm.elbow_position(man.arm)(q)).ravel()
    tip = np.asarray(arm.forward_kinematics(man.arm)(q)).ravel()
    xs, ys = [0.0, elbow[0], tip[0]], [0.0, elbow[1], tip[1]]
    ax.plot(xs, ys, "-o", color=color, lw=3, ms=6, label=label, alpha=alpha)
    return tip


def fig03_configuration(man: Manipulator, exp: Experiments):
    """Fig. 3: the inverse elbow configuration, the 20 cm circle and the step-test poses."""
    fig, ax = plt.subplots(figsize=(6, 5))
    c = exp.circle
    th = np.linspace(0.0, 2 * math.pi, 200)
    ax.plot(
        c.centre_x_m + c.diameter_m / 2 * np.cos(th),
        c.centre_y_m + c.diameter_m / 2 * np.sin(th),
        "k--",
        label=f"circle, {c.diameter_m * 100:.0f} cm",
    )
    s = exp.step
    for q1, col in ((s.q1_low_deg, "C0"), (s.q1_high_deg, "C1")):
        draw_arm(ax, man, np.radians([q1, s.q2_deg]), color=col, label=f"q = ({q1:.0f}, {s.q2_deg:.0f}) deg")
    ax.annotate("q1", (0.05, 0.01))
    ax.axhline(0.0, color="0.8", lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m, up)")
    ax.set_title("Fig. 3: inverse elbow configuration (q2 < 0)")
    ax.legend(loc="lower left", fontsize=8)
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
    th = np.linspace(0, 2 * math.pi, 200)
    circle_q = arm.inverse_kinematics(
        man.arm,
        np.column_stack([c.centre_x_m + c.diameter_m / 2 * np.cos(th), c.centre_y_m + c.diameter_m / 2 * np.sin(th)]),
    )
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
