"""One batched DP evaluation (:meth:`hybrid.decomposed.chains.ChainBatch.respond`) against the
number of ensembles.

The chain is the bench's: the air-conditioner ensemble of :func:`hybrid.instances.
standard_problem` on :func:`hybrid.bench.scale.synthetic_feeder` (1,000 buses, 999 ensembles of
one 8-state, 16-edge chain, scalar welfare weights: the linearly solvable kernel), its members
repeated to ``E`` ensembles, 96 steps, seeded prices ``xi`` uniform in ``[0, 0.05)`` money per
kW of one device. Three ways, one process, medians over the repeats:

* ``whole, BLAS threads``: the batch at once on OpenBLAS's own threads (the code before);
* ``whole, 1 thread``: the batch at once, BLAS held to one thread;
* ``chunked``: :data:`~hybrid.decomposed.chains.CHUNK_ENSEMBLES` at a time on one thread (the
  default).

Printed per size: seconds per evaluation and microseconds per ensemble-step of each, and the
largest difference of the chunked answer (``rho``, ``p``, ``V[0]``) from the whole one.

Run: ``python -m hybrid.bench.dp_batch`` (``--quick``: 500 and 1,000 ensembles).

``--sensitivities``: instead, the limits' sensitivities (:func:`hybrid.decomposed.dual.
located_sensitivities` of the limits) on the synthetic nets of 1,000 to 10,000 buses at the
Newton point of their base loads, for seeded random working sets of :data:`LIMITS_PER_BUS`
limits per bus, over the whole tree and over each limit's own subtree of the root: seconds
per call, microseconds per bus and limit, the per-subtree networks' setup (once per
problem), the share of the ``(C, W)`` matrix that is nonzero and the largest difference of
the two.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import statistics
import time
from pathlib import Path

import numpy as np

from hybrid.bench import print_table, write_rows
from hybrid.bench.scale import synthetic_feeder
from hybrid.decomposed import chains
from hybrid.decomposed.blocks import Subtrees
from hybrid.decomposed.branch_flow import newton_power_flow
from hybrid.decomposed.chains import ChainBatch, chain_batches
from hybrid.decomposed.dual import located_sensitivities
from hybrid.decomposed.reduced import ReducedProblem
from hybrid.instances import standard_problem

SIZES = (1000, 2000, 5000, 10000, 20000)
"""Ensembles per batch."""

N_STEPS = 96

LIMITS_PER_BUS = 336 / 5000
"""Working-set limits per bus: the 5,000-bus day's optimum has 336 positive multipliers."""

WAYS = {"whole, BLAS threads": (None, None), "whole, 1 thread": (None, 1), "chunked": (0, 1)}
"""Label: (chunk: ``None`` the whole batch, ``0`` the default; BLAS threads, ``None`` default)."""


def tiled(batch: ChainBatch, n_ens: int) -> ChainBatch:
    """``batch`` with its members repeated (cyclically) to ``n_ens`` ensembles."""
    take = np.resize(np.arange(batch.size), n_ens)
    return dataclasses.replace(
        batch, members=batch.members[take], items=[batch.items[i] for i in take],
        initial=np.ascontiguousarray(batch.initial[:, take]), n_devices=batch.n_devices[take],
        gamma_edges=np.ascontiguousarray(batch.gamma_edges[:, :, take]),
        gamma_source=None if batch.gamma_source is None
        else np.ascontiguousarray(batch.gamma_source[:, :, take]),
        gamma_scalar=None if batch.gamma_scalar is None else batch.gamma_scalar[take])


def base_batch() -> ChainBatch:
    """The bench's chain batch (module docstring)."""
    (batch,) = chain_batches(standard_problem(synthetic_feeder(1000, seed=0), n_steps=N_STEPS,
                                              v_min_pu=0.8))
    return batch


def time_way(batch: ChainBatch, xi: np.ndarray, chunk: int | None, threads: int | None,
             repeats: int) -> tuple[float, chains.BatchResponse]:
    """Median seconds of ``repeats`` evaluations one way (:data:`WAYS`), and the last answer."""
    saved = chains.BLAS_THREADS
    chains.BLAS_THREADS = threads
    try:
        seconds = []
        for _ in range(repeats):
            started = time.perf_counter()
            response = batch.respond(xi, chunk=batch.size if chunk is None else chunk or None)
            seconds.append(time.perf_counter() - started)
    finally:
        chains.BLAS_THREADS = saved
    return statistics.median(seconds), response


