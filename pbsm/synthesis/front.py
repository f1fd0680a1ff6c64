"""The trade-off of tracking against safe recovery: for each bound of the recovery speed, the best
tracking a controller reaches under every other constraint (the epsilon-constraint method), and where
the start's (Table I's) gains lie beside it.

Recovery is measured as the worst peak tip speed after a large error (the step, the switch, the
releases of a push, the restart) in units of the ideal sliding-mode recovery's ``e0 / lambda_0``
(:mod:`pbsm.synthesis.evaluation`): 1 is the recovery the paper's PBSMC is designed for, a PID's
violent response several times it.  Each point of the front is one tuning (:func:`pbsm.synthesis.tune.tune`)
with that bound and the same objective, ensemble, seed and budget; together they are the lowest
objective found for each bound, so the curve falls as the bound is relaxed (where it does not, the
budget was too small to find the better point and the curve says so).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from pbsm.control.controllers import Controller
from pbsm.params import Tuning
from pbsm.scenarios.ensembles import Budget
from pbsm.synthesis import evaluation, tune
from pbsm.synthesis.space import SearchSpace

__all__ = ["pareto_front", "nondominated"]


def nondominated(points: Sequence[dict]) -> list[int]:
    """Indices of the points (``{"recovery_speed_ratio", "objective"}``, both to be small) that no other
    point beats in both (ties kept), in order of their recovery ratio."""
    keep = []
    for i, p in enumerate(points):
        if not any(
            q["recovery_speed_ratio"] <= p["recovery_speed_ratio"]
            and q["objective"] <= p["objective"]
            and (q["recovery_speed_ratio"], q["objective"]) != (p["recovery_speed_ratio"], p["objective"])
            for q in points
        ):
            keep.append(i)
    return sorted(keep, key=lambda i: points[i]["recovery_speed_ratio"])


def _point(record: dict, params: dict, factor: float | None) -> dict:
    return {
        "speed_factor": factor,
        "feasible": bool(record["feasible"]),
        "violation": record["violation"],
        "objective": record["objective"],
        "recovery_speed_ratio": record["values"].get("recovery_speed_ratio"),
        "params": dict(params),
        "constraints": record["constraints"],
    }


def pareto_front(
    controller: Controller,
    space: SearchSpace,
    ens: evaluation.Ensemble,
    tun: Tuning,
    factors: Sequence[float],
    budget: int,
    seed: int,
    threads: int = 2,
    client=None,
    progress: Callable | None = None,
) -> dict:
    """The front of ``controller`` on ``ens``: one tuning per bound ``factor`` of the recovery speed
    (in units of ``e0 / lambda_0``), each with ``budget`` candidates and ``seed``.

    Returns ``{"controller", "factors", "points", "front", "start"}``: ``points`` the best of each
    tuning (:func:`_point` fields: ``feasible``, ``objective`` in mm, ``recovery_speed_ratio``,
    ``params``), ``front`` the indices of the feasible ones that no other feasible one beats
    (:func:`nondominated`), ``start`` the start's gains (Table I for the paper's controllers) measured
    the same way (with the default bound: its constraints say which it breaks).  ``progress(k)`` after
    each tuning.
    """
    if not factors:
        raise ValueError("a front needs at least one bound of the recovery speed")
    points = []
    for k, factor in enumerate(factors):
        r = tune.tune(controller, space, ens, tun, budget, seed, threads=threads, client=client, speed_factor=factor)
        if r.best:
            points.append(_point(r.best["record"], r.best["params"], float(factor)))
        if progress is not None:
            progress(k + 1)
    start = dict(zip(space.names, space.start, strict=True))
    (rec,) = evaluation.evaluate(ens, tun, controller, space, [start], Budget(threads=threads), client)
    feasible = [i for i, p in enumerate(points) if p["feasible"]]
    front = [feasible[j] for j in nondominated([points[i] for i in feasible])]
    return {
        "controller": controller.name,
        "factors": [float(f) for f in factors],
        "points": points,
        "front": front,
        "start": _point(rec, start, None),
    }
