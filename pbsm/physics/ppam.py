"""PPAM force and volume: the ideal pleated membrane by quadrature, and its smooth fit.

The pleated pneumatic artificial muscle (Daerden & Lefeber) pulls with ``F = p l0^2 f_t(eps, l0/R)``
and holds ``V = l0^3 f_v(eps, l0/R)``, with ``l0`` the membrane (fibre) length, ``R`` the radius of
the end fittings and ``eps = 1 - L/l0`` the contraction.  The membrane is axisymmetric, thin, has
inextensible meridional fibres and carries **no hoop stress** (the pleats unfold instead).  Then

* meridional equilibrium gives ``n r = C`` (``n`` the tension per unit circumference),
* normal equilibrium ``n kappa = p`` integrates to ``cos(phi) = 1 - (Rm^2 - r^2)/b`` with
  ``b = 2 C / p``, ``phi`` the slope of the meridian and ``Rm`` the equator radius,
* a cut at the equator gives ``F = p pi (b - Rm^2)``.

In units of ``R``, write ``b = k Rm^2`` (``k > 1`` for a pulling muscle) and let ``theta_R`` be the
value of ``asin(sqrt(k) w)`` at the fitting, where ``w^2 = (Rm^2 - r^2)/b``.  Then ``Rm =
1/cos(theta_R)`` and every meridian integral becomes smooth on ``[0, theta_R]``:

* half fibre length ``s = sqrt(k)/cos(theta_R) int dt / g``,
* half length ``L/2 = sqrt(k)/cos(theta_R) int (1 - sin^2 t / k) dt / g``,
* half volume ``V/2 = pi sqrt(k)/cos^3(theta_R) int cos^2 t (1 - sin^2 t / k) dt / g``,

with ``g = sqrt(2 - sin^2 t / k)``.  The fibre length ``2 s = l0/R`` fixes ``theta_R`` for each
``k``; ``k -> 1`` is the maximum contraction (zero force), ``k -> inf`` the straight cylinder.
Gauss-Legendre quadrature of these smooth integrands is exact to rounding.

The symbolic plant uses the smooth fit ``f_t ~ c_h / sqrt(eps) + c0 + c1 eps + c2 eps^2 + c3 eps^3``
and its integral for ``f_v`` (so ``d f_v / d eps = f_t`` holds exactly, as virtual work demands of
the ideal membrane, and the muscle is conservative).  A fit is computed once per machine and kept in
the build cache (:func:`fit`).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import sys
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from pbsm import atomic, compile

__all__ = [
    "membrane_state",
    "force_function",
    "volume_function",
    "max_contraction",
    "PPAMFit",
    "fit",
    "force_fit",
    "volume_fit",
]

# Gauss-Legendre rule for the smooth meridian integrals (48 nodes: exact to rounding here).
_NODES, _WEIGHTS = np.polynomial.legendre.leggauss(48)
# Fit window and quality: relative error of f_t and f_v checked on this window.
FIT_WINDOW = (0.02, 0.38)
# Digits kept of each fit coefficient, so the generated code does not depend on rounding noise.
_FIT_DIGITS = 12


def _brentq(f, a: float, b: float, **options) -> float:
    """SciPy's ``brentq``, imported on first use: ``scipy.optimize`` takes longer to import than the rest
    of a run's start-up, and only the membrane's quadrature (the fit, the exact functions) needs it."""
    from scipy.optimize import brentq

    return brentq(f, a, b, **options)


def _integrals(k: float, theta_r: float) -> tuple[float, float, float]:
    """Half fibre length, half length and half volume, all in units of R (R^3)."""
    t = 0.5 * theta_r * (_NODES + 1.0)
    w = 0.5 * theta_r * _WEIGHTS
    s2 = np.sin(t) ** 2 / k
    g = np.sqrt(2.0 - s2)
    c = math.sqrt(k) / math.cos(theta_r)
    half_s = c * np.dot(w, 1.0 / g)
    half_len = c * np.dot(w, (1.0 - s2) / g)
    half_vol = math.pi * c / math.cos(theta_r) ** 2 * np.dot(w, np.cos(t) ** 2 * (1.0 - s2) / g)
    return float(half_s), float(half_len), float(half_vol)


def _check_ratio(l0_over_R: float) -> None:
    if not (math.isfinite(l0_over_R) and l0_over_R > 1.0):
        raise ValueError(f"l0_over_R = {l0_over_R!r} is not allowed; it must be a finite number above 1")


def membrane_state(k: float, l0_over_R: float) -> tuple[float, float, float]:
    """Contraction, ``f_t`` and ``f_v`` of the ideal membrane with shape parameter ``k >= 1``.

    Parameters
    ----------
    k : float
        ``b / Rm^2``: 1 at maximum contraction (no force), large for a nearly straight membrane.
    l0_over_R : float
        Fibre length over end-fitting radius.

    Returns
    -------
    eps, f_t, f_v : float
        Contraction ``1 - L/l0``, ``F / (p l0^2)`` and ``V / l0^3``.
    """
    _check_ratio(l0_over_R)
    if not (math.isfinite(k) and k >= 1.0):
        raise ValueError(f"k = {k!r} is not allowed; it must be a finite number >= 1")
    half = 0.5 * l0_over_R
    theta_r = _brentq(lambda th: _integrals(k, th)[0] - half, 1e-14, 0.5 * math.pi - 1e-12, xtol=1e-15, rtol=1e-15)
    half_s, half_len, half_vol = _integrals(k, theta_r)
    eps = 1.0 - half_len / half_s
    f_t = math.pi * (k - 1.0) / math.cos(theta_r) ** 2 / l0_over_R**2
    f_v = 2.0 * half_vol / l0_over_R**3
    return eps, f_t, f_v


@functools.lru_cache(maxsize=64)
def max_contraction(l0_over_R: float) -> float:
    """The contraction at which the ideal PPAM's force vanishes (exact, by quadrature)."""
    return membrane_state(1.0, l0_over_R)[0]


