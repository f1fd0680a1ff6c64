"""Typed, validated parameter sets read from ``models/*.toml`` (the only module that reads files).

Every leaf of a parameter file is a table ``{value, unit, source, note}``: the number, its unit
(checked against the unit the code expects), its provenance (``paper``, ``derived`` or
``estimate``) and one line saying where it comes from.  An ``estimate`` also carries its plausible
``range = [lo, hi]`` and a ``distribution`` over it (``uniform`` or ``log-uniform``); a ``paper`` or
``derived`` value carries neither (it is not a guess to be varied: a derived value follows from the
others).  The loaders return frozen dataclasses whose field names carry the unit (``length_m``); the
provenance of every value stays readable through :func:`provenance_table`, the estimates with their
ranges through :func:`estimates`, and :func:`with_values` gives a set with some estimates replaced.
Where a set comes from is its ``sources``: the files it was read from (path and SHA-256 of the bytes
read, the default file first, then a user's partial file merged over it) and, in the order applied, the
values set over them (``{"set": "method2.kp=4", "by": ...}``, as :func:`format_assignment` writes them),
so that a run's provenance can name and reproduce its parameters.

Examples
--------
>>> from pbsm.params import load_manipulator
>>> man = load_manipulator()
>>> man.arm.link1.length_m
0.3
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import math
import numbers
import os
import re
import stat
import tomllib
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "MODELS_DIR",
    "SOURCES",
    "Link",
    "Joint",
    "Arm",
    "MuscleGroup",
    "Pneumatics",
    "Sensor",
    "Sampling",
    "Manipulator",
    "Method1Gains",
    "Method2Gains",
    "PIDCartesianGains",
    "PIDJointGains",
    "DeltaP",
    "Estimation",
    "PIDBaseline",
    "ModelError",
    "SweepDistribution",
    "Controllers",
    "Circle",
    "Step",
    "Switch",
    "Push",
    "FaultSet",
    "MetricSettings",
    "ClaimRuns",
    "PointMassStudy",
    "ModelChecks",
    "Experiments",
    "TuningObjective",
    "TuningConstraints",
    "TuningEnsemble",
    "TuningOptimiser",
    "TuningFront",
    "Method1Search",
    "Method2Search",
    "PIDCartesianSearch",
    "PIDJointSearch",
    "Tuning",
    "IdentificationFit",
    "IdentificationNoise",
    "IdentificationSelection",
    "IdentificationDesign",
    "Identification",
    "load_manipulator",
    "load_controllers",
    "load_experiments",
    "load_tuning",
    "load_identification",
    "provenance_table",
    "ParameterSets",
    "override",
    "apply_overrides",
    "parse_assignment",
    "format_assignment",
    "from_rows",
    "DISTRIBUTIONS",
    "estimates",
    "with_values",
]

# models/ of the source tree (editable install) or of the installed package
MODELS_DIR = Path(str(importlib.resources.files("pbsm.models")))
SOURCES = ("paper", "derived", "estimate", "user", "tuned", "identified")
DISTRIBUTIONS = ("uniform", "log-uniform")
_LEAF_KEYS = {"value", "unit", "source", "note"}
_RANGE_KEYS = {"range", "distribution"}
_PLUGIN_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*\Z")  # a controller's name (pbsm.control.controllers)
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_INF = math.inf


def _q(unit: str, lo: float = -_INF, hi: float = _INF, *, lo_open: bool = False) -> Any:
    """A quantity field: expected ``unit`` and allowed range (``lo < x`` when ``lo_open``)."""
    return field(metadata={"unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open})


# --------------------------------------------------------------------------- manipulator
@dataclass(frozen=True)
class Link:
    """One rigid link of the planar arm (centre of mass on the link axis)."""

    length_m: float = _q("m", 0.0, 5.0, lo_open=True)
    mass_kg: float = _q("kg", 0.0, 100.0, lo_open=True)
    com_m: float = _q("m", 0.0, 5.0)
    inertia_kg_m2: float = _q("kg m^2", 0.0, 10.0, lo_open=True)


@dataclass(frozen=True)
class Joint:
    """Friction and mechanical end stops of one revolute joint.

    A stop pushes back with ``k d^1.5 (1 + alpha dd/dt)`` at penetration ``d`` (Hunt-Crossley).
    """

    viscous_friction_N_m_s_rad: float = _q("N m s/rad", 0.0, 100.0)
    coulomb_friction_N_m: float = _q("N m", 0.0, 100.0)
    coulomb_smoothing_rad_s: float = _q("rad/s", 0.0, 10.0, lo_open=True)
    min_deg: float = _q("deg", -180.0, 180.0)
    max_deg: float = _q("deg", -180.0, 180.0)
    stop_stiffness_N_m_rad1_5: float = _q("N m/rad^1.5", 0.0, 1e6)
    stop_damping_s_rad: float = _q("s/rad", 0.0, 100.0)


@dataclass(frozen=True)
class Arm:
    """The 2-DOF arm in the vertical plane: links, joints and gravity."""

    link1: Link
    link2: Link
    joint1: Joint
    joint2: Joint
    gravity_m_s2: float = _q("m/s^2", 0.0, 100.0)


@dataclass(frozen=True)
class MuscleGroup:
    """The antagonistic PPAM pair of one joint and its attachment geometry.

    In the frame of the proximal body with the joint at the origin, the anchors sit at
    ``(-anchor_distance_m, +/-anchor_offset_m)`` and the distal attachment points at
    ``R(theta) (0, +/-lever_m)``, with ``theta = q - neutral_angle_deg``.  The first muscle of the
    pair (the ``+`` side) pulls ``q`` up.
    """

    n_series: int = _q("1", 1, 20)
    l0_m: float = _q("m", 0.0, 1.0, lo_open=True)
    l0_over_R: float = _q("1", 3.0, 20.0)
    lever_m: float = _q("m", 0.0, 0.5, lo_open=True)
    anchor_distance_m: float = _q("m", 0.0, 2.0, lo_open=True)
    anchor_offset_m: float = _q("m", 0.0, 0.5)
    neutral_angle_deg: float = _q("deg", -180.0, 180.0)
    neutral_contraction: float = _q("1", 0.0, 0.4, lo_open=True)
    hysteresis_fraction: float = _q("1", 0.0, 0.2)
    hysteresis_contraction: float = _q("1", 0.0, 0.2, lo_open=True)
    dead_volume_m3: float = _q("m^3", 0.0, 0.01)


@dataclass(frozen=True)
class Pneumatics:
    """Proportional pressure regulators feeding the muscles (one per muscle).

    ``flow_limit_l_min`` is the regulator's largest flow in standard litres per minute (free air at
    atmospheric pressure): it limits ``dp/dt`` to ``n p_atm Q / V``, so a larger muscle fills more
    slowly (see :func:`pbsm.physics.pneumatics.regulator_rate`).
    """

    atmospheric_pressure_bar: float = _q("bar", 0.5, 1.5)
    min_pressure_bar: float = _q("bar", 0.0, 20.0)
    max_pressure_bar: float = _q("bar", 0.0, 20.0, lo_open=True)
    time_constant_s: float = _q("s", 0.0, 1.0, lo_open=True)
    flow_limit_l_min: float = _q("l/min", 0.0, 1e5, lo_open=True)
    deadband_bar: float = _q("bar", 0.0, 1.0)
    polytropic_index: float = _q("1", 1.0, 1.67)


@dataclass(frozen=True)
class Sensor:
    """Joint angle measurement, and the plausibility bound every controller's tick applies to it.

    An encoder reading that implies a joint speed above ``max_joint_speed_rad_s`` is replaced by the
    prediction from the previous reading and velocity estimate; more than ``max_rejected_samples``
    such readings in a row raise a sensor fault (and the reading is taken again).
    """

    encoder_counts_per_rev: int = _q("1", 1, 10**9)
    max_joint_speed_rad_s: float = _q("rad/s", 0.0, 1e4, lo_open=True)
    max_rejected_samples: int = _q("1", 1, 10**6)


@dataclass(frozen=True)
class Sampling:
    """Controller sample period and the plant's integration sub-steps per sample."""

    period_s: float = _q("s", 0.0, 0.1, lo_open=True)
    # the RK4 sub-steps are unrolled into the generated step: 16 build and compile in about 10 s on the
    # 2-core machine (1 in 2 s, 4 in 4 s), 100 made 4.9 MB of C that gcc had not compiled after 2 minutes;
    # the convergence tests show 1 is enough for the paper's arm (tip < 0.1 mm against 4 times finer)
    plant_substeps: int = _q("1", 1, 16)


