"""``hybrid bench operation``: how long each re-solve of the receding horizon takes.

For each case, the day is operated once (:func:`hybrid.receding.loop.operate`, one run,
seed 0, the fleet of the case, perfect forecasts) with the decomposed solver, cold (every
re-solve from zero multipliers) and warm (from the previous re-solve's multipliers shifted by
one step, ``HybridOptions.decomposed_start``). Each row gives the re-solve
seconds over the day's steps (median, 90th percentile, max; the plan's read-back included).
The NLP row re-solves the remaining horizon at every ``T/8``-th step from the plan's own
distribution there (a full NLP day would take minutes); ``vs decomposed`` divides each row's
median by the cold decomposed median of the same steps measured in the same run.
The acceptance: a 96-step ieee33 day re-solves each step in at most 1 s median.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from hybrid.bench import print_table, write_rows
from hybrid.cases import load_case
from hybrid.receding.horizon import remaining_problem
from hybrid.receding.loop import operate
from hybrid.receding.plan import solve_plan

CASES = Path(__file__).resolve().parents[2] / "cases"
FULL = (("ieee33-voltage-limited-dr", None), ("ieee33-price-response", None))
QUICK = (("ieee33-voltage-limited-dr", [65, 76]),)
SAMPLES = 8
"""Steps of the day the NLP re-solves (every ``T / SAMPLES``-th)."""


def _planned_state(plan, problem, step: int) -> list[np.ndarray]:
    """Each ensemble's planned distribution at ``step``: ``rho0`` pushed through the plan."""
    states = []
    for item, transitions in zip(problem.ensembles, plan.transitions, strict=True):
        rho = np.asarray(item.ensemble.initial, dtype=float)
        for t in range(step):
            rho = transitions[t] @ rho
        states.append(rho)
    return states


def _stats(seconds: np.ndarray) -> dict:
    return {"steps": int(seconds.size), "median_s": float(np.median(seconds)),
            "p90_s": float(np.percentile(seconds, 90)), "max_s": float(seconds.max())}


def _case_rows(name: str, window: list[int] | None) -> list[dict]:

    case = load_case(CASES / f"{name}.toml")
    overrides = {"window": window} if window else None
    problem, options = case.problem(overrides), case.options(overrides)
    T = problem.n_steps
    label = f"{name} ({T} steps)"
    rows = []
    cold = None
    for start in ("cold", "warm"):
        operation = operate(problem, options, method="decomposed", seed=0,
                            warm_start=start == "warm")
        closed = operation.runs[0]["closed"]
        if start == "cold":
            cold = closed.seconds
        rows.append({"case": label, "solver": "decomposed", "start": start,
                     **_stats(closed.seconds), "plan_s": operation.plan.seconds,
                     "failed": int(closed.fallback.sum()),
                     "vs decomposed": float(np.median(closed.seconds) / np.median(cold))})
    steps = np.arange(0, T, max(1, T // SAMPLES))
    seconds = {"nlp": [], "decomposed": []}
    for k in steps:
        rest = remaining_problem(problem, int(k), _planned_state(operation.plan, problem, k))
        for method in seconds:
            started = time.perf_counter()
            solve_plan(rest, options, method)
            seconds[method].append(time.perf_counter() - started)
    nlp, dec = np.array(seconds["nlp"]), np.array(seconds["decomposed"])
    rows.append({"case": label, "solver": "nlp", "start": "warm (DP)", **_stats(nlp),
                 "plan_s": None, "failed": None,
                 "vs decomposed": float(np.median(nlp) / np.median(dec))})
    return rows


def run(quick: bool = False, json_path: Path | None = None) -> list[dict]:
    """Print the re-solve timing table; return its rows."""
    rows = []
    for name, window in (QUICK if quick else FULL):
        rows.extend(_case_rows(name, window))
    print_table("Receding horizon: seconds per re-solve of the remaining day", rows,
                ["case", "solver", "start", "steps", "median_s", "p90_s", "max_s", "plan_s",
                 "failed", "vs decomposed"],
                {"median_s": "median, s", "p90_s": "p90, s", "max_s": "max, s",
                 "plan_s": "plan, s"})
    if json_path is not None:
        write_rows(rows, json_path)
    return rows
