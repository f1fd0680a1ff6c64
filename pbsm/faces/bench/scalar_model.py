"""The NumPy model's plant, RK4 step and method 2 rewritten on scalars, for the compiled peers.

A performance-minded user porting :mod:`pbsm.faces.bench.numpy_model` to Numba or JAX writes the same
equations on scalars (no small arrays, which cost an allocation each in Numba and a gather each in
JAX) with the model's numbers folded in as constants.  :func:`make_functions` builds that code once
for a given array library: the Numba peer passes ``numba.njit`` and NumPy's ufuncs, the JAX peer
``jax.numpy``.  States are tuples: ``x`` the 12 plant states, ``c`` the controller's
``[a(k-1), a(k-2), q_prev, dq_prev, rejected]`` (two each, rejected: the encoder readings replaced in a row).
"""

from __future__ import annotations

from types import SimpleNamespace


def make_functions(K: dict, ops: SimpleNamespace, jit=lambda f: f) -> SimpleNamespace:
    """``tip(x)``, ``controller(c, x, ref, gains, mu)`` and ``plant_step(x, p_ref, hand)``.

    Parameters
    ----------
    K : dict
        :func:`pbsm.faces.bench.numpy_model.scalar_constants` of the model.
    ops : SimpleNamespace
        ``sqrt, sin, cos, hypot, floor, fabs, fmin, fmax, copysign, where`` of the array library.
    jit : callable
        Applied to every function (``numba.njit``; the identity for JAX, which traces the caller).
    """
    sqrt, sin, cos, hypot, floor = ops.sqrt, ops.sin, ops.cos, ops.hypot, ops.floor
    fabs, fmin, fmax, copysign, where = ops.fabs, ops.fmin, ops.fmax, ops.copysign, ops.where
    l1, l2, m1, m2, cm1, cm2, I1, I2, grav = (K[k] for k in ("l1", "l2", "m1", "m2", "c1", "c2", "I1", "I2", "grav"))
    fit_lo, fit_hi, PA = K["fit_lo"], K["fit_hi"], K["pa_per_bar"]
    g0, g1 = K["groups"]
    j0, j1 = K["joints"]
    p_min, p_max, deadband, tau_reg = K["p_min"], K["p_max"], K["deadband"], K["tau_reg"]
    polytropic, p_atm, fill = K["polytropic"], K["p_atm"], K["fill"]
    T, substeps, res, alpha, p_m, min_gain = K["T"], K["substeps"], K["res"], K["alpha"], K["p_m"], K["min_gain"]
    inv_res = 1.0 / res
    max_step, max_rejected = K["max_step"], K["max_rejected"]

    @jit
    def soft_sign(v):
        return v / sqrt(1.0 + v * v)

    @jit
    def muscle(g, q, s):
        """Torque function (N m/bar), dL/dq, volume and contraction of one muscle of group ``g`` (side ``s``)."""
        th = q - g[0]
        st, ct = sin(th), cos(th)
        d, h, a = g[1], g[2], g[3]
        ux, uy = d - s * a * st, h - a * ct
        L = hypot(ux, uy)
        dl = (ux * (-s * a * ct) + uy * (a * st)) / L
        eps = 1.0 - (L - g[4]) / g[5]
        e = fmin(fmax(eps, fit_lo), fit_hi)
        c_h, c0, c1, c2, c3, v0 = g[6], g[7], g[8], g[9], g[10], g[11]
        f_t = fmax(c_h / sqrt(e) + c0 + e * (c1 + e * (c2 + e * c3)), 0.0)
        f_v = v0 + 2 * c_h * sqrt(e) + e * (c0 + e * (c1 / 2 + e * (c2 / 3 + e * c3 / 4)))
        return -g[12] * f_t * dl, dl, g[13] * f_v + g[14], eps

    @jit
    def tip(x):
        s1, c1 = sin(x[0]), cos(x[0])
        s12, c12 = sin(x[0] + x[1]), cos(x[0] + x[1])
        return l1 * c1 + l2 * c12, l1 * s1 + l2 * s12, -l1 * s1 - l2 * s12, -l2 * s12, l1 * c1 + l2 * c12, l2 * c12

    @jit
    def gravity(q0, q1, e0, e1, e2):
        """The gravity torques with the first moments scaled by ``1 + e``."""
        c1, c12 = cos(q0), cos(q0 + q1)
        t2 = grav * m2 * cm2 * c12 * (1 + e2)
        return grav * m1 * cm1 * c1 * (1 + e0) + grav * m2 * l1 * c1 * (1 + e1) + t2, 0.0 + 0.0 + t2

    @jit
    def pressure_rate(p, m, dl, vol, dq, p_ref, z, g):
        vol_rate = m / PA * dq
        err = fmin(fmax(p_ref, p_min), p_max) - p
        err = err - deadband * soft_sign(err / deadband)
        slew = fill / vol  # the regulator's flow limit on dp/dt in this volume
        valve = slew * soft_sign(err / (tau_reg * slew))
        eps_rate = -dl * dq / g[5]
        return valve - polytropic * (p + p_atm) * vol_rate / vol, (eps_rate - fabs(eps_rate) * z) / g[16]

    @jit
    def joint_torque(q, dq, jt):
        lo, hi, k, al = jt[0], jt[1], jt[2], jt[3]
        over, under = fmax(q - hi, 0.0), fmax(lo - q, 0.0)
        stop = -k * over**1.5 * fmax(1 + al * dq, 0.0) + k * under**1.5 * fmax(1 - al * dq, 0.0)
        return stop, jt[4] * dq + jt[5] * soft_sign(dq / jt[6])

    @jit
    def ode(x, pr, hand):
        q0, q1, dq0, dq1 = x[0], x[1], x[2], x[3]
        ma, dla, va, _ = muscle(g0, q0, 1.0)
        mb, dlb, vb, _ = muscle(g0, q0, -1.0)
        mc, dlc, vc, _ = muscle(g1, q1, 1.0)
        md, dld, vd, _ = muscle(g1, q1, -1.0)
        tau0 = 0.0 + x[4] * ma * (1.0 - g0[15] * x[8])
        tau0 = tau0 + x[5] * mb * (1.0 - g0[15] * x[9])
        tau1 = 0.0 + x[6] * mc * (1.0 - g1[15] * x[10])
        tau1 = tau1 + x[7] * md * (1.0 - g1[15] * x[11])
        pa, za = pressure_rate(x[4], ma, dla, va, dq0, pr[0], x[8], g0)
        pb, zb = pressure_rate(x[5], mb, dlb, vb, dq0, pr[1], x[9], g0)
        pc, zc = pressure_rate(x[6], mc, dlc, vc, dq1, pr[2], x[10], g1)
        pd, zd = pressure_rate(x[7], md, dld, vd, dq1, pr[3], x[11], g1)
        stop0, friction0 = joint_torque(q0, dq0, j0)
        stop1, friction1 = joint_torque(q1, dq1, j1)
        tau0 = tau0 + stop0 - friction0
        tau1 = tau1 + stop1 - friction1
        rx, ry, J00, J01, J10, J11 = tip(x)
        fx = hand[2] * (hand[0] - rx) - hand[3] * (J00 * dq0 + J01 * dq1)
        fy = hand[2] * (hand[1] - ry) - hand[3] * (J10 * dq0 + J11 * dq1)
        tau0 = tau0 + (J00 * fx + J10 * fy)
        tau1 = tau1 + (J01 * fx + J11 * fy)
        cq2, sq2 = cos(q1), sin(q1)
        M11 = m1 * cm1**2 + I1 + m2 * (l1**2 + cm2**2 + 2 * l1 * cm2 * cq2) + I2
        M12 = m2 * (cm2**2 + l1 * cm2 * cq2) + I2
        M22 = m2 * cm2**2 + I2
        hh = -m2 * l1 * cm2 * sq2
        gr0, gr1 = gravity(q0, q1, 0.0, 0.0, 0.0)
        rhs0 = tau0 - hh * (2 * dq0 * dq1 + dq1**2) - gr0
        rhs1 = tau1 + hh * dq0**2 - gr1
        det = M11 * M22 - M12 * M12
        ddq0 = (M22 * rhs0 - M12 * rhs1) / det
        ddq1 = (M11 * rhs1 - M12 * rhs0) / det
        return (dq0, dq1, ddq0, ddq1, pa, pb, pc, pd, za, zb, zc, zd)

    @jit
    def axpy(x, a, k):
        return (
            x[0] + a * k[0],
            x[1] + a * k[1],
            x[2] + a * k[2],
            x[3] + a * k[3],
            x[4] + a * k[4],
            x[5] + a * k[5],
            x[6] + a * k[6],
            x[7] + a * k[7],
            x[8] + a * k[8],
            x[9] + a * k[9],
            x[10] + a * k[10],
            x[11] + a * k[11],
        )

    @jit
    def rk4_combine(x, h, k1, k2, k3, k4):
        return (
            x[0] + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0]),
            x[1] + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1]),
            x[2] + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2]),
            x[3] + h / 6 * (k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3]),
            x[4] + h / 6 * (k1[4] + 2 * k2[4] + 2 * k3[4] + k4[4]),
            x[5] + h / 6 * (k1[5] + 2 * k2[5] + 2 * k3[5] + k4[5]),
            x[6] + h / 6 * (k1[6] + 2 * k2[6] + 2 * k3[6] + k4[6]),
            x[7] + h / 6 * (k1[7] + 2 * k2[7] + 2 * k3[7] + k4[7]),
            x[8] + h / 6 * (k1[8] + 2 * k2[8] + 2 * k3[8] + k4[8]),
            x[9] + h / 6 * (k1[9] + 2 * k2[9] + 2 * k3[9] + k4[9]),
            x[10] + h / 6 * (k1[10] + 2 * k2[10] + 2 * k3[10] + k4[10]),
            x[11] + h / 6 * (k1[11] + 2 * k2[11] + 2 * k3[11] + k4[11]),
        )

    h = T / substeps

    @jit
    def plant_step(x, pr, hand):
        """RK4 over one period (``substeps`` steps), set points and hand held."""
        for _ in range(substeps):
            k1 = ode(x, pr, hand)
            k2 = ode(axpy(x, h / 2, k1), pr, hand)
            k3 = ode(axpy(x, h / 2, k2), pr, hand)
            k4 = ode(axpy(x, h, k3), pr, hand)
            x = rk4_combine(x, h, k1, k2, k3, k4)
        return x

    @jit
    def law(sigma, a1, a2, kp, ki, kd, lam, limit):
        """The proxy-based sliding mode law, eqs. (20)-(22)."""
        den = kd + kp * T + ki * T**2
        f_star = den / (lam + T) * sigma + ki * a1 + ((kp + ki * T) * lam - kd) / ((lam + T) * T) * (a1 - a2)
        f = fmin(fmax(f_star, -limit), limit)
        return f, ((kd + kp * T) * a1 + kd * (a1 - a2) + T**2 * f) / den

    @jit
    def delta_p(mp, mn, g, f):
        """Eqs. (16), (23): the pressure difference of one pair."""
        diff = mp - mn
        diff = where(fabs(diff) < min_gain, copysign(min_gain, diff), diff)
        return (g - p_m * (mp + mn)) / diff + f

    @jit
    def plausible(qm, q_prev, dq_prev, rejected):
        """The encoder's plausibility check: the angle to use and the new count of rejected readings."""
        implausible = fabs(qm - q_prev) > max_step
        count = where(implausible, rejected + 1.0, 0.0)
        persistent = count > max_rejected
        q = where(implausible, where(persistent, qm, q_prev + T * dq_prev), qm)
        return q, where(persistent, 0.0, count)

    @jit
    def torque_error(m, u, e0, e1, e2):
        """The controller's torque function with its error, quadratic in the contraction's offset ``u``."""
        return (1 + e0 + e1 * u + e2 * u * u) * m

    @jit
    def controller(c, x, ref, gains, mu):
        """One sample of method 2: the new controller state and the four set points."""
        kp, ki, kd, lam, limit = gains[0], gains[1], gains[2], gains[3], gains[4]
        qm0, rej0 = plausible(res * floor(x[0] * inv_res + 0.5), c[4], c[6], c[8])
        qm1, rej1 = plausible(res * floor(x[1] * inv_res + 0.5), c[5], c[7], c[9])
        dqm0 = alpha * c[6] + (1 - alpha) * (qm0 - c[4]) / T
        dqm1 = alpha * c[7] + (1 - alpha) * (qm1 - c[5]) / T
        f0, a0 = law((ref[0] - qm0) + lam * (ref[2] - dqm0), c[0], c[2], kp, ki, kd, lam, limit)  # eq. (19)
        f1, a1 = law((ref[1] - qm1) + lam * (ref[3] - dqm1), c[1], c[3], kp, ki, kd, lam, limit)
        ma, _, _, ea = muscle(g0, qm0 + mu[4], 1.0)
        mb, _, _, eb = muscle(g0, qm0 + mu[4], -1.0)
        mc, _, _, ec = muscle(g1, qm1 + mu[5], 1.0)
        md, _, _, ed = muscle(g1, qm1 + mu[5], -1.0)
        gr0, gr1 = gravity(qm0, qm1, mu[6], mu[7], mu[8])
        ma = torque_error(ma, ea - g0[17], mu[0], mu[11], mu[15])
        mb = torque_error(mb, eb - g0[17], mu[1], mu[12], mu[16])
        mc = torque_error(mc, ec - g1[17], mu[2], mu[13], mu[17])
        md = torque_error(md, ed - g1[17], mu[3], mu[14], mu[18])
        dp0 = delta_p(ma, mb, gr0, f0)
        dp1 = delta_p(mc, md, gr1, f1)
        p_ref = (
            fmin(fmax(p_m + dp0, p_min), p_max),
            fmin(fmax(p_m - dp0, p_min), p_max),
            fmin(fmax(p_m + dp1, p_min), p_max),
            fmin(fmax(p_m - dp1, p_min), p_max),
        )
        return (a0, a1, c[0], c[1], qm0, qm1, dqm0, dqm1, rej0, rej1), p_ref

    return SimpleNamespace(tip=tip, controller=controller, plant_step=plant_step, ode=ode)
