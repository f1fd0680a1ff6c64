"""References of the paper's experiments, sampled at the controller period, and the simulated hand.

A :class:`Reference` holds, per sample, the desired joint angles and velocities, the desired tip
position and velocity, and the hand: a stiff spring-damper between the tip and a grip point
(``[grip_x, grip_y, stiffness, damping]``; zero stiffness and damping when the hand has let go).
A user's reference comes from a joint path (:meth:`Reference.from_joint_path`) or a tip path
(:meth:`Reference.from_tip_path`), a function of time or samples, the rest computed from the arm.

Examples
--------
>>> import numpy as np
>>> from pbsm.scenarios.trajectories import Reference
>>> ref = Reference.from_joint_path(lambda t: [0.9 + 0.2 * np.sin(t), -1.4 + 0 * t], duration_s=2.0)
>>> len(ref), ref.dq_d[0].round(3), ref.r_d.shape
(2000, array([0.2, 0. ]), (2000, 2))
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import ClassVar

import casadi as ca
import numpy as np

from pbsm.params import Arm, Circle, Manipulator, Push, Step, Switch, load_manipulator
from pbsm.physics import arm
from pbsm.scenarios import memory

__all__ = [
    "Reference",
    "circle",
    "step",
    "switch",
    "push",
    "hand_force",
    "circle_point",
    "sample_times",
    "REFERENCE_SLICE_SAMPLES",
    "sample_slices",
    "evaluate_samples",
    "cartesian_reference",
    "read_joint_path",
]

REFERENCE_SLICE_SAMPLES = 1 << 17
"""Samples of a reference computed in one piece: a longer one is built in slices of this many
(:func:`sample_slices`), so that Python sees a Ctrl-C between them: at the circle's measured 0.7 us a
sample, about 0.09 s a slice.  A sample's rows depend on that sample alone, so the slices give the values
of one piece to the bit.  A reference of one of the paper's experiments (tens of thousands of samples) is
one slice."""


@dataclass(frozen=True)
class Reference:
    """A sampled reference: rows are samples ``k = 0..N-1`` at ``t = t0 + k T`` (``t0 = 0`` but for the
    step, which starts early to let the arm settle).

    ``q_d``, ``dq_d``, ``r_d`` and ``dr_d`` given as ``(N, 2)`` arrays are copied into one block of a
    sample a row (:meth:`packed`) and held as views of it, unless they already are views of one such
    block (a :meth:`head`, or views of an ``(N, 8)`` array of your own, which is then held): the closed
    loop reads that block as it is.  Changing them in place changes the reference."""

    t: np.ndarray  # (N,)
    q_d: np.ndarray  # (N, 2) rad
    dq_d: np.ndarray  # (N, 2) rad/s
    r_d: np.ndarray  # (N, 2) m
    dr_d: np.ndarray  # (N, 2) m/s
    hand: np.ndarray  # (N, 4): grip x, grip y (m), stiffness (N/m), damping (N s/m)
    events: tuple = ()  # times of note: the step switches, the trajectory switch, the releases
    fault: np.ndarray | None = None  # (N, 13) fault inputs (pbsm.scenarios.simulate.nominal_faults if None)
    x0: np.ndarray | None = None  # initial plant state, if not at rest on q_d[0]

    PARTS: ClassVar[tuple[str, ...]] = ("q_d", "dq_d", "r_d", "dr_d")  # the parts of a row of packed()

    def __post_init__(self):
        # the four reference parts become views of one (N, 8) block, one sample a row: the layout the
        # closed loop reads, so that a run takes it as it is (packed()); parts that are not (N, 2)
        # arrays of numbers are left as they are, for the run to refuse naming the part
        if self.packed() is not None:
            return
        parts = {name: getattr(self, name) for name in self.PARTS}
        try:
            arrays = [np.asarray(part, dtype=float) for part in parts.values()]
            n = len(self.t)
        except (TypeError, ValueError):
            return
        if any(a.shape != (n, 2) for a in arrays):
            return
        block = np.empty((n, 2 * len(self.PARTS)))
        for i, (name, a) in enumerate(zip(parts, arrays, strict=True)):
            block[:, 2 * i : 2 * i + 2] = a
            object.__setattr__(self, name, block[:, 2 * i : 2 * i + 2])

    def __reduce__(self):
        # rebuilt through the constructor, so that a copy (pickled for Dask, deep-copied) is packed too
        return (type(self), tuple(getattr(self, f.name) for f in dataclasses.fields(self)))

    def __len__(self) -> int:
        return self.t.size

    def packed(self) -> np.ndarray | None:
        """``(N, 8)``: ``[q_d, dq_d, r_d, dr_d]`` of a sample a row, a view of the memory the four parts
        are views of, or None if they are not laid out so (the parts of a reference as built, or of its
        :meth:`head`, are; parts assigned afterwards, or mutated into other arrays, need not be)."""
        first = self.q_d
        base = getattr(first, "base", None)
        if not (
            isinstance(base, np.ndarray)
            and base.dtype == np.float64
            and base.ndim == 2
            and base.shape[1] == 2 * len(self.PARTS)
            and base.flags.c_contiguous
        ):
            return None
        row = base.strides[0]
        start = first.__array_interface__["data"][0]
        offset = start - base.__array_interface__["data"][0]
        n = len(first) if first.ndim == 2 else -1
        for i, name in enumerate(self.PARTS):
            part = getattr(self, name)
            if not (
                isinstance(part, np.ndarray)
                and part.base is base
                and part.dtype == base.dtype
                and part.shape == (n, 2)
                and part.strides == (row, base.itemsize)
                and part.__array_interface__["data"][0] == start + 2 * i * base.itemsize
            ):
                return None
        if offset % row or n != len(self.t):
            return None
        return base[offset // row : offset // row + n]

    def head(self, n: int) -> Reference:
        """The first ``n`` samples."""
        fault = None if self.fault is None else self.fault[:n]
        return Reference(
            self.t[:n],
            self.q_d[:n],
            self.dq_d[:n],
            self.r_d[:n],
            self.dr_d[:n],
            self.hand[:n],
            self.events,
            fault,
            self.x0,
        )

    def stacked(self) -> np.ndarray:
        """``(8, N)``: ``[q_d, dq_d, r_d, dr_d]`` as the closed loop takes them."""
        return np.vstack([self.q_d.T, self.dq_d.T, self.r_d.T, self.dr_d.T])

    @classmethod
    def from_joint_path(
        cls,
        path: Callable | np.ndarray,
        *,
        duration_s: float | None = None,
        velocity: Callable | np.ndarray | None = None,
        man: Manipulator | None = None,
    ) -> Reference:
        """The reference of a joint path: the tip path and its velocity computed by the arm's forward
        kinematics and Jacobian (``r_d = fk(q_d)``, ``dr_d = J(q_d) dq_d``).

        Parameters
        ----------
        path : callable or array
            ``q_d`` (rad, q1 from the horizontal, q2 relative to link 1): a function of the array of
            sample times ``t`` (s) returning ``(N, 2)`` or a pair of ``(N,)`` arrays, sampled at
            ``t = k T`` for ``duration_s``; or ``(N, 2)`` samples at the period ``T`` of
            ``man.sampling``.
        duration_s : float, optional
            How long (s), for a callable ``path``; samples give their own length.
        velocity : callable or array, optional
            ``dq_d`` (rad/s) in the same form; by default the derivative of ``path`` (central
            differences of the function, or second-order differences of the samples).
        man : Manipulator, optional
            The arm and its sample period (default the files of ``models/``): the one the runs use.

        Raises
        ------
        ValueError
            For a path that is not finite, has the wrong shape or fewer than 3 samples, or leaves
            the joints' ranges (``[joint1]``, ``[joint2]`` ``min_deg``/``max_deg``), naming the time.
        """
        man = man if man is not None else load_manipulator()
        t = _path_times(path, duration_s, man.sampling.period_s)
        q_d = _sampled(path, t, "joint path", "rad")
        dq_d = _velocity(path, velocity, t, q_d, "joint")
        _check_joint_range(man.arm, t, q_d, "joint path")
        fk, jacobian = arm.forward_kinematics(man.arm), arm.jacobian(man.arm)
        block = np.empty((len(t), 2 * len(cls.PARTS)))
        for s in sample_slices(len(t)):
            jac = _matrices(evaluate_samples(jacobian, q_d[s]), 2)
            block[s, 0:2], block[s, 2:4] = q_d[s], dq_d[s]
            block[s, 4:6] = evaluate_samples(fk, q_d[s])
            block[s, 6:8] = np.einsum("nij,nj->ni", jac, dq_d[s])
        return cls(t, *_parts(block), np.zeros((len(t), 4)))

    @classmethod
    def from_tip_path(
        cls,
        path: Callable | np.ndarray,
        *,
        duration_s: float | None = None,
        velocity: Callable | np.ndarray | None = None,
        man: Manipulator | None = None,
    ) -> Reference:
        """The reference of a tip path: the joint path by the arm's inverse kinematics on the
        inverse-elbow branch ``q2 < 0`` (paper Fig. 3; the other branch lies outside the elbow's range
        ``[joint2]`` in ``models/manipulator.toml``), its velocity ``dq_d = J(q_d)^-1 dr_d``.

        Parameters
        ----------
        path : callable or array
            ``r_d`` (m, from the shoulder, y up): as the joint path of :meth:`from_joint_path`.
        duration_s : float, optional
            How long (s), for a callable ``path``.
        velocity : callable or array, optional
            ``dr_d`` (m/s); by default the derivative of ``path``.
        man : Manipulator, optional
            The arm and its sample period (default the files of ``models/``).

        Raises
        ------
        ValueError
            As :meth:`from_joint_path`, and for a point out of the arm's reach.
        """
        man = man if man is not None else load_manipulator()
        t = _path_times(path, duration_s, man.sampling.period_s)
        r_d = _sampled(path, t, "tip path", "m")
        dr_d = _velocity(path, velocity, t, r_d, "tip")
        try:
            q_d = arm.inverse_kinematics(man.arm, r_d)
        except ValueError as err:
            raise ValueError(f"tip path: {err}") from None
        _check_joint_range(man.arm, t, q_d, "tip path")
        return cartesian_reference(man.arm, t, lambda s: (r_d[s], dr_d[s]))


def sample_slices(n: int) -> Iterator[slice]:
    """The samples ``0..n-1`` in order, in slices of :data:`REFERENCE_SLICE_SAMPLES` (the last one shorter)."""
    step = REFERENCE_SLICE_SAMPLES
    for start in range(0, n, step):
        yield slice(start, min(start + step, n))


def evaluate_samples(fn: ca.Function, rows: np.ndarray) -> np.ndarray:
    """``fn`` (one dense input, one dense output) at every sample: ``rows`` is ``(N, k)``, a sample's input a
    row (its ``k`` entries in CasADi's column-major order), the result ``(N, m)`` likewise.

    The values of one call of ``fn.map(N)`` on ``rows.T`` to the bit, but through CasADi's buffer
    interface (no conversion to and from ``DM``, which cost more than the computation) and in
    :func:`sample_slices`, so that a Ctrl-C is seen between slices."""
    rows = np.ascontiguousarray(rows, dtype=float)
    k, m = fn.numel_in(0), fn.numel_out(0)
    if fn.n_in() != 1 or fn.n_out() != 1 or fn.nnz_in(0) != k or fn.nnz_out(0) != m:
        raise ValueError(f"{fn.name()}: evaluate_samples takes a function of one dense input to one dense output")
    if rows.ndim != 2 or rows.shape[1] != k:
        raise ValueError(f"{fn.name()}: rows of shape {rows.shape}; it takes (N, {k}), a sample's input a row")
    out = np.empty((rows.shape[0], m))
    buffers: dict[int, tuple] = {}  # by width: the slices' and the last, shorter one's
    for s in sample_slices(rows.shape[0]):
        width = s.stop - s.start
        if width not in buffers:
            fn_n = _mapped(fn, width)
            buffers[width] = (fn_n, *fn_n.buffer())  # the map kept alive with its buffer
        _, buf, evaluate = buffers[width]
        buf.set_arg(0, memoryview(rows[s].reshape(-1)))
        buf.set_res(0, memoryview(out[s].reshape(-1)))
        evaluate()
        if buf.ret() != 0:
            raise RuntimeError(f"evaluating {fn.name()} failed (status {buf.ret()})")
    return out


@functools.lru_cache(maxsize=16)
def _mapped(fn: ca.Function, width: int) -> ca.Function:
    """``fn.map(width)``, made once (making it takes about as long as evaluating it): a reference longer
    than a slice evaluates the map of a slice once a slice."""
    return fn.map(width)


def _matrices(rows: np.ndarray, size: int) -> np.ndarray:
    """``(N, size, size)``: the matrices whose column-major entries are the rows of ``rows``."""
    return rows.reshape(-1, size, size).transpose(0, 2, 1)


def _parts(block: np.ndarray) -> tuple[np.ndarray, ...]:
    """The views ``q_d, dq_d, r_d, dr_d`` of an ``(N, 8)`` block (:meth:`Reference.packed`)."""
    return tuple(block[:, 2 * i : 2 * i + 2] for i in range(len(Reference.PARTS)))


def sample_times(duration_s: float, T: float, what: str, hint: str) -> np.ndarray:
    """``k T`` for the ``round(duration_s / T)`` samples of a run (made in :func:`sample_slices`), refused
    with one line (naming ``what`` and ``hint``: what shortens it) before they are made if the run's time
    series would need more memory than is available (:func:`pbsm.scenarios.memory.check_samples`)."""
    n = round(duration_s / T)
    memory.check_samples(n, duration_s, T, what, hint)
    t = np.empty(n)
    for s in sample_slices(n):
        t[s] = T * np.arange(s.start, s.stop)
    return t


_DIFF_STEP_S = 1e-5  # central differences of a path given as a function: truncation and rounding near 1e-11


def _path_times(path, duration_s, period_s: float) -> np.ndarray:
    """The sample times of a path: ``duration_s`` of ``period_s`` for a function, one a sample else."""
    if callable(path):
        ok = isinstance(duration_s, int | float) and not isinstance(duration_s, bool) and math.isfinite(duration_s)
        if not (ok and duration_s >= 3 * period_s):
            raise ValueError(
                f"duration {duration_s!r} s is not allowed; a path given as a function needs a finite duration_s "
                f"of at least 3 samples ({3 * period_s:g} s)"
            )
        return sample_times(duration_s, period_s, "the path", "a shorter duration_s")
    if duration_s is not None:
        raise ValueError("duration_s is for a path given as a function; samples give their own length")
    try:
        n = len(np.asarray(path, dtype=float))
    except (TypeError, ValueError):
        raise ValueError(
            f"path {type(path).__name__} is not allowed; give a function of t or (N, 2) samples of numbers"
        ) from None
    return period_s * np.arange(n)


def _sampled(values, t: np.ndarray, what: str, unit: str) -> np.ndarray:
    """``(N, 2)`` samples of ``values`` (a function of ``t`` or an array) at the times ``t``."""
    raw = values(t) if callable(values) else values
    try:
        a = np.asarray(raw, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} gives {type(raw).__name__}; it must give numbers ({unit})") from None
    n = len(t)
    if a.shape == (2, n) and n != 2:
        a = a.T
    if a.shape != (n, 2):
        raise ValueError(f"{what} has shape {a.shape}; it must be ({n}, 2), one row of two values ({unit}) a sample")
    if n < 3:
        raise ValueError(f"{what} has {n} samples; a path needs at least 3")
    if not np.all(np.isfinite(a)):
        k = int(np.argmax(~np.all(np.isfinite(a), axis=1)))
        raise ValueError(f"{what} is not finite at t = {t[k]:g} s ({a[k].tolist()})")
    return np.ascontiguousarray(a)


def _velocity(path, velocity, t: np.ndarray, samples: np.ndarray, space: str) -> np.ndarray:
    """The given velocity of a path, or its derivative: central differences of a function, second-order
    differences of samples."""
    unit = "rad/s" if space == "joint" else "m/s"
    if velocity is not None:
        if callable(velocity) != callable(path):
            raise ValueError(f"the {space} velocity must be given as the path is: a function of t or samples")
        return _sampled(velocity, t, f"{space} velocity", unit)
    if callable(path):
        h = _DIFF_STEP_S
        ahead = _sampled(path, t + h, f"{space} path", unit)
        behind = _sampled(path, t - h, f"{space} path", unit)
        return (ahead - behind) / (2 * h)
    return np.gradient(samples, t, axis=0, edge_order=2)


def _check_joint_range(a: Arm, t: np.ndarray, q_d: np.ndarray, what: str) -> None:
    """Refuse a joint path outside the joints' mechanical ranges, naming the first sample outside."""
    for j, joint in enumerate((a.joint1, a.joint2)):
        deg = np.degrees(q_d[:, j])
        out = (deg < joint.min_deg) | (deg > joint.max_deg)
        if np.any(out):
            k = int(np.argmax(out))
            raise ValueError(
                f"{what} puts q{j + 1} at {deg[k]:.4g} deg at t = {t[k]:g} s; joint {j + 1} moves from "
                f"{joint.min_deg:g} to {joint.max_deg:g} deg (joint{j + 1}.min_deg, max_deg)"
            )


def cartesian_reference(
    a: Arm,
    t: np.ndarray,
    tip: Callable[[slice], tuple[np.ndarray, np.ndarray]],
    hand: np.ndarray | None = None,
    events=(),
    fault: np.ndarray | None = None,
) -> Reference:
    """The reference of a tip path at the times ``t``: ``tip(s)`` gives the tip's position and velocity
    ``(r_d, dr_d)`` (m, m/s; ``(len(t[s]), 2)`` each) at the samples of the slice ``s``, the joint path
    follows by the arm's inverse kinematics (``q2 <= 0``) and ``dq_d = J(q_d)^-1 dr_d``, computed slice
    by slice (:func:`sample_slices`).  ``hand`` (default: no hand), ``events`` and ``fault`` as
    :class:`Reference`'s."""
    n = len(t)
    jacobian = arm.jacobian(a)
    block = np.empty((n, 2 * len(Reference.PARTS)))
    for s in sample_slices(n):
        r_d, dr_d = tip(s)
        q_d = arm.inverse_kinematics(a, r_d)
        jac = _matrices(evaluate_samples(jacobian, q_d), 2)
        block[s, 0:2] = q_d
        block[s, 2:4] = np.linalg.solve(jac, dr_d[:, :, None])[:, :, 0]
        block[s, 4:6], block[s, 6:8] = r_d, dr_d
    hand = np.zeros((n, 4)) if hand is None else hand
    return Reference(t, *_parts(block), hand, tuple(events), fault)


def circle_point(c: Circle, phase):
    """Point and unit tangent direction of the circle at ``phase`` (rad, 0 = rightmost point)."""
    rad = c.diameter_m / 2
    ph = np.asarray(phase, dtype=float)
    pts = np.column_stack([c.centre_x_m + rad * np.cos(ph), c.centre_y_m + rad * np.sin(ph)])
    tangent = np.column_stack([-np.sin(ph), np.cos(ph)])
    return pts, tangent


def circle(a: Arm, c: Circle, period_s: float, T: float) -> Reference:
    """The 20 cm circle, counter-clockwise from its rightmost point, for ``c.n_periods`` periods."""
    if not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"period {period_s!r} s is not allowed; it must be a positive number of seconds")
    t = sample_times(
        c.n_periods * period_s,
        T,
        "the circle",
        "fewer circle.n_periods, a shorter --period or a longer sampling.period_s",
    )
    omega = 2 * math.pi / period_s
    speed = omega * c.diameter_m / 2

    def tip(s):
        pts, tangent = circle_point(c, omega * t[s])
        return pts, speed * tangent

    return cartesian_reference(a, t, tip)


