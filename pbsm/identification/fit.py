"""Fit the plant's estimates to a logged experiment: maximum a posteriori by multiple shooting and IPOPT, with
intervals from the curvature and a report of what the log cannot separate.

The problem
-----------
The plant is the simulator's own RK4 model (:mod:`pbsm.physics.plant`), driven by the log's set points
(each held over its period, as the controllers send them).  The log's record is cut into intervals of
``shooting_interval_s`` (``models/identification.toml``); the state at the first sample of each (angles,
speeds, muscle pressures, hysteresis states: 12) is a variable, and so is the coordinate ``u`` in [0, 1]
of each fitted estimate (:class:`pbsm.identification.problem.Estimate`).  Each interval is simulated
from its state; the end of one must meet the state of the next (equality constraints), so at the
solution the intervals join into one simulation from the first state.

The priors are the estimates' ranges and distributions: uniform, or log-uniform (uniform in ``log``),
so the prior density is constant in ``u`` on [0, 1] and zero outside, and the posterior's mode is the
likelihood's maximum inside the ranges (bounds ``0 <= u <= 1``).  The likelihood treats each reading as
the model's value plus independent noise: an encoder's rounding to the nearest count is uniform over
one count, whose standard deviation is ``count / sqrt(12)``; a measured pressure's is
``pressure_sensor_bar``.  The objective is half the sum of the squared residuals divided by those
deviations.  IPOPT (through CasADi) solves it with exact first derivatives of the compiled plant
(:mod:`pbsm.identification.problem`) and the Gauss-Newton approximation of the Hessian, ``J^T J``,
which is positive semi-definite and exact where the residuals vanish.

Why it is well posed
--------------------
The rounding error of the encoder is bounded (half a count) and enters the residual linearly, so it
neither biases a smooth fit nor makes the objective rough; the Gaussian of the same variance is the
least-squares weight that matches its second moment.  The pleats' hysteresis is part of the model
(Dahl states ``z``, smooth in the state), and its states at each interval's start are variables like
the others, so the fit never needs to know the history before the log began.  Multiple shooting keeps
each simulated stretch short, so a start far from the solution cannot make the arm wander off the log
(single shooting would integrate the error of a wrong gravity or lever arm over the whole record).
Estimates the log does not inform make the curvature singular along some directions; their bounds
keep IPOPT's steps finite, and the report says which they are (:attr:`Fit.cannot_separate`, the rank).

Intervals
---------
At the solution, the information the log holds about ``(s_0, u)`` is ``A^T A`` of the residuals'
Jacobian along the joined simulation (the constraints eliminated).  The covariance of the fitted
coordinates is the inverse of its Schur complement after ``s_0``; the estimates that are not fitted
are held at their values, and their own uncertainty (their prior, uniform over the range: variance
1/12 in ``u``) is added through their cross-information (a *consider* covariance), so an interval
also covers what the fixed estimates may be.  Each interval is the Gaussian quantile of
``interval_level`` about the fit in ``u``, clipped to the range and mapped to the value.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np

from pbsm.identification import problem
from pbsm.identification.logs import Log, LogError
from pbsm.params import Identification, Manipulator, load_identification
from pbsm.physics import plant

__all__ = [
    "FitError",
    "Fit",
    "Selection",
    "identifiable",
    "identify",
    "identified_toml",
    "estimate_seconds",
    "correlation_time",
    "check_keys",
    "information",
]


class FitError(RuntimeError):
    """IPOPT failed or hit its iteration limit: one line with its reason (``iterations_log``: where its log is)."""

    def __init__(self, message: str, iterations_log: Path | None = None):
        super().__init__(message)
        self.iterations_log = iterations_log


@dataclass(frozen=True)
class Selection:
    """What a log tells about every fittable estimate, all fitted together (:func:`identifiable`).

    ``shrinkage[key]``: the posterior standard deviation over the prior's, in the coordinate where
    the prior is uniform (1: the log says nothing, 0: it pins the value); ``identified``: the keys at
    most ``max_shrinkage``, in file order.
    """

    shrinkage: dict[str, float]
    identified: tuple[str, ...]
    max_shrinkage: float


@dataclass(frozen=True)
class Fit:
    """The result of :func:`identify`.

    ``values``/``start``: the fitted estimates and where the fit started, by key; ``intervals``: the
    ``level`` interval of each, the uncertainty of the estimates held at their values included (their
    priors, the consider covariance); ``intervals_data``: the same from the log's noise alone, as if the
    held estimates were exact; ``correlation``: of the fitted estimates (rows in ``keys`` order),
    with ``cannot_separate`` the pairs above ``correlation_limit``; ``rank``: how many independent
    combinations of the fitted estimates the log identifies (eigen-directions of the information
    narrowed to at most ``max_shrinkage`` of the prior), out of ``len(keys)``; ``residual_counts``:
    the RMS of the angle residuals in encoder counts (rounding alone gives 1/sqrt(12) = 0.29);
    ``correlation_time``: of the residuals, by which the noise's covariance was widened
    (:func:`correlation_time`); ``iterations``, ``status``: IPOPT's.
    """

    keys: tuple[str, ...]
    values: dict[str, float]
    start: dict[str, float]
    units: dict[str, str]
    intervals: dict[str, tuple[float, float]]
    intervals_data: dict[str, tuple[float, float]]
    level: float
    correlation: np.ndarray
    cannot_separate: tuple[tuple[str, str, float], ...]
    rank: int
    shrinkage: dict[str, float]
    residual_counts: float
    correlation_time: float
    cost: float
    iterations: int
    status: str
    samples: int
    log_source: str
    log_sha256: str
    states: np.ndarray = field(repr=False)

    def to_dict(self) -> dict:
        """The result as JSON-ready data (the states left out)."""
        return {
            "keys": list(self.keys),
            "values": self.values,
            "start": self.start,
            "units": self.units,
            "intervals": {k: list(v) for k, v in self.intervals.items()},
            "intervals_data": {k: list(v) for k, v in self.intervals_data.items()},
            "level": self.level,
            "correlation": np.round(self.correlation, 6).tolist(),
            "cannot_separate": [list(p) for p in self.cannot_separate],
            "rank": self.rank,
            "shrinkage": self.shrinkage,
            "residual_counts": self.residual_counts,
            "correlation_time": self.correlation_time,
            "cost": self.cost,
            "iterations": self.iterations,
            "status": self.status,
            "samples": self.samples,
            "log": {"file": self.log_source, "sha256": self.log_sha256},
        }


# --------------------------------------------------------------------------- the data
@dataclass
class _Data:
    n: int  # intervals
    m: int  # samples per interval
    p_ref: np.ndarray  # (4, n m)
    f_tip: np.ndarray  # (2, n m)
    y: np.ndarray  # (6, n m) measured (NaN rows where not logged)
    rows: np.ndarray  # which of the 6 measurement rows are logged
    weight: np.ndarray  # (6,) 1 / standard deviation
    count_rad: float


def _data(log: Log, man: Manipulator, settings: Identification) -> _Data:
    if abs(log.period_s - man.sampling.period_s) > 1e-12 * man.sampling.period_s:
        raise LogError(
            f"{log.source}: sampled at {log.period_s!r} s, but the model's period is {man.sampling.period_s!r} s"
        )
    m = int(round(settings.fit.shooting_interval_s / man.sampling.period_s))
    m = max(m, 2)
    n = len(log.t) // m
    if n < 2:
        raise LogError(f"{log.source}: {len(log.t)} samples hold fewer than two shooting intervals of {m} samples")
    k = n * m
    _check_layout(log, man)
    y = np.full((6, k), np.nan)
    y[0:2] = log.q[:k].T
    rows = [0, 1]
    if log.p is not None:
        y[2:6] = log.p[:k].T
        rows += [2, 3, 4, 5]
    count = 2 * math.pi / man.sensor.encoder_counts_per_rev
    weight = np.r_[[math.sqrt(12.0) / count] * 2, [1.0 / settings.noise.pressure_sensor_bar] * 4]
    f_tip = np.zeros((2, k)) if log.f_tip is None else log.f_tip[:k].T
    return _Data(
        n, m, np.ascontiguousarray(log.p_ref[:k].T), np.ascontiguousarray(f_tip), y, np.array(rows), weight, count
    )


def _state_prior(man: Manipulator) -> np.ndarray:
    """The information of the uniform prior each state of an interval's start has from what the plant
    allows (12 / span^2): the angles within the joints' widest range, the speeds within the encoder's
    plausibility bound, the pressures within the valves' range, the Dahl states within [-1, 1].  The
    intervals' covariance needs it where the log leaves a state uninformed (a hysteresis state of a
    muscle that barely hysteretic, a pressure not measured), which would otherwise make it singular."""
    ranges = {r["key"]: r["range"] for r in problem.estimates(man)}

    def span(key, value):
        lo, hi = ranges.get(key, (value, value))
        return hi - lo

    q = [
        math.radians(
            span(f"arm.{j}.max_deg", getattr(man.arm, j).max_deg) / 2
            + getattr(man.arm, j).max_deg
            - getattr(man.arm, j).min_deg
            + span(f"arm.{j}.min_deg", getattr(man.arm, j).min_deg) / 2
        )
        for j in ("joint1", "joint2")
    ]
    v = 2 * man.sensor.max_joint_speed_rad_s
    p = man.pneumatics.max_pressure_bar - man.pneumatics.min_pressure_bar
    spans = np.r_[q, v, v, [p] * 4, [2.0] * 4]
    return _PRIOR_INFO / spans**2


def _check_layout(log: Log, man: Manipulator) -> None:
    """Refuse a log whose angles lie outside the widest joint range of the model (another arm, or another
    convention for the angles)."""
    ranges = {r["key"]: r["range"] for r in problem.estimates(man)}
    for j, joint in enumerate(("joint1", "joint2")):
        lo = math.radians(ranges.get(f"arm.{joint}.min_deg", (getattr(man.arm, joint).min_deg,))[0])
        hi = math.radians(ranges.get(f"arm.{joint}.max_deg", (0, getattr(man.arm, joint).max_deg))[-1])
        bad = np.flatnonzero((log.q[:, j] < lo) | (log.q[:, j] > hi))
        if bad.size:
            i = int(bad[0])
            raise LogError(
                f"{log.source}, column 'q{j + 1}', row {i + 1}: {math.degrees(log.q[i, j]):.4g} deg lies outside the "
                f"model's joint range [{math.degrees(lo):.4g}, {math.degrees(hi):.4g}] deg (a log of another arm "
                "layout, or angles in another convention?)"
            )


def _initial_states(data: _Data, log: Log, man: Manipulator, theta: dict[str, float]) -> np.ndarray:
    """States at the intervals' first samples from the log: angles as read, speeds from a local quadratic
    fit of the angles over one interval (Savitzky-Golay), pressures as measured or, if not logged, the set
    points through the regulators' first-order lag, hysteresis states 0."""
    from scipy.signal import savgol_filter

    k = data.n * data.m
    window = data.m + 1 - data.m % 2
    q = log.q[:k]
    dq = savgol_filter(q, window, 2, deriv=1, delta=man.sampling.period_s, axis=0)
    if log.p is not None:
        p = log.p[:k]
    else:
        tau = theta.get("pneumatics.time_constant_s", man.pneumatics.time_constant_s)
        a = man.sampling.period_s / tau
        p = np.empty((k, 4))
        p[0] = log.p_ref[0]
        for i in range(1, k):
            p[i] = p[i - 1] + a * (log.p_ref[i - 1] - p[i - 1])
    idx = np.arange(data.n) * data.m
    s = np.zeros((plant.N_STATES, data.n))
    s[plant.Q] = q[idx].T
    s[plant.DQ] = dq[idx].T
    s[plant.P] = p[idx].T
    return s


