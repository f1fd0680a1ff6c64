"""The pressure-step rigs: a regulator into a fixed volume and into the free arm (paper, IV-A)."""

import numpy as np
import pytest

from pbsm.physics import actuation, pneumatics
from pbsm.scenarios import pressure_step


def neutral(man):
    return np.radians([man.muscles_joint1.neutral_angle_deg, man.muscles_joint2.neutral_angle_deg])


def test_fixed_volume_step_reaches_the_set_point_no_faster_than_the_flow_allows(man):
    q = neutral(man)
    run = pressure_step.fixed_volume_step(man, 0, q, 0.5, 2.5, 0.4)
    assert run.t[0] == 0.0 and run.p[0] == 0.5 and abs(run.p[-1] - 2.5) < 2 * man.pneumatics.deadband_bar
    volume = float(np.asarray(actuation.muscle_volumes(man)(q)).ravel()[0])
    slew = float(pneumatics.flow_rate_limit(man.pneumatics, volume))
    assert np.diff(run.p).max() / man.sampling.period_s <= slew * (1 + 1e-9)
    # the 2 bar rise cannot beat the flow limit; it settles once it is within 2 % of the step
    ts = run.settling_time(0.02)
    assert 2.0 * 0.98 / slew < ts < run.t[-1]
    assert np.all(np.diff(run.p) >= -1e-12)  # a fill into a fixed volume does not overshoot


def test_a_larger_volume_fills_more_slowly(man):
    """Muscle 1 (joint 1, the larger PPAMs) against muscle 3 (joint 2) at the same pose."""
    q = neutral(man)
    v = np.asarray(actuation.muscle_volumes(man)(q)).ravel()
    assert v[0] > v[2]
    big = pressure_step.fixed_volume_step(man, 0, q, 0.5, 2.5, 0.4).settling_time(0.02)
    small = pressure_step.fixed_volume_step(man, 2, q, 0.5, 2.5, 0.4).settling_time(0.02)
    assert small < big


def test_free_arm_step_moves_the_joint_and_fills_slower_than_a_fixed_volume(man):
    q0 = neutral(man)
    free = pressure_step.free_arm_step(man, 0, q0, [0.5, 0.5, 1.5, 1.5], 2.5, 0.4, 0.2)
    fixed = pressure_step.fixed_volume_step(man, 0, free.q[0], 0.5, 2.5, 0.4)
    assert free.p_from == 0.5 and free.p_to == 2.5 and free.muscle == 0
    assert free.q[-1, 0] - free.q[0, 0] > np.radians(10)  # muscle 1 pulls q1 up
    # the muscle's volume grows as it contracts: the regulator has to fill more air
    assert free.settling_time(0.02) > fixed.settling_time(0.02)
    assert np.isfinite(free.first_time_beyond(0, np.degrees(free.q[0, 0]) + 5.0))
    assert free.first_time_beyond(0, -90.0) == np.inf


def test_bad_input_is_refused(man):
    q = neutral(man)
    with pytest.raises(ValueError, match="muscle"):
        pressure_step.fixed_volume_step(man, 4, q, 0.5, 2.5, 0.1)
    with pytest.raises(ValueError, match="p_to"):
        pressure_step.fixed_volume_step(man, 0, q, 0.5, 0.5, 0.1)
    with pytest.raises(ValueError, match="duration_s"):
        pressure_step.fixed_volume_step(man, 0, q, 0.5, 2.5, 0.0)
    with pytest.raises(ValueError, match="q ="):
        pressure_step.fixed_volume_step(man, 0, [0.1], 0.5, 2.5, 0.1)
    with pytest.raises(ValueError, match="p_hold"):
        pressure_step.free_arm_step(man, 0, q, [0.5, 0.5, 1.5], 2.5, 0.1, 0.0)
    with pytest.raises(ValueError, match=r"q0 = \[0.1\] is not allowed; it must be 2 finite joint angles"):
        pressure_step.free_arm_step(man, 0, [0.1], [0.5, 0.5, 1.5, 1.5], 2.5, 0.1, 0.0)
    with pytest.raises(ValueError, match="hold_s"):
        pressure_step.free_arm_step(man, 0, q, [0.5, 0.5, 1.5, 1.5], 2.5, 0.1, -1.0)
    run = pressure_step.fixed_volume_step(man, 0, q, 0.5, 2.5, 0.1)
    with pytest.raises(ValueError, match="band"):
        run.settling_time(2.0)
    with pytest.raises(ValueError, match="joint"):
        run.first_time_beyond(2, 10.0)