def switch(a: Arm, c: Circle, s: Switch, T: float) -> Reference:
    """The circle at the first period, then discontinuously the second, restarted at phase 0."""
    t = sample_times(
        s.switch_time_s + s.after_s,
        T,
        "the switch",
        "a shorter switch.switch_time_s or switch.after_s, or a longer sampling.period_s",
    )

    def tip(sl):
        ts = t[sl]
        first = ts < s.switch_time_s
        omega = np.where(first, 2 * math.pi / s.period_first_s, 2 * math.pi / s.period_second_s)
        phase = np.where(first, omega * ts, omega * (ts - s.switch_time_s))
        pts, tangent = circle_point(c, phase)
        return pts, (omega * c.diameter_m / 2)[:, None] * tangent

    return cartesian_reference(a, t, tip, events=(s.switch_time_s,))


def step(a: Arm, s: Step, T: float) -> Reference:
    """q1 switched between its two values every ``hold_s`` (velocity reference zero), q2 held.

    The reference starts at ``t = -settle_s``: the arm first settles on the start pose under its
    controller, so the experiment proper (rest, then the first switch at ``first_switch_s``) begins
    from a settled arm rather than from the start-up transient.
    """
    duration = s.settle_s + s.first_switch_s + s.n_switches * s.hold_s
    hint = "fewer step.n_switches, a shorter step.hold_s or a longer sampling.period_s"
    t = sample_times(duration, T, "the step", hint) - s.settle_s
    fk = arm.forward_kinematics(a)
    block = np.zeros((t.size, 2 * len(Reference.PARTS)))  # the velocities stay zero
    for sl in sample_slices(t.size):
        n_switched = np.clip(np.floor((t[sl] - s.first_switch_s) / s.hold_s + 1e-9) + 1, 0, s.n_switches)
        high = (n_switched % 2) == 1
        q1 = np.where(high, s.q1_high_deg, s.q1_low_deg)
        q_d = np.radians(np.column_stack([q1, np.full(q1.size, s.q2_deg)]))
        block[sl, 0:2], block[sl, 4:6] = q_d, evaluate_samples(fk, q_d)
    events = tuple(s.first_switch_s + i * s.hold_s for i in range(s.n_switches))
    return Reference(t, *_parts(block), np.zeros((t.size, 4)), events)