@dataclass(frozen=True)
class Manipulator:
    """Everything the simulated plant needs (``models/manipulator.toml``)."""

    arm: Arm
    muscles_joint1: MuscleGroup
    muscles_joint2: MuscleGroup
    pneumatics: Pneumatics
    sensor: Sensor
    sampling: Sampling
    provenance: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})
    sources: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})

    @property
    def muscle_groups(self) -> tuple[MuscleGroup, MuscleGroup]:
        """The pairs of joint 1 (muscles 1, 2) and joint 2 (muscles 3, 4)."""
        return (self.muscles_joint1, self.muscles_joint2)


# --------------------------------------------------------------------------- controllers
class _GainVector:
    def gains(self, period_s: float) -> list[float]:
        """The law's gain vector ``[Kp, Ki, Kd, lambda, limit, T]``."""
        return [self.kp, self.ki, self.kd, self.lambda_s, self.limit, period_s]


@dataclass(frozen=True)
class Method1Gains(_GainVector):
    """Cartesian PBSMC gains, Table I (a)."""

    kp: float = _q("N/m", 0.0, 1e6)
    ki: float = _q("N/(m s)", 0.0, 1e6)
    kd: float = _q("N s/m", 0.0, 1e6)
    lambda_s: float = _q("s", 0.0, 100.0)
    limit: float = _q("N", 0.0, _INF, lo_open=True)


@dataclass(frozen=True)
class Method2Gains(_GainVector):
    """Joint-space PBSMC gains acting directly on Delta-p, Table I (b)."""

    kp: float = _q("bar/rad", 0.0, 1e3)
    ki: float = _q("bar/(rad s)", 0.0, 1e3)
    kd: float = _q("bar s/rad", 0.0, 1e3)
    lambda_s: float = _q("s", 0.0, 100.0)
    limit: float = _q("bar", 0.0, _INF, lo_open=True)


class _PIDGainVector:
    def gains(self, period_s: float) -> list[float]:
        """The PID's gain vector ``[Kp, Ki, Kd, T]``."""
        return [self.kp, self.ki, self.kd, period_s]


@dataclass(frozen=True)
class PIDCartesianGains(_PIDGainVector):
    """The Cartesian PID baseline's gains (Fig. 8): Table I (a)'s Kp, Ki, Kd unless tuned."""

    kp: float = _q("N/m", 0.0, 1e6)
    ki: float = _q("N/(m s)", 0.0, 1e6)
    kd: float = _q("N s/m", 0.0, 1e6)


@dataclass(frozen=True)
class PIDJointGains(_PIDGainVector):
    """The joint PID baseline's gains on Delta-p: Table I (b)'s Kp, Ki, Kd unless tuned."""

    kp: float = _q("bar/rad", 0.0, 1e3)
    ki: float = _q("bar/(rad s)", 0.0, 1e3)
    kd: float = _q("bar s/rad", 0.0, 1e3)


@dataclass(frozen=True)
class DeltaP:
    """The Delta-p approach: mean pressure and the guard of the torque-to-Delta-p division."""

    mean_pressure_bar: float = _q("bar", 0.0, 20.0)
    min_torque_gain_N_m_bar: float = _q("N m/bar", 0.0, 100.0, lo_open=True)


@dataclass(frozen=True)
class Estimation:
    """How the controllers estimate joint velocities from the encoder angles."""

    velocity_filter_time_constant_s: float = _q("s", 0.0, 1.0)


@dataclass(frozen=True)
class PIDBaseline:
    """The PID + gravity compensation baselines (Fig. 8)."""

    low_gain_scale: float = _q("1", 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class ModelError:
    """The default mismatch (``--model-error 1``) between the controller's model and the plant.

    The controller's torque functions are ``(1 + s_i + a_i u_i + b_i u_i^2) m_i(q_j + d_j)``: a scale
    ``s_i``, a shift ``d_j`` of the curves, and a smooth error in the muscle's contraction, with
    ``u_i = eps_i(q_j + d_j) - eps_n`` the contraction away from the pair's neutral contraction (the
    ideal membrane against a real PPAM's wall thickness and fibre elasticity, which make the error
    grow towards both ends of the contraction range: ``a_i`` its slope, ``b_i`` its curvature).  Its
    gravity torque weighs the three first-moment terms of the potential energy (link 1, link 2's
    mass at the elbow, link 2's own moment) by ``1 + e_k``.  The regulators, which the controller
    does not model, deliver their set point plus ``pressure_offset_bar`` with a time constant off by
    the relative ``regulator_time_constant``.  ``--model-error X`` multiplies every error by ``X``;
    0 gives the controller the plant's exact model.
    """

    torque_scale_muscle1: float = _q("1", -0.9, 10.0)
    torque_scale_muscle2: float = _q("1", -0.9, 10.0)
    torque_scale_muscle3: float = _q("1", -0.9, 10.0)
    torque_scale_muscle4: float = _q("1", -0.9, 10.0)
    torque_shift_joint1_deg: float = _q("deg", -45.0, 45.0)
    torque_shift_joint2_deg: float = _q("deg", -45.0, 45.0)
    gravity_link1: float = _q("1", -0.9, 10.0)
    gravity_link2_elbow: float = _q("1", -0.9, 10.0)
    gravity_link2_moment: float = _q("1", -0.9, 10.0)
    pressure_offset_bar: float = _q("bar", -1.0, 1.0)
    regulator_time_constant: float = _q("1", -0.9, 10.0)
    torque_slope_muscle1: float = _q("1", -5.0, 5.0)
    torque_slope_muscle2: float = _q("1", -5.0, 5.0)
    torque_slope_muscle3: float = _q("1", -5.0, 5.0)
    torque_slope_muscle4: float = _q("1", -5.0, 5.0)
    torque_curvature_muscle1: float = _q("1", -50.0, 50.0)
    torque_curvature_muscle2: float = _q("1", -50.0, 50.0)
    torque_curvature_muscle3: float = _q("1", -50.0, 50.0)
    torque_curvature_muscle4: float = _q("1", -50.0, 50.0)

    GROUPS: typing.ClassVar[dict[str, tuple[str, ...]]] = {
        "torque_scale": tuple(f"torque_scale_muscle{i}" for i in range(1, 5)),
        "torque_shift_deg": ("torque_shift_joint1_deg", "torque_shift_joint2_deg"),
        "gravity": ("gravity_link1", "gravity_link2_elbow", "gravity_link2_moment"),
        "torque_slope": tuple(f"torque_slope_muscle{i}" for i in range(1, 5)),
        "torque_curvature": tuple(f"torque_curvature_muscle{i}" for i in range(1, 5)),
    }
    """Groups of keys that :meth:`named` takes at once (muscles 1..4, joints 1, 2, the three gravity terms)."""

    @classmethod
    def named(cls, errors: typing.Mapping[str, Any], origin: str = "model error") -> ModelError:
        """The model error given by name, zero (the plant's exact value) wherever none is given.

        ``errors`` maps the keys of ``[model_error]`` (``"gravity_link1": -0.1``, units as in
        ``models/controllers.toml``: the shifts in deg, the offset in bar) or a group of
        :attr:`GROUPS` (``"torque_scale": [0.1, 0.04, 0.08, 0.02]``, one value per key, or one
        number for all) to values, each checked against the range its key allows.  ``pbsm.run`` takes
        the mapping as ``model_error=``; :meth:`vector` is the ``mu`` of :func:`pbsm.simulate`.

        Examples
        --------
        >>> from pbsm.params import ModelError
        >>> err = ModelError.named({"torque_scale": 0.1, "gravity_link1": -0.2})
        >>> err.torque_scale_muscle3, err.gravity_link1, err.gravity_link2_elbow
        (0.1, -0.2, 0.0)
        """
        if not isinstance(errors, typing.Mapping):
            raise ValueError(f"{origin}: {errors!r} is not a mapping of names to values")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        values: dict[str, Any] = {}
        for key, value in errors.items():
            if key in fields:
                members, given = (key,), [value]
            elif key in cls.GROUPS:
                members = cls.GROUPS[key]
                scalar = isinstance(value, numbers.Real) or isinstance(value, str)
                given = [value] * len(members) if scalar else list(value) if isinstance(value, list | tuple) else None
                if given is None or len(given) != len(members):
                    wanted = f"{len(members)} values ({', '.join(members)}) or one number"
                    _fail(origin, key, f"needs {wanted}, got {value!r}")
            else:
                _fail(origin, str(key), f"unknown name; names: {', '.join([*fields, *cls.GROUPS])}")
            for member, v in zip(members, given, strict=True):
                if member in values:
                    _fail(origin, member, "is given twice (by its own name and by its group)")
                values[member] = _number(origin, member, v, fields[member].metadata, float, "value")
        return cls(**{name: values.get(name, 0.0) for name in fields})

    def vector(self, scale: float = 1.0) -> list[float]:
        """``[s_1..s_4, d_1, d_2 (rad), e_1..e_3, offset (bar), tau error, a_1..a_4, b_1..b_4]`` times ``scale``."""
        if not math.isfinite(scale):
            raise ValueError(f"model error {scale!r} is not allowed; it must be a finite number")
        raw = [getattr(self, f.name) for f in dataclasses.fields(self)]
        raw[4], raw[5] = math.radians(raw[4]), math.radians(raw[5])
        return [scale * v for v in raw]


@dataclass(frozen=True)
class SweepDistribution:
    """How the model-error sweep samples the controller's model and the regulators, per run.

    Torque-function scale errors, gravity first-moment errors and the regulators' pressure offset
    are normal with these standard deviations; the torque-function shift is normal per joint; the
    regulators' time-constant error is uniform in ``[-range, +range]``; per muscle, the slope of the
    contraction error is normal with ``torque_slope_sd`` and its curvature uniform in
    ``[0, torque_curvature_max]`` (the ideal membrane overstates a real PPAM's force towards both
    ends of the contraction range, never less there than in the middle).
    """

    torque_scale_sd: float = _q("1", 0.0, 1.0)
    torque_shift_sd_deg: float = _q("deg", 0.0, 20.0)
    gravity_sd: float = _q("1", 0.0, 1.0)
    pressure_offset_sd_bar: float = _q("bar", 0.0, 0.5)
    regulator_time_constant_range: float = _q("1", 0.0, 0.9)
    torque_slope_sd: float = _q("1", 0.0, 5.0)
    torque_curvature_max: float = _q("1", 0.0, 50.0)


@dataclass(frozen=True)
class Controllers:
    """Controller settings (``models/controllers.toml``)."""

    method1: Method1Gains
    method2: Method2Gains
    pid_cartesian: PIDCartesianGains
    pid_joint: PIDJointGains
    delta_p: DeltaP
    estimation: Estimation
    pid: PIDBaseline
    model_error: ModelError
    sweep: SweepDistribution
    # the values a file or --set gives a plug-in controller ([plugins.NAME] tables), as
    # ((name, ((param, value), ...)), ...); checked against the plug-in's parameters where it is built
    plugins: tuple = field(default=(), metadata={"table": "plugins"})
    provenance: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})
    sources: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})

    def plugin_values(self, name: str) -> dict[str, float]:
        """``{param: value}`` that the files and overrides set for the plug-in controller ``name``
        (its table ``[plugins.NAME]``); empty where they set none."""
        return dict(next((values for table, values in self.plugins if table == name), ()))


