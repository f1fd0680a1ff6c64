"""Scalar measures of simulated responses (settling, rise, overshoot, drift)."""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "settling_time",
    "first_time_within",
    "relative_drift",
    "common_metrics",
    "circle_metrics",
    "step_metrics",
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


# --------------------------------------------------------------------------- experiment metrics
# Thresholds named in the public metric definitions (design: transition / recovery "within 5 mm").
TIP_BAND_M = 0.005
STILL_SPEED_M_S = 0.005  # "still": tip slower than 5 mm/s
STEP_SETTLING_BAND = 0.02  # 2 % of the step
RISE_LOW, RISE_HIGH = 0.1, 0.9


def _finite_or_none(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def common_metrics(res) -> dict:
    """Metrics of every experiment: the largest Delta-p command, valve saturation, peak tip speed."""
    return {
        "max_abs_dp_bar": float(np.abs(res.dp_cmd).max()),
        "pressure_saturation_fraction": float(np.mean(res.saturated)),
        "peak_tip_speed_m_s": float(np.hypot(*res.dr.T).max()),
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


def switch_metrics(res, t_switch: float) -> dict:
    """After the trajectory switch: peak tip acceleration and the time until the error is back within 5 mm."""
    win = res.t >= t_switch
    accel = np.gradient(res.dr[win], res.t[win], axis=0)
    return {
        "peak_tip_accel_m_s2": float(np.hypot(*accel.T).max()),
        "transition_time_s": _finite_or_none(
            first_time_within(res.t[win] - t_switch, res.tip_error[win], 0.0, TIP_BAND_M)
        ),
    }


def push_metrics(res, releases, target) -> dict:
    """After each release: peak tip speed, overshoot past the target, recovery within 5 mm (worst push)."""
    target = np.asarray(target, dtype=float)
    speeds, overs, recov = [], [], []
    starts = np.nonzero(np.diff(res.hand_active.astype(int)) == 1)[0] + 1
    for tr in releases:
        later = res.t[starts][res.t[starts] > tr]
        end = later[0] if later.size else res.t[-1] + 1.0
        win = (res.t >= tr) & (res.t < end)
        off = res.r[win] - target
        away = off[0] / max(np.linalg.norm(off[0]), 1e-12)
        speeds.append(np.hypot(*res.dr[win].T).max())
        overs.append(max(0.0, -float(np.min(off @ away))))
        recov.append(settling_time(res.t[win] - tr, np.hypot(*off.T), 0.0, TIP_BAND_M))
    return {
        "peak_tip_speed_after_release_m_s": float(max(speeds)),
        "overshoot_mm": 1e3 * float(max(overs)),
        "recovery_time_s": _finite_or_none(max(recov)),
    }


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
