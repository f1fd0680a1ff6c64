"""The muscles as drawn in Fig. 3 are the model's: lengths and lever arms of pbsm.physics.actuation."""

import numpy as np
import pytest

from pbsm.physics import actuation, muscle_points


def test_drawn_muscles_have_the_models_lengths_and_lever_arms(man, rng):
    geo = actuation.muscle_geometry(man)
    connectors = [actuation.connector_length(mg) for mg in (man.muscles_joint1,) * 2 + (man.muscles_joint2,) * 2]
    j1, j2 = man.arm.joint1, man.arm.joint2
    for _ in range(50):
        q = np.radians([rng.uniform(j1.min_deg, j1.max_deg), rng.uniform(j2.min_deg, j2.max_deg)])
        L, _, dL = (np.asarray(v).ravel() for v in geo(q))
        mp = muscle_points.muscle_points(man, q)
        span = np.linalg.norm(mp.lever - mp.anchor, axis=1)
        assert np.allclose(span, L + np.array(connectors), rtol=0, atol=1e-12)
        assert np.allclose(np.linalg.norm(mp.membrane_end - mp.anchor, axis=1), L, rtol=0, atol=1e-12)
        # the moment arm of the pull (lever point towards anchor) about its joint is -dL/dq (virtual work)
        r = mp.lever - mp.joint
        u = (mp.anchor - mp.lever) / span[:, None]
        arm_ = r[:, 0] * u[:, 1] - r[:, 1] * u[:, 0]
        assert np.allclose(arm_, -dL, rtol=0, atol=1e-9)
        assert arm_[0] > 0 > arm_[1] and arm_[2] > 0 > arm_[3]  # muscles 1, 3 pull their angle up


def test_joint_2_muscles_ride_on_link_1(man):
    q = np.radians([30.0, -80.0])
    mp = muscle_points.muscle_points(man, q)
    assert np.allclose(mp.joint[:2], 0.0) and np.allclose(mp.joint[2:], mp.joint[2])
    link1 = np.array([np.cos(q[0]), np.sin(q[0])])
    along = mp.anchor[2:] @ link1
    assert np.allclose(along, man.arm.link1.length_m - man.muscles_joint2.anchor_distance_m)


def test_bad_input_is_refused(man):
    with pytest.raises(ValueError, match="q ="):
        muscle_points.muscle_points(man, [0.1, np.nan])
