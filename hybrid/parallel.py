"""Solve many hybrid problems on a Dask cluster: the variants of a study, the feeders of a
network.

Local processes by default (one thread each: Ipopt and MUMPS are single-threaded here), or an
existing scheduler by address. Workers need no files: they receive the built problem and
return the verified result (:func:`hybrid.solve.solve_hybrid`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem
from hybrid.results import HybridResult
from hybrid.solve import solve_hybrid


def solve_one(problem: HybridProblem, options: HybridOptions) -> HybridResult:
    """What a worker runs (module-level so that Dask can pickle it)."""

    return solve_hybrid(problem, options)


def solve_all(jobs: Sequence[tuple[HybridProblem, HybridOptions]], scheduler: str | None = None,
              n_workers: int | None = None,
              on_done: Callable[[int, HybridResult], None] | None = None,
              key: str = "problem") -> list[HybridResult]:
    """Solve every ``(problem, options)`` of ``jobs`` on a Dask cluster; results in input order.

    ``scheduler``: address of an existing Dask scheduler (``tcp://host:8786``); ``None`` starts a
    local cluster of ``n_workers`` processes (default: the number of cores, at most the number of
    jobs). ``on_done(index, result)`` is called as each job finishes (in completion order);
    ``key`` names the Dask tasks (``<key>-<index>``). When the loop is left early (an exception
    from a job or ``on_done``, or ``KeyboardInterrupt``), the pending jobs are cancelled and a
    local cluster is shut down before the exception propagates.
    """
    # lazy: dask is loaded only for parallel runs
    from dask.distributed import Client, LocalCluster, as_completed

    if not jobs:
        return []
    cluster = client = None
    futures: dict = {}
    try:
        if scheduler is None:
            workers = n_workers or max(1, min(os.cpu_count() or 1, len(jobs)))
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                   dashboard_address=":0")
            client = Client(cluster)
        else:
            client = Client(scheduler)
        for index, (problem, options) in enumerate(jobs):
            future = client.submit(solve_one, problem, options, key=f"{key}-{index}",
                                   pure=False)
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