# --------------------------------------------------------------------------- the model over the intervals
class _Model:
    """The compiled intervals mapped over the log, with the last Jacobian kept (IPOPT asks for the
    gradient, the constraints' Jacobian and the Hessian at the same point)."""

    def __init__(self, man: Manipulator, data: _Data, fitted: Sequence[problem.Estimate], base: np.ndarray):
        self.data = data
        self.state_prior = _state_prior(man)
        self.iv = problem.interval_functions(man, data.m)
        self.keys = self.iv.keys
        self.fit_idx = np.array([self.keys.index(e.key) for e in fitted], dtype=int)
        self.fitted = list(fitted)
        self.all_estimates = problem.fittable(man)
        self.base = base
        threads = max(1, min(2, os.cpu_count() or 1))
        self.predict = self.iv.predict.map(data.n, "thread", threads)
        self.jacobian = self.iv.jacobian.map(data.n, "thread", threads)
        self.nf, self.nt = len(fitted), len(self.keys)
        self._last: tuple[bytes, tuple] | None = None
        rows = data.rows
        m = data.m
        self.res_rows = (rows[None, :] + 6 * np.arange(m)[:, None]).ravel()  # rows of vec(y) that are measured
        self.w = np.tile(data.weight[rows], m)
        self.y_meas = [data.y[rows, i * m : (i + 1) * m].T.ravel() for i in range(data.n)]

    def theta(self, u: np.ndarray) -> np.ndarray:
        th = self.base.copy()
        for j, e in enumerate(self.fitted):
            th[self.fit_idx[j]] = float(e.from_unit(u[j]))
        return th

    def split(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return w[: self.nf], w[self.nf :].reshape(self.data.n, plant.N_STATES).T

    def evaluate(self, w: np.ndarray):
        u, s = self.split(w)
        y, x_end = self.predict(s, self.data.p_ref, self.data.f_tip, self.theta(u))
        y, x_end = np.asarray(y), np.asarray(x_end)
        m = self.data.m
        r = np.concatenate(
            [self.w * (y[:, i * m : (i + 1) * m].T.ravel()[self.res_rows] - self.y_meas[i]) for i in range(self.data.n)]
        )
        g = (x_end[:, :-1] - s[:, 1:]).T.ravel()
        return r, g

    def blocks(self, w: np.ndarray):
        """Per interval: the weighted residual Jacobians with respect to its state and to every estimate's
        coordinate, and the end state's (``(Ar_s, Ar_u, Ax_s, Ax_u)``, ``u`` of all :attr:`keys`)."""
        key = w.tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        u, s = self.split(w)
        th = self.theta(u)
        jj = np.asarray(self.jacobian(s, self.data.p_ref, self.data.f_tip, th))
        nx, nb, m6 = plant.N_STATES, plant.N_STATES + self.nt, 6 * self.data.m
        jj = jj.reshape(m6 + nx, nb, self.data.n, order="F").transpose(2, 0, 1)  # (n, rows, nb)
        slope = self._slopes(u)
        ar = jj[:, self.res_rows, :] * self.w[None, :, None]
        out = (ar[:, :, :nx], ar[:, :, nx:] * slope, jj[:, m6:, :nx], jj[:, m6:, nx:] * slope)
        self._last = (key, out)
        return out

    def _slopes(self, u: np.ndarray) -> np.ndarray:
        """``d theta / d u`` of every estimate (the unfitted at their values' coordinates)."""
        out = np.empty(self.nt)
        fitted = dict(zip(self.fit_idx.tolist(), range(self.nf), strict=True))
        for i, e in enumerate(self.all_estimates):
            uu = u[fitted[i]] if i in fitted else float(e.to_unit(self.base[i]))
            out[i] = float(e.slope(uu))
        return out


class _Callback(ca.Callback):
    """A CasADi function evaluated by ``fn`` in Python (NumPy arrays in, values out); ``jacobian``, if
    given, is the callback of its Jacobian (CasADi's signature: the inputs, the outputs, then every
    output's block for every input)."""

    def __init__(self, name: str, ins: list[ca.Sparsity], outs: list[ca.Sparsity], fn: Callable, jacobian=None):
        ca.Callback.__init__(self)
        self._ins, self._outs, self._fn, self._jac = ins, outs, fn, jacobian
        self.construct(name, {})

    def has_jacobian(self):
        return self._jac is not None

    def get_jacobian(self, name, inames, onames, opts):
        return self._jac

    def get_n_in(self):
        return len(self._ins)

    def get_n_out(self):
        return len(self._outs)

    def get_sparsity_in(self, i):
        return self._ins[i]

    def get_sparsity_out(self, i):
        return self._outs[i]

    def eval(self, args):
        return self._fn(*[np.asarray(a.full()).ravel() for a in args])


def _sparsity(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> tuple[ca.Sparsity, np.ndarray]:
    """The CasADi pattern of the entries ``(rows, cols)`` and the order that sorts values given in that
    order into the pattern's (column-major)."""
    order = np.lexsort((rows, cols))
    r, c = rows[order], cols[order]
    colind = np.searchsorted(c, np.arange(shape[1] + 1))
    return ca.Sparsity(shape[0], shape[1], colind.tolist(), r.tolist()), order


class _Problem:
    """The NLP of the fit for IPOPT: objective and constraints, their derivatives and the Gauss-Newton
    Hessian of the Lagrangian as CasADi callbacks on :class:`_Model`."""

    def __init__(self, model: _Model, damping: float):
        self.model = model
        # the Gauss-Newton Hessian's damping of the pressure and hysteresis states (see IdentificationFit)
        self.damping = np.diag(np.r_[np.zeros(4), np.full(plant.N_STATES - 4, damping)])
        n, nx, nf = model.data.n, plant.N_STATES, model.nf
        self.nw, self.ng = nf + nx * n, nx * (n - 1)
        fi = model.fit_idx
        # constraints' Jacobian: per interval i < n-1, rows 12 i .. : u columns, s_i columns, -I on s_{i+1}
        rr, cc = [], []
        for i in range(n - 1):
            r0 = nx * i
            rows = np.arange(r0, r0 + nx)
            rr += [np.repeat(rows, nf), np.repeat(rows, nx), rows]
            cc += [
                np.tile(np.arange(nf), nx),
                np.tile(nf + nx * i + np.arange(nx), nx),
                nf + nx * (i + 1) + np.arange(nx),
            ]
        self.jac_sp, self.jac_order = _sparsity(np.concatenate(rr), np.concatenate(cc), (self.ng, self.nw))
        # Hessian's upper triangle: u-u, u-s_i, s_i-s_i
        iu, ju = np.triu_indices(nf)
        rr, cc = [iu], [ju]
        for i in range(n):
            c0 = nf + nx * i
            rr.append(np.repeat(np.arange(nf), nx))
            cc.append(np.tile(c0 + np.arange(nx), nf))
            a, b = np.triu_indices(nx)
            rr.append(c0 + a)
            cc.append(c0 + b)
        self.hess_sp, self.hess_order = _sparsity(np.concatenate(rr), np.concatenate(cc), (self.nw, self.nw))
        self._triu = (iu, ju, np.triu_indices(nx))
        self._fi = fi
        dense = ca.Sparsity.dense
        x_sp, p_sp = dense(self.nw, 1), dense(0, 1)
        f_sp, g_sp = dense(1, 1), dense(self.ng, 1)
        jac_ins = [x_sp, p_sp, f_sp, g_sp]
        jac_outs = [dense(1, self.nw), ca.Sparsity(1, 0), self.jac_sp, ca.Sparsity(self.ng, 0)]
        self.jac_fg = _Callback("jac_ident_fg", jac_ins, jac_outs, self._jac_fg)
        self.fg = _Callback("ident_fg", [x_sp, p_sp], [f_sp, g_sp], self._fg, self.jac_fg)
        # what IPOPT calls once an iteration (without them CasADi would build them from jac_fg, a call of it
        # per colour of the Jacobian's sparsity)
        self.grad_f = _Callback("ident_grad_f", [x_sp, p_sp], [f_sp, dense(self.nw, 1)], self._grad_f)
        self.jac_g = _Callback("ident_jac_g", [x_sp, p_sp], [g_sp, self.jac_sp], self._jac_g)
        hess_in = [x_sp, p_sp, dense(1, 1), dense(self.ng, 1)]
        self.hess = _Callback("ident_hess_lag", hess_in, [self.hess_sp], self._hess)

    def _fg(self, w, _p):
        r, g = self.model.evaluate(w)
        return [0.5 * float(r @ r), g]

    def _grad_f(self, w, p):
        grad = self._jac_fg(w, p, None, None)[0]
        r, _ = self.model.evaluate(w)
        return [0.5 * float(r @ r), grad.ravel()]

    def _jac_g(self, w, p):
        _, g = self.model.evaluate(w)
        return [g, self._jac_fg(w, p, None, None)[2]]

    def _jac_fg(self, w, _p, _f, _g):
        r, _ = self.model.evaluate(w)
        ar_s, ar_u, ax_s, ax_u = self.model.blocks(w)
        n, m, nx = self.model.data.n, ar_s.shape[1], plant.N_STATES
        rb = r.reshape(n, m)
        gu = np.einsum("irk,ir->k", ar_u[:, :, self._fi], rb)
        gs = np.einsum("irk,ir->ik", ar_s, rb).ravel()
        vals = []
        for i in range(n - 1):
            vals += [ax_u[i][:, self._fi].ravel(), ax_s[i].ravel(), -np.ones(nx)]
        data = np.concatenate(vals)[self.jac_order] if vals else np.zeros(0)
        return [np.r_[gu, gs][None, :], ca.DM(1, 0), ca.DM(self.jac_sp, data), ca.DM(self.ng, 0)]

    def _hess(self, w, _p, lam_f, _lam_g):
        ar_s, ar_u, _, _ = self.model.blocks(w)
        au = ar_u[:, :, self._fi]
        iu, ju, (a, b) = self._triu
        huu = np.einsum("irk,irl->kl", au, au)
        hus = np.einsum("irk,irl->ikl", au, ar_s)
        hss = np.einsum("irk,irl->ikl", ar_s, ar_s)
        hss = hss + self.damping[None]
        vals = [huu[iu, ju]]
        for i in range(self.model.data.n):
            vals += [hus[i].ravel(), hss[i][a, b]]
        return [ca.DM(self.hess_sp, float(lam_f[0]) * np.concatenate(vals)[self.hess_order])]


# --------------------------------------------------------------------------- information and intervals
def _posterior(model: _Model, w: np.ndarray, free: np.ndarray, prior: float) -> tuple[np.ndarray, np.ndarray]:
    """The Gaussian posterior of the coordinates ``free`` (indices into :attr:`_Model.keys`) at ``w``, the
    others held at their values: ``(cov, sens)``, the covariance from the log's noise and ``d u_free /
    d u_other``, how the fit would move if a held estimate moved (for the consider covariance).

    The information is the Gauss-Newton ``J^T J`` of every residual over the coordinates and all the
    interval states, with the continuity constraints linearised (the bordered, KKT, system solved
    sparsely): the same as along one joined simulation, without propagating its sensitivities over the
    whole record, which grow without bound where the arm left alone is unstable.  ``prior`` is the
    information added to each free coordinate (0: flat; a tiny ridge keeps a direction the log does not
    inform finite, as wide as the range or wider).
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    ar_s, ar_u, ax_s, ax_u = model.blocks(w)
    n, mr, nx, nt = model.data.n, ar_s.shape[1], plant.N_STATES, model.nt
    other = np.array([i for i in range(nt) if i not in set(free.tolist())], dtype=int)
    nf = len(free)
    nv = nf + nx * n
    # J over (u_free, S) and over u_other
    rows_s = (np.arange(n)[:, None, None] * mr + np.arange(mr)[None, :, None]).repeat(nx, 2)
    cols_s = (nf + nx * np.arange(n)[:, None, None] + np.arange(nx)[None, None, :]).repeat(mr, 1)
    rows_u = (np.arange(n * mr)[:, None]).repeat(nf, 1)
    cols_u = np.arange(nf)[None, :].repeat(n * mr, 0)
    jv = sp.coo_matrix(
        (
            np.r_[ar_s.ravel(), ar_u[:, :, free].reshape(n * mr, nf).ravel()],
            (np.r_[rows_s.ravel(), rows_u.ravel()], np.r_[cols_s.ravel(), cols_u.ravel()]),
        ),
        shape=(n * mr, nv),
    ).tocsc()
    jc = ar_u[:, :, other].reshape(n * mr, len(other))
    # constraints: x_end_i(s_i, u) - s_{i+1} = 0
    ci, cj, cv = [], [], []
    for i in range(n - 1):
        r0 = nx * i
        rr = np.arange(r0, r0 + nx)
        ci += [np.repeat(rr, nx), np.repeat(rr, nf), rr]
        cj += [np.tile(nf + nx * i + np.arange(nx), nx), np.tile(np.arange(nf), nx), nf + nx * (i + 1) + np.arange(nx)]
        cv += [ax_s[i].ravel(), ax_u[i][:, free].ravel(), -np.ones(nx)]
    ng = nx * (n - 1)
    cmat = sp.coo_matrix((np.concatenate(cv), (np.concatenate(ci), np.concatenate(cj))), shape=(ng, nv)).tocsc()
    cc = np.concatenate([ax_u[i][:, other] for i in range(n - 1)]) if other.size else np.zeros((ng, 0))
    h = (jv.T @ jv).tocsc()
    ridge = 1e-12 * max(float(h.diagonal().max()), 1.0)
    h = h + sp.diags(np.r_[np.full(nf, prior + ridge), np.tile(model.state_prior, n)])
    kkt = sp.bmat([[h, cmat.T], [cmat, None]], format="csc")
    lu = spla.splu(kkt)
    e = np.zeros((nv + ng, nf))
    e[np.arange(nf), np.arange(nf)] = 1.0
    cov = lu.solve(e)[:nf]
    if other.size:
        rhs = -np.vstack([np.asarray(jv.T @ jc), cc])
        sens = lu.solve(rhs)[:nf]
    else:
        sens = np.zeros((nf, 0))
    return 0.5 * (cov + cov.T), sens


def correlation_time(x: np.ndarray, window: float = 5.0) -> float:
    """The integrated autocorrelation time ``1 + 2 sum_k rho_k`` of a series (in samples; 1 for independent
    values), with Sokal's automatic window: the sum stops at the first lag ``k >= window * tau(k)``.

    An encoder's rounding error is not independent from sample to sample: while a joint moves by less
    than a count per period, readings repeat and so do their errors.  The variance of a mean of ``N``
    such errors is ``tau / N`` of one, not ``1 / N``, so the intervals of a fit that weighs every reading
    as independent are ``sqrt(tau)`` too narrow; :func:`identify` widens them by it (the residuals'
    ``tau``, the largest of the logged channels).
    """
    x = np.asarray(x, dtype=float) - float(np.mean(x))
    n = len(x)
    if n < 2 or not np.any(x):
        return 1.0
    f = np.fft.rfft(x, n=2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n]
    rho = acf / acf[0]
    tau = 1.0
    for k in range(1, n):
        tau += 2.0 * rho[k]
        if k >= window * tau:
            break
    return max(tau, 1.0)


_PRIOR_INFO = 12.0  # 1 / variance of a uniform prior on [0, 1]: the prior's information in u


def _prepare(log: Log, man: Manipulator, settings: Identification | None):
    settings = settings if settings is not None else load_identification()
    data = _data(log, man, settings)
    return settings, data


def identifiable(log: Log, man: Manipulator, settings: Identification | None = None) -> Selection:
    """Which estimates ``log`` identifies, judged at ``man``'s values with every fittable estimate free.

    The information is taken along the log itself (each interval's state as :func:`identify` starts
    it: the angles read, their smoothed rate, the pressures measured or lagged from the set points), so
    no fit is needed: the choice of what to fit is made before fitting.
    """
    settings, data = _prepare(log, man, settings)
    ests = problem.fittable(man)
    base = np.array([e.value for e in ests])
    model = _Model(man, data, [], base)
    s0 = _initial_states(data, log, man, {})
    cov, _ = _posterior(model, s0.T.ravel(), np.arange(len(ests)), _PRIOR_INFO)
    shrink = np.sqrt(np.clip(np.diag(cov) * _PRIOR_INFO, 0.0, None))
    values = {e.key: float(v) for e, v in zip(ests, shrink, strict=True)}
    chosen = tuple(e.key for e in ests if values[e.key] <= settings.selection.max_shrinkage)
    return Selection(values, chosen, settings.selection.max_shrinkage)


def check_keys(man: Manipulator, keys: Sequence[str]) -> None:
    """Refuse, in one line, keys that are not fittable estimates of ``man`` (or repeat, or are none)."""
    _resolve_keys(man, list(keys))


def _at_model_values(log: Log, man: Manipulator, keys: Sequence[str], settings: Identification | None):
    """The settings, the model of ``keys`` over ``log`` and its point at ``man``'s values (the interval
    states from the log, as :func:`identify` starts them)."""
    settings, data = _prepare(log, man, settings)
    fitted = _resolve_keys(man, list(keys))
    model = _Model(man, data, fitted, np.array([e.value for e in problem.fittable(man)]))
    s0 = _initial_states(data, log, man, {})
    return settings, model, np.r_[[float(e.to_unit(e.value)) for e in fitted], s0.T.ravel()]


def information(log: Log, man: Manipulator, keys: Sequence[str], settings: Identification | None = None) -> float:
    """How much ``log`` informs the estimates ``keys`` at ``man``'s values, the others held: the
    log-determinant of their posterior information in the coordinates where their priors are uniform
    (the priors' included, so a direction the log leaves alone counts as the prior's), the states taken
    as :func:`identifiable` takes them.  Larger is better (D-optimal design)."""
    settings, model, w = _at_model_values(log, man, keys, settings)
    cov, _ = _posterior(model, w, model.fit_idx, _PRIOR_INFO)
    sign, logdet = np.linalg.slogdet(cov)
    return float(-logdet) if sign > 0 else -math.inf


def estimate_seconds(log: Log, man: Manipulator, keys: Sequence[str], settings: Identification | None = None) -> float:
    """The expected wall time of :func:`identify` (s): one evaluation of the intervals' Jacobians, timed
    here, times ``expected_iterations`` (each iteration evaluates them once, plus the line search's
    cheaper predictions)."""
    settings, model, w = _at_model_values(log, man, keys, settings)
    t0 = time.perf_counter()
    model.blocks(w)
    model.evaluate(w)
    return (time.perf_counter() - t0) * settings.fit.expected_iterations


def _resolve_keys(man: Manipulator, keys: Sequence[str]) -> list[problem.Estimate]:
    ests = {e.key: e for e in problem.fittable(man)}
    rows = {r["key"]: r for r in problem.estimates(man)}
    out = []
    for key in keys:
        if key not in ests:
            if key in rows:
                raise ValueError(f"parameter {key!r} cannot be fitted: {problem.parametric.FIXED[key]}")
            raise ValueError(
                f"parameter {key!r} is not an estimate of the plant with a range; choose from {', '.join(ests)}"
            )
        out.append(ests[key])
    if len(set(keys)) != len(keys):
        raise ValueError(f"parameters {list(keys)!r} repeat a key")
    if not out:
        raise ValueError("no parameter to fit: name at least one (--params) or use a log that identifies some")
    return out


def identify(
    log: Log,
    man: Manipulator,
    keys: Sequence[str] | None = None,
    start: dict[str, float] | None = None,
    settings: Identification | None = None,
    progress: Callable[[int, float], None] | None = None,
    iterations_log: Path | str | None = None,
) -> Fit:
    """Fit the estimates ``keys`` of ``man`` to ``log`` (maximum a posteriori, see the module's text).

    Parameters
    ----------
    log : the logged experiment (:func:`pbsm.identification.logs.read_log`).
    man : the model: its estimates' values are the start (unless ``start`` says otherwise) and the values
        of the estimates not fitted; their ranges and distributions are the priors.
    keys : the estimates to fit (dotted keys); default: those the log identifies (:func:`identifiable`).
    start : start values by key (each inside its range).
    settings : ``models/identification.toml`` by default.
    progress : called with IPOPT's iteration and objective after every iteration.
    iterations_log : where IPOPT writes its log of iterations (kept if the fit fails).

    Raises
    ------
    ValueError
        A key that is not a fittable estimate, a start outside its range.
    pbsm.identification.logs.LogError
        A log at another period, too short for two intervals, or with angles outside the model's range.
    FitError
        IPOPT failed or reached ``max_iterations``.
    """
    settings, data = _prepare(log, man, settings)
    if keys is None:
        keys = identifiable(log, man, settings).identified
        if not keys:
            raise ValueError(
                f"{log.source}: the log identifies none of the estimates (each stays wider than "
                f"{settings.selection.max_shrinkage:g} of its prior); excite the arm more or name --params"
            )
    fitted = _resolve_keys(man, list(keys))
    start = dict(start or {})
    for key, value in start.items():
        e = next((f for f in fitted if f.key == key), None)
        if e is None:
            raise ValueError(
                f"start value for {key!r}, which is not fitted; fitted: {', '.join(f.key for f in fitted)}"
            )
        if not e.lo <= value <= e.hi:
            raise ValueError(f"start value {value!r} of {key!r} is outside its range [{e.lo!r}, {e.hi!r}] {e.unit}")
    ests = problem.fittable(man)
    base = np.array([e.value for e in ests])
    model = _Model(man, data, fitted, base)
    u0 = np.array([float(e.to_unit(start.get(e.key, e.value))) for e in fitted])
    s0 = _initial_states(data, log, man, {e.key: float(e.from_unit(u)) for e, u in zip(fitted, u0, strict=True)})
    nlp = _Problem(model, settings.fit.state_damping)
    w0 = np.r_[u0, s0.T.ravel()]
    x = ca.MX.sym("w", nlp.nw)
    f, g = nlp.fg(x, ca.MX(0, 1))
    opts = {
        "grad_f": nlp.grad_f,
        "jac_g": nlp.jac_g,
        "hess_lag": nlp.hess,
        "print_time": False,
        "calc_lam_p": False,
        "ipopt.print_level": 0 if progress is None else 0,
        "ipopt.sb": "yes",
        "ipopt.max_iter": settings.fit.max_iterations,
        "ipopt.tol": settings.fit.tolerance,
    }
    tmp = None
    if iterations_log is None:
        tmp = tempfile.mkdtemp(prefix="pbsm-ipopt-")
        iterations_log = Path(tmp) / "ipopt.log"
    opts["ipopt.output_file"] = str(iterations_log)
    opts["ipopt.file_print_level"] = 5
    watch = _Progress(nlp.nw, nlp.ng, progress, settings)
    opts["iteration_callback"] = watch
    solver = ca.nlpsol("pbsm_identify", "ipopt", {"x": x, "f": f, "g": g}, opts)
    lbw = np.r_[np.zeros(len(fitted)), np.full(nlp.nw - len(fitted), -np.inf)]
    ubw = np.r_[np.ones(len(fitted)), np.full(nlp.nw - len(fitted), np.inf)]
    try:
        sol = solver(x0=w0, lbx=lbw, ubx=ubw, lbg=0.0, ubg=0.0)
        stats = solver.stats()
        if watch.settled:
            stats = {**stats, "success": True, "return_status": "Objective_Settled"}
        if not stats["success"]:
            raise FitError(
                f"IPOPT did not converge: {stats['return_status']} after {stats['iter_count']} iterations",
                Path(iterations_log) if tmp is None else None,
            )
        w = np.asarray(sol["x"]).ravel()
        return _result(model, w, fitted, u0, log, settings, stats)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)


class _Progress(ca.Callback):
    """IPOPT's iteration callback: reports each iteration to ``progress(iteration, objective)`` and ends
    the fit once it has settled (:class:`pbsm.params.IdentificationFit`'s ``objective_settle``): over the
    last ``settle_iterations`` iterations the objective fell by less than ``objective_settle`` and the
    intervals meet to ``continuity_tolerance``."""

    def __init__(self, nw: int, ng: int, progress: Callable[[int, float], None] | None, settings: Identification):
        ca.Callback.__init__(self)
        self._nw, self._ng, self._progress = nw, ng, progress
        self._fit = settings.fit
        self.history: list[float] = []
        self.settled = False
        self.construct("ident_progress", {})

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self._nw)
        if name in ("g", "lam_g"):
            return ca.Sparsity.dense(self._ng)
        return ca.Sparsity(0, 0)

    def eval(self, args):
        names = ca.nlpsol_out()
        f = float(args[names.index("f")])
        g = np.asarray(args[names.index("g")]).ravel()
        if self._progress is not None:
            self._progress(len(self.history), f)
        self.history.append(f)
        k = self._fit.settle_iterations
        if len(self.history) > k and g.size and float(np.abs(g).max()) <= self._fit.continuity_tolerance:
            if self.history[-k - 1] - f < self._fit.objective_settle:
                self.settled = True
                return [1]
        return [0]


def _result(model: _Model, w: np.ndarray, fitted, u0, log: Log, settings: Identification, stats) -> Fit:
    u, s = model.split(w)
    r, _ = model.evaluate(w)
    noise, sens = _posterior(model, w, model.fit_idx, 0.0)
    series = r.reshape(model.data.n * model.data.m, len(model.data.rows))
    tau = max(correlation_time(series[:, c]) for c in range(series.shape[1]))
    noise = noise * tau  # serially correlated readings hold fewer independent ones (see correlation_time)
    cov = noise + sens @ sens.T / _PRIOR_INFO  # the consider covariance: the held estimates' priors added
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    std_data = np.sqrt(np.clip(np.diag(noise), 0.0, None))
    from scipy.stats import norm

    z = float(norm.ppf(0.5 + settings.fit.interval_level / 2))
    intervals, data_only, values, starts = {}, {}, {}, {}

    def interval(e, uj, sj):
        lo, hi = np.clip(uj - z * sj, 0.0, 1.0), np.clip(uj + z * sj, 0.0, 1.0)
        return (float(e.from_unit(lo)), float(e.from_unit(hi)))

    for j, e in enumerate(fitted):
        intervals[e.key] = interval(e, u[j], std[j])
        data_only[e.key] = interval(e, u[j], std_data[j])
        values[e.key] = float(e.from_unit(u[j]))
        starts[e.key] = float(e.from_unit(u0[j]))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(std, std)
    corr = np.nan_to_num(corr)
    limit = settings.selection.correlation_limit
    pairs = tuple(
        (fitted[a].key, fitted[b].key, round(float(corr[a, b]), 4))
        for a in range(len(fitted))
        for b in range(a + 1, len(fitted))
        if abs(corr[a, b]) > limit
    )
    info = np.linalg.pinv(noise, hermitian=True)
    need = _PRIOR_INFO * (1.0 / settings.selection.max_shrinkage**2 - 1.0)
    rank = int(np.sum(np.linalg.eigvalsh(info) >= need))
    shrink = np.sqrt(np.clip(np.diag(np.linalg.inv(info + _PRIOR_INFO * np.eye(len(info)))) * _PRIOR_INFO, 0.0, None))
    q_rows = np.tile(np.isin(model.data.rows, [0, 1]), model.data.m)
    rq = r.reshape(model.data.n, -1)[:, q_rows].ravel() / math.sqrt(12.0)
    return Fit(
        keys=tuple(e.key for e in fitted),
        values=values,
        start=starts,
        units={e.key: e.unit for e in fitted},
        intervals=intervals,
        intervals_data=data_only,
        level=settings.fit.interval_level,
        correlation=corr,
        cannot_separate=pairs,
        rank=rank,
        shrinkage={e.key: float(v) for e, v in zip(fitted, shrink, strict=True)},
        residual_counts=float(np.sqrt(np.mean(rq**2))),
        correlation_time=float(tau),
        cost=float(0.5 * r @ r),
        iterations=int(stats["iter_count"]),
        status=str(stats["return_status"]),
        samples=model.data.n * model.data.m,
        log_source=str(log.source),
        log_sha256=log.sha256,
        states=s,
    )


def identified_toml(fit: Fit) -> str:
    """The fitted values as a partial manipulator file (provenance ``identified``): load it with
    ``--model`` (it changes only these values); each note names the log, the method, the interval and
    the residual."""
    head = [
        f"# Identified by pbsm identify from {fit.log_source} (sha256 {fit.log_sha256}).",
        f"# Maximum a posteriori (multiple shooting, IPOPT: {fit.status}, {fit.iterations} iterations) over "
        f"{fit.samples} samples; angle residual {fit.residual_counts:.3g} encoder counts RMS.",
        f"# {len(fit.keys)} estimates fitted, {fit.rank} independent combinations identified."
        + (
            " Not separated: "
            + "; ".join(f"{a} and {b} (correlation {c:+.2f})" for a, b, c in fit.cannot_separate)
            + "."
            if fit.cannot_separate
            else ""
        ),
        "# Load it with --model (it changes only the values below).",
    ]
    tables: dict[str, list[str]] = {}
    for key in fit.keys:
        table, name = key.rsplit(".", 1)
        lo, hi = fit.intervals[key]
        dlo, dhi = fit.intervals_data[key]
        note = (
            f"pbsm identify: MAP from {Path(fit.log_source).name} (sha256 {fit.log_sha256[:12]}), multiple shooting "
            f"and IPOPT; {fit.level:.0%} interval [{dlo:.6g}, {dhi:.6g}] from the log alone, [{lo:.6g}, {hi:.6g}] "
            f"with the held estimates' ranges; start {fit.start[key]:.6g}; angle residual "
            f"{fit.residual_counts:.3g} counts RMS"
        )
        leaf = (
            f'value = {fit.values[key]!r}, unit = {_json(fit.units[key])}, source = "identified", note = {_json(note)}'
        )
        tables.setdefault(table, []).append(f"{name} = {{ {leaf} }}")
    body = []
    for table, lines in tables.items():
        body += ["", f"[{table}]", *lines]
    return "\n".join(head + body) + "\n"


def _json(text: str) -> str:
    import json

    return json.dumps(text)