def _k_of_eps(eps: float, l0_over_R: float) -> float:
    eps_max = max_contraction(l0_over_R)
    if not (math.isfinite(eps) and 0.0 < eps <= eps_max):
        raise ValueError(
            f"eps = {eps!r} is not allowed; the contraction must lie in (0, {eps_max:.4f}] for l0/R = {l0_over_R}"
        )
    if eps == eps_max:
        return 1.0
    # eps decreases monotonically in k; search in u = log(k - 1)
    u = _brentq(lambda u: membrane_state(1.0 + math.exp(u), l0_over_R)[0] - eps, -40.0, 40.0, xtol=1e-13)
    return 1.0 + math.exp(u)


def _exact(index: int, eps, l0_over_R: float) -> np.ndarray | float:
    _check_ratio(l0_over_R)
    arr = np.asarray(eps, dtype=float)
    out = np.array([membrane_state(_k_of_eps(float(e), l0_over_R), l0_over_R)[index] for e in arr.ravel()])
    out = out.reshape(arr.shape)
    return float(out) if out.ndim == 0 else out


def force_function(eps, l0_over_R: float):
    """Exact ``f_t(eps, l0/R) = F / (p l0^2)`` of the ideal PPAM (scalar or array ``eps``)."""
    return _exact(1, eps, l0_over_R)


def volume_function(eps, l0_over_R: float):
    """Exact ``f_v(eps, l0/R) = V / l0^3`` of the ideal PPAM (scalar or array ``eps``)."""
    return _exact(2, eps, l0_over_R)


@dataclass(frozen=True)
class PPAMFit:
    """Smooth closed-form ``f_t`` and ``f_v`` for one ``l0/R``, with their measured errors.

    ``f_t = c_h / sqrt(eps) + c0 + c1 eps + c2 eps^2 + c3 eps^3`` and
    ``f_v = v0 + 2 c_h sqrt(eps) + c0 eps + c1 eps^2/2 + c2 eps^3/3 + c3 eps^4/4``.
    """

    l0_over_R: float
    c_h: float
    c: tuple[float, float, float, float]
    v0: float
    window: tuple[float, float]
    max_rel_error_force: float
    max_rel_error_volume: float


def _round(x: float) -> float:
    return float(f"{x:.{_FIT_DIGITS}g}")


@functools.lru_cache(maxsize=16)
def fit(l0_over_R: float) -> PPAMFit:
    """Least-squares fit of the exact ``f_t`` (relative error) over :data:`FIT_WINDOW`.

    The coefficients are rounded to 12 significant digits so that generated code is stable.

    The fit (500 states of the membrane, each found by a root search of SciPy's, and SciPy's import:
    together most of a run's start-up) is computed once and kept in the build cache
    (``ppam/`` of :func:`pbsm.compile.cache_dir`; not with an empty ``PBSM_CACHE_DIR``), keyed by
    everything that determines it: ``l0_over_R`` to the bit, the source of this module, the versions of
    Python, NumPy and SciPy, and the machine's architecture.  A stored fit is used only if its key is
    the one asked for and it is a small regular file holding a whole fit; anything else is computed
    again and replaced.  A cache that cannot be written is not used.
    """
    _check_ratio(l0_over_R)
    where = _fit_location(l0_over_R)
    stored = None if where is None else _read_fit(*where, l0_over_R)
    if stored is not None:
        return stored
    pf = _computed_fit(l0_over_R)
    if where is not None:
        _write_fit(*where, pf)
    return pf


_FIT_FILE_MAX_BYTES = 4096  # a stored fit is about 500 bytes
_SOURCE = Path(__file__)


