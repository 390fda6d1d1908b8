"""``hybrid bench engine``: the DP regimes, Newton vs gradient descent for lambda, tracking.

The chain is :func:`hybrid.tcl.tcl_chain` with its defaults (the paper's 8 states, 4 on and
4 off); the cost is the paper's ``1 + rand(t)`` on the on states (seed 0). Three tables:

1. **regimes** at T = 96 and T = 10,000 (``--quick``: 1,000): ``scalar`` (gamma = 1),
   ``per_source`` (gamma 1 on the on states, 2 on the off states) and ``per_transition`` (the
   paper's gamma = 10 except 1 along the cycle); the full ``solve_mdp`` call (validation,
   backward, policy, forward, objective). ``x scalar`` = median / the scalar median at the same
   T.
2. **lambda**: the per-transition problem at T = 96 solved with Newton and with the paper's
   fixed-step gradient descent (eq. lambda_iterative) for a grid of steps, all to the same
   tolerance ``max_b |sum_a p - 1| <= 4 eps`` per step, for the paper's gamma (10, and 1 along
   the cycle) and a wider spread (10 and 0.1). Iterations are summed over the 96 steps (all 8
   columns of a step iterate together); ``x newton`` = median / Newton's median of the whole
   ``solve_mdp``; ``root ms`` the median time spent in the root-finder alone. The
   best fixed step of the grid (fewest iterations) is what the paper's "appropriate step"
   would be.
3. **tracking** iterations, from :func:`hybrid.bench.tracking_rows.tracking_table` when that
   module exists.

Timings are medians (and the best) of wall-clock seconds over repeats in this process, and the
median CPU seconds of the process (less sensitive to other jobs on a shared machine).
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

import numpy as np
from rich.table import Table

from hybrid.bench import write_rows
from hybrid.bench.tracking_rows import tracking_table
from hybrid.cli.console import console as make_console
from hybrid.dp import solve_mdp
from hybrid.dp.lambda_root import DEFAULT_TOL
from hybrid.errors import SolverError
from hybrid.experiments.paper import paper_cost, penalty_gamma
from hybrid.tcl import on_states, tcl_chain

GRADIENT_STEPS = (0.05, 0.1, 0.2, 0.5, 1.0, 1.5, 2.0, 3.0)
"""Fixed steps tried for the paper's gradient descent (units of gamma)."""


def _problem(n_steps: int, seed: int = 0):
    """The paper's example: chain, cost and the three kinds of gamma."""

    ens = tcl_chain()
    n_states = ens.n_states
    cost = paper_cost(n_steps, seed, n_states)
    gammas = {
        "scalar": 1.0,
        "per_source": np.where(on_states(n_states), 1.0, 2.0),
        "per_transition": penalty_gamma(n_steps, n_states),
    }
    return ens, cost, gammas


def _timed(function, repeats: int):
    """``(median wall s, best wall s, median CPU s, values)`` over ``repeats`` calls."""
    seconds, cpu, values = [], [], []
    for _ in range(repeats):
        started, started_cpu = time.perf_counter(), time.process_time()
        values.append(function())
        seconds.append(time.perf_counter() - started)
        cpu.append(time.process_time() - started_cpu)
    return statistics.median(seconds), min(seconds), statistics.median(cpu), values


def regime_rows(quick: bool) -> list[dict]:
    """Table 1: the three DP regimes at two horizons."""

    horizons = {96: 10 if quick else 50, 1_000 if quick else 10_000: 3 if quick else 7}
    rows = []
    for n_steps, repeats in horizons.items():
        ens, cost, gammas = _problem(n_steps)
        baseline = None
        for regime, gamma in gammas.items():
            solve_mdp(ens, cost, gamma)  # warm-up
            median, best, cpu, solutions = _timed(
                lambda e=ens, c=cost, g=gamma: solve_mdp(e, c, g), repeats)
            solution = solutions[-1]
            assert solution.regime == regime
            baseline = median if baseline is None else baseline
            info = solution.info
            rows.append({
                "table": "regimes", "regime": regime, "steps": n_steps, "repeats": repeats,
                "median_ms": 1e3 * median, "best_ms": 1e3 * best, "cpu_ms": 1e3 * cpu,
                "us_per_step": 1e6 * median / n_steps, "x_scalar": median / baseline,
                "backward_share": info["seconds"]["backward"] / info["seconds"]["total"],
                "lambda_iterations_mean": info.get("lambda_iterations_mean"),
                "lambda_iterations_max": info.get("lambda_iterations_max"),
                "value_gap": info["value_gap"],
            })
    return rows


