"""Run one function over many jobs on a Dask cluster: the variants of a study, the feeders of a
network (:func:`hybrid.solve.solve_all` runs :func:`hybrid.solve.solve_hybrid` here).

Local processes by default (one thread each: Ipopt and MUMPS are single-threaded here), or an
existing scheduler by address. Workers need no files: they receive the built problem and
return the verified result.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any


def run_all(function: Callable[..., Any], jobs: Sequence[tuple], scheduler: str | None = None,
            n_workers: int | None = None, on_done: Callable[[int, Any], None] | None = None,
            key: str = "problem") -> list:
    """``function(*job)`` for every ``job`` of ``jobs`` on a Dask cluster; results in input
    order. ``function`` must be defined at module level (Dask pickles it by name).

    ``scheduler``: address of an existing Dask scheduler (``tcp://host:8786``); ``None`` starts a
    local cluster of ``n_workers`` processes (default: the number of cores, at most the number of
    jobs). ``on_done(index, result)`` is called as each job finishes (in completion order);
    ``key`` names the Dask tasks (``<key>-<index>``). When the loop is left early (an exception
    from a job or ``on_done``, or ``KeyboardInterrupt``), the pending jobs are cancelled and a
    local cluster is shut down before the exception propagates.
    """
    # lazy: dask is loaded only for parallel runs
    from dask.distributed import as_completed

    if not jobs:
        return []
    cluster = client = None
    futures: dict = {}
    try:
        client, cluster = _client(scheduler, n_workers, len(jobs))
        for index, job in enumerate(jobs):
            future = client.submit(function, *job, key=f"{key}-{index}", pure=False)
            futures[future] = index
        results: list = [None] * len(jobs)
        for future in as_completed(futures):
            index = futures[future]
            results[index] = future.result()
            if on_done is not None:
                on_done(index, results[index])
    except BaseException:
        # Ctrl-C, SIGTERM or a failure: no pending job is left running on the cluster.
        if client is not None and futures:
            client.cancel(list(futures), force=True)
        raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return results


def _client(scheduler: str | None, n_workers: int | None, n_jobs: int) -> tuple[Any, Any]:
    """A Dask client of the scheduler at ``scheduler``, or of a new local cluster of
    ``n_workers`` single-threaded processes (default: the cores, at most ``n_jobs``), and that
    cluster (``None`` for a scheduler's)."""
    # lazy: dask is loaded only for parallel runs
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        return Client(scheduler), None
    workers = n_workers or max(1, min(os.cpu_count() or 1, n_jobs))
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                           dashboard_address=":0")
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


@contextmanager
def cluster_map(scheduler: str | None = None, n_workers: int | None = None,
                n_jobs: int = 1) -> Iterator[Callable[[Callable, Sequence[tuple]], list]]:
    """A ``mapper(function, jobs) -> [function(*job) for job in jobs]`` (input order) that runs
    the jobs on one Dask cluster for as long as the ``with`` block lasts: the scheduler at
    ``scheduler``, or a local cluster of ``n_workers`` processes (default: the cores, at most
    ``n_jobs``), shut down on leaving. The coupled feeders' solves of every top iteration go
    through it (:func:`hybrid.solve.solve_network`). ``function`` must be defined at module
    level."""
    client, cluster = _client(scheduler, n_workers, n_jobs)

    def mapper(function: Callable, jobs: Sequence[tuple]) -> list:
        futures = [client.submit(function, *job, pure=False) for job in jobs]
        try:
            return client.gather(futures)
        except BaseException:
            client.cancel(futures, force=True)
            raise

    try:
        yield mapper
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
