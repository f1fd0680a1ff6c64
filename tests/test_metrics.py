"""Metrics that measure the claims: smoothness, error rebound, delivered Delta-p, both steps from a settled arm."""

import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from pbsm.scenarios import experiments, metrics, trajectories


def test_high_frequency_fraction_of_two_tones():
    T = 1e-3
    t = T * np.arange(4000)  # whole periods of both tones
    slow, fast = 0.3 * np.sin(2 * np.pi * 1.0 * t), 0.1 * np.sin(2 * np.pi * 10.0 * t)
    v = np.column_stack([slow + fast, np.zeros_like(t)])
    assert metrics.high_frequency_fraction(v, T, 5.0) == pytest.approx(0.1**2 / (0.3**2 + 0.1**2), rel=1e-9)
    assert metrics.high_frequency_fraction(v, T, 12.0) == pytest.approx(0.0, abs=1e-12)
    assert metrics.high_frequency_fraction(slow, T, 0.5) == pytest.approx(1.0)
    assert metrics.high_frequency_fraction(np.zeros((10, 2)), T, 5.0) == 0.0
    with pytest.raises(ValueError, match="a window of 1 sample"):
        metrics.high_frequency_fraction(np.zeros((1, 2)), T, 5.0)


def test_dominant_frequency_is_the_strongest_tone_whatever_the_offset():
    T = 1e-3
    t = T * np.arange(4000)
    weak, strong = 0.1 * np.sin(2 * np.pi * 1.0 * t), 0.3 * np.sin(2 * np.pi * 7.0 * t)
    assert metrics.dominant_frequency(5.0 + weak + strong, T) == pytest.approx(7.0)  # the offset is not 0 Hz
    both = np.column_stack([weak, 0.2 * np.sin(2 * np.pi * 11.0 * t)])  # the components' energies add
    assert metrics.dominant_frequency(both, T) == pytest.approx(11.0)
    assert metrics.dominant_frequency(np.full(100, 3.0), T) == 0.0
    with pytest.raises(ValueError, match="a window of 1 sample"):
        metrics.dominant_frequency(np.zeros(1), T)


def test_a_smooth_pulse_is_smooth_and_a_ringing_one_is_not():
    T = 1e-3
    t = T * np.arange(3000)
    pulse = np.where(t < 1.0, np.sin(np.pi * t) ** 2, 0.0)  # a smooth 1 s move, from rest to rest
    ripple = np.where(t < 1.0, np.sin(2 * np.pi * 9.0 * t), 0.0)  # 9 Hz, as joint 2 rings
    assert metrics.high_frequency_fraction(pulse, T, 5.0) < 1e-4
    # a ripple of 0.3 of the speed's peak carries 11 % of the energy (9 % above the band: the gated tone
    # leaks below it), one of 0.1 about 1.3 %: either side of the 5 % of the claims' "smooth"
    assert 0.08 < metrics.high_frequency_fraction(pulse + 0.3 * ripple, T, 5.0) < 0.11
    assert 0.009 < metrics.high_frequency_fraction(pulse + 0.1 * ripple, T, 5.0) < 0.014


def test_down_key():
    assert metrics.down_key("peak_joint_speed_rad_s") == "peak_joint_speed_down_rad_s"
    assert metrics.down_key("tip_speed_hf_fraction") == "tip_speed_hf_down_fraction"
    with pytest.raises(ValueError, match="'overshoot' has no unit suffix"):
        metrics.down_key("overshoot")


def test_error_rebound():
    assert metrics.error_rebound([5.0, 4.0, 3.0, 3.0, 1.0]) == 0.0
    assert metrics.error_rebound([5.0, 1.0, 2.5, 0.5, 1.0]) == pytest.approx(1.5)
    assert metrics.error_rebound([]) == 0.0


def _fake(t, q, q_d, p=None):
    n = t.size
    return SimpleNamespace(
        t=t,
        q=q,
        q_d=q_d,
        dq=np.gradient(q, t, axis=0),
        dr=np.zeros((n, 2)),
        dp_cmd=np.zeros((n, 2)),
        saturated=np.zeros(n, dtype=bool),
        p=np.zeros((n, 4)) if p is None else p,
    )


def test_delivered_dp_and_metrics_only_after_t0():
    t = np.linspace(-1.0, 1.0, 201)
    p = np.column_stack([np.full_like(t, 3.5), np.full_like(t, 2.5), np.full_like(t, 2.0), np.full_like(t, 4.0)])
    p[t < 0, 0] = 9.0  # a start-up transient before t = 0 is not scored
    res = _fake(t, np.zeros((t.size, 2)), np.zeros((t.size, 2)), p)
    assert np.allclose(metrics.delivered_dp(res)[t >= 0], [0.5, -1.0])
    assert metrics.common_metrics(res)["max_abs_dp_delivered_bar"] == pytest.approx(1.0)


def test_held_joint_and_settled_state():
    t = np.linspace(0.0, 2.0, 2001)
    q = np.column_stack([np.zeros_like(t), 0.1 * np.sin(np.pi * t)])
    res = _fake(t, q, np.zeros_like(q))
    assert metrics.held_joint_deviation(res, 0.0, 1.0, 1) == pytest.approx(0.1, rel=1e-6)
    assert metrics.held_joint_deviation(res, 0.0, 1.0, 0) == 0.0
    s = metrics.settled_state(res, 2.0, 0.5)
    assert s["settled_error_deg"] == pytest.approx(math.degrees(0.1), rel=1e-6)  # at t = 1.5 s
    with pytest.raises(ValueError, match="no samples"):
        metrics.settled_state(res, 0.0, 0.5)