def push(a: Arm, p: Push, T: float, rng: np.random.Generator) -> Reference:
    """A fixed target; the hand drags the tip to random points (seeded ``rng``) and lets go.

    The event times are the moments the hand starts to open; its grip fades over ``release_s``.
    """
    cycle = p.drag_s + p.hold_s + p.release_s + p.rest_s
    hint = "fewer push.n_pushes, shorter push phases or a longer sampling.period_s"
    t = sample_times(p.first_push_s + p.n_pushes * cycle, T, "the push", hint)
    target = np.array([p.target_x_m, p.target_y_m])
    hand = np.zeros((t.size, 4))
    releases = []
    for i in range(p.n_pushes):
        angle = rng.uniform(0.0, 2 * math.pi)
        dist = rng.uniform(p.distance_min_m, p.distance_max_m)
        start = p.first_push_s + i * cycle
        release = start + p.drag_s + p.hold_s
        active = (t >= start) & (t < release + p.release_s)
        ramp = np.clip((t[active] - start) / p.drag_s, 0.0, 1.0)
        smooth = 0.5 * (1 - np.cos(math.pi * ramp))
        hand[active, 0:2] = target + dist * np.array([math.cos(angle), math.sin(angle)]) * smooth[:, None]
        grip = np.clip(1.0 - (t[active] - release) / p.release_s, 0.0, 1.0)  # the hand opens
        hand[active, 2] = p.hand_stiffness_N_m * grip
        hand[active, 3] = p.hand_damping_N_s_m * grip
        releases.append(release)
    return cartesian_reference(
        a, t, lambda s: (np.tile(target, (len(t[s]), 1)), np.zeros((len(t[s]), 2))), hand, releases
    )


