"""Scalar measures of simulated responses (settling, rise, overshoot, smoothness, drift).

Experiment metrics are taken over ``t >= 0``; a run may start earlier to let the arm settle (the
step: :func:`pbsm.scenarios.trajectories.step`).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from pbsm.physics import arm

__all__ = [
    "settling_time",
    "first_time_within",
    "relative_drift",
    "high_frequency_fraction",
    "dominant_frequency",
    "delivered_dp",
    "error_rebound",
    "speed_ripple_fraction",
    "tip_speed_ripple_fraction",
    "link_lengths",
    "chord_joint_deviation",
    "common_metrics",
    "circle_metrics",
    "step_metrics",
    "held_joint_deviation",
    "settled_state",
    "down_key",
    "tip_speed_hf_fraction",
    "switch_metrics",
    "push_metrics",
    "fault_metrics",
]


def settling_time(t, y, final: float, band: float) -> float:
    """First time after which ``|y - final| <= band`` for good (``t[0]`` if always inside).

    Returns ``inf`` when the response is outside the band at the last sample.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    outside = np.nonzero(np.abs(y - final) > band)[0]
    if outside.size == 0:
        return float(t[0])
    if outside[-1] == y.size - 1:
        return float("inf")
    return float(t[outside[-1] + 1])


def first_time_within(t, y, final: float, band: float) -> float:
    """First time at which ``|y - final| <= band`` (``inf`` if never)."""
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    inside = np.nonzero(np.abs(y - final) <= band)[0]
    return float(t[inside[0]]) if inside.size else float("inf")


def relative_drift(values, scale: float) -> np.ndarray:
    """``(values - values[0]) / scale``: drift of a conserved quantity."""
    v = np.asarray(values, dtype=float)
    return (v - v[0]) / scale


def high_frequency_fraction(v, period_s: float, band_hz: float) -> float:
    """Share of the energy of ``v`` (samples in rows, components in columns) above ``band_hz``.

    The energy is that of the discrete Fourier transform of the window as sampled (no taper, no
    detrending: a transient that starts and ends at rest has no edge to leak from); the mean is part
    of the total, so a slow motion in one direction counts as slow.  0 for a signal that is zero.
    """
    v = np.asarray(v, dtype=float)
    v = v[:, None] if v.ndim == 1 else v
    if v.shape[0] < 2:
        raise ValueError(f"a window of {v.shape[0]} sample(s) has no spectrum; it needs at least 2")
    power = np.sum(np.abs(np.fft.rfft(v, axis=0)) ** 2, axis=1)
    total = float(power.sum())
    if total == 0.0:
        return 0.0
    freqs = np.fft.rfftfreq(v.shape[0], period_s)
    return float(power[freqs > band_hz].sum() / total)


def dominant_frequency(v, period_s: float) -> float:
    """The frequency (Hz) at which ``v`` (samples in rows, components in columns) has most of its energy:
    the largest bin of the discrete Fourier transform of the window, its mean removed first (so that a
    steady offset is not read as the slowest frequency), the components' energies summed; where a ringing
    or a chattering signal sits.  0 for a constant signal.
    """
    v = np.asarray(v, dtype=float)
    v = v[:, None] if v.ndim == 1 else v
    if v.shape[0] < 2:
        raise ValueError(f"a window of {v.shape[0]} sample(s) has no spectrum; it needs at least 2")
    power = np.sum(np.abs(np.fft.rfft(v - v.mean(axis=0), axis=0)) ** 2, axis=1)
    if not power.any():
        return 0.0
    return float(np.fft.rfftfreq(v.shape[0], period_s)[int(np.argmax(power))])


def error_rebound(err) -> float:
    """Largest rise of ``err`` above its running minimum: 0 for a monotone approach, the overshoot's
    size for an error that passes a minimum and grows again."""
    e = np.asarray(err, dtype=float)
    return float(np.max(e - np.minimum.accumulate(e))) if e.size else 0.0