# --------------------------------------------------------------------------- experiments
@dataclass(frozen=True)
class Circle:
    """The circular reference of the tracking experiments (paper, IV-D)."""

    diameter_m: float = _q("m", 0.0, 1.2, lo_open=True)
    centre_x_m: float = _q("m", -1.0, 1.0)
    centre_y_m: float = _q("m", -1.0, 1.0)
    period_slow_s: float = _q("s", 0.0, 1e3, lo_open=True)
    period_fast_s: float = _q("s", 0.0, 1e3, lo_open=True)
    n_periods: int = _q("1", 2, 100)
    min_samples_per_period: int = _q("1", 10, 100000)
    max_period_s: float = _q("s", 0.0, 1e4, lo_open=True)


@dataclass(frozen=True)
class Step:
    """The joint step experiment (paper, IV-D, Figs. 7, 8, 14)."""

    q1_low_deg: float = _q("deg", -180.0, 180.0)
    q1_high_deg: float = _q("deg", -180.0, 180.0)
    q2_deg: float = _q("deg", -180.0, 180.0)
    first_switch_s: float = _q("s", 0.0, 1e3, lo_open=True)
    hold_s: float = _q("s", 0.0, 1e3, lo_open=True)
    n_switches: int = _q("1", 1, 100)
    settle_s: float = _q("s", 0.0, 1e3)  # the arm settles before t = 0 (the reference starts at -settle_s)


@dataclass(frozen=True)
class Switch:
    """The discontinuous change of circular trajectory (paper, IV-D, Figs. 9, 15)."""

    period_first_s: float = _q("s", 0.0, 1e3, lo_open=True)
    period_second_s: float = _q("s", 0.0, 1e3, lo_open=True)
    switch_time_s: float = _q("s", 0.0, 1e3, lo_open=True)
    after_s: float = _q("s", 0.0, 1e3, lo_open=True)


@dataclass(frozen=True)
class Push:
    """A fixed target; a hand drags the tip away and lets go, several times (Figs. 10, 16)."""

    target_x_m: float = _q("m", -1.0, 1.0)
    target_y_m: float = _q("m", -1.0, 1.0)
    n_pushes: int = _q("1", 1, 100)
    first_push_s: float = _q("s", 0.0, 1e3)
    distance_min_m: float = _q("m", 0.0, 1.0, lo_open=True)
    distance_max_m: float = _q("m", 0.0, 1.0, lo_open=True)
    drag_s: float = _q("s", 0.0, 100.0, lo_open=True)
    hold_s: float = _q("s", 0.0, 100.0)
    release_s: float = _q("s", 0.0, 10.0, lo_open=True)
    rest_s: float = _q("s", 0.0, 100.0, lo_open=True)
    hand_stiffness_N_m: float = _q("N/m", 0.0, 1e5, lo_open=True)
    hand_damping_N_s_m: float = _q("N s/m", 0.0, 1e4)


@dataclass(frozen=True)
class FaultSet:
    """Faults of the robustness study: the arm holds the push target, the fault strikes at ``onset_s``."""

    onset_s: float = _q("s", 0.0, 100.0, lo_open=True)
    observe_s: float = _q("s", 0.0, 100.0, lo_open=True)
    glitch_deg: float = _q("deg", -180.0, 180.0)
    stuck_muscle: int = _q("1", 1, 4)
    stuck_s: float = _q("s", 0.0, 100.0, lo_open=True)
    supply_factor: float = _q("1", 0.0, 1.0, lo_open=True)
    supply_s: float = _q("s", 0.0, 100.0, lo_open=True)
    payload_kg: float = _q("kg", 0.0, 10.0, lo_open=True)
    payload_s: float = _q("s", 0.0, 100.0, lo_open=True)
    restart_off_s: float = _q("s", 0.0, 100.0, lo_open=True)
    leak_muscle: int = _q("1", 1, 4)
    leak_rate_1_s: float = _q("1/s", 0.0, 1000.0, lo_open=True)
    leak_s: float = _q("s", 0.0, 100.0, lo_open=True)
    settle_s: float = _q("s", 0.0, 100.0, lo_open=True)


@dataclass(frozen=True)
class MetricSettings:
    """How the metrics measure smoothness and a settled arm (``[metrics]``)."""

    smooth_band_hz: float = _q("Hz", 0.0, 1e3, lo_open=True)
    settled_window_s: float = _q("s", 0.0, 100.0, lo_open=True)
    transition_window_s: float = _q("s", 0.0, 100.0, lo_open=True)


