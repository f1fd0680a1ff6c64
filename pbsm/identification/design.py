"""Excitation design: a safe joint reference whose run makes the estimates asked identifiable.

The excitation is a multisine of each joint about a centre pose (``[design]`` of
``models/identification.toml``): ``components`` sines per joint, log-spaced from ``frequency_min_hz`` to
``frequency_max_hz`` and the two joints' interleaved (so their motions are uncorrelated), each with a
random phase, the sum scaled to ``amplitude_deg``.  It is scaled down, as a whole, until it stays
``stop_margin_deg`` inside the narrowest range of each joint's stops and the tip never moves faster than
``tip_speed_max_m_s``.  Each of ``candidates`` phase draws (seeded) is run by the joint PID on the model
(its own model perfect; the encoder rounds the angles); a run whose valves clip more than
``saturation_max_fraction`` of its samples, or whose tip still outruns the limit after being scaled
down four times, is refused, and of the others the one whose log informs the
estimates asked the most (D-optimal: the largest log-determinant of their posterior information,
:func:`pbsm.identification.fit.information`) is proposed.  It is written as a joint-path file
(``t [s], q1 [deg], q2 [deg]``) that ``pbsm run reference --reference FILE`` runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pbsm import atomic
from pbsm.identification import fit, logs, problem
from pbsm.params import Controllers, Experiments, Identification, Manipulator, load_identification
from pbsm.physics import arm
from pbsm.scenarios import experiments, simulate, trajectories

__all__ = ["Design", "design", "write_path", "simulated_log"]

_RETRIES = 4  # runs of a candidate scaled down to the tip-speed limit before it is refused


@dataclass(frozen=True)
class Design:
    """A proposed excitation: the joint path ``q_d`` (rad, ``(N, 2)`` at the model's period), its
    ``scale`` (of ``amplitude_deg``), the criterion (log-determinant of the information about ``keys``),
    the run's valve-clip share and peak tip speed, and every candidate's criterion (``None``: refused)."""

    q_d: np.ndarray
    keys: tuple[str, ...]
    scale: float
    criterion: float
    saturation: float
    peak_tip_speed_m_s: float
    candidates: tuple[float | None, ...]
    seed: int


def _multisine(settings: Identification, period_s: float, rng: np.random.Generator) -> np.ndarray:
    d = settings.design
    n = int(round(d.duration_s / period_s)) + 1
    t = np.arange(n) * period_s
    freqs = np.geomspace(d.frequency_min_hz, d.frequency_max_hz, 2 * d.components)
    out = np.zeros((n, 2))
    for j in range(2):
        for f in freqs[j::2]:
            out[:, j] += np.sin(2 * math.pi * f * t + rng.uniform(0, 2 * math.pi))
        out[:, j] /= np.max(np.abs(out[:, j]))
    return out


def _scale(man: Manipulator, settings: Identification, shape: np.ndarray) -> float:
    """The largest scale in (0, 1] of ``amplitude_deg`` that keeps the stops' margin and the tip-speed limit."""
    d = settings.design
    ranges = {r["key"]: r["range"] for r in problem.estimates(man)}
    centre = np.radians([d.centre_q1_deg, d.centre_q2_deg])
    amp = math.radians(d.amplitude_deg)
    scale = 1.0
    for j, joint in enumerate(("joint1", "joint2")):
        lo = max(ranges.get(f"arm.{joint}.min_deg", (getattr(man.arm, joint).min_deg,) * 2))
        hi = min(ranges.get(f"arm.{joint}.max_deg", (getattr(man.arm, joint).max_deg,) * 2))
        lo, hi = math.radians(lo + d.stop_margin_deg), math.radians(hi - d.stop_margin_deg)
        if not lo < centre[j] < hi:
            raise ValueError(
                f"[design] centre of joint {j + 1} ({math.degrees(centre[j]):g} deg) is not inside its stops' "
                f"range less the margin ({math.degrees(lo):g} to {math.degrees(hi):g} deg)"
            )
        up, down = float(np.max(shape[:, j])), float(-np.min(shape[:, j]))
        scale = min(scale, (hi - centre[j]) / (amp * up), (centre[j] - lo) / (amp * down))
    jac = arm.jacobian(man.arm)
    dt = man.sampling.period_s
    for _ in range(20):  # the tip speed is linear in the scale only for small swings: shrink until it holds
        q = centre + scale * amp * shape
        dq = np.gradient(q, dt, axis=0)
        speed = _tip_speed(jac, q, dq)
        if speed <= d.tip_speed_max_m_s:
            return scale
        scale *= 0.95 * d.tip_speed_max_m_s / speed
    return scale


def _tip_speed(jac, q: np.ndarray, dq: np.ndarray) -> float:
    js = np.asarray(jac.map(len(q))(q.T))  # (2, 2 N): the N Jacobians side by side
    j = js.reshape(2, len(q), 2).transpose(1, 0, 2)
    v = np.einsum("nij,nj->ni", j, dq)
    return float(np.max(np.hypot(v[:, 0], v[:, 1])))


def simulated_log(
    man: Manipulator, q_d: np.ndarray, *, ctl: Controllers | None = None, exp: Experiments | None = None
) -> tuple[logs.Log, simulate.Result]:
    """The log an encoder would have recorded of the joint PID running the joint path ``q_d`` on the arm
    ``man`` (its own model perfect): the angles rounded to the encoder's counts
    (:func:`pbsm.scenarios.simulate.quantize`), the set points as sent; and the run.  A synthetic log of
    an arm of one's choice, for a validation such as the coverage test."""
    ref = trajectories.Reference.from_joint_path(q_d, man=man)
    res = experiments.run(ref, "pid-joint", model_error=0.0, man=man, ctl=ctl, exp=exp)
    return _log_of(res, man), res


def _log_of(res: simulate.Result, man: Manipulator) -> logs.Log:
    return logs.Log(
        t=res.t - res.t[0],
        q=simulate.quantize(man, res.q),
        p_ref=res.p_ref,
        p=None,
        f_tip=None,
        period_s=man.sampling.period_s,
        source=Path("design"),
        sha256="",
    )


def design(
    man: Manipulator,
    keys: tuple[str, ...] | list[str],
    *,
    ctl: Controllers | None = None,
    exp: Experiments | None = None,
    settings: Identification | None = None,
    seed: int = 0,
) -> Design:
    """The excitation proposed for the estimates ``keys`` of ``man`` (see the module's text).

    Raises
    ------
    ValueError
        A key that is not a fittable estimate, a centre pose outside the stops, or no candidate the valves
        can follow.
    """
    settings = settings if settings is not None else load_identification()
    fit.check_keys(man, keys)
    rng = np.random.default_rng(seed)
    period = man.sampling.period_s
    best, scores = None, []
    centre = np.radians([settings.design.centre_q1_deg, settings.design.centre_q2_deg])
    amp = math.radians(settings.design.amplitude_deg)
    for _ in range(settings.design.candidates):
        shape = _multisine(settings, period, rng)
        scale = _scale(man, settings, shape)
        limit = settings.design.tip_speed_max_m_s
        for _ in range(_RETRIES):  # the loop's tip may overshoot the reference's speed: shrink until it holds
            q_d = centre + scale * amp * shape
            log, res = simulated_log(man, q_d, ctl=ctl, exp=exp)
            speed = float(np.max(np.hypot(res.dr[:, 0], res.dr[:, 1])))
            if speed <= limit:
                break
            scale *= 0.95 * limit / speed
        else:
            scores.append(None)
            continue
        sat = float(np.mean(res.saturated))
        if sat > settings.design.saturation_max_fraction:
            scores.append(None)
            continue
        score = fit.information(log, man, keys, settings)
        scores.append(score)
        if best is None or score > best[0]:
            best = (score, q_d, scale, sat, speed)
    if best is None:
        raise ValueError(
            f"none of {settings.design.candidates} candidate excitations keeps the valves' clip below "
            f"{settings.design.saturation_max_fraction:g} of the samples; lower [design] amplitude_deg"
        )
    score, q_d, scale, sat, speed = best
    return Design(q_d, tuple(keys), scale, score, sat, speed, tuple(scores), seed)


def write_path(d: Design, path: Path | str, period_s: float, force: bool = False) -> Path:
    """Write the design's joint path as ``t [s], q1 [deg], q2 [deg]`` (what ``pbsm run reference --reference``
    reads), completely or not at all, never over a file unless ``force``."""
    path = Path(path)
    atomic.check_writable(path, force)
    t = np.arange(len(d.q_d)) * period_s
    rows = np.column_stack([t, np.degrees(d.q_d)])
    head = [
        f"# pbsm identify --design for {', '.join(d.keys)} (seed {d.seed}): a multisine at {d.scale:.3g} of its",
        f"# amplitude, log-det information {d.criterion:.4g}, valves clipped {100 * d.saturation:.2g} %, peak tip "
        f"speed {d.peak_tip_speed_m_s:.3g} m/s on the model; run it with pbsm run reference --reference FILE",
        "t [s], q1 [deg], q2 [deg]",
    ]
    body = "\n".join(",".join(repr(round(float(v), 9)) for v in row) for row in rows)
    atomic.write_file(path, "\n".join(head) + "\n" + body + "\n", force=force)
    return path