def run(quick: bool = False, json_path: Path | None = None, repeats: int | None = None
        ) -> list[dict]:
    """Time the evaluations (module docstring); print and return the rows."""
    repeats = repeats or 3
    base = base_batch()
    rows = []
    for n_ens in (500, 1000) if quick else SIZES:
        batch = tiled(base, n_ens)
        xi = np.random.default_rng(n_ens).uniform(0.0, 0.05, (n_ens, N_STEPS))
        row: dict = {"ensembles": n_ens, "load_avg": os.getloadavg()[0]}
        answers = {}
        for label, (chunk, threads) in WAYS.items():
            seconds, answers[label] = time_way(batch, xi, chunk, threads, repeats)
            row[f"{label} s"] = seconds
            row[f"{label} us/ens-step"] = seconds / (n_ens * N_STEPS) * 1e6
        whole, chunked = answers["whole, 1 thread"], answers["chunked"]
        row["chunked - whole"] = max(float(np.abs(chunked.rho - whole.rho).max()),
                                     float(np.abs(chunked.p - whole.p).max()),
                                     float(np.abs(chunked.value - whole.value).max()))
        rows.append(row)
    columns = ["ensembles", "load_avg"] + [f"{label} {unit}" for label in WAYS
                                           for unit in ("s", "us/ens-step")] + ["chunked - whole"]
    print_table(f"One batched DP evaluation, {N_STEPS} steps, median of {repeats}", rows,
                columns)
    if json_path is not None:
        write_rows(rows, json_path)
    return rows


def sensitivity_rows(sizes: tuple[int, ...] = (1000, 2000, 5000, 10000), repeats: int = 3
                     ) -> list[dict]:
    """Time the limits' sensitivities (module docstring); print and return the rows."""
    rows = []
    for n_buses in sizes:
        problem = standard_problem(synthetic_feeder(n_buses, seed=0), n_steps=N_STEPS,
                                   v_min_pu=0.8)
        reduced = ReducedProblem(problem, penalty=1e3)
        loads = reduced.loads(np.zeros((len(problem.ensembles), N_STEPS)))
        _, factor, _ = newton_power_flow(reduced.network, loads.p, loads.q)
        width = int(round(LIMITS_PER_BUS * n_buses))
        index = np.random.default_rng(n_buses).choice(reduced.limits.size, width, replace=False)
        located = reduced.limits.locate(index)
        started = time.perf_counter()
        subtrees = Subtrees(reduced)
        subtrees.local_node  # noqa: B018 (built once per problem, cached: timed apart)
        setup = time.perf_counter() - started
        row = {"buses": n_buses, "limits": width, "subtrees": subtrees.count,
               "load_avg": os.getloadavg()[0], "setup s": setup}
        found = {}
        for label, by in (("whole tree", None), ("per subtree", subtrees)):
            seconds = []
            for _ in range(repeats):
                started = time.perf_counter()
                found[label] = located_sensitivities(reduced, factor, *located, by)
                seconds.append(time.perf_counter() - started)
            median = statistics.median(seconds)
            row[f"{label} s"] = median
            row[f"{label} us/bus-limit"] = median / (n_buses * width) * 1e6
        row["nonzero"] = float((found["whole tree"] != 0).mean())
        row["difference"] = float(np.abs(found["per subtree"] - found["whole tree"]).max())
        rows.append(row)
    print_table(f"Limits' sensitivities, {N_STEPS} steps, median of {repeats}", rows,
                list(rows[0]))
    return rows


def main() -> None:
    """``python -m hybrid.bench.dp_batch [--quick] [--repeats N] [--json FILE]
    [--sensitivities]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--json", type=Path, default=None)
    parser.add_argument("--sensitivities", action="store_true")
    args = parser.parse_args()
    if args.sensitivities:
        rows = sensitivity_rows((1000, 2000) if args.quick else (1000, 2000, 5000, 10000),
                                args.repeats or 3)
        if args.json is not None:
            write_rows(rows, args.json)
        return
    run(quick=args.quick, json_path=args.json, repeats=args.repeats)


if __name__ == "__main__":
    main()
