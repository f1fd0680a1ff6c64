"""Where the four muscles lie in the plane of the arm: anchor, end of the PPAMs and lever point (for Fig. 3).

The attachment geometry of a pair (:class:`pbsm.params.MuscleGroup`) is written in the frame of the
proximal body with the joint at the origin: anchors at ``(-anchor_distance_m, +/-anchor_offset_m)``,
lever points at ``R(q - neutral) (0, +/-lever_m)``.  For joint 2 the proximal body is link 1 (its
frame turns with ``q1``, ``x`` along the link, origin at the elbow); for joint 1 it is the base,
whose frame is turned by :data:`BASE_FRAME_DEG` so that the joint-1 muscles hang down the base
column.  That turn is a choice of drawing only: every length, and so the whole model, depends on
``q - neutral`` alone.  Each muscle is drawn as its ``n_series`` PPAMs from the anchor (the active
length ``L`` of :func:`pbsm.physics.actuation.muscle_geometry`) followed by the rigid connector to
the lever point.  Muscles 1 and 3 (the ``+`` side, ``p_m + Delta p``) pull their joint angle up.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pbsm.params import Manipulator
from pbsm.physics import actuation, arm

__all__ = ["BASE_FRAME_DEG", "MusclePoints", "muscle_points"]

BASE_FRAME_DEG = 90.0
"""Turn of the base frame in the drawing (deg): the joint-1 muscles hang straight down from joint 1."""


def _rot(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s], [s, c]])


@dataclass(frozen=True)
class MusclePoints:
    """Points of muscles 1..4 in the arm's plane (m), one row per muscle: ``anchor`` (on the
    proximal body), ``membrane_end`` (where the PPAMs end and the connector starts), ``lever``
    (the attachment on the distal body), and ``joint`` (the joint each muscle turns)."""

    anchor: np.ndarray
    membrane_end: np.ndarray
    lever: np.ndarray
    joint: np.ndarray


def muscle_points(man: Manipulator, q) -> MusclePoints:
    """The points of the four muscles at joint angles ``q`` (rad)."""
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (2,) or not np.all(np.isfinite(q)):
        raise ValueError(f"q = {q.tolist()} is not allowed; it must be 2 finite joint angles (rad)")
    elbow = np.asarray(arm.elbow_position(man.arm)(q)).ravel()
    frames = ((np.zeros(2), math.radians(BASE_FRAME_DEG)), (elbow, float(q[0])))
    active = np.asarray(actuation.muscle_geometry(man)(q)[0]).ravel()
    anchor, end, lever, joint = (np.zeros((4, 2)) for _ in range(4))
    for j, mg in enumerate(man.muscle_groups):
        origin, turn = frames[j]
        body = _rot(turn)
        theta = float(q[j]) - math.radians(mg.neutral_angle_deg)
        for k, side in enumerate((1.0, -1.0)):
            i = 2 * j + k
            anchor[i] = origin + body @ np.array([-mg.anchor_distance_m, side * mg.anchor_offset_m])
            lever[i] = origin + body @ _rot(theta) @ np.array([0.0, side * mg.lever_m])
            along = lever[i] - anchor[i]
            end[i] = anchor[i] + active[i] * along / np.linalg.norm(along)
            joint[i] = origin
    return MusclePoints(anchor, end, lever, joint)
