"""An operation as tables: per run, loop, step and bus (on a three-phase feeder per node: bus
and phase) what was planned and what happened (``operation.csv``), per step the import and its
cost (``import.csv``), and the summary of closed against open loop (``summary.json``); columns
in ``docs/outputs.md``."""

from __future__ import annotations

import numpy as np
import pandas as pd

from hybrid.problem.three_phase import ThreePhaseProblem
from hybrid.receding.loop import Operation
from hybrid.receding.outcome import LoopOutcome, outcome_of

LOOPS = ("closed", "open")


def outcomes(operation: Operation) -> list[dict[str, tuple[LoopOutcome, LoopOutcome]]]:
    """Per run and loop ``(planned, realised)`` outcomes."""
    return [{name: (outcome_of(day, run[name], planned=True), outcome_of(day, run[name]))
             for name in LOOPS} for run, day in zip(operation.runs, operation.realised,
                                                    strict=True)]


def operation_table(operation: Operation, results: list | None = None) -> pd.DataFrame:
    """One row per run, loop, step (1-based) and bus (pandapower index)."""
    problem = operation.problem
    results = outcomes(operation) if results is None else results
    T = problem.n_steps
    three_phase = isinstance(problem, ThreePhaseProblem)
    if three_phase:  # one row per node: bus (name) and phase
        elements = {"bus": np.array([b for b, _ in problem.feeder.bus_phases], dtype=object),
                    "phase": np.array([p for _, p in problem.feeder.bus_phases], dtype=int)}
    else:
        elements = {"bus": np.asarray(problem.feeder.buses)}
    n = elements["bus"].size
    frames = []
    for r, (run, pair) in enumerate(zip(operation.runs, results, strict=True)):
        for name in LOOPS:
            loop, (planned, realised) = run[name], pair[name]
            if three_phase:
                i_miss = np.maximum(realised.i_violation_at_nodes,
                                    _vuf_at_nodes(problem, realised))
            else:
                i_miss = np.hstack([np.zeros((T, 1)), realised.i_violation_pu])
            frames.append(pd.DataFrame({
                "run": r, "loop": name, "step": np.repeat(np.arange(1, T + 1), n),
                **{key: np.tile(values, T) for key, values in elements.items()},
                "planned_p_mw": planned.p_mw.ravel(), "realised_p_mw": realised.p_mw.ravel(),
                "planned_v_pu": planned.v_pu.ravel(), "realised_v_pu": realised.v_pu.ravel(),
                "v_violation": (realised.v_violation_pu > 0).ravel(),
                "i_violation": (i_miss > 0).ravel(),
                "violation_pu": np.maximum(realised.v_violation_pu, i_miss).ravel(),
                "resolve_seconds": np.repeat(loop.seconds, n),
                "status": np.repeat([s.value for s in loop.statuses], n),
                "fallback": np.repeat(loop.fallback, n),
            }))
    return pd.concat(frames, ignore_index=True)


def _vuf_at_nodes(problem: ThreePhaseProblem, outcome) -> np.ndarray:
    """``(T, K)`` by how much each node's bus exceeds ``vuf_max``."""
    out = np.zeros_like(outcome.v_pu)
    for u, bus in enumerate(outcome.vuf_bus_names):
        for phase in (1, 2, 3):
            out[:, problem.feeder.node(bus, phase)] = outcome.vuf_violation[:, u]
    return out


def import_table(operation: Operation, results: list | None = None) -> pd.DataFrame:
    """One row per run, loop and step: planned and realised import (MW) and their cost."""
    problem = operation.problem
    results = outcomes(operation) if results is None else results
    T, hours = problem.n_steps, problem.step_hours
    request = (problem.request_mw if problem.mode == "demand_response"
               else np.full(T, np.nan))
    frames = []
    for r, (run, pair, day) in enumerate(zip(operation.runs, results, operation.realised,
                                             strict=True)):
        for name in LOOPS:
            planned, realised = pair[name]
            planned_price = run[name].planned_price_per_mwh
            frames.append(pd.DataFrame({
                "run": r, "loop": name, "step": np.arange(1, T + 1),
                "planned_import_mw": planned.p_head_mw, "realised_import_mw": realised.p_head_mw,
                "request_mw": request, "planned_price_per_mwh": planned_price,
                "realised_price_per_mwh": day.price_per_mwh,
                "planned_cost": planned_price * planned.p_head_mw * hours,
                "realised_cost": day.price_per_mwh * realised.p_head_mw * hours,
            }))
    return pd.concat(frames, ignore_index=True)


def summary(operation: Operation, results: list | None = None) -> dict:
    """The headline figures (JSON-ready): re-solve timings, the failed steps, and per loop the
    realised energy cost, welfare, request deviation and violations (mean over runs and per
    run), with the plan's own (mean-field) figures for reference."""
    problem = operation.problem
    results = outcomes(operation) if results is None else results
    seconds = np.concatenate([run["closed"].seconds for run in operation.runs]) \
        if operation.runs else np.zeros(0)
    loops = {}
    for name in LOOPS:
        per_run = [pair[name][1].totals() for pair in results]
        loops[name] = {"mean": {key: float(np.mean([row[key] for row in per_run]))
                                for key in per_run[0]} if per_run else {},
                       "runs": per_run}
    plan = results[0]["open"][0].totals() if results else {}
    plan.pop("welfare_cost", None)  # the plan's own welfare is the solver's, not a loop's
    return {
        "schema": "hybrid/operation", "schema_version": 1, "case": problem.name,
        "mode": problem.mode, "n_steps": problem.n_steps, "step_minutes": problem.step_minutes,
        "method": operation.method, "warm_start": operation.warm_start,
        "forecasts": _forecasts(operation), "seed": operation.seed, "runs": len(operation.runs),
        "fleet_scale": operation.fleet_scale,
        "simulated_devices": int(operation.fleet_sizes.sum()),
        "plan_status": operation.plan.status.value,
        "plan_seconds": operation.plan.seconds,
        "resolve_seconds": {"median": float(np.median(seconds)) if seconds.size else None,
                            "max": float(seconds.max()) if seconds.size else None,
                            "mean": float(seconds.mean()) if seconds.size else None,
                            "count": int(seconds.size)},
        "failed_steps": [{"run": r, "step": k + 1, "status": status}
                         for r, k, status in operation.failed_steps],
        "plan": plan, "closed": loops["closed"], "open": loops["open"],
    }


def _forecasts(operation: Operation) -> dict | str:
    """``"perfect"``, or the forecast-error model's parameters."""
    if operation.forecast is None:
        return "perfect"
    model = operation.forecast
    return {"model": "gaussian_ar1", "base_load_rel_std": model.base_load_rel_std,
            "price_rel_std": model.price_rel_std, "autocorrelation": model.autocorrelation,
            "bus_correlation": model.bus_correlation}