def hand_force(a: Arm, q, dq, hand):
    """Force of the hand on the tip (N): ``k (grip - r) - c dr/dt`` (CasADi expressions)."""
    r = arm.forward_kinematics(a)(q)
    dr = ca.mtimes(arm.jacobian(a)(q), dq)
    return hand[2] * (hand[0:2] - r) - hand[3] * dr


_PATH_UNITS = {
    "t": {"s": 1.0, "ms": 1e-3},
    "q1": {"rad": 1.0, "deg": math.pi / 180},
    "q2": {"rad": 1.0, "deg": math.pi / 180},
}


def read_joint_path(path, man: Manipulator | None = None, tolerance: float = 0.01) -> Reference:
    """The reference of a joint-path file (``pbsm run reference --reference FILE``, what ``pbsm identify
    --design`` writes): CSV text, ``#`` lines comments, a header ``t [s], q1 [deg], q2 [deg]`` (``ms``;
    ``rad``), then one sample a line at the model's period ``T`` (within ``tolerance`` of it), from
    ``t = 0``.  The velocities and the tip path are computed (:meth:`Reference.from_joint_path`).

    Raises
    ------
    ValueError
        One line naming the file and, where it applies, the column and the row.
    """
    from pathlib import Path

    man = man if man is not None else load_manipulator()
    file = Path(path)
    try:
        text = file.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"{file}: cannot be read as a joint path ({err})") from None
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{file}: no header; a joint path starts with 't [s], q1 [deg], q2 [deg]'")
    factors = []
    for i, cell in enumerate(lines[0].split(",")):
        name, _, unit = cell.strip().partition("[")
        name, unit = name.strip(), unit.rstrip("] ").strip()
        want = ("t", "q1", "q2")[i] if i < 3 else None
        if want is None or name != want or unit not in _PATH_UNITS[want]:
            allowed = "t [s|ms], q1 [deg|rad], q2 [deg|rad]"
            raise ValueError(f"{file}, column {i + 1} ({cell.strip()!r}): the header must be {allowed}")
        factors.append(_PATH_UNITS[want][unit])
    if len(factors) != 3:
        raise ValueError(f"{file}: the header must have the columns t, q1, q2")
    rows = []
    for k, ln in enumerate(lines[1:], 1):
        cells = ln.split(",")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            vals = []
        if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"{file}, row {k}: {ln.strip()!r} is not three finite numbers")
        rows.append(vals)
    data = np.asarray(rows) * np.asarray(factors)
    period = man.sampling.period_s
    if len(data) < 3:
        raise ValueError(f"{file}: {len(data)} samples; a joint path needs at least 3")
    dt = np.diff(data[:, 0])
    bad = np.flatnonzero(np.abs(dt - period) > tolerance * period)
    if abs(data[0, 0]) > tolerance * period or bad.size:
        k = 1 if abs(data[0, 0]) > tolerance * period else int(bad[0]) + 2
        raise ValueError(f"{file}, column 't', row {k}: samples must start at 0 s and follow every T = {period:g} s")
    return Reference.from_joint_path(data[:, 1:], man=man)