def speed_ripple_fraction(speed) -> float:
    """How far a speed profile is from rising once and falling once, as a share of its peak.

    A smooth, overdamped motion from rest to rest (or the ideal sliding-mode recovery, speed
    ``e0/lambda exp(-t/lambda)``) speeds up once and slows down once: before its peak its speed never
    drops, after it never rises again.  This is the larger of the largest drop below the running
    maximum before the peak and the largest rise above the running minimum after it, over the peak:
    0 for a single-peaked profile, whatever its frequencies; a ring, or an overshoot and its return,
    adds a second hump.  It is measured in the speed's own amplitude, not its energy, so a tremor
    of a tenth of a millimetre scores a few hundredths however long it lasts.  0 for a speed that
    is zero throughout.
    """
    s = np.asarray(speed, dtype=float)
    if s.ndim != 1 or s.size == 0:
        raise ValueError(f"a speed profile of shape {s.shape} is not allowed; it needs one or more samples (N,)")
    k = int(np.argmax(s))
    peak = float(s[k])
    if peak == 0.0:
        return 0.0
    before, after = s[: k + 1], s[k:]
    drop = float(np.max(np.maximum.accumulate(before) - before))
    rise = float(np.max(after - np.minimum.accumulate(after)))
    return max(drop, rise) / peak


# --------------------------------------------------------------------------- experiment metrics
# Thresholds named in the public metric definitions (design: transition / recovery "within 5 mm").
TIP_BAND_M = 0.005
STILL_SPEED_M_S = 0.005  # "still": tip slower than 5 mm/s
STEP_SETTLING_BAND = 0.02  # 2 % of the step
RISE_LOW, RISE_HIGH = 0.1, 0.9


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def delivered_dp(res) -> np.ndarray:
    """``(N, 2)`` Delta-p the regulators deliver, per joint: half the difference of the muscles'
    pressures, ``(p_a - p_b) / 2`` (bar), the quantity the controller commands as ``p_m +/- Delta-p``."""
    p = np.asarray(res.p, dtype=float)
    return 0.5 * np.column_stack([p[:, 0] - p[:, 1], p[:, 2] - p[:, 3]])


def common_metrics(res) -> dict:
    """Metrics of every experiment (over ``t >= 0``): the largest Delta-p commanded and delivered,
    valve saturation, peak tip speed."""
    now = res.t >= 0
    return {
        "max_abs_dp_bar": float(np.abs(res.dp_cmd[now]).max()),
        "max_abs_dp_delivered_bar": float(np.abs(delivered_dp(res)[now]).max()),
        "pressure_saturation_fraction": float(np.mean(res.saturated[now])),
        "peak_tip_speed_m_s": float(np.hypot(*res.dr[now].T).max()),
    }


def circle_metrics(res, period_s: float) -> dict:
    """Tip error ``|r_d - r|`` over the time after the first period."""
    err = res.tip_error[res.t >= period_s]
    return {"rms_error_mm": 1e3 * float(np.sqrt(np.mean(err**2))), "max_error_mm": 1e3 * float(err.max())}


def step_metrics(res, t_step: float, t_end: float, q_from: float, q_to: float) -> dict:
    """The first step of q1 from ``q_from`` to ``q_to`` (rad) in ``[t_step, t_end)``."""
    win = (res.t >= t_step) & (res.t < t_end)
    t, q1 = res.t[win] - t_step, res.q[win, 0]
    size = q_to - q_from
    frac = (q1 - q_from) / size
    above_lo, above_hi = np.nonzero(frac >= RISE_LOW)[0], np.nonzero(frac >= RISE_HIGH)[0]
    rise = t[above_hi[0]] - t[above_lo[0]] if above_hi.size and above_lo.size else math.inf
    over = max(0.0, float(np.max((q1 - q_to) * np.sign(size))))
    return {
        "overshoot_deg": math.degrees(over),
        "rise_time_s": _finite_or_none(rise),
        "settling_time_s": _finite_or_none(settling_time(t, q1, q_to, STEP_SETTLING_BAND * abs(size))),
        "peak_joint_speed_rad_s": float(np.abs(res.dq[win]).max()),
    }


def held_joint_deviation(res, t_start: float, t_end: float, joint: int) -> float:
    """Largest ``|q_j - q_d,j|`` (rad) of ``joint`` in ``[t_start, t_end)``: how far a joint the
    reference holds still is moved by the other joint's step."""
    win = (res.t >= t_start) & (res.t < t_end)
    return float(np.abs(res.q[win, joint] - res.q_d[win, joint]).max())


def settled_state(res, t_switch: float, window_s: float) -> dict:
    """How settled the arm is over ``window_s`` before ``t_switch``: the largest joint error and speed."""
    win = (res.t >= t_switch - window_s) & (res.t < t_switch)
    if not np.any(win):
        raise ValueError(f"no samples in the {window_s!r} s before the switch at {t_switch!r} s")
    return {
        "settled_error_deg": math.degrees(float(np.abs(res.q[win] - res.q_d[win]).max())),
        "settled_joint_speed_rad_s": float(np.abs(res.dq[win]).max()),
    }


