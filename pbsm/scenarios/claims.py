"""The paper's claims as records with decision rules fixed before the results, and the engine that judges them.

Each :class:`Claim` holds the paper's words and where they stand, the metrics it reads, and a rule
whose thresholds come from those words with a margin (the record says how).  :func:`evaluate` is a
pure function from metric records (as :func:`pbsm.scenarios.experiments.report` and
:func:`pbsm.scenarios.sweep.model_error_sweep` produce them) to one :class:`Verdict` per claim, so every rule
can be tested on synthetic metrics; :func:`nominal_evidence` runs what the claims need on the
nominal arm, and :func:`nominal_claims` does both.

Examples
--------
>>> from pbsm import claims
>>> [c.id for c in claims.CLAIMS][:3]
['C1', 'C2', 'C3']
>>> verdicts = claims.nominal_claims()          # doctest: +SKIP
>>> claims.claims_json(verdicts)["claims"][0]   # doctest: +SKIP
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from pbsm.params import (
    Controllers,
    Experiments,
    Manipulator,
    apply_overrides,
    load_controllers,
    load_experiments,
    load_manipulator,
)
from pbsm.scenarios import experiments, metrics, sweep

__all__ = [
    "Claim",
    "Verdict",
    "Evidence",
    "CLAIMS",
    "claim",
    "newcombe_interval",
    "gain_scales",
    "evaluate",
    "nominal_evidence",
    "nominal_claims",
    "claims_json",
]

PBSMC = ("method1", "method2")
PID = ("pid-cartesian", "pid-joint")
# Each PBSMC form beside the PID of the same space: Cartesian (Table I (a)) and joint (Table I (b)).
PAIRS = (("method1", "pid-cartesian"), ("method2", "pid-joint"))
SLOW, FAST = "circle (10 s)", "circle (5 s)"
STEPS = ("", "_down")  # metric-key infix of the first (up) and the second (down) step


def _step_key(key: str, infix: str) -> str:
    """The key of step metric ``key`` for the first step (``infix`` empty) or the second (``_down``)."""
    return metrics.down_key(key) if infix else key


# --------------------------------------------------------------------------- evidence
class Evidence:
    """Metric records indexed for the rules: ``(run label, controller, gain scale, model error)``.

    Parameters
    ----------
    records : records of :func:`pbsm.scenarios.experiments.report` (``gain_scale`` and ``model_error`` 1 when absent).
    sweeps : records of :func:`pbsm.scenarios.sweep.model_error_sweep`, one per controller.
    """

    def __init__(self, records: Iterable[dict] = (), sweeps: Iterable[dict] = ()):
        self._runs: dict = {}
        for rec in records:
            key = (experiments.run_label(rec), rec["controller"], float(rec.get("gain_scale", 1.0)), rec["model_error"])
            if key in self._runs:
                raise ValueError(f"two records for {key[0]} / {key[1]} (gain scale {key[2]:g}, model error {key[3]:g})")
            self._runs[key] = rec["metrics"]
        self._sweeps: dict = {}
        for rec in sweeps:
            if rec.get("sweep") != "model-error":
                raise ValueError(f"a sweep record of kind {rec.get('sweep')!r} is not a model-error sweep")
            if rec["controller"] in self._sweeps:
                raise ValueError(f"two model-error sweeps for {rec['controller']}")
            self._sweeps[rec["controller"]] = rec
        self.read: dict = {}  # every value a rule read, by path

    def metric(self, run: str, controller: str, key: str, gain_scale: float = 1.0, model_error: float = 1.0) -> float:
        """A metric of one run (``run`` as :func:`pbsm.scenarios.experiments.run_label` writes it).

        Raises ``ValueError`` if it is absent.
        """
        rec = self._runs.get((run, controller, float(gain_scale), float(model_error)))
        if rec is None:
            scale = "" if gain_scale == 1.0 else f", gain scale {gain_scale:g}"
            raise ValueError(
                f"no record of {run} / {controller}{scale} (model error {model_error:g}) among the records"
            )
        if key not in rec:
            raise ValueError(f"the record of {run} / {controller} has no metric {key!r}")
        value = rec[key]
        if value is None or not math.isfinite(value):
            raise ValueError(f"{run} / {controller}: {key} is {value!r}; a decision rule needs a finite value")
        path = f"{run}/{controller}" + ("" if gain_scale == 1.0 else f" x{gain_scale:.3g}") + f"/{key}"
        self.read[path] = float(value)
        return float(value)

    def gain_scales(self, run: str, controller: str) -> list[float]:
        """The gain scales with a record of ``run`` for ``controller`` (model error 1), ascending."""
        return sorted({k[2] for k in self._runs if k[0] == run and k[1] == controller and k[3] == 1.0})

    def sweep(self, controller: str) -> dict:
        """The model-error sweep record of ``controller``; ``ValueError`` if absent."""
        if controller not in self._sweeps:
            raise ValueError(f"no model-error sweep of {controller} among the sweep records")
        return self._sweeps[controller]


# --------------------------------------------------------------------------- records
@dataclass(frozen=True)
class Claim:
    """One claim of the paper and the rule that decides it.

    ``thresholds`` are ``(name, value)`` pairs, each justified in ``justification``; ``decide``
    returns ``(holds, detail)`` from the claim (its thresholds) and the :class:`Evidence`.
    """

    id: str
    quote: str
    where: str
    metrics: tuple[str, ...]
    rule: str
    justification: str
    thresholds: tuple[tuple[str, float], ...]
    decide: Callable[[Claim, Evidence], tuple[bool, str]] = field(repr=False, compare=False)

    def threshold(self, name: str) -> float:
        """The value of the threshold ``name``."""
        for key, value in self.thresholds:
            if key == name:
                return value
        raise KeyError(f"claim {self.id} has no threshold {name!r}")


@dataclass(frozen=True)
class Verdict:
    """The verdict on one claim: whether it holds, every value its rule read, and which part failed."""

    id: str
    holds: bool
    values: dict
    detail: str


def _fails(parts: list[tuple[bool, str]]) -> tuple[bool, str]:
    failed = [text for ok, text in parts if not ok]
    return (not failed, "all parts hold" if not failed else "; ".join(failed))


# ---- C1
def _c1(c: Claim, ev: Evidence) -> tuple[bool, str]:
    parts = []
    for ctrl in PBSMC:
        for infix in STEPS:
            name = "up" if not infix else "down"
            over = ev.metric("step", ctrl, _step_key("overshoot_deg", infix))
            held = ev.metric("step", ctrl, _step_key("q2_deviation_deg", infix))
            hf = ev.metric("step", ctrl, _step_key("tip_speed_hf_fraction", infix))
            parts += [
                (over < c.threshold("overshoot_max_deg"), f"{ctrl} {name}-step overshoot {over:.3g} deg"),
                (held < c.threshold("held_joint_max_deg"), f"{ctrl} {name}-step q2 deviation {held:.3g} deg"),
                (hf < c.threshold("hf_max_fraction"), f"{ctrl} {name}-step tip-speed energy above the band {hf:.3g}"),
            ]
    return _fails(parts)


# ---- C2
def _peak_step_speed(ev: Evidence, ctrl: str) -> float:
    return max(ev.metric("step", ctrl, _step_key("peak_joint_speed_rad_s", i)) for i in STEPS)


def _c2(c: Claim, ev: Evidence) -> tuple[bool, str]:
    gentle = max(_peak_step_speed(ev, p) for p in PBSMC)
    parts = []
    for ctrl in PID:
        over = max(ev.metric("step", ctrl, _step_key("overshoot_deg", i)) for i in STEPS)
        speed = _peak_step_speed(ev, ctrl)
        parts += [
            (over > c.threshold("overshoot_min_deg"), f"{ctrl} overshoot {over:.3g} deg"),
            (
                speed >= c.threshold("speed_ratio_min") * gentle,
                f"{ctrl} peak joint speed {speed:.3g} rad/s against the PBSMC's {gentle:.3g}",
            ),
        ]
    return _fails(parts)


# ---- C3
def _c3(c: Claim, ev: Evidence) -> tuple[bool, str]:
    parts = []
    for ctrl in PBSMC:
        slow, fast = ev.metric(SLOW, ctrl, "rms_error_mm"), ev.metric(FAST, ctrl, "rms_error_mm")
        parts.append(
            (fast >= c.threshold("growth_min") * slow, f"{ctrl} rms {slow:.3g} mm (10 s) -> {fast:.3g} mm (5 s)")
        )
    return _fails(parts)


# ---- C4
def _c4(c: Claim, ev: Evidence) -> tuple[bool, str]:
    parts = []
    for run in (SLOW, FAST):
        m1, m2 = ev.metric(run, "method1", "rms_error_mm"), ev.metric(run, "method2", "rms_error_mm")
        parts.append((m2 <= c.threshold("ratio_max") * m1, f"{run}: method2 {m2:.3g} mm against method1 {m1:.3g} mm"))
    return _fails(parts)


# ---- C5
def newcombe_interval(k1: int, n1: int, k2: int, n2: int, confidence: float = 0.95) -> tuple[float, float]:
    """Newcombe's hybrid score interval for the difference ``k1/n1 - k2/n2`` of two proportions.

    Built from the two Wilson score intervals (Newcombe 1998, Stat. Med. 17:873, method 10); for
    positively correlated (paired) samples it is conservative.
    """
    for k, n in ((k1, n1), (k2, n2)):
        if not (isinstance(n, int | np.integer) and n >= 1 and isinstance(k, int | np.integer) and 0 <= k <= n):
            raise ValueError(f"counts {k!r} of {n!r} are not allowed; they need 0 <= k <= n and n >= 1")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence {confidence!r} is not allowed; it must lie in (0, 1)")
    p1, p2 = k1 / n1, k2 / n2
    l1, u1 = stats.binomtest(int(k1), int(n1)).proportion_ci(confidence, "wilson")
    l2, u2 = stats.binomtest(int(k2), int(n2)).proportion_ci(confidence, "wilson")
    d = p1 - p2
    return float(d - math.hypot(p1 - l1, u2 - p2)), float(d + math.hypot(u1 - p1, p2 - l2))


def _c5(c: Claim, ev: Evidence) -> tuple[bool, str]:
    lost = c.threshold("lost_rms_mm")
    counts = {}
    for ctrl in PBSMC:
        rms = np.asarray(ev.sweep(ctrl)["per_run"][SLOW]["rms_error_mm"], dtype=float)
        if rms.size == 0 or not np.all(np.isfinite(rms)):
            raise ValueError(f"the model-error sweep of {ctrl} has no finite 10 s circle errors")
        counts[ctrl] = (int(np.sum(rms > lost)), int(rms.size))
        ev.read[f"sweep/{ctrl}/{SLOW}/lost_fraction"] = counts[ctrl][0] / counts[ctrl][1]
    (k1, n1), (k2, n2) = counts["method1"], counts["method2"]
    lo, hi = newcombe_interval(k1, n1, k2, n2, c.threshold("confidence"))
    ev.read["sweep/lost_fraction_difference_ci95_low"] = lo
    ev.read["sweep/lost_fraction_difference_ci95_high"] = hi
    p1, p2 = k1 / n1, k2 / n2
    return _fails(
        [
            (lo > 0.0, f"lost {k1}/{n1} (method1) against {k2}/{n2} (method2): 95 % interval [{lo:.3g}, {hi:.3g}]"),
            (p1 >= c.threshold("ratio_min") * p2, f"method1 loses the circle {p1:.3g} of the time, method2 {p2:.3g}"),
        ]
    )


# ---- C6
def _c6(c: Claim, ev: Evidence) -> tuple[bool, str]:
    parts = []
    for ctrl, pid in PAIRS:
        hf = ev.metric("switch", ctrl, "tip_speed_hf_fraction")
        rebound = ev.metric("switch", ctrl, "error_rebound_mm")
        speed = ev.metric("switch", ctrl, "peak_tip_speed_after_switch_m_s")
        speed_pid = ev.metric("switch", pid, "peak_tip_speed_after_switch_m_s")
        parts += [
            (hf < c.threshold("hf_max_fraction"), f"{ctrl} tip-speed energy above the band {hf:.3g}"),
            (rebound < c.threshold("rebound_max_mm"), f"{ctrl} error rebound {rebound:.3g} mm"),
            (
                speed <= c.threshold("speed_ratio_max") * speed_pid,
                f"{ctrl} peak tip speed {speed:.3g} m/s against {pid}'s {speed_pid:.3g}",
            ),
        ]
    return _fails(parts)


# ---- C7
def _c7(c: Claim, ev: Evidence) -> tuple[bool, str]:
    parts = []
    for ctrl, pid in PAIRS:
        hf = ev.metric("push", ctrl, "tip_speed_hf_fraction")
        speed = ev.metric("push", ctrl, "peak_tip_speed_after_release_m_s")
        speed_pid = ev.metric("push", pid, "peak_tip_speed_after_release_m_s")
        parts += [
            (hf < c.threshold("hf_max_fraction"), f"{ctrl} tip-speed energy above the band {hf:.3g}"),
            (
                speed <= c.threshold("speed_ratio_max") * speed_pid,
                f"{ctrl} peak speed after release {speed:.3g} m/s against {pid}'s {speed_pid:.3g}",
            ),
        ]
    return _fails(parts)


# ---- C8
def _pid_rms_at(speeds: np.ndarray, rms: np.ndarray, speed: float) -> float | None:
    """The PID curve's circle error at step peak speed ``speed`` (log-log interpolation); at a speed
    below the gentlest point, that point's error (the curve only rises towards gentler steps); None
    above the full-gain point (the PID is gentler than ``speed`` at every gain)."""
    order = np.argsort(speeds)
    s, e = speeds[order], rms[order]
    if speed > s[-1]:
        return None
    if speed <= s[0]:
        return float(e[0])
    return float(np.exp(np.interp(math.log(speed), np.log(s), np.log(e))))


def _c8(c: Claim, ev: Evidence) -> tuple[bool, str]:
    parts = []
    for pid in PID:
        scales = [g for g in ev.gain_scales("step", pid) if g in ev.gain_scales(SLOW, pid)]
        if len(scales) < 2 or 1.0 not in scales:
            raise ValueError(f"claim C8 needs the step and the 10 s circle of {pid} at gain scale 1 and lower ones")
        speeds = np.array([ev.metric("step", pid, "peak_joint_speed_rad_s", g) for g in scales])
        rms = np.array([ev.metric(SLOW, pid, "rms_error_mm", g) for g in scales])
        full, low = scales.index(1.0), 0  # scales ascend: the lowest gain first
        parts += [
            (
                speeds[low] <= c.threshold("gentler_max") * speeds[full],
                f"{pid} x{scales[low]:g} peak joint speed {speeds[low]:.3g} rad/s against {speeds[full]:.3g} at x1",
            ),
            (
                rms[low] >= c.threshold("worse_min") * rms[full],
                f"{pid} x{scales[low]:g} circle rms {rms[low]:.3g} mm against {rms[full]:.3g} at x1",
            ),
        ]
        for ctrl in PBSMC:
            s, e = ev.metric("step", ctrl, "peak_joint_speed_rad_s"), ev.metric(SLOW, ctrl, "rms_error_mm")
            e_pid = _pid_rms_at(speeds, rms, s)
            ok = e_pid is not None and c.threshold("worse_min") * e <= e_pid
            at = "is gentler at every gain" if e_pid is None else f"tracks with {e_pid:.3g} mm at that speed"
            parts.append((ok, f"{ctrl} ({s:.3g} rad/s, {e:.3g} mm): {pid} {at}"))
    return _fails(parts)


# ---- C9
def _c9(c: Claim, ev: Evidence) -> tuple[bool, str]:
    parts = []
    for ctrl, pid in PAIRS:
        for run in (SLOW, FAST):
            e, e_pid = ev.metric(run, ctrl, "rms_error_mm"), ev.metric(run, pid, "rms_error_mm")
            parts.append((e <= c.threshold("ratio_max") * e_pid, f"{run}: {ctrl} {e:.3g} mm against {pid} {e_pid:.3g}"))
    return _fails(parts)


# ---- C10
def _c10(c: Claim, ev: Evidence) -> tuple[bool, str]:
    ratio, smooth = c.threshold("ratio_max"), c.threshold("hf_max_fraction")
    speeds = [("step", _step_key("peak_joint_speed_rad_s", i)) for i in STEPS]
    speeds.append(("push", "peak_tip_speed_after_release_m_s"))
    hfs = [("step", _step_key("tip_speed_hf_fraction", i)) for i in STEPS] + [("push", "tip_speed_hf_fraction")]
    parts = []
    for run, key in speeds:
        v1, v2 = ev.metric(run, "method1", key), ev.metric(run, "method2", key)
        parts.append((v2 <= ratio * v1, f"{run} {key}: method2 {v2:.3g} against method1 {v1:.3g}"))
    for run, key in hfs:
        v1, v2 = ev.metric(run, "method1", key), ev.metric(run, "method2", key)
        parts.append((v2 <= max(ratio * v1, smooth), f"{run} {key}: method2 {v2:.3g} against method1 {v1:.3g}"))
    return _fails(parts)


_SMOOTH = (
    "smooth: at most a twentieth of the tip-speed energy above [metrics] smooth_band_hz (5 Hz, 12 times the "
    "sliding mode's corner 1/(2 pi lambda)); a ripple carrying 5 % of the energy has about a fifth of the speed's "
    "amplitude, the least a viewer of the paper's plots would call shaking"
)

CLAIMS: tuple[Claim, ...] = (
    Claim(
        id="C1",
        quote="The smooth, overdamped response is clearly visible.",
        where="IV-D, Fig. 7; IV-F, Fig. 14",
        metrics=(
            "step/{method1,method2}/overshoot_deg, overshoot_down_deg",
            "step/{method1,method2}/q2_deviation_deg, q2_deviation_down_deg",
            "step/{method1,method2}/tip_speed_hf_fraction, tip_speed_hf_down_fraction",
        ),
        rule="for both PBSMC methods and both steps (30->70, 70->30 deg): overshoot < 1 deg, the held joint q2 "
        "within 4 deg of its reference, tip-speed energy above the band < 0.05",
        justification="overdamped: no overshoot; 1 deg (2.5 % of the 40 deg step) leaves room for the encoder count "
        "and the pleats' friction. The response is that of the arm, so the joint held still (q2) must stay still: "
        "within a tenth of the step the other joint makes. " + _SMOOTH + ".",
        thresholds=(("overshoot_max_deg", 1.0), ("held_joint_max_deg", 4.0), ("hf_max_fraction", 0.05)),
        decide=_c1,
    ),
    Claim(
        id="C2",
        quote="the violent response and overshoot we get from a PID + gravity compensation controller when applying "
        "a similar input step",
        where="IV-D, Fig. 8",
        metrics=("step/{pid-cartesian,pid-joint}/overshoot_deg, overshoot_down_deg, peak_joint_speed_rad_s",),
        rule="for both PID baselines: the larger overshoot of the two steps > 2 deg, and the peak joint speed at least "
        "twice the faster PBSMC's",
        justification="overshoot: twice the 1 deg below which C1 calls a step overdamped (5 % of the step), so the two "
        "verdicts cannot both rest on the same wobble; a claim that there is overshoot is met by either step. "
        "violent: the paper contrasts Fig. 8 with Fig. 7 ('Note the difference'), so violence is relative to the "
        "PBSMC: at least twice its peak joint speed.",
        thresholds=(("overshoot_min_deg", 2.0), ("speed_ratio_min", 2.0)),
        decide=_c2,
    ),
    Claim(
        id="C3",
        quote="As can be expected, figure 6 clearly shows that position errors increase with desired angular "
        "velocities.",
        where="IV-D, Fig. 6; IV-F, Fig. 13",
        metrics=("circle (10 s), circle (5 s)/{method1,method2}/rms_error_mm",),
        rule="for both PBSMC methods: rms error on the 5 s circle >= 1.2 x that on the 10 s circle",
        justification="'clearly shows ... increase': twice the speed must give a visibly larger error, at least "
        "20 % more (a difference of a few percent is not clear on a plot).",
        thresholds=(("growth_min", 1.2),),
        decide=_c3,
    ),
    Claim(
        id="C4",
        quote="It is obvious from figures 12 and 13 that tracking performance is much better than in the previous "
        "case.",
        where="IV-F, Figs. 12, 13 against Figs. 5, 6",
        metrics=("circle (10 s), circle (5 s)/{method1,method2}/rms_error_mm",),
        rule="on both circles: method 2's rms error <= 0.5 x method 1's",
        justification="'much better', 'obvious' on plots drawn to the same scale (Fig. 13's caption): at most half the "
        "error.",
        thresholds=(("ratio_max", 0.5),),
        decide=_c4,
    ),
    Claim(
        id="C5",
        quote="relatively accurate estimates of the system parameters were essential in order to achieve acceptable "
        "results, much more so than in the second method ... An inaccurate model leads to severe degradation of "
        "tracking performance.",
        where="IV-D; IV-E ('less sensitive to model inaccuracies')",
        metrics=("model-error sweep/{method1,method2}/circle (10 s)/rms_error_mm per run",),
        rule="share of sweep runs that lose the 10 s circle (rms error > 50 mm): method 1's minus method 2's has a "
        "95 % Newcombe interval above zero, and method 1's share is at least twice method 2's",
        justification="severe degradation: an rms error of half the circle's radius (50 mm) means the tip no longer "
        "follows the circle. 'essential ... much more so': method 1 must lose it significantly more often (the "
        "interval excludes zero; it treats the two sweeps as independent, conservative for the shared draws) and at "
        "least twice as often.",
        thresholds=(("lost_rms_mm", 50.0), ("confidence", 0.95), ("ratio_min", 2.0)),
        decide=_c5,
    ),
    Claim(
        id="C6",
        quote="It is clear that the transition is smooth, overdamped and safe for the operator.",
        where="IV-D, Fig. 9; IV-F, Fig. 15",
        metrics=(
            "switch/{method1,method2}/tip_speed_hf_fraction, error_rebound_mm",
            "switch/{method1,pid-cartesian,method2,pid-joint}/peak_tip_speed_after_switch_m_s",
        ),
        rule="for both PBSMC methods after the trajectory switch: tip-speed energy above the band < 0.05, tip-error "
        "rebound < 5 mm, and peak tip speed <= 0.5 x that of the PID of the same space",
        justification=_SMOOTH + ". overdamped: the error does not pass a minimum and grow again by more than the 5 mm "
        "band of 'back on the circle' (2.5 % of the 20 cm jump). safe: as in C2, relative to the PID the paper "
        "contrasts it with: at most half its peak tip speed.",
        thresholds=(("hf_max_fraction", 0.05), ("rebound_max_mm", 5.0), ("speed_ratio_max", 0.5)),
        decide=_c6,
    ),
    Claim(
        id="C7",
        quote="It was easy to push the system away from its target position, and it recovered smoothly when it was "
        "released.",
        where="IV-D, Fig. 10; IV-F, Fig. 16; abstract ('smooth, slow recovery')",
        metrics=(
            "push/{method1,method2}/tip_speed_hf_fraction",
            "push/{method1,pid-cartesian,method2,pid-joint}/peak_tip_speed_after_release_m_s",
        ),
        rule="for both PBSMC methods after every release: tip-speed energy above the band < 0.05, and peak tip speed "
        "<= 0.5 x that of the PID of the same space",
        justification=_SMOOTH + ". slow (the abstract's 'smooth, slow recovery'): at most half the PID's peak speed, "
        "as in C2 and C6.",
        thresholds=(("hf_max_fraction", 0.05), ("speed_ratio_max", 0.5)),
        decide=_c7,
    ),
    Claim(
        id="C8",
        quote="Lowering the PID gains will cause a more gradual response, but tracking performance then becomes very "
        "bad. The Proxy-Based Sliding Mode controller is obviously safer when dealing with large input steps, while "
        "still providing acceptable tracking performance.",
        where="IV-D",
        metrics=(
            "step/{pid-cartesian,pid-joint} x gain scales/peak_joint_speed_rad_s",
            "circle (10 s)/{pid-cartesian,pid-joint} x gain scales/rms_error_mm",
            "step, circle (10 s)/{method1,method2}/peak_joint_speed_rad_s, rms_error_mm",
        ),
        rule="for both PIDs, gains scaled from 1 to [claims] gain_scale_low: the softest PID's step peak joint speed "
        "<= 0.5 x the full-gain one's and its 10 s circle rms >= 2 x; and each PBSMC point (step peak speed, circle "
        "rms) lies on the favourable side of each PID curve: the curve's rms at the PBSMC's speed (log-log "
        "interpolation; the softest point's below its speed) >= 2 x the PBSMC's rms",
        justification="'more gradual' and 'very bad' are a trade-off along the gain: the softest PID must be at least "
        "twice as gentle and track at least twice as badly as the full-gain one. 'safer ... while still providing "
        "acceptable tracking': at the PBSMC's peak speed a PID tracks at least twice as badly ('very bad' against "
        "'acceptable').",
        thresholds=(("gentler_max", 0.5), ("worse_min", 2.0)),
        decide=_c8,
    ),
    Claim(
        id="C9",
        quote="it combines an overdamped, slow and safe recovery from unexpected disturbances and abnormal events "
        "with good tracking performance during normal operation",
        where="I; II (the method as an extension of PID control)",
        metrics=("circle (10 s), circle (5 s)/{method1,pid-cartesian,method2,pid-joint}/rms_error_mm",),
        rule="on both circles: each PBSMC method's rms error <= 1.5 x that of the PID of the same space",
        justification="in normal operation the proxy stays in its PID-like zone, so the PBSMC tracks as the PID does; "
        "'good tracking' beside the PID the paper sets it against: within half again its error.",
        thresholds=(("ratio_max", 1.5),),
        decide=_c9,
    ),
    Claim(
        id="C10",
        quote="Safety (i.e. slow and smooth response to big steps and a smooth recovery to disturbances), is just as "
        "good as with the first method.",
        where="IV-F, Figs. 14-16",
        metrics=(
            "step/{method1,method2}/peak_joint_speed_rad_s, peak_joint_speed_down_rad_s",
            "push/{method1,method2}/peak_tip_speed_after_release_m_s",
            "step, push/{method1,method2}/tip_speed_hf_fraction (and _down)",
        ),
        rule="method 2's step peak joint speeds (both steps) and peak tip speed after release <= 1.25 x method 1's; "
        "its tip-speed energy above the band (both steps, push) <= 1.25 x method 1's or below the 0.05 of 'smooth'",
        justification="'just as good': not measurably worse, within a quarter; smoothness is as good when both are "
        "smooth by the limit of C1, C6, C7.",
        thresholds=(("ratio_max", 1.25), ("hf_max_fraction", 0.05)),
        decide=_c10,
    ),
)


def claim(claim_id: str) -> Claim:
    """The record of claim ``claim_id`` (``C1`` ... ``C10``)."""
    for c in CLAIMS:
        if c.id == claim_id:
            return c
    raise ValueError(f"claim {claim_id!r} is not known; choose from {', '.join(c.id for c in CLAIMS)}")


def evaluate(records: Iterable[dict], sweeps: Iterable[dict] = (), claims: Sequence[Claim] = CLAIMS) -> list[Verdict]:
    """One :class:`Verdict` per claim from metric records (a pure function: no simulation).

    Parameters
    ----------
    records : :func:`pbsm.scenarios.experiments.report` records: every experiment of the paper for every
        controller, and for C8 the PIDs' step and 10 s circle at lower ``gain_scale``.
    sweeps : :func:`pbsm.scenarios.sweep.model_error_sweep` records of method 1 and method 2 (C5).
    claims : the claims to judge (default all).

    Raises
    ------
    ValueError
        If a rule needs a record or metric that is not given, or a metric is not finite.
    """
    ev = Evidence(records, sweeps)
    out = []
    for c in claims:
        ev.read = {}
        try:
            holds, detail = c.decide(c, ev)
        except ValueError as err:
            raise ValueError(f"claim {c.id}: {err}") from None
        out.append(Verdict(c.id, bool(holds), dict(ev.read), detail))
    return out


# --------------------------------------------------------------------------- runs
def gain_scales(exp: Experiments) -> np.ndarray:
    """The PID gain scales of C8's trade-off curve: geometric from 1 down to ``[claims] gain_scale_low``."""
    return np.geomspace(1.0, exp.claims.gain_scale_low, exp.claims.n_gain_scales)