@dataclass(frozen=True)
class ClaimRuns:
    """The extra runs the claims need on the nominal arm (``[claims]``)."""

    gain_scale_low: float = _q("1", 0.0, 1.0, lo_open=True)
    n_gain_scales: int = _q("1", 2, 50)
    sweep_runs: int = _q("1", 1, 1024)
    sweep_seed: int = _q("1", 0, 2**31 - 1)
    threshold_margin: float = _q("1", 0.0, 0.5)
    ensemble_sweep_runs: int = _q("1", 1, 1024)


@dataclass(frozen=True)
class PointMassStudy:
    """The law's study on a point mass (``[point_mass]``, notebook 02, :mod:`pbsm.scenarios.point_mass`)."""

    mass_kg: float = _q("kg", 0.0, 1e3, lo_open=True)
    duration_s: float = _q("s", 0.0, 1e3, lo_open=True)
    release_s: float = _q("s", 0.0, 1e3, lo_open=True)
    hand_drag_s: float = _q("s", 0.0, 1e3, lo_open=True)
    hand_stiffness_N_m: float = _q("N/m", 0.0, 1e7, lo_open=True)
    hand_damping_N_s_m: float = _q("N s/m", 0.0, 1e6)
    push_small_m: float = _q("m", 0.0, 10.0, lo_open=True)
    push_large_m: float = _q("m", 0.0, 10.0, lo_open=True)
    step_small_m: float = _q("m", 0.0, 10.0, lo_open=True)
    step_large_m: float = _q("m", 0.0, 10.0, lo_open=True)
    lambda_study_duration_s: float = _q("s", 0.0, 1e3, lo_open=True)
    lambda_short_s: float = _q("s", 0.0, 100.0, lo_open=True)
    lambda_long_s: float = _q("s", 0.0, 100.0, lo_open=True)
    kp_stiff_N_m: float = _q("N/m", 0.0, 1e7, lo_open=True)
    kd_stiff_N_s_m: float = _q("N s/m", 0.0, 1e6)
    proxy_study_duration_s: float = _q("s", 0.0, 1e3, lo_open=True)
    massless_step_s: float = _q("s", 0.0, 1.0, lo_open=True)
    proxy_mass_heavy_kg: float = _q("kg", 0.0, 1e3, lo_open=True)
    proxy_mass_light_kg: float = _q("kg", 0.0, 1e3, lo_open=True)
    proxy_step_heavy_s: float = _q("s", 0.0, 1.0, lo_open=True)
    proxy_step_coarse_s: float = _q("s", 0.0, 1.0, lo_open=True)
    proxy_step_fine_s: float = _q("s", 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class ModelChecks:
    """The settings of the model's checks (``[model_checks]``, notebook 01)."""

    pressure_step_bar: float = _q("bar", 0.0, 10.0, lo_open=True)
    pressure_step_s: float = _q("s", 0.0, 100.0, lo_open=True)
    free_arm_hold_s: float = _q("s", 0.0, 100.0)
    energy_q1_deg: float = _q("deg", -180.0, 180.0)
    energy_q2_deg: float = _q("deg", -180.0, 180.0)
    energy_duration_s: float = _q("s", 0.0, 1e3, lo_open=True)


@dataclass(frozen=True)
class Experiments:
    """The paper's experiments as data (``models/experiments.toml``)."""

    circle: Circle
    step: Step
    switch: Switch
    push: Push
    faults: FaultSet
    metrics: MetricSettings
    claims: ClaimRuns
    point_mass: PointMassStudy
    model_checks: ModelChecks
    provenance: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})
    sources: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})


# --------------------------------------------------------------------------- gain synthesis
@dataclass(frozen=True)
class TuningObjective:
    """What ``pbsm tune`` minimises: a percentile over the ensemble of the circles' RMS tip error."""

    percentile: float = _q("%", 50.0, 100.0)


@dataclass(frozen=True)
class TuningConstraints:
    """The safety constraints of ``pbsm tune``, on every arm of the ensemble."""

    recovery_time_constant_s: float = _q("s", 0.0, 100.0, lo_open=True)
    saturation_max_fraction: float = _q("1", 0.0, 1.0)
    damping_min: float = _q("1", 0.0, 1.0)


@dataclass(frozen=True)
class TuningEnsemble:
    """The arms ``pbsm tune`` tunes on, and the held-out arms it is checked on."""

    plants: int = _q("1", 1, 4096)
    seed: int = _q("1", 0, 2**31 - 1)
    held_out_seed: int = _q("1", 0, 2**31 - 1)
    held_out_plants: int = _q("1", 1, 4096)


@dataclass(frozen=True)
class TuningOptimiser:
    """CMA-ES (``cma``) as ``pbsm tune`` runs it, in the unit cube of the log-scaled bounds."""

    budget: int = _q("1", 1, 10**6)
    sigma0: float = _q("1", 0.0, 1.0, lo_open=True)
    max_hours: float = _q("h", 0.0, 1000.0, lo_open=True)


@dataclass(frozen=True)
class TuningFront:
    """The trade-off front that ``pbsm reproduce`` and notebook 12 draw (:func:`pbsm.synthesis.front.paper_fronts`):
    one small tuning per bound of the recovery speed, spaced geometrically from ``speed_factor_min`` to
    ``speed_factor_max`` (in units of ``e0 / lambda_0``), on the nominal arm."""

    speed_factor_min: float = _q("1", 0.0, 1e3, lo_open=True)
    speed_factor_max: float = _q("1", 0.0, 1e3, lo_open=True)
    points: int = _q("1", 1, 50)
    budget: int = _q("1", 2, 10**6)


@dataclass(frozen=True)
class Method1Search:
    """The bounds of method 1's tunable gains."""

    kp_low: float = _q("N/m", 0.0, 1e6, lo_open=True)
    kp_high: float = _q("N/m", 0.0, 1e6, lo_open=True)
    ki_low: float = _q("N/(m s)", 0.0, 1e6, lo_open=True)
    ki_high: float = _q("N/(m s)", 0.0, 1e6, lo_open=True)
    kd_low: float = _q("N s/m", 0.0, 1e6, lo_open=True)
    kd_high: float = _q("N s/m", 0.0, 1e6, lo_open=True)
    lambda_s_low: float = _q("s", 0.0, 100.0, lo_open=True)
    lambda_s_high: float = _q("s", 0.0, 100.0, lo_open=True)
    limit_low: float = _q("N", 0.0, 1e6, lo_open=True)
    limit_high: float = _q("N", 0.0, 1e6, lo_open=True)


@dataclass(frozen=True)
class Method2Search:
    """The bounds of method 2's tunable gains."""

    kp_low: float = _q("bar/rad", 0.0, 1e3, lo_open=True)
    kp_high: float = _q("bar/rad", 0.0, 1e3, lo_open=True)
    ki_low: float = _q("bar/(rad s)", 0.0, 1e3, lo_open=True)
    ki_high: float = _q("bar/(rad s)", 0.0, 1e3, lo_open=True)
    kd_low: float = _q("bar s/rad", 0.0, 1e3, lo_open=True)
    kd_high: float = _q("bar s/rad", 0.0, 1e3, lo_open=True)
    lambda_s_low: float = _q("s", 0.0, 100.0, lo_open=True)
    lambda_s_high: float = _q("s", 0.0, 100.0, lo_open=True)
    limit_low: float = _q("bar", 0.0, 100.0, lo_open=True)
    limit_high: float = _q("bar", 0.0, 100.0, lo_open=True)


@dataclass(frozen=True)
class PIDCartesianSearch:
    """The bounds of the Cartesian PID's tunable gains."""

    kp_low: float = _q("N/m", 0.0, 1e6, lo_open=True)
    kp_high: float = _q("N/m", 0.0, 1e6, lo_open=True)
    ki_low: float = _q("N/(m s)", 0.0, 1e6, lo_open=True)
    ki_high: float = _q("N/(m s)", 0.0, 1e6, lo_open=True)
    kd_low: float = _q("N s/m", 0.0, 1e6, lo_open=True)
    kd_high: float = _q("N s/m", 0.0, 1e6, lo_open=True)


