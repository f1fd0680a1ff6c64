"""The point-mass simulator: the PBSMC step, its PID special case and the proxy with mass (eqs. 1-13)."""

import math

import numpy as np
import pytest

from pbsm.control.pbsmc import PBSMC
from pbsm.scenarios import point_mass

# Table I (a) at T = 1 ms on a 1 kg mass; a stiff hand that drags the mass out over 0.5 s and lets go at 1 s
KP, KI, KD, LAM, F, T = 200.0, 100.0, 10.0, 0.4, 10.0, 1e-3
MASS = 1.0


def hand(push):
    return point_mass.Hand(push_m=push, stiffness_N_m=2000.0, damping_N_s_m=60.0, drag_s=0.5, release_s=1.0)


def test_the_pid_law_is_the_backward_euler_pid_on_the_mass():
    """lambda = 0, F = inf: f(k) = Kp e + Ki T sum e + Kd (e(k) - e(k-1)) / T, written out independently."""
    run = point_mass.simulate(point_mass.pid_law(KP, KI, KD, T), 1.5, MASS, hand=hand(0.05))
    h = hand(0.05)
    x = v = e_prev = total = 0.0
    worst = 0.0
    for k in range(run.f.size):
        e = 0.0 - x
        total += e
        f = KP * e + KI * T * total + KD * (e - e_prev) / T
        e_prev = e
        worst = max(worst, abs(f - run.f[k]))
        v += T * (f + h.force(k * T, x, v)) / MASS
        x += T * v
    assert worst < 1e-9 * max(1.0, np.abs(run.f).max())
    assert abs(x - run.x[-1]) < 1e-12


def test_a_small_push_is_answered_exactly_like_the_pid():
    """Inside the PID-like zone (|e| < F/Kp = 5 cm) the limit is never reached: the two laws coincide."""
    small = hand(0.005)
    pbsmc = point_mass.simulate(point_mass.pbsmc_law(KP, KI, KD, LAM, F, T), 3.0, MASS, hand=small)
    pid = point_mass.simulate(point_mass.pid_law(KP, KI, KD, T), 3.0, MASS, hand=small)
    assert pid.max_abs_force < F
    assert np.abs(pbsmc.x - pid.x).max() < 1e-12


def test_a_large_push_slides_back_without_overshoot_where_the_pid_overshoots():
    big = hand(0.40)
    pbsmc = point_mass.simulate(point_mass.pbsmc_law(KP, KI, KD, LAM, F, T), 4.0, MASS, hand=big)
    pid = point_mass.simulate(point_mass.pid_law(KP, KI, KD, T), 4.0, MASS, hand=big)
    assert pbsmc.max_abs_force <= F * (1 + 1e-12)
    assert pid.max_abs_force > 5 * F
    # the sliding mode: a first-order lag of time constant lambda, 2 % in about 4 lambda (physics reference)
    assert pbsmc.overshoot(1.0) < 0.02 and pid.overshoot(1.0) > 0.2
    assert 2 * LAM < pbsmc.settling_time(1.0, 0.02) < 6 * LAM


def test_a_reference_step_is_reached_at_the_target():
    run = point_mass.simulate(point_mass.pbsmc_law(KP, KI, KD, LAM, F, T), 4.0, MASS, target_m=0.4)
    assert run.target_m == 0.4 and abs(run.x[-1] - 0.4) < 0.4 * 0.02
    assert run.overshoot(0.0) < 0.01


def test_a_light_resolved_proxy_approaches_the_massless_law():
    """Eqs. (4)-(6) with m -> 0 and a step much shorter than m / Kd tend to the massless step (eqs. 10-13)."""
    big = hand(0.40)
    ref = point_mass.simulate(point_mass.pbsmc_law(KP, KI, KD, LAM, F, 1e-4), 3.0, MASS, hand=big)
    coarse = point_mass.simulate(point_mass.ProxyWithMass(0.01, KP, KI, KD, LAM, F, 1e-4), 3.0, MASS, hand=big)
    fine = point_mass.simulate(point_mass.ProxyWithMass(0.01, KP, KI, KD, LAM, F, 2e-6), 3.0, MASS, hand=big)

    def gap(run):
        after = ref.t >= 1.0
        return np.abs(np.interp(ref.t, run.t, run.x) - ref.x)[after].max()

    # against the 5 cm local zone F/Kp: resolved, within 5 % of it; under-resolved (the chattering,
    # F dt / m = 0.1 m/s a step, does not average out), beyond 20 % of it
    assert gap(fine) < 2.5e-3 < 1e-2 < gap(coarse)


def test_the_proxy_mass_force_follows_eq_3():
    law = point_mass.ProxyWithMass(0.1, KP, KI, KD, LAM, F, 1e-4)
    law.reset()
    f0 = law.force(0.0, 0.0, 0.0)
    assert f0 == 0.0 and law.xp == 0.0  # proxy on the mass at its target: no sliding force, no coupling
    f1 = law.force(-0.01, 0.0, 0.0)  # mass 1 cm below the proxy: Kp (x_p - x) + Ki a + Kd (v_p - v)
    assert f1 == pytest.approx(KP * 0.01 + KI * 1e-4 * 0.01, rel=1e-12)


def test_bad_input_is_refused():
    law = point_mass.pbsmc_law(KP, KI, KD, LAM, F, T)
    with pytest.raises(ValueError, match="mass_kg"):
        point_mass.simulate(law, 1.0, 0.0)
    with pytest.raises(ValueError, match="duration_s"):
        point_mass.simulate(law, -1.0, 1.0)
    with pytest.raises(ValueError, match="target_m"):
        point_mass.simulate(law, 1.0, 1.0, target_m=math.nan)
    with pytest.raises(ValueError, match="law"):
        point_mass.simulate(PBSMC(KP, KI, KD, LAM, F, T), 1.0, 1.0)
    with pytest.raises(ValueError, match="hand = 3.0 is not allowed; it must be a Hand or None"):
        point_mass.simulate(law, 1.0, 1.0, hand=3.0)
    with pytest.raises(ValueError, match="dim = 1"):
        point_mass.SampledLaw(PBSMC(KP, KI, KD, LAM, F, T, dim=2))
    with pytest.raises(ValueError, match="proxy_mass_kg"):
        point_mass.ProxyWithMass(0.0, KP, KI, KD, LAM, F, 1e-4)
    with pytest.raises(ValueError, match="release_s"):
        point_mass.Hand(0.1, 2000.0, 60.0, drag_s=0.5, release_s=-1.0)
