"""``hybrid bench simulate``: Monte Carlo of a schedule, vectorised over runs vs one run at a time.

The schedule is the natural (uncontrolled) day of the standard instance on ``ieee33``
(:func:`hybrid.instances.standard_problem`: 32 fleets of air conditioners, 96 steps), so no
solve is needed: every fleet follows its chain's natural matrices. Two ways to simulate
``R`` days:

- ``vectorised``: :func:`hybrid.operation.simulate.simulate_schedule` with ``runs = R``: one
  device simulation per ensemble over ``R * N`` devices and one branch-flow sweep over
  ``R * T`` load cases;
- ``one run at a time`` (the baseline): ``simulate_schedule(runs=1)`` in a loop, timed on a
  few runs and quoted per run.

``ms / run`` is a median over repeats divided by the runs; ``x loop`` the baseline's per-run
time over the method's.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from pathlib import Path

import numpy as np

from hybrid.bench import print_table, write_rows
from hybrid.instances import standard_problem
from hybrid.operation.fleet import FleetEnsemble
from hybrid.operation.risk import expected_loads
from hybrid.operation.schedule import Schedule
from hybrid.operation.simulate import simulate_schedule
from networks.load import load
from networks.sweep import power_flow

LOOP_RUNS = 20


def natural_schedule(n_steps: int = 96):
    """The uncontrolled day of the standard ieee33 instance as a
    :class:`~hybrid.operation.schedule.Schedule` (every fleet follows its natural chain)."""

    problem = standard_problem(load("ieee33"), n_steps=n_steps)
    feeder = problem.feeder
    ensembles = []
    for item, position in zip(problem.ensembles, problem.bus_of_ensemble, strict=True):
        chain = item.ensemble
        natural = np.asarray(chain.transition, float)
        natural = natural if natural.ndim == 3 else np.repeat(natural[None], n_steps, axis=0)
        ensembles.append(FleetEnsemble(
            name=item.name, bus=int(item.bus), position=int(position),
            n_devices=float(item.n_devices), transitions=natural,
            initial=np.asarray(chain.initial, float),
            state_power_kw=np.asarray(chain.power, float), q_per_p=item.q_per_p))
    schedule = Schedule(
        name=problem.name, feeder=feeder, step_minutes=problem.step_minutes, start_hour=0.0,
        base_p_mw=problem.base_p_mw, base_q_mvar=problem.base_q_mvar,
        price_per_mwh=problem.price_per_mwh, request_mw=np.full(n_steps, np.nan),
        p_head_mw=np.zeros(n_steps), v_min_pu=problem.v_min_pu, v_max_pu=problem.v_max_pu,
        i_max_pu=problem.enforced_ratings_pu, ensembles=tuple(ensembles))
    planned = power_flow(feeder, *expected_loads(schedule)).p_head_mw
    return dataclasses.replace(schedule, p_head_mw=planned)


def _median_seconds(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(time.perf_counter() - started)
    return statistics.median(times)


def run(quick: bool = False, json_path: Path | None = None) -> list[dict]:
    """Time both ways for a few run counts; print a table and return its rows."""

    schedule = natural_schedule()
    repeats = 1 if quick else 3
    sizes = (100,) if quick else (100, 1000)
    loop_runs = 5 if quick else LOOP_RUNS

    def loop() -> None:
        for seed in range(loop_runs):
            simulate_schedule(schedule, runs=1, seed=seed)

    loop_per_run = _median_seconds(loop, repeats) / loop_runs
    devices = sum(int(np.floor(e.n_devices + 0.5)) for e in schedule.ensembles)
    rows = [{"method": "one run at a time", "runs": loop_runs, "devices": devices,
             "median_s": loop_per_run * loop_runs, "ms_per_run": 1e3 * loop_per_run,
             "x_loop": 1.0}]
    for runs in sizes:
        seconds = _median_seconds(lambda r=runs: simulate_schedule(schedule, runs=r, seed=1),
                                  repeats)
        rows.append({"method": "vectorised", "runs": runs, "devices": devices,
                     "median_s": seconds, "ms_per_run": 1e3 * seconds / runs,
                     "x_loop": loop_per_run / (seconds / runs)})
    print_table(f"simulate_schedule on ieee33, 96 steps, {len(schedule.ensembles)} fleets, "
                f"medians of {repeats}", rows,
                ["method", "runs", "devices", "median_s", "ms_per_run", "x_loop"],
                {"median_s": "median s", "ms_per_run": "ms / run", "x_loop": "x loop"})
    if json_path is not None:
        write_rows(rows, json_path)
    return rows