@dataclass(frozen=True)
class PIDJointSearch:
    """The bounds of the joint PID's tunable gains."""

    kp_low: float = _q("bar/rad", 0.0, 1e3, lo_open=True)
    kp_high: float = _q("bar/rad", 0.0, 1e3, lo_open=True)
    ki_low: float = _q("bar/(rad s)", 0.0, 1e3, lo_open=True)
    ki_high: float = _q("bar/(rad s)", 0.0, 1e3, lo_open=True)
    kd_low: float = _q("bar s/rad", 0.0, 1e3, lo_open=True)
    kd_high: float = _q("bar s/rad", 0.0, 1e3, lo_open=True)


@dataclass(frozen=True)
class Tuning:
    """Gain synthesis (``models/tuning.toml``): objective, constraints, ensembles, optimiser, search bounds."""

    objective: TuningObjective
    constraints: TuningConstraints
    ensemble: TuningEnsemble
    optimiser: TuningOptimiser
    front: TuningFront
    method1: Method1Search
    method2: Method2Search
    pid_cartesian: PIDCartesianSearch
    pid_joint: PIDJointSearch
    provenance: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})
    sources: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})

    def bounds(self, table: str) -> dict[str, tuple[float, float]]:
        """``{name: (low, high)}`` of the search table ``table`` (``"method2"``)."""
        search = getattr(self, table)
        names = [f.name[: -len("_low")] for f in dataclasses.fields(search) if f.name.endswith("_low")]
        return {n: (getattr(search, n + "_low"), getattr(search, n + "_high")) for n in names}


# --------------------------------------------------------------------------- identification
@dataclass(frozen=True)
class IdentificationFit:
    """How ``pbsm identify`` fits (:mod:`pbsm.identification.fit`): multiple shooting, IPOPT, intervals."""

    shooting_interval_s: float = _q("s", 0.0, 10.0, lo_open=True)
    max_iterations: int = _q("1", 1, 100000)
    tolerance: float = _q("1", 0.0, 1.0, lo_open=True)
    objective_settle: float = _q("1", 0.0, 1e6, lo_open=True)
    settle_iterations: int = _q("1", 1, 1000)
    continuity_tolerance: float = _q("1", 0.0, 1.0, lo_open=True)
    state_damping: float = _q("1", 0.0, 1e12)
    interval_level: float = _q("1", 0.5, 0.9999)
    max_minutes: float = _q("min", 0.0, 1e5, lo_open=True)
    expected_iterations: int = _q("1", 1, 100000)


@dataclass(frozen=True)
class IdentificationNoise:
    """What the fit assumes of the measurements beside the encoder (whose quantisation the manipulator
    file gives)."""

    pressure_sensor_bar: float = _q("bar", 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class IdentificationSelection:
    """Which estimates a log identifies (:func:`pbsm.identification.fit.identifiable`)."""

    max_shrinkage: float = _q("1", 0.0, 1.0, lo_open=True)
    correlation_limit: float = _q("1", 0.0, 1.0, lo_open=True)


@dataclass(frozen=True)
class IdentificationDesign:
    """The excitation ``pbsm identify --design`` proposes (:mod:`pbsm.identification.design`): a multisine
    reference of the joints about a centre pose, run by the joint PID."""

    duration_s: float = _q("s", 1.0, 3600.0)
    centre_q1_deg: float = _q("deg", -180.0, 180.0)
    centre_q2_deg: float = _q("deg", -180.0, 180.0)
    amplitude_deg: float = _q("deg", 0.0, 90.0, lo_open=True)
    frequency_min_hz: float = _q("Hz", 0.0, 100.0, lo_open=True)
    frequency_max_hz: float = _q("Hz", 0.0, 100.0, lo_open=True)
    components: int = _q("1", 1, 100)
    stop_margin_deg: float = _q("deg", 0.0, 90.0)
    tip_speed_max_m_s: float = _q("m/s", 0.0, 10.0, lo_open=True)
    saturation_max_fraction: float = _q("1", 0.0, 1.0)
    candidates: int = _q("1", 1, 100)


@dataclass(frozen=True)
class Identification:
    """System identification settings (``models/identification.toml``): the fit, the noise, the selection
    and the excitation design."""

    fit: IdentificationFit
    noise: IdentificationNoise
    selection: IdentificationSelection
    design: IdentificationDesign
    provenance: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})
    sources: tuple = field(default=(), compare=False, repr=False, metadata={"internal": True})


# --------------------------------------------------------------------------- loading
def _fail(file: Path | str, key: str, msg: str) -> typing.NoReturn:
    raise ValueError(f"{file}: {key}: {msg}")


def _leaf(file: Path | str, key: str, raw: Any, meta: dict, kind: type) -> tuple[Any, dict]:
    if not isinstance(raw, dict):
        _fail(file, key, "must be a table {value, unit, source, note}")
    missing = sorted(_LEAF_KEYS - raw.keys())
    unknown = sorted(raw.keys() - _LEAF_KEYS - _RANGE_KEYS)
    if missing:
        _fail(file, key, f"missing {', '.join(missing)}; a value needs value, unit, source, note")
    if unknown:
        _fail(file, key, f"unknown {', '.join(unknown)}; allowed: value, unit, source, note, range, distribution")
    value, unit, source, note = raw["value"], raw["unit"], raw["source"], raw["note"]
    if unit != meta["unit"]:
        _fail(file, key, f"unit {unit!r} is not the expected {meta['unit']!r}")
    if source not in SOURCES:
        _fail(file, key, f"source {source!r} is not one of {', '.join(SOURCES)}")
    if not isinstance(note, str) or not note.strip():
        _fail(file, key, "note must be a non-empty string saying where the value comes from")
    value = _number(file, key, value, meta, kind, "value")
    row = {"value": value, "unit": unit, "source": source, "note": note}
    row.update(_estimate_range(file, key, raw, meta, kind, value))
    return value, row


def _number(file: Path | str, key: str, value: Any, meta: dict, kind: type, what: str) -> Any:
    """``value`` checked for its kind (int or float) and the field's allowed range."""
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            _fail(file, key, f"{what} {value!r} must be an integer")
    else:
        if value == "inf":
            value = math.inf
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(file, key, f"{what} {value!r} must be a number")
        value = float(value)
        if math.isnan(value) or (math.isinf(value) and meta["hi"] != _INF):
            _fail(file, key, f"{what} {value!r} must be finite")
    lo, hi = meta["lo"], meta["hi"]
    bad_lo = value <= lo if meta["lo_open"] else value < lo
    if bad_lo or value > hi:
        left = "(" if meta["lo_open"] else "["
        _fail(file, key, f"{what} {value!r} is outside the allowed range {left}{lo}, {hi}]")
    return value


def _estimate_range(file: Path | str, key: str, raw: dict, meta: dict, kind: type, value: Any) -> dict:
    """The ``range`` and ``distribution`` of an estimate, validated; none for paper or derived values.

    An estimate needs both; its range ``[lo, hi]`` has ``lo < hi``, lies inside the field's allowed
    range and holds the nominal value; ``log-uniform`` needs ``lo > 0``.
    """
    given = sorted(_RANGE_KEYS & raw.keys())
    if raw["source"] != "estimate":
        if given:
            _fail(file, key, f"a {raw['source']} value has no {' or '.join(given)}; only an estimate is varied")
        return {}
    for name in sorted(_RANGE_KEYS - raw.keys()):
        _fail(
            file,
            key,
            f"an estimate needs a {name} (range = [lo, hi], distribution = one of {', '.join(DISTRIBUTIONS)})",
        )
    rng, dist = raw["range"], raw["distribution"]
    if not isinstance(rng, list) or len(rng) != 2:
        _fail(file, key, f"range {rng!r} must be a pair [lo, hi]")
    lo, hi = (_number(file, key, v, meta, kind, "range end") for v in rng)
    if not lo < hi:
        _fail(file, key, f"range [{lo!r}, {hi!r}] must have lo < hi")
    if not lo <= value <= hi:
        _fail(file, key, f"value {value!r} is outside its range [{lo!r}, {hi!r}]")
    if dist not in DISTRIBUTIONS:
        _fail(file, key, f"distribution {dist!r} is not one of {', '.join(DISTRIBUTIONS)}")
    if dist == "log-uniform" and lo <= 0:
        _fail(file, key, f"a log-uniform range needs lo > 0, got [{lo!r}, {hi!r}]")
    return {"range": (lo, hi), "distribution": dist}


