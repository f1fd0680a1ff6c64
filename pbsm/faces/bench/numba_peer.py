"""The closed loop in Numba: the scalar model under ``@njit``, the whole run in one call, ``prange``
over the runs of a batch.  Needs the ``bench`` extra (``pip install -e '.[bench]'``)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numba
import numpy as np

from pbsm.faces.bench.numpy_model import NumpyModel, scalar_constants
from pbsm.faces.bench.scalar_model import make_functions


@numba.njit
def _where(cond, a, b):
    return a if cond else b


OPS = SimpleNamespace(
    sqrt=math.sqrt,
    sin=math.sin,
    cos=math.cos,
    hypot=math.hypot,
    floor=np.floor,
    fabs=abs,
    fmin=min,
    fmax=max,
    copysign=math.copysign,
    where=_where,
)


def build(nm: NumpyModel) -> SimpleNamespace:
    """``run(x0, c0, refs, hand, gains, mu) -> tips (n, 2)`` and ``run_batch(..., mus) -> (tips (B, n, 2),
    final states (B, 12))``, compiled on their first call (``refs`` is ``(n, 8)``, ``hand`` ``(n, 4)``)."""
    f = make_functions(scalar_constants(nm), OPS, numba.njit)
    tip, controller, plant_step = f.tip, f.controller, f.plant_step

    @numba.njit
    def loop(x0, c0, refs, hand, gains, mu, tips):
        x = (x0[0], x0[1], x0[2], x0[3], x0[4], x0[5], x0[6], x0[7], x0[8], x0[9], x0[10], x0[11])
        c = (c0[0], c0[1], c0[2], c0[3], c0[4], c0[5], c0[6], c0[7], c0[8], c0[9])
        for k in range(tips.shape[0]):
            r = tip(x)
            tips[k, 0], tips[k, 1] = r[0], r[1]
            c, p_ref = controller(c, x, refs[k], gains, mu)
            x = plant_step(x, p_ref, hand[k])
        return x

    @numba.njit
    def run(x0, c0, refs, hand, gains, mu):
        tips = np.empty((refs.shape[0], 2))
        loop(x0, c0, refs, hand, gains, mu, tips)
        return tips

    @numba.njit(parallel=True)
    def run_batch(x0, c0, refs, hand, gains, mus):
        runs = mus.shape[1]
        tips = np.empty((runs, refs.shape[0], 2))
        final = np.empty((runs, 12))
        for b in numba.prange(runs):
            mu = np.ascontiguousarray(mus[:, b])
            x = loop(x0, c0, refs, hand, gains, mu, tips[b])
            for i in range(12):
                final[b, i] = x[i]
        return tips, final

    return SimpleNamespace(run=run, run_batch=run_batch)


def set_threads(threads: int) -> None:
    """The number of threads ``prange`` spreads the batch over."""
    numba.set_num_threads(threads)