_UNITS = ("_rad_s", "_deg", "_fraction", "_s")


def down_key(key: str) -> str:
    """``overshoot_deg`` -> ``overshoot_down_deg``: the key of a step metric for the second (down) step."""
    for unit in _UNITS:
        if key.endswith(unit):
            return f"{key[: -len(unit)]}_down{unit}"
    raise ValueError(f"metric {key!r} has no unit suffix ({', '.join(_UNITS)})")


def tip_speed_hf_fraction(res, t_start: float, t_end: float, band_hz: float) -> float:
    """Share of the tip-velocity energy above ``band_hz`` in ``[t_start, t_end)`` (smoothness)."""
    win = (res.t >= t_start) & (res.t < t_end)
    return high_frequency_fraction(res.dr[win], float(res.t[1] - res.t[0]), band_hz)


def tip_speed_ripple_fraction(res, t_start: float, t_end: float) -> float:
    """:func:`speed_ripple_fraction` of the speed of the tip error ``r_d - r`` in ``[t_start, t_end)``.

    The error's speed is the tip's speed towards a still target (the step, the push) and its speed
    relative to a moving one (the new circle after the switch), so the ideal recovery
    ``e(t) = e0 exp(-t/lambda)`` scores 0 in every experiment.  The reference's velocity is the
    difference of ``r_d`` inside the window (a jump of the reference before the window's first sample
    is not in it).
    """
    win = (res.t >= t_start) & (res.t < t_end)
    t = res.t[win]
    if t.size < 2:
        raise ValueError(f"a window of {t.size} sample(s) in [{t_start!r}, {t_end!r}) s has no speed profile")
    dr_d = np.gradient(res.r_d[win], t, axis=0)
    return speed_ripple_fraction(np.hypot(*(dr_d - res.dr[win]).T))


def link_lengths(q, r) -> tuple[float, float]:
    """The link lengths ``(l1, l2)`` (m) that the run's own joint angles and tip positions imply.

    The tip is ``l1 (cos q1, sin q1) + l2 (cos(q1+q2), sin(q1+q2))``, linear in the lengths: a least
    squares fit over the samples (exact for a run of the planar arm), so a metric needs no parameter
    set beside the result.
    """
    q, r = np.asarray(q, dtype=float), np.asarray(r, dtype=float)
    a = np.zeros((2 * len(q), 2))
    a[0::2, 0], a[1::2, 0] = np.cos(q[:, 0]), np.sin(q[:, 0])
    a[0::2, 1], a[1::2, 1] = np.cos(q[:, 0] + q[:, 1]), np.sin(q[:, 0] + q[:, 1])
    (l1, l2), *_ = np.linalg.lstsq(a, r.reshape(-1), rcond=None)
    return float(l1), float(l2)


def chord_joint_deviation(res, t_start: float, t_end: float, joint: int) -> float:
    """Largest ``|q_j - q_j^chord|`` (rad) in ``[t_start, t_end)``: the joint against the joint path of
    the straight tip path (the chord) from the target before ``t_start`` to the target after it.

    A Cartesian controller (method 1's proxy, eq. 12) moves the tip on that chord, and the chord alone
    moves a joint the joint reference holds still; each sample's tip is projected on the chord
    (clipped to its ends) and the joint angle that puts the tip at that chord point (inverse
    kinematics on the ``q2 <= 0`` branch, lengths by :func:`link_lengths`) is the chord's.
    """
    before = np.nonzero(res.t < t_start)[0]
    win = (res.t >= t_start) & (res.t < t_end)
    if before.size == 0 or not np.any(win):
        raise ValueError(f"the chord at {t_start!r} s needs samples before it and in [{t_start!r}, {t_end!r}) s")
    a, b = res.r_d[before[-1]], res.r_d[np.nonzero(win)[0][0]]
    l1, l2 = link_lengths(res.q, res.r)
    d = b - a
    span = float(d @ d)
    s = np.clip((res.r[win] - a) @ d / span, 0.0, 1.0) if span > 0 else np.zeros(int(np.sum(win)))
    lengths = SimpleNamespace(link1=SimpleNamespace(length_m=l1), link2=SimpleNamespace(length_m=l2))
    path = arm.inverse_kinematics(lengths, a + s[:, None] * d)  # reads the two lengths only
    diff = (res.q[win, joint] - path[:, joint] + np.pi) % (2 * np.pi) - np.pi
    return float(np.abs(diff).max())