def _plugin_tables(file: Path | str, tables: Any, prov: dict) -> tuple:
    """The ``[plugins.NAME]`` tables of a controllers file: each a table of values for the plug-in
    controller ``NAME``'s parameters, a bare number or a table with at least ``value`` (``unit``
    defaults to none, ``source`` to ``user``, ``note`` to the file).  The names are checked against
    the plug-in where its parameters are resolved (:meth:`pbsm.control.controllers.Controller.parameters`)."""
    if not isinstance(tables, dict):
        _fail(file, "plugins", "must be a table of [plugins.NAME] tables, one per plug-in controller")
    out = []
    for name, table in tables.items():
        if not (isinstance(table, dict) and _PLUGIN_NAME.match(name)):
            _fail(file, f"plugins.{name}", "must be a table of a plug-in controller's parameters, [plugins.NAME]")
        values = []
        for param, raw in table.items():
            key = f"plugins.{name}.{param}"
            if not _IDENT.match(param):
                _fail(file, key, "a parameter name is an identifier (letters, digits, '_')")
            leaf = dict(raw) if isinstance(raw, dict) else {"value": raw}
            unknown = sorted(leaf.keys() - _LEAF_KEYS)
            if unknown or "value" not in leaf:
                _fail(file, key, "must be a number or a table {value, unit, source, note}")
            leaf = {"unit": "", "source": "user", "note": f"set in {file}", **leaf}
            meta = {"lo": -_INF, "hi": _INF, "lo_open": False}
            value = _number(file, key, leaf["value"], meta, float, "value")
            if not math.isfinite(value):
                _fail(file, key, f"value {value!r} must be finite")
            if leaf["source"] not in SOURCES:
                _fail(file, key, f"source {leaf['source']!r} is not one of {', '.join(SOURCES)}")
            if not isinstance(leaf["unit"], str) or not isinstance(leaf["note"], str) or not leaf["note"].strip():
                _fail(file, key, "unit must be a string and note a non-empty string")
            prov[key] = {**leaf, "value": value}
            values.append((param, value))
        out.append((name, tuple(values)))
    return tuple(out)


def _build(cls: type, table: Any, file: Path | str, prefix: str, prov: dict) -> Any:
    where = prefix or "top level"
    if not isinstance(table, dict):
        _fail(file, where, "must be a table")
    if cls is Controllers and not prefix and "plugins" in table:
        table = dict(table)
        tables = table.pop("plugins")
        obj = _build(cls, table, file, prefix, prov)
        return dataclasses.replace(obj, plugins=_plugin_tables(file, tables, prov))
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if not (f.metadata.get("internal") or "table" in f.metadata)}
    unknown = sorted(table.keys() - fields.keys())
    if unknown:
        allowed = ", ".join(fields)
        _fail(file, f"{prefix}.{unknown[0]}" if prefix else unknown[0], f"unknown key; allowed in {where}: {allowed}")
    values = {}
    for name, f in fields.items():
        key = f"{prefix}.{name}" if prefix else name
        if name not in table:
            _fail(file, key, "missing")
        kind = hints[name]
        if dataclasses.is_dataclass(kind):
            values[name] = _build(kind, table[name], file, key, prov)
        else:
            values[name], prov[key] = _leaf(file, key, table[name], f.metadata, kind)
    return cls(**values)


def _merge(base: dict, user: dict, file: Path) -> dict:
    """``user``'s tables and values over ``base``: a partial file changes only the keys it names.

    A leaf of ``user`` may be a bare number or a table with at least ``value``; the fields it leaves
    out come from ``base``, with provenance ``user`` and a note naming the file unless it says otherwise.
    """
    out = dict(base)
    for key, value in user.items():
        old = base.get(key)
        if isinstance(old, dict) and _LEAF_KEYS <= old.keys():  # a leaf of the base file
            if not isinstance(value, dict):
                value = {"value": value}
            if "value" in value:
                value = _user_leaf(old, value, f"set in {file}")
            out[key] = value
        elif isinstance(old, dict) and isinstance(value, dict):
            out[key] = _merge(old, value, file)
        else:
            out[key] = value  # unknown keys and wrong shapes are refused by _build
    return out


def _user_leaf(old: dict, given: dict, note: str) -> dict:
    """A leaf set by a user over ``old``: provenance ``user`` (a point value, so no range) unless
    ``given`` names its own source; ``unit`` and ``note`` left out come from ``old``, a range never
    does (an estimate of the user's needs its own)."""
    base = {k: v for k, v in old.items() if k not in _RANGE_KEYS}
    return {**base, "source": "user", "note": note, **given}


def _load(cls: type, path: Path | str | None, default: str) -> Any:
    file, data, digest = _read(path, default)
    sources = ({"file": str(file.resolve()), "sha256": digest},)
    if path is not None:  # a user's file: complete, or only the keys it changes
        base_file, base, base_digest = _read(None, default)
        data = _merge(base, data, file)
        sources = ({"file": str(base_file.resolve()), "sha256": base_digest}, *sources)
    prov: dict = {}
    obj = _build(cls, data, file, "", prov)
    rows = tuple({"key": k, **v} for k, v in prov.items())
    return dataclasses.replace(obj, provenance=rows, sources=sources), file


_MAX_FILE_BYTES = 1 << 20  # a parameter file is a few kB; this refuses a wrong file before reading it all


def _read(path: Path | str | None, default: str) -> tuple[Path, dict, str]:
    """The parsed TOML of a regular file of at most 1 MiB, in UTF-8 (with or without a byte-order mark),
    and the SHA-256 of its bytes; every error names the file."""
    file = Path(path) if path is not None else MODELS_DIR / default
    try:
        st = os.stat(file)  # never open a FIFO or a device: it could block or never end
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{file}: not a regular file; a parameter file must be a TOML file")
        if st.st_size > _MAX_FILE_BYTES:
            raise ValueError(f"{file}: {st.st_size} bytes; a parameter file may have at most {_MAX_FILE_BYTES} bytes")
        with open(file, "rb") as fh:
            raw = fh.read(_MAX_FILE_BYTES + 1)
    except OSError as err:
        raise ValueError(f"{file}: cannot be read ({err.strerror or err})") from None
    if len(raw) > _MAX_FILE_BYTES:
        raise ValueError(f"{file}: more than {_MAX_FILE_BYTES} bytes; a parameter file may have at most that many")
    try:
        text = raw.decode("utf-8-sig")  # a byte-order mark, as some Windows editors write, is not part of the text
    except UnicodeDecodeError as err:
        raise ValueError(f"{file}: not UTF-8 text (byte {err.start} is {raw[err.start]:#04x})") from None
    try:
        return file, tomllib.loads(text), hashlib.sha256(raw).hexdigest()
    except tomllib.TOMLDecodeError as err:
        raise ValueError(f"{file}: not valid TOML ({err})") from None
    except RecursionError:  # arrays or inline tables nested thousands deep: tomllib recurses per level
        msg = "values nested too deeply to parse; a parameter file holds numbers in tables"
        raise ValueError(f"{file}: {msg}") from None


