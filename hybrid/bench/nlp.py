"""``hybrid bench nlp``: the hybrid NLP on the standard instance, against a conic baseline.

The instance (:func:`hybrid.instances.standard_problem`): an 8-state AC chain at every load bus,
40 % of each bus's peak load controllable, 15-minute steps, exact branch flow, the lower voltage
limit chosen so that it binds. Every configuration runs in a fresh process (so that its peak
memory is its own) ``repeats`` times; the table quotes medians. The conic baseline is the same
instance's SOC relaxation through cvxpy and Clarabel, run in the same command; ``vs_conic`` is
its end-to-end time divided by the row's.
"""

from __future__ import annotations

import importlib.util
import os
import resource
import statistics
import time
from pathlib import Path

from rich.console import Console

from hybrid.bench import print_table, run_isolated, write_rows
from hybrid.instances import standard_problem
from hybrid.options import HybridOptions, NLPSettings
from hybrid.reference.conic_hybrid import solve_soc_conic
from hybrid.solve import solve_hybrid
from networks.load import load

BINDING_V_MIN_PU = {"ieee33": 0.92, "ieee69": 0.918}
"""Lower voltage limits that bind on the standard day (unconstrained minima about 0.914 pu;
0.93 on ieee33 and 0.92 on ieee69 are infeasible at the evening peak)."""


def _configurations(quick: bool) -> list[dict]:
    steps = 24 if quick else 96
    rows = [
        {"case": "ieee33", "steps": steps, "formulation": "exact", "start": "warm"},
        {"case": "ieee33", "steps": steps, "formulation": "exact", "start": "cold"},
        {"case": "ieee33", "steps": steps, "formulation": "exact", "start": "soc"},
        {"case": "ieee33", "steps": steps, "formulation": "soc", "start": "warm"},
        {"case": "ieee33", "steps": steps, "formulation": "soc", "start": "conic"},
    ]
    if not quick:
        rows += [
            {"case": "ieee33", "steps": 288, "formulation": "exact", "start": "warm"},
            {"case": "ieee69", "steps": 96, "formulation": "exact", "start": "warm"},
        ]
    return rows


def _problem(case: str, steps: int):

    step_minutes = 15.0 * 96 / steps if steps > 96 else 15.0
    return standard_problem(load(case), n_steps=steps, step_minutes=step_minutes,
                            v_min_pu=BINDING_V_MIN_PU[case])


def _run_one(config: dict) -> dict:
    """Run one configuration (in a child process) and return its row."""
    started = time.perf_counter()
    problem = _problem(config["case"], config["steps"])
    instance_seconds = time.perf_counter() - started
    row = dict(config)
    if config["start"] == "conic":

        result = solve_soc_conic(problem)
        row.update(solver=result.solver, status=result.status, build_seconds=result.build_seconds,
                   setup_seconds=0.0, warm_start_seconds=0.0, solve_seconds=result.solve_seconds,
                   iterations=None, objective=result.objective)
    else:

        result = solve_hybrid(problem, HybridOptions(
            method="nlp", formulation=config["formulation"],
            nlp=NLPSettings(start=config["start"]), verify=False))
        timings = result.timings
        row.update(solver="ipopt", status=result.status.value, build_seconds=timings["build"],
                   setup_seconds=timings["setup"], warm_start_seconds=timings["warm_start"]
                   + timings.get("soc_setup", 0.0) + timings.get("soc_solve", 0.0),
                   solve_seconds=timings["solve"], iterations=result.iterations,
                   objective=result.objective)
    row["instance_seconds"] = instance_seconds
    row["total_seconds"] = (row["build_seconds"] + row["setup_seconds"]
                            + row["warm_start_seconds"] + row["solve_seconds"])
    row["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return row


def _median_row(rows: list[dict]) -> dict:
    out = dict(rows[0])
    for key in ("build_seconds", "setup_seconds", "warm_start_seconds", "solve_seconds",
                "total_seconds", "peak_memory_mb", "instance_seconds"):
        out[key] = statistics.median(r[key] for r in rows)
    out["repeats"] = len(rows)
    return out


def run(quick: bool = False, json_path: Path | None = None, repeats: int | None = None
        ) -> list[dict]:
    """Run every configuration ``repeats`` times in fresh processes; print and return rows."""

    repeats = repeats or (1 if quick else 3)
    rows = []
    console = Console(width=200)
    configurations = _configurations(quick)
    if importlib.util.find_spec("cvxpy") is None or importlib.util.find_spec("clarabel") is None:
        console.print("the conic baseline needs cvxpy and Clarabel (pip install -e '.[test]'); "
                      "its rows are left out")
        configurations = [c for c in configurations if c["start"] != "conic"]
    for config in configurations:
        rows.append(_median_row(run_isolated(_run_one, config, repeats)))
        console.log(f"{config} done: {rows[-1]['total_seconds']:.2f} s")

    baseline = {(r["case"], r["steps"]): r["total_seconds"] for r in rows
                if r["start"] == "conic"}
    for r in rows:
        conic = baseline.get((r["case"], r["steps"]))
        r["vs_conic"] = conic / r["total_seconds"] if conic else None

    columns = ["case", "steps", "formulation", "start", "solver", "status", "iterations",
               "build_seconds", "setup_seconds", "warm_start_seconds", "solve_seconds",
               "total_seconds", "peak_memory_mb", "objective", "vs_conic"]
    print_table(f"hybrid NLP, medians of {repeats} run(s), {os.cpu_count()} cores", rows,
                columns, _HEADERS)
    if json_path is not None:
        write_rows(rows, json_path)
    return rows


_HEADERS = {"formulation": "form", "iterations": "iter", "build_seconds": "build s",
            "setup_seconds": "setup s", "warm_start_seconds": "start s",
            "solve_seconds": "solve s", "total_seconds": "total s", "peak_memory_mb": "peak MB",
            "vs_conic": "vs conic"}