def test_step_reference_starts_early_to_settle(man, exp):
    ref = trajectories.step(man.arm, exp.step, man.sampling.period_s)
    assert ref.t[0] == pytest.approx(-exp.step.settle_s)
    assert ref.events == (exp.step.first_switch_s, exp.step.first_switch_s + exp.step.hold_s)
    before = ref.t < exp.step.first_switch_s
    assert np.allclose(np.degrees(ref.q_d[before, 0]), exp.step.q1_low_deg)


def test_step_metrics_cover_both_steps_from_a_settled_arm(man, ctl, exp):
    res = experiments.run("step", "method2", man=man, ctl=ctl, exp=exp)
    m = experiments.compute_metrics(res, exp)
    for key in ("overshoot_deg", "rise_time_s", "peak_joint_speed_rad_s", "q2_deviation_deg", "tip_speed_hf_fraction"):
        assert m[key] is not None and m[metrics.down_key(key)] is not None
    assert m["max_abs_dp_delivered_bar"] <= man.pneumatics.max_pressure_bar
    # without the settling time the first switch comes during the start-up transient
    hurried = dataclasses.replace(exp, step=dataclasses.replace(exp.step, settle_s=0.0))
    m0 = experiments.compute_metrics(experiments.run("step", "method2", man=man, ctl=ctl, exp=hurried), hurried)
    assert m["settled_joint_speed_rad_s"] < m0["settled_joint_speed_rad_s"]


def test_smoothness_of_the_switch_and_the_push(exp):
    for name in ("switch", "push"):
        m = experiments.report(experiments.run(name, "method2"), exp)["metrics"]
        assert 0.0 <= m["tip_speed_hf_fraction"] <= 1.0
    assert m["max_abs_dp_delivered_bar"] > 0.0


def _arm_run(q, l1=0.3, l2=0.3, t_step=0.0):
    """A result-like record of joint angles ``q`` (N, 2) every 1 ms, its tip by forward kinematics; the
    tip reference jumps at ``t_step`` from the first sample's tip to the last's."""
    t = 1e-3 * np.arange(len(q)) - 1e-3
    r = np.column_stack(
        [
            l1 * np.cos(q[:, 0]) + l2 * np.cos(q[:, 0] + q[:, 1]),
            l1 * np.sin(q[:, 0]) + l2 * np.sin(q[:, 0] + q[:, 1]),
        ]
    )
    r_d = np.where((t < t_step)[:, None], r[0], r[-1])
    return SimpleNamespace(t=t, q=q, r=r, r_d=r_d)


def test_link_lengths_come_from_the_run_itself():
    q = np.radians(np.column_stack([np.linspace(30, 70, 50), np.linspace(-60, -100, 50)]))
    assert metrics.link_lengths(q, _arm_run(q, 0.31, 0.27).r) == pytest.approx((0.31, 0.27), abs=1e-12)


def test_the_chord_alone_swings_q2_by_geometry_and_its_own_path_not():
    """The tip on the straight line between q = (30, -80) and (70, -80) deg: q2 leaves -80 deg by 7.9 deg
    (the held-joint part of C1 against the reference), but not its chord's q2 path."""
    from pbsm.physics import arm

    lengths = SimpleNamespace(link1=SimpleNamespace(length_m=0.3), link2=SimpleNamespace(length_m=0.3))
    ends = np.radians([[30.0, -80.0], [70.0, -80.0]])
    tips = _arm_run(ends).r
    s = 0.5 - 0.5 * np.cos(np.linspace(0, np.pi, 2000))
    q = arm.inverse_kinematics(lengths, tips[0] + s[:, None] * (tips[1] - tips[0]))
    q = np.vstack([q[:1], q])  # one sample at rest before the step
    res = _arm_run(q)
    assert math.degrees(np.max(np.abs(q[:, 1] - ends[0, 1]))) == pytest.approx(7.9, abs=0.05)
    assert metrics.chord_joint_deviation(res, 0.0, math.inf, 1) < 1e-9
    bump = q.copy()
    bump[:, 1] += math.radians(5.0) * np.sin(np.pi * s[np.r_[0, : len(s)]]) ** 2  # q2 off its path by 5 deg
    assert math.degrees(metrics.chord_joint_deviation(_arm_run(bump), 0.0, math.inf, 1)) == pytest.approx(5.0, rel=0.05)
    with pytest.raises(ValueError, match="needs samples before it"):
        metrics.chord_joint_deviation(res, -1.0, math.inf, 1)


def test_speed_ripple_fraction_of_simple_profiles():
    assert metrics.speed_ripple_fraction(np.array([0.0, 1.0, 2.0, 1.0, 0.0])) == 0.0
    assert metrics.speed_ripple_fraction(np.array([0.0, 2.0, 0.5, 1.0, 0.0])) == pytest.approx(0.25)  # a second hump
    assert metrics.speed_ripple_fraction(np.array([0.0, 1.0, 0.5, 2.0, 0.0])) == pytest.approx(0.25)  # a dip before
    assert metrics.speed_ripple_fraction(np.zeros(4)) == 0.0
    with pytest.raises(ValueError, match="speed profile of shape"):
        metrics.speed_ripple_fraction(np.zeros((3, 2)))