def _check_manipulator(file: Path | str, man: Manipulator) -> None:
    for j, joint in (("arm.joint1", man.arm.joint1), ("arm.joint2", man.arm.joint2)):
        if joint.min_deg >= joint.max_deg:
            _fail(file, f"{j}.min_deg", f"value {joint.min_deg!r} must be below max_deg {joint.max_deg!r}")
    for k, link in (("arm.link1", man.arm.link1), ("arm.link2", man.arm.link2)):
        if link.com_m > link.length_m:
            _fail(file, f"{k}.com_m", f"value {link.com_m!r} must lie on the link (at most {link.length_m!r})")
    for k, mg in (("muscles_joint1", man.muscles_joint1), ("muscles_joint2", man.muscles_joint2)):
        # the muscles must fit between anchor and attachment at the neutral angle (a rigid connector >= 0)
        reach = math.hypot(mg.anchor_distance_m, mg.anchor_offset_m - mg.lever_m)
        active = mg.n_series * mg.l0_m * (1.0 - mg.neutral_contraction)
        if reach < active:
            _fail(
                file,
                f"{k}.anchor_distance_m",
                f"value {mg.anchor_distance_m!r} is too short for {mg.n_series} muscles of l0_m {mg.l0_m!r} "
                f"at neutral_contraction {mg.neutral_contraction!r} (they need {active:.4g} m)",
            )
    pn = man.pneumatics
    if pn.min_pressure_bar >= pn.max_pressure_bar:
        _fail(file, "pneumatics.min_pressure_bar", f"value {pn.min_pressure_bar!r} must be below max_pressure_bar")


def _check_experiments(file: Path | str, exp: Experiments) -> None:
    if exp.push.distance_min_m > exp.push.distance_max_m:
        _fail(file, "push.distance_min_m", f"value {exp.push.distance_min_m!r} must not exceed distance_max_m")


def load_manipulator(path: Path | str | None = None) -> Manipulator:
    """Read and validate a plant parameter file (default ``models/manipulator.toml``).

    Raises
    ------
    ValueError
        Naming the file, the key and what is allowed, for an unknown or missing key, a wrong
        unit, source or type, or a non-finite or out-of-range value.
    """
    man, file = _load(Manipulator, path, "manipulator.toml")
    _check_manipulator(file, man)
    return man


def load_controllers(path: Path | str | None = None) -> Controllers:
    """Read and validate a controller parameter file (default ``models/controllers.toml``)."""
    ctl, _ = _load(Controllers, path, "controllers.toml")
    return ctl


def _check_tuning(file: Path | str, tun: Tuning) -> None:
    for table in ("method1", "method2", "pid_cartesian", "pid_joint"):
        for name, (lo, hi) in tun.bounds(table).items():
            if not lo < hi:
                _fail(file, f"{table}.{name}_low", f"{lo!r} must be below {table}.{name}_high ({hi!r})")
    f = tun.front
    if f.speed_factor_min > f.speed_factor_max or (f.points > 1 and f.speed_factor_min == f.speed_factor_max):
        _fail(
            file,
            "front.speed_factor_min",
            f"{f.speed_factor_min!r} must be below front.speed_factor_max ({f.speed_factor_max!r}) "
            "(or equal to it with points = 1)",
        )


def load_tuning(path: Path | str | None = None) -> Tuning:
    """Read and validate the gain-synthesis settings (default ``models/tuning.toml``)."""
    tun, file = _load(Tuning, path, "tuning.toml")
    _check_tuning(file, tun)
    return tun


def load_identification(path: Path | str | None = None) -> Identification:
    """Read and validate the identification settings (default ``models/identification.toml``)."""
    ident, _ = _load(Identification, path, "identification.toml")
    return ident


def load_experiments(path: Path | str | None = None) -> Experiments:
    """Read and validate the experiment definitions (default ``models/experiments.toml``)."""
    exp, file = _load(Experiments, path, "experiments.toml")
    _check_experiments(file, exp)
    return exp


def provenance_table(params: Manipulator | Controllers | Experiments) -> list[dict]:
    """Rows ``{key, value, unit, source, note}`` of a loaded parameter set, in file order."""
    if not params.provenance:
        raise ValueError("provenance is known only for parameter sets returned by the loaders")
    return [dict(row) for row in params.provenance]


def estimates(params: Manipulator | Controllers | Experiments) -> list[dict]:
    """The estimate-tagged parameters of a loaded set, in file order, with their plausible ranges.

    Returns
    -------
    list of dict
        Rows ``{key, nominal, unit, range: (lo, hi), distribution, integer, note}``: ``key`` is the
        dotted key of the file (``"arm.link2.mass_kg"``), ``distribution`` one of
        :data:`DISTRIBUTIONS` and ``integer`` tells a count or index (sample it as an integer).

    Examples
    --------
    >>> from pbsm.params import estimates, load_manipulator
    >>> row = next(r for r in estimates(load_manipulator()) if r["key"] == "arm.link2.mass_kg")
    >>> row["range"][0] < row["nominal"] < row["range"][1]
    True
    """
    rows = provenance_table(params)
    return [
        {
            "key": r["key"],
            "nominal": r["value"],
            "unit": r["unit"],
            "range": r["range"],
            "distribution": r["distribution"],
            "integer": isinstance(r["value"], int),
            "note": r["note"],
        }
        for r in rows
        if r["source"] == "estimate"
    ]


_CHECKS = {Manipulator: _check_manipulator, Experiments: _check_experiments, Tuning: _check_tuning}


def with_values(params: Manipulator | Controllers | Experiments, values: dict) -> Any:
    """A copy of a loaded parameter set with some estimates replaced, validated like the file.

    Parameters
    ----------
    params : a set returned by a loader (or by this function).
    values : ``{key: value}`` with dotted keys of estimate-tagged parameters (see :func:`estimates`).

    Raises
    ------
    ValueError
        One line naming the key, for a key that is not a parameter or not an estimate, and for a
        value of the wrong kind, outside the estimate's range, or breaking a check of the file
        (for example link 2's centre of mass beyond its length).

    Examples
    --------
    >>> from pbsm.params import load_manipulator, with_values
    >>> with_values(load_manipulator(), {"arm.link2.mass_kg": 0.35}).arm.link2.mass_kg
    0.35
    """
    rows = {r["key"]: r for r in provenance_table(params)}
    label = f"{type(params).__name__} with values"
    for key in values:
        if key not in rows:
            _fail(label, key, "is not a parameter of this set; params.estimates() lists the ones that may be replaced")
        if rows[key]["source"] != "estimate":
            _fail(label, key, f"is a {rows[key]['source']} value, not an estimate; only estimates may be replaced")
    table: dict = {}
    for key, row in rows.items():
        leaf = {k: row[k] for k in ("value", "unit", "source", "note")}
        if "range" in row:
            leaf["range"], leaf["distribution"] = list(row["range"]), row["distribution"]
        if key in values:
            leaf["value"] = _plain(values[key])
        node = table
        *parents, name = key.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[name] = leaf
    prov: dict = {}
    obj = _build(type(params), table, label, "", prov)
    check = _CHECKS.get(type(params))
    if check is not None:
        check(label, obj)
    sources = (*params.sources, *({"set": format_assignment(k, v), "by": "with_values"} for k, v in values.items()))
    return dataclasses.replace(obj, provenance=tuple({"key": k, **v} for k, v in prov.items()), sources=sources)


def _plain(value: Any) -> Any:
    """NumPy scalars as Python numbers (an integer stays an integer); anything else unchanged."""
    if isinstance(value, bool):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    return value


# --------------------------------------------------------------------------- overrides
_DEFAULT_FILES = {
    Manipulator: "manipulator.toml",
    Controllers: "controllers.toml",
    Experiments: "experiments.toml",
    Tuning: "tuning.toml",
    Identification: "identification.toml",
}


def _raw(params: Manipulator | Controllers | Experiments) -> dict:
    """The nested leaf tables of a loaded parameter set (from its provenance rows)."""
    if not params.provenance:
        raise ValueError("overrides apply to parameter sets returned by the loaders")
    return _tables(params.provenance)


def _tables(rows) -> dict:
    out: dict = {}
    for row in rows:
        *tables, leaf = row["key"].split(".")
        node = out
        for t in tables:
            node = node.setdefault(t, {})
        node[leaf] = {k: (list(v) if k == "range" else v) for k, v in row.items() if k != "key"}
    return out