def lambda_rows(quick: bool) -> list[dict]:
    """Table 2: Newton against the paper's fixed-step gradient descent for lambda."""
    rows = []
    for scenario, along in (("paper 10/1", 1.0), ("wide 10/0.1", 0.1)):
        rows.extend(_lambda_scenario(quick, scenario, along))
    return rows


def _lambda_scenario(quick: bool, scenario: str, along: float) -> list[dict]:

    n_steps = 96
    repeats = 5 if quick else 21
    ens, cost, gammas = _problem(n_steps)
    gamma = gammas["per_transition"]
    gamma[gamma == 1.0] = along
    solve_mdp(ens, cost, gamma)
    newton_s, newton_best, newton_cpu, newtons = _timed(lambda: solve_mdp(ens, cost, gamma),
                                                        repeats)
    newton = newtons[-1]
    common = {"table": "lambda", "scenario": scenario, "steps": n_steps, "tol": DEFAULT_TOL}

    def describe(solutions, median, best, cpu):
        solution = solutions[-1]
        info = solution.info
        return {
            "converged": True, "iterations": info["lambda_iterations"],
            "iterations_per_step": info["lambda_iterations_mean"],
            "iterations_max": info["lambda_iterations_max"],
            "median_ms": 1e3 * median, "best_ms": 1e3 * best, "cpu_ms": 1e3 * cpu,
            "x_newton": median / newton_s,
            "root_ms": 1e3 * statistics.median(s.info["lambda_seconds"] for s in solutions),
            "residual": info["lambda_residual"],
            "max_rho_diff": float(np.abs(solution.rho - newton.rho).max()),
        }

    rows = [{**common, "method": "newton", "step": None,
             **describe(newtons, newton_s, newton_best, newton_cpu)}]
    for step in GRADIENT_STEPS:
        row = {**common, "method": "gradient", "step": step}
        try:
            median, best, cpu, gradients = _timed(
                lambda s=step: solve_mdp(ens, cost, gamma, lambda_method="gradient",
                                         lambda_step=s), max(1, repeats // 4))
        except SolverError as exc:
            rows.append({**row, "converged": False, "error": str(exc)})
            continue
        rows.append({**row, **describe(gradients, median, best, cpu)})
    converged = [r for r in rows if r["method"] == "gradient" and r["converged"]]
    if converged:
        min(converged, key=lambda r: r["iterations"])["best_step"] = True
    return rows


def tracking_rows(quick: bool) -> list[dict]:
    """Table 3: the tracking benchmark's rows (:mod:`hybrid.bench.tracking_rows`)."""

    return [{"table": "tracking", **row} for row in tracking_table(quick)]


def _format(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        if value == 0.0:
            return "0"
        if abs(value) >= 100 or (abs(value) >= 0.01 and float(value).is_integer()):
            return f"{value:.0f}"
        return f"{value:.3g}"
    return str(value)


def _print(title: str, rows: list[dict], columns: list[str]) -> None:


    table = Table(title=title)
    for column in columns:
        table.add_column(column)
    for row in rows:
        table.add_row(*(_format(row.get(column)) for column in columns))
    console = make_console()
    console.width = max(console.width, 190)
    console.print(table)


def run(quick: bool = False, json_path: Path | None = None) -> list[dict]:
    """Run the three tables, print them and return (and optionally write) the rows."""
    cores = os.cpu_count()
    regimes = regime_rows(quick)
    _print(f"DP regimes, S = 8, medians of wall time, {cores} cores", regimes,
           ["regime", "steps", "repeats", "median_ms", "best_ms", "cpu_ms", "us_per_step",
            "x_scalar",
            "backward_share", "lambda_iterations_mean", "lambda_iterations_max", "value_gap"])
    lambdas = lambda_rows(quick)
    _print(f"lambda root: Newton vs fixed-step gradient descent, T = 96, tol = 4 eps "
           f"({DEFAULT_TOL:.2g})", lambdas,
           ["scenario", "method", "step", "converged", "iterations", "iterations_per_step",
            "iterations_max", "median_ms", "best_ms", "cpu_ms", "x_newton", "root_ms",
            "residual",
            "max_rho_diff", "best_step"])
    tracking = tracking_rows(quick)
    if tracking:
        columns = [key for key in tracking[0] if key != "table"]
        _print("tracking (hybrid.bench.tracking_rows)", tracking, columns)
    rows = regimes + lambdas + tracking
    if json_path is not None:
        write_rows(rows, json_path)
    return rows