def switch_metrics(res, t_switch: float, band_hz: float | None = None, transition_s: float | None = None) -> dict:
    """After the trajectory switch: peak tip acceleration and speed, the time until the error is back
    within 5 mm; with ``band_hz`` the tip speed's energy share above it; with ``transition_s`` the
    rebound of the tip error (an overshoot) and the ripple of its speed (:func:`tip_speed_ripple_fraction`)
    in that time after the switch."""
    win = res.t >= t_switch
    accel = np.gradient(res.dr[win], res.t[win], axis=0)
    out = {
        "peak_tip_accel_m_s2": float(np.hypot(*accel.T).max()),
        "transition_time_s": _finite_or_none(
            first_time_within(res.t[win] - t_switch, res.tip_error[win], 0.0, TIP_BAND_M)
        ),
        "peak_tip_speed_after_switch_m_s": float(np.hypot(*res.dr[win].T).max()),
    }
    if transition_s is not None:
        early = win & (res.t < t_switch + transition_s)
        out["error_rebound_mm"] = 1e3 * error_rebound(res.tip_error[early])
        out["tip_speed_ripple_fraction"] = tip_speed_ripple_fraction(res, t_switch, t_switch + transition_s)
    if band_hz is not None:
        out["tip_speed_hf_fraction"] = tip_speed_hf_fraction(res, t_switch, math.inf, band_hz)
    return out


def push_metrics(res, releases, target, band_hz: float | None = None) -> dict:
    """After each release: peak tip speed, overshoot past the target, recovery within 5 mm, the ripple of
    the tip's speed (:func:`tip_speed_ripple_fraction`), and with ``band_hz`` the tip speed's energy share
    above it (each the worst push)."""
    target = np.asarray(target, dtype=float)
    speeds, overs, recov, hf, ripple = [], [], [], [], []
    for tr, end in release_windows(res, releases):
        win = (res.t >= tr) & (res.t < end)
        off = res.r[win] - target
        away = off[0] / max(np.linalg.norm(off[0]), 1e-12)
        speeds.append(np.hypot(*res.dr[win].T).max())
        overs.append(max(0.0, -float(np.min(off @ away))))
        recov.append(settling_time(res.t[win] - tr, np.hypot(*off.T), 0.0, TIP_BAND_M))
        ripple.append(tip_speed_ripple_fraction(res, tr, end))
        if band_hz is not None:
            hf.append(tip_speed_hf_fraction(res, tr, end, band_hz))
    out = {
        "peak_tip_speed_after_release_m_s": float(max(speeds)),
        "overshoot_mm": 1e3 * float(max(overs)),
        "recovery_time_s": _finite_or_none(max(recov)),
        "tip_speed_ripple_fraction": float(max(ripple)),
    }
    if band_hz is not None:
        out["tip_speed_hf_fraction"] = float(max(hf))
    return out


def release_windows(res, releases) -> list[tuple[float, float]]:
    """``(release, end)`` of each release of a push: until the hand takes hold again, or past the run's end."""
    starts = np.nonzero(np.diff(res.hand_active.astype(int)) == 1)[0] + 1
    out = []
    for tr in releases:
        later = res.t[starts][res.t[starts] > tr]
        out.append((float(tr), float(later[0]) if later.size else float(res.t[-1] + 1.0)))
    return out


def recoveries(res, windows) -> list[dict]:
    """Per window ``(start, end)`` (s): the tip error at its start (``e0_m``, what the controller recovers
    from) and the tip's peak speed in it (``peak_speed_m_s``)."""
    speed = np.hypot(*res.dr.T)
    out = []
    for start, end in windows:
        win = (res.t >= start) & (res.t < end)
        k = int(np.argmax(win))
        out.append(
            {"start_s": float(start), "e0_m": float(res.tip_error[k]), "peak_speed_m_s": float(speed[win].max())}
        )
    return out


def fault_metrics(res, start: float, end: float, settle_s: float) -> dict:
    """After a fault: recovered (within 5 mm of the reference and still for the last ``settle_s``),
    the recovery time from the fault's end, and the peak tip speed from its start."""
    err = res.tip_error
    speed = np.hypot(*res.dr.T)
    last = res.t >= res.t[-1] - settle_s
    recovered = bool(np.all(err[last] <= TIP_BAND_M) and np.all(speed[last] <= STILL_SPEED_M_S))
    after = res.t >= end
    return {
        "recovered": recovered,
        "recovery_time_s": _finite_or_none(settling_time(res.t[after] - end, err[after], 0.0, TIP_BAND_M)),
        "peak_tip_speed_m_s": float(speed[res.t >= start].max()),
        "max_error_mm": 1e3 * float(err[res.t >= start].max()),
    }