def from_rows(kind: type, rows, origin: str, sources=()) -> Any:
    """The parameter set of class ``kind`` (:class:`Experiments`, ...) whose :func:`provenance_table` is
    ``rows``, validated like a file (errors name ``origin``), with ``sources`` as its
    :attr:`~Manipulator.sources`: a set written out as its rows and read back is the same set."""
    if kind not in _DEFAULT_FILES:
        raise ValueError(f"{origin}: {kind!r} is not a kind of parameter set")
    keyed = isinstance(rows, list | tuple) and all(isinstance(r, dict) and isinstance(r.get("key"), str) for r in rows)
    if not keyed:
        raise ValueError(f"{origin}: the rows of a parameter set are a list of tables with a 'key' each")
    prov: dict = {}
    obj = _build(kind, _tables(rows), origin, "", prov)
    check = _CHECKS.get(kind)
    if check is not None:
        check(origin, obj)
    rows = tuple({"key": k, **v} for k, v in prov.items())
    return dataclasses.replace(obj, provenance=rows, sources=tuple(dict(s) for s in sources))


def override(params, values: dict[str, Any], origin: str = "override"):
    """A copy of ``params`` with the values of ``values`` (``{"method2.kp": 4.0}``), validated like a file.

    Each value gets provenance ``user`` and a note naming ``origin``; an unknown key, a table
    instead of a value, or a value the file would refuse raises ``ValueError`` naming
    ``origin`` and the key.
    """
    cls = type(params)
    if cls not in _DEFAULT_FILES:
        raise ValueError(f"{params!r} is not a parameter set")
    if not values:
        return params
    raw = _raw(params)
    for key, value in values.items():
        if cls is Controllers and key.split(".")[0] == "plugins":
            _override_plugin(raw, key, value, origin)
            continue
        *tables, leaf = key.split(".")
        node = raw
        for i, t in enumerate(tables):
            nxt = node.get(t) if isinstance(node, dict) else None
            if not isinstance(nxt, dict) or (_LEAF_KEYS <= nxt.keys()):
                where = ".".join(tables[:i]) or "top level"
                allowed = ", ".join(k for k in node) if isinstance(node, dict) else ""
                _fail(origin, ".".join(tables[: i + 1]), f"unknown table; allowed in {where}: {allowed}")
            node = nxt
        old = node.get(leaf)
        if old is None:
            allowed = ", ".join(node)
            _fail(origin, key, f"unknown key; allowed in {'.'.join(tables) or 'top level'}: {allowed}")
        if not (_LEAF_KEYS <= old.keys()):
            _fail(origin, key, f"is a table; set one of its values: {', '.join(old)}")
        node[leaf] = _user_leaf(old, {"value": value}, f"set by {origin}")
    prov: dict = {}
    obj = _build(cls, raw, origin, "", prov)
    check = _CHECKS.get(cls)
    if check is not None:
        check(origin, obj)
    rows = tuple({"key": k, **v} for k, v in prov.items())
    sources = (*params.sources, *({"set": format_assignment(k, v), "by": origin} for k, v in values.items()))
    return dataclasses.replace(obj, provenance=rows, sources=sources)


def _override_plugin(raw: dict, key: str, value: Any, origin: str) -> None:
    """Set ``plugins.NAME.PARAM`` in the raw tables of a controllers set (the table made if new)."""
    parts = key.split(".")
    if len(parts) != 3 or not _PLUGIN_NAME.match(parts[1]):
        _fail(origin, key, "a plug-in's value is set as NAME.PARAM (or plugins.NAME.PARAM), NAME the controller's name")
    node = raw.setdefault("plugins", {}).setdefault(parts[1], {})
    old = node.get(parts[2])
    base = old if old is not None else {"value": value, "unit": "", "source": "user", "note": ""}
    node[parts[2]] = _user_leaf(base, {"value": value}, f"set by {origin}")


def parse_assignment(text: str) -> tuple[str, Any]:
    """``"method2.kp=4"`` as ``("method2.kp", 4)``; the value is read as a TOML value (``inf`` too)."""
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key or not value:
        raise ValueError(f"--set {text!r} is not allowed; write KEY=VALUE, e.g. method2.kp=4")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except (tomllib.TOMLDecodeError, RecursionError):
        raise ValueError(f"--set {key}: value {value[:40]!r} is not a number") from None
    return key, parsed


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        value = float(value)
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return '"' + "".join(c if c.isprintable() and c not in '"\\' else f"\\u{ord(c):04x}" for c in value) + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise ValueError(f"{value!r} is not a value of a parameter file (a number, a boolean, a string or an array)")


def format_assignment(key: str, value: Any) -> str:
    """``("method2.kp", 4)`` as ``"method2.kp=4"``: the text :func:`parse_assignment` reads back as the same
    key and value (floats exactly, ``inf`` and ``nan`` included; ``--set`` takes it as it is)."""
    return f"{key}={_toml_value(value)}"


@dataclass(frozen=True)
class ParameterSets:
    """The parameter sets of a run after overrides.

    ``model_man`` is the parameter set the controller's model is built from when it differs from
    the plant's ``man`` (``model.`` or ``plant.`` overrides), else ``None``.
    """

    man: Manipulator
    ctl: Controllers
    exp: Experiments
    model_man: Manipulator | None = None


def apply_overrides(
    overrides: dict[str, Any],
    man: Manipulator | None = None,
    ctl: Controllers | None = None,
    exp: Experiments | None = None,
    origin: str = "override",
    plugins: typing.Collection[str] = (),
) -> ParameterSets:
    """Route ``{"key": value}`` overrides to the parameter set each key belongs to, and apply them.

    Keys are the files' dotted keys (``method2.kp``, ``arm.link2.mass_kg``, ``circle.diameter_m``);
    a manipulator key changes the plant and the controller's model alike, unless prefixed
    ``plant.`` (the plant only: the controller keeps its model) or ``model.`` (the controller's
    model only: the arm stays as it is).  ``NAME.PARAM`` sets a parameter of the plug-in controller
    ``NAME`` when ``NAME`` is one of ``plugins`` (the names of the controllers available; the
    controllers file's ``[plugins.NAME]`` tables), as does ``plugins.NAME.PARAM``.
    """
    man = man if man is not None else load_manipulator()
    ctl = ctl if ctl is not None else load_controllers()
    exp = exp if exp is not None else load_experiments()
    tops = {cls: {f.name for f in dataclasses.fields(cls) if not f.metadata.get("internal")} for cls in _DEFAULT_FILES}
    tops[Controllers].discard("plugins")  # its keys are plugins.NAME.PARAM (or NAME.PARAM), routed below
    groups: dict[str, dict] = {"both": {}, "plant": {}, "model": {}, "ctl": {}, "exp": {}}
    for key, value in overrides.items():
        if not isinstance(key, str):
            raise ValueError(f"{origin}: {key!r} is not a key; keys are strings such as 'method2.kp'")
        scope, _, rest = key.partition(".")
        if scope in ("plant", "model"):
            if rest.split(".")[0] not in tops[Manipulator]:
                allowed = ", ".join(sorted(tops[Manipulator]))
                _fail(origin, key, f"'{scope}.' applies to the manipulator's keys ({allowed})")
            groups[scope][rest] = value
            continue
        top = key.split(".")[0]
        if top == "plugins" or (top in plugins and top not in tops[Controllers]):
            groups["ctl"][key if top == "plugins" else f"plugins.{key}"] = value
        elif top in tops[Manipulator]:
            groups["both"][key] = value
        elif top in tops[Controllers]:
            groups["ctl"][key] = value
        elif top in tops[Experiments]:
            groups["exp"][key] = value
        else:
            known = sorted(tops[Manipulator] | tops[Controllers] | tops[Experiments])
            extra = [p for p in plugins if p not in tops[Controllers]]
            named = f", or a plug-in controller's name ({', '.join(extra)})" if extra else ""
            _fail(origin, key, f"unknown key; keys start with plant., model. or one of {', '.join(known)}{named}")
    both = override(man, groups["both"], origin)
    plant_man = override(both, groups["plant"], origin)
    model_man = override(both, groups["model"], origin)
    return ParameterSets(
        man=plant_man,
        ctl=override(ctl, groups["ctl"], origin),
        exp=override(exp, groups["exp"], origin),
        model_man=None if model_man == plant_man else model_man,
    )