def nominal_evidence(
    man: Manipulator | None = None,
    ctl: Controllers | None = None,
    exp: Experiments | None = None,
    progress=None,
    threads: int = 2,
    paper_records: Sequence[dict] | None = None,
    overrides: dict | None = None,
) -> tuple[list[dict], list[dict]]:
    """Run what the claims need on the nominal arm: ``(records, sweeps)`` for :func:`evaluate`.

    Every experiment of the paper for every controller, the PIDs' step and 10 s circle at the lower
    :func:`gain_scales`, and the model-error sweep of both PBSMC methods (``[claims]`` runs and
    seed).  ``progress`` wraps the list of jobs (for example ``tqdm``).  ``paper_records``: the
    records of the paper's experiments when they have already been run on these sets (they are
    then not run again).  ``overrides`` (:func:`pbsm.params.apply_overrides`, ``plant.``/``model.``
    scopes included) apply to every run, as in :func:`pbsm.scenarios.experiments.run`.
    """
    man = man if man is not None else load_manipulator()
    ctl = ctl if ctl is not None else load_controllers()
    exp = exp if exp is not None else load_experiments()
    overrides = dict(overrides or {})
    sets = apply_overrides(overrides, man, ctl, exp)
    jobs: list[tuple[str, Callable[[], dict]]] = []
    for e, c, p in experiments.runs_of_the_paper(sets.exp) if paper_records is None else ():
        jobs.append(
            (
                "run",
                lambda e=e, c=c, p=p: experiments.run(e, c, period_s=p, man=man, ctl=ctl, exp=exp, overrides=overrides),
            )
        )
    for g in gain_scales(sets.exp)[1:]:
        for c in PID:
            for e, p in (("step", None), ("circle", sets.exp.circle.period_slow_s)):
                jobs.append(
                    (
                        "run",
                        lambda e=e, c=c, p=p, g=g: experiments.run(
                            e, c, period_s=p, gain_scale=float(g), man=man, ctl=ctl, exp=exp, overrides=overrides
                        ),
                    )
                )
    runs, seed = sets.exp.claims.sweep_runs, sets.exp.claims.sweep_seed
    for c in PBSMC:
        jobs.append(
            (
                "sweep",
                lambda c=c: sweep.model_error_sweep(
                    c, runs, seed, man=sets.man, ctl=sets.ctl, exp=sets.exp, threads=threads, model_man=sets.model_man
                ),
            )
        )
    records, sweeps = list(paper_records or []), []
    for kind, job in progress(jobs) if progress is not None else jobs:
        if kind == "run":
            records.append(experiments.report(job(), sets.exp))
        else:
            sweeps.append(job())
    return records, sweeps


def nominal_claims(
    man: Manipulator | None = None,
    ctl: Controllers | None = None,
    exp: Experiments | None = None,
    progress=None,
    overrides: dict | None = None,
) -> list[Verdict]:
    """Run :func:`nominal_evidence` (with ``overrides``) and :func:`evaluate` it."""
    exp = exp if exp is not None else load_experiments()
    records, sweeps = nominal_evidence(man, ctl, exp, progress, overrides=overrides)
    return evaluate(records, sweeps)


def claims_json(verdicts: Sequence[Verdict], claims: Sequence[Claim] = CLAIMS) -> dict:
    """``{"claims": [{"id", "quote", "where", "metric", "rule", "justification", "thresholds",
    "nominal": {"values", "holds", "detail"}}]}`` for the verdicts given."""
    by_id = {c.id: c for c in claims}
    out = []
    for v in verdicts:
        c = by_id[v.id]
        out.append(
            {
                "id": c.id,
                "quote": c.quote,
                "where": c.where,
                "metric": list(c.metrics),
                "rule": c.rule,
                "justification": c.justification,
                "thresholds": dict(c.thresholds),
                "nominal": {"values": v.values, "holds": v.holds, "detail": v.detail},
            }
        )
    return {"claims": out}
