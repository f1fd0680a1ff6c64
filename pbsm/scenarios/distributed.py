"""The model-error sweep's batches as tasks on ``dask.distributed``.

:func:`cluster` opens a client: a :class:`distributed.LocalCluster` of worker processes on this
machine, or an existing cluster's scheduler by address.  :func:`map_batches` sends each
experiment's shared inputs (parameter sets, controller, reference, gains) to every worker once
(``scatter(..., broadcast=True)``), then submits one task per batch of runs, never one per run; a
worker keeps the shared inputs in memory and its compiled loop in :mod:`pbsm.scenarios.simulate`'s
module-level cache, itself loaded from the content-hashed build cache of :mod:`pbsm.compile`, so
that a worker builds or loads the batched function once per experiment however many batches it
runs.  The tasks compute exactly what the local loop computes, so the results are identical run by
run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
from collections.abc import Callable, Iterator, Sequence

import numpy as np

from pbsm.scenarios import sweep

__all__ = [
    "CONNECT_TIMEOUT_S",
    "SweepInputs",
    "ExperimentInputs",
    "Completed",
    "check_address",
    "cluster",
    "map_batches",
]

CONNECT_TIMEOUT_S = 3.0
"""How long :func:`cluster` waits for a scheduler before it gives up (s)."""
_SCHEMES = ("tcp", "tls", "inproc", "ws", "wss", "ucx")


@dataclasses.dataclass(frozen=True, eq=False)
class SweepInputs:
    """What every batch of a sweep shares: sent to each worker once, so that all its tasks hold the same
    objects and hit the same entry of the compiled-loop cache."""

    man: object
    ctl: object
    spec: object
    gains: object
    threads: int
    model_man: object = None


@dataclasses.dataclass(frozen=True, eq=False)
class ExperimentInputs:
    """What the batches of one sweep experiment share: its reference, circle period (None for the
    step) and the samples its error is measured over."""

    ref: object
    period: float | None
    after: np.ndarray


def _run_batch(common: SweepInputs, experiment: ExperimentInputs, mus: np.ndarray) -> dict:
    """One task: the metrics of the runs of the batch ``mus`` (runs on a worker)."""
    c, e = common, experiment
    return sweep._batch_metrics(c.man, c.ctl, c.spec, e.ref, c.gains, mus, c.threads, e.period, e.after, c.model_man)


class Completed:
    """``futures`` as they complete, each task's error raised at once; with a length, so that a
    progress bar (``tqdm``) can wrap it."""

    def __init__(self, futures):
        self.futures = futures

    def __len__(self):
        return len(self.futures)

    def __iter__(self):
        import distributed

        for done in distributed.as_completed(self.futures):
            done.result()
            yield done


def check_address(address: str) -> str:
    """``address`` if it is a scheduler address ``[scheme://]host:port``, else ValueError naming it."""
    from distributed.comm.addressing import parse_address, parse_host_port

    text = str(address).strip()
    try:
        scheme, location = parse_address(text, strict=False)
        host, port = parse_host_port(location)
    except ValueError as err:
        raise ValueError(f"scheduler address {address!r} is not allowed: {err}; give [tcp://]HOST:PORT") from None
    if scheme not in _SCHEMES or not host or not (isinstance(port, int) and 1 <= port <= 65535):
        raise ValueError(
            f"scheduler address {address!r} is not allowed; give SCHEME://HOST:PORT with SCHEME one of "
            f"{', '.join(_SCHEMES)} and PORT in 1..65535"
        )
    return text


@contextlib.contextmanager
def cluster(
    scheduler: str | None = None, workers: int | None = None, timeout: float = CONNECT_TIMEOUT_S
) -> Iterator[object]:
    """A ``distributed.Client``: on the scheduler at ``scheduler``, or on a new local cluster.

    Parameters
    ----------
    scheduler : address of a running scheduler (``tcp://host:8786``); None starts a
        :class:`distributed.LocalCluster` of ``workers`` processes, one thread each.
    workers : worker processes of the local cluster (default: this machine's cores); not allowed
        with ``scheduler``.
    timeout : seconds to wait for the scheduler before a ValueError says it is unreachable.
    """
    import distributed

    if scheduler is not None and workers is not None:
        raise ValueError(f"workers {workers!r} is not allowed with a scheduler address; it sizes a local cluster")
    if workers is not None and not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise ValueError(f"workers {workers!r} is not allowed; it must be a positive integer")
    if not timeout > 0:
        raise ValueError(f"timeout {timeout!r} is not allowed; it must be positive (s)")
    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # a refused connection is reported once, below, not logged per retry
    try:
        with contextlib.ExitStack() as stack:
            if scheduler is None:
                local = stack.enter_context(
                    distributed.LocalCluster(
                        n_workers=workers if workers is not None else os.cpu_count() or 1,
                        threads_per_worker=1,
                        processes=True,
                        host="127.0.0.1",
                        dashboard_address=None,
                        # no dashboard; the scheduler's own HTTP endpoint on a free loopback port
                        scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                        silence_logs=logging.CRITICAL,
                    )
                )
                client = stack.enter_context(distributed.Client(local, timeout=timeout))
            else:
                address = check_address(scheduler)
                try:
                    client = stack.enter_context(distributed.Client(address, timeout=timeout))
                except OSError as err:  # TimeoutError and refused connections
                    raise ValueError(
                        f"scheduler {address!r} is not reachable within {timeout:g} s ({type(err).__name__})"
                    ) from None
            quiet.setLevel(level)
            yield client
    finally:
        quiet.setLevel(level)


def map_batches(
    client,
    common: SweepInputs,
    experiments: Sequence[ExperimentInputs],
    jobs: Sequence[tuple[int, np.ndarray]],
    progress: Callable[[int], None] | None = None,
) -> list[dict]:
    """The metrics of each job ``(experiment index, mus)``, in the order given, as tasks on ``client``.

    ``common`` and ``experiments`` go to every worker once; each job is one task of a whole batch.
    ``progress``, if given, is called with the batch's number of runs as each task finishes.
    """
    shared = client.scatter(common, broadcast=True)
    per_experiment = [client.scatter(e, broadcast=True) for e in experiments]
    futures = [client.submit(_run_batch, shared, per_experiment[i], mus, pure=False) for i, mus in jobs]
    runs_of = {f.key: mus.shape[1] for f, (_, mus) in zip(futures, jobs, strict=True)}
    for done in Completed(futures):
        if progress is not None:
            progress(runs_of[done.key])
    return client.gather(futures)