@functools.cache
def _code() -> dict | None:
    """What, besides ``l0_over_R``, a fit is a function of: this module's source and what runs it
    (``None`` if the source or a version cannot be read: then no fit is stored)."""
    try:
        source = hashlib.sha256(_SOURCE.read_bytes()).hexdigest()
        versions = {name: importlib.metadata.version(name) for name in ("numpy", "scipy")}
    except (OSError, importlib.metadata.PackageNotFoundError):
        return None
    return {"source": source, "python": sys.version, "machine": platform.machine(), "versions": versions}


def _fit_location(l0_over_R: float) -> tuple[Path, str] | None:
    """Where the fit of ``l0_over_R`` is kept and its whole key, or ``None`` if it is not kept."""
    code, raw = _code(), os.environ.get("PBSM_CACHE_DIR")
    if code is None or (raw is not None and not raw.strip()):
        return None
    key = json.dumps({"l0_over_R": float(l0_over_R).hex(), **code}, sort_keys=True)
    return compile.cache_dir() / "ppam" / f"fit-{hashlib.sha256(key.encode()).hexdigest()[:32]}.json", key


def _read_fit(path: Path, key: str, l0_over_R: float) -> PPAMFit | None:
    """The fit stored at ``path`` under ``key``, or ``None`` if there is none or it is not a whole one."""
    raw = atomic.read_small_file(path, _FIT_FILE_MAX_BYTES)
    try:
        doc = json.loads(raw) if raw is not None else None
    except (ValueError, RecursionError):  # not JSON, or nested deeper than the parser goes
        return None
    if not (isinstance(doc, dict) and doc.get("key") == key and isinstance(doc.get("fit"), dict)):
        return None
    values = doc["fit"]
    numbers = ("c_h", "v0", "max_rel_error_force", "max_rel_error_volume")
    c = values.get("c")
    if set(values) != {*numbers, "c"} or not (isinstance(c, list) and len(c) == 4):
        return None
    if not all(type(v) is float and math.isfinite(v) for v in [*c, *(values[k] for k in numbers)]):
        return None
    return PPAMFit(l0_over_R=l0_over_R, window=FIT_WINDOW, **{k: values[k] for k in numbers}, c=tuple(c))


def _write_fit(path: Path, key: str, pf: PPAMFit) -> None:
    values = {k: v for k, v in dataclasses.asdict(pf).items() if k not in ("l0_over_R", "window")}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic.remove_orphans(path.parent)  # of writers that were killed
        atomic.write_file(path, json.dumps({"key": key, "fit": values}), force=True, through_links=False)
    except OSError:
        pass


def _computed_fit(l0_over_R: float) -> PPAMFit:
    """:func:`fit`, computed."""
    lo, hi = FIT_WINDOW
    # sample densely in k, keep the points inside the window
    ks = 1.0 + np.logspace(-4.0, 4.0, 500)
    rows = np.array([membrane_state(float(k), l0_over_R) for k in ks])
    rows = rows[(rows[:, 0] >= lo) & (rows[:, 0] <= hi)]
    eps, f_t, f_v = rows.T
    basis = np.column_stack([eps**-0.5, np.ones_like(eps), eps, eps**2, eps**3])
    coef, *_ = np.linalg.lstsq(basis / f_t[:, None], np.ones_like(f_t), rcond=None)
    c_h, c0, c1, c2, c3 = (_round(v) for v in coef)
    vbasis = 2 * c_h * np.sqrt(eps) + c0 * eps + c1 * eps**2 / 2 + c2 * eps**3 / 3 + c3 * eps**4 / 4
    v0 = _round(float(np.mean(f_v - vbasis)))
    ft_fit = basis @ np.array([c_h, c0, c1, c2, c3])
    fv_fit = v0 + vbasis
    return PPAMFit(
        l0_over_R=l0_over_R,
        c_h=c_h,
        c=(c0, c1, c2, c3),
        v0=v0,
        window=FIT_WINDOW,
        max_rel_error_force=float(np.max(np.abs(ft_fit / f_t - 1.0))),
        max_rel_error_volume=float(np.max(np.abs(fv_fit / f_v - 1.0))),
    )


def force_fit(eps, pf: PPAMFit):
    """The fitted ``f_t(eps)``; ``eps`` may be a CasADi expression or a NumPy array."""
    c0, c1, c2, c3 = pf.c
    return pf.c_h / _sqrt(eps) + c0 + eps * (c1 + eps * (c2 + eps * c3))


def volume_fit(eps, pf: PPAMFit):
    """The fitted ``f_v(eps)``, the integral of :func:`force_fit` (``d f_v / d eps = f_t``)."""
    c0, c1, c2, c3 = pf.c
    return pf.v0 + 2.0 * pf.c_h * _sqrt(eps) + eps * (c0 + eps * (c1 / 2 + eps * (c2 / 3 + eps * (c3 / 4))))


def _sqrt(x):
    return ca.sqrt(x) if isinstance(x, (ca.SX, ca.MX, ca.DM)) else np.sqrt(x)
