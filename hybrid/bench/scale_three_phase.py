"""The three-phase rows of ``hybrid bench scale``: IEEE 123 over 96 steps, the decomposed solver
against the NLP and against the peer ``distopf``'s LinDist3Flow OPF.

Instance (:func:`standard_three_phase_problem`): the three-phase analogue of
:func:`hybrid.instances.standard_problem` on the library feeder ``ieee123`` (regulators at their
settled taps): one air-conditioner ensemble per load entry of the feeder, on that entry's
phase (a wye entry) or phase pair (a delta entry), its natural mean draw 40 % of the entry's
nominal power, the rest following :func:`hybrid.instances.residential_load_shape`; the day-ahead
price; a lower voltage limit :data:`V_MIN_MARGIN_PU` above the lowest node voltage of the
optimum without one (it binds).

Methods (each in a fresh process, build and solve timed, verification off):

- ``decomposed``, ``nlp``: :func:`hybrid.solve.solve_hybrid` with that method (the exact
  unbalanced model; the NLP is the formulation ``ivr``);
- ``distopf``: the peer's LinDist3Flow OPF of the same feeder read from the same OpenDSS file
  (``distopf.create_case``, its matrix model solved by ``Case.run_opf`` at its loss objective),
  one OPF per step for the same number of steps, at the file's loads (``distopf`` has no
  devices to schedule); skipped with a message when ``distopf`` is not installed.

Voltage errors against OpenDSS (``max_dv_opendss_pu``), at the file's loads: distopf's
linearised voltages, our LinDist3Flow's (:mod:`networks.threephase.lindist3flow`) and the
exact model's (:func:`networks.threephase.power_flow.power_flow_3ph`), with the regulators at
OpenDSS's settled taps (the library feeder) and, ``*_file_taps``, at the taps the file writes
(what distopf's reader takes); for the two exact solvers the largest difference of their
optimal voltages from OpenDSS at their optimal injections (the verification's).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import multiprocessing
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from hybrid.bench import write_rows
from hybrid.decomposed.three_phase import solve_three_phase
from hybrid.instances import day_ahead_price, residential_load_shape
from hybrid.options import HybridOptions
from hybrid.problem import KW_PER_MW
from hybrid.problem.three_phase import (
    PHASE_NUMBER,
    PhaseEnsemble,
    ThreePhaseProblem,
    entry_voltages_pu,
    load_regime,
)
from hybrid.solve import solve_hybrid
from hybrid.tcl import TCLParameters, tcl_chain
from networks.load import load
from networks.threephase.library import OPENDSS_DATA, THREE_PHASE_LIBRARY
from networks.threephase.lindist3flow import lindist3flow_v_pu
from networks.threephase.opendss import from_opendss
from networks.threephase.power_flow import power_flow_3ph
from networks.threephase.references import opendss_reference

FEEDER = "ieee123"
V_MIN_MARGIN_PU = 0.002
"""The binding lower limit: this much above the lowest node voltage of the free optimum."""

CONTROLLABLE_SHARE = 0.4


def standard_three_phase_problem(feeder, n_steps: int = 96, step_minutes: float = 15.0,
                                 v_min_pu: float = 0.9) -> ThreePhaseProblem:
    """The standard three-phase instance on ``feeder`` (see the module docstring)."""
    chain = tcl_chain(TCLParameters(step_minutes=step_minutes))
    mean_kw = float(chain.power @ chain.initial)
    shape = residential_load_shape(n_steps, step_minutes)
    loads = feeder.loads
    ensembles = []
    letters = {v: k for k, v in PHASE_NUMBER.items()}
    for e in np.flatnonzero(loads.p_mw > 0):
        bus, phase = feeder.bus_phases[loads.node_a[e]]
        connection = letters[phase]
        if loads.node_b[e] >= 0:
            pair = letters[feeder.bus_phases[loads.node_b[e]][1]]
            connection = next(c for c in ("ab", "bc", "ca") if set(c) == {connection, pair})
        pf = loads.p_mw[e] / np.hypot(loads.p_mw[e], loads.q_mvar[e])
        ensembles.append(PhaseEnsemble(
            f"ac{e}_{bus}_{connection}", bus, chain,
            CONTROLLABLE_SHARE * loads.p_mw[e] * KW_PER_MW / mean_kw, power_factor=float(pf),
            welfare_weight_per_nat=0.05, group="ac", phase=connection))
    rest = 1.0 - CONTROLLABLE_SHARE
    return ThreePhaseProblem(
        feeder, ensembles, step_minutes, day_ahead_price(n_steps, step_minutes),
        np.outer(shape, rest * loads.p_mw), np.outer(shape, rest * loads.q_mvar),
        v_min_pu=v_min_pu, name=f"{feeder.name}-3ph-{n_steps}x{step_minutes:g}min")


def instance(n_steps: int) -> ThreePhaseProblem:
    """The benchmark problem with its binding lower limit, and the switching loads in the
    regimes of its optimum (found by the decomposed solver, at most four rounds), so that each
    timed solve is one solve."""
    feeder = load(FEEDER)
    free = solve_three_phase(standard_three_phase_problem(feeder, n_steps))
    if free.status != "optimal":
        raise RuntimeError(f"{FEEDER}: the optimum without a binding limit is {free.status}")
    u = free.values["vr"] + 1j * free.values["vi"]
    keep = np.ones(feeder.n_nodes, dtype=bool)
    keep[feeder.source_nodes] = False
    lowest = float(np.abs(u[keep]).min())
    problem = standard_three_phase_problem(feeder, n_steps, v_min_pu=lowest + V_MIN_MARGIN_PU)
    for _ in range(4):
        solution = solve_three_phase(problem)
        v = ((solution.values["vr"] + 1j * solution.values["vi"]).T
             * feeder.v_base_kv * 1e3)
        regime = load_regime(feeder.loads, entry_voltages_pu(feeder, feeder.loads, v))
        if problem.load_regime is not None and (regime == problem.load_regime).all():
            break
        problem = dataclasses.replace(problem, load_regime=regime)
    return problem


def run_row(config: dict) -> dict:
    """One three-phase row (in a child process; see the module docstring)."""
    if config["method"] == "distopf":
        return distopf_row(config)
    started = time.perf_counter()
    problem = instance(config["steps"])
    row = dict(config, feeder=f"{FEEDER}-3ph", instance_seconds=time.perf_counter() - started,
               buses=problem.feeder.n_buses, ensembles=len(problem.ensembles))
    started = time.perf_counter()
    result = solve_hybrid(problem, HybridOptions(method=config["method"]))
    wall = time.perf_counter() - started
    timings = result.timings
    verify = timings.get("verify", 0.0)
    if config["method"] == "decomposed":
        counts = result.solver_stats.get("iterations", {})
        build = timings.get("build", 0.0)
        row.update(outer=counts.get("outer"), inner=counts.get("inner"), dp=counts.get("dp"))
    else:
        build = timings.get("build", 0.0) + timings.get("setup", 0.0)
        row.update(outer=None, inner=result.iterations, dp=None)
    check = result.checks.get("opendss_max_voltage_mismatch_pu")
    row.update(status=result.status.value, objective=result.objective, build_seconds=build,
               solve_seconds=wall - build - verify, verify_seconds=verify,
               regime_rounds=result.solver_stats.get("regime_rounds"),
               max_dv_opendss_pu=None if check is None else float(check.value))
    return row


def _opendss_bus_voltages(feeder) -> dict:
    """OpenDSS's voltage (pu) of every node at the file's loads, by ``(bus, phase)``."""
    reference = opendss_reference(feeder, [1.0])
    return {(bus.lower(), int(phase)): float(v)
            for (bus, phase), v in zip(feeder.bus_phases, reference["v_pu"][0], strict=True)}


def distopf_row(config: dict) -> dict:
    """distopf's LinDist3Flow OPF of IEEE 123, one per step, and its voltages' error against
    OpenDSS at the file's loads, beside ours; a row saying why when distopf is missing."""
    row = dict(config, feeder=f"{FEEDER}-3ph")
    if importlib.util.find_spec("distopf") is None:
        return dict(row, status="skipped: distopf is not installed (pip install "
                    "'hybrid[bench]')")
    import distopf  # optional: the peer's package, only for this row

    path = Path(OPENDSS_DATA) / THREE_PHASE_LIBRARY[FEEDER][1]
    started = time.perf_counter()
    case = distopf.create_case(path, model_type="dss", n_steps=1)
    case.bus_data["v_min"], case.bus_data["v_max"] = 0.8, 1.2  # no binding limit: a flow
    row["build_seconds"] = time.perf_counter() - started
    started = time.perf_counter()
    for _ in range(config["steps"]):
        result = case.run_opf(objective="loss", wrapper="matrix")
    row["solve_seconds"] = time.perf_counter() - started
    row.update(status="optimal" if result.converged else "failed")
    # against OpenDSS at its settled regulator taps (the library feeder's), and at the taps as
    # the file writes them (which distopf's reader takes)
    for suffix, feeder in (("", load(FEEDER)),
                           ("_file_taps", from_opendss(path, name=FEEDER, taps="file"))):
        errors = _errors(feeder, result.voltages)
        row.update({f"max_dv_opendss{suffix}_pu": errors["distopf"],
                    f"lindist3flow_dv_opendss{suffix}_pu": errors["lindist3flow"],
                    f"exact_dv_opendss{suffix}_pu": errors["exact"],
                    "distopf_nodes_compared": errors["nodes"], "buses": feeder.n_buses})
    return row


def _errors(feeder, theirs) -> dict:
    """Largest per-phase voltage differences from OpenDSS on ``feeder`` at the file's loads:
    distopf's voltages ``theirs`` (its result table), our LinDist3Flow's and the exact
    model's."""
    reference = _opendss_bus_voltages(feeder)
    errors = [abs(float(getattr(r, letter)) - reference[(str(r.name).lower(), number)])
              for r in theirs.itertuples() for letter, number in (("a", 1), ("b", 2), ("c", 3))
              if (str(r.name).lower(), number) in reference]
    dss = np.array([reference[(bus.lower(), int(phase))] for bus, phase in feeder.bus_phases])
    return {"distopf": float(max(errors)), "nodes": len(errors),
            "lindist3flow": float(np.abs(lindist3flow_v_pu(feeder)[0] - dss).max()),
            "exact": float(np.abs(power_flow_3ph(feeder).v_pu[0] - dss).max())}


def configurations(quick: bool) -> list[dict]:
    """The three-phase rows of ``hybrid bench scale``."""
    steps = 24 if quick else 96
    return [{"feeder": f"{FEEDER}-3ph", "steps": steps, "method": method}
            for method in ("decomposed", "nlp", "distopf")]


def add_ratios(rows: list[dict]) -> None:
    """Each row's ``total_seconds`` (build plus solve), ``vs_decomposed`` (its total over the
    decomposed solver's on the same feeder) and ``objective_gap`` (relative to the decomposed
    solver's objective), in place; skipped rows get none."""
    decomposed = {r["feeder"]: r for r in rows if r["method"] == "decomposed"}
    for r in rows:
        if "solve_seconds" in r:
            r["total_seconds"] = r["build_seconds"] + r["solve_seconds"]
    for r in rows:
        mine = decomposed.get(r["feeder"])
        if mine is None or "total_seconds" not in r:
            continue
        r["vs_decomposed"] = r["total_seconds"] / mine["total_seconds"]
        if r.get("objective") is not None:
            r["objective_gap"] = (r["objective"] - mine["objective"]) / abs(mine["objective"])


COLUMNS = ("feeder", "buses", "steps", "ensembles", "method", "status", "outer", "inner",
           "build_seconds", "solve_seconds", "total_seconds", "vs_decomposed", "objective",
           "objective_gap", "regime_rounds", "max_dv_opendss_pu", "lindist3flow_dv_opendss_pu",
           "exact_dv_opendss_pu", "max_dv_opendss_file_taps_pu",
           "lindist3flow_dv_opendss_file_taps_pu")


def run(quick: bool = False, json_path: Path | None = None) -> list[dict]:
    """The three-phase rows alone (``hybrid bench scale-three-phase``), each in a fresh
    process; print and return them."""
    console = Console(width=240)
    context = multiprocessing.get_context("spawn")
    rows = []
    for config in configurations(quick):
        with context.Pool(1) as pool:
            rows.append(pool.apply(run_row, (config,)))
        console.log(f"{config} done: {rows[-1].get('status')}")
    add_ratios(rows)
    table = Table(title="three-phase: decomposed, NLP and distopf's LinDist3Flow OPF")
    for column in COLUMNS:
        table.add_column(column.replace("_seconds", " s").replace("_", " "), justify="right")
    for r in rows:
        table.add_row(*(_cell(r.get(column)) for column in COLUMNS))
    console.print(table)
    if json_path is not None:
        write_rows(rows, json_path)
    return rows


def _cell(value) -> str:
    if isinstance(value, float):
        return f"{value:.10g}" if abs(value) >= 1000 else f"{value:.3g}"
    return "-" if value is None else str(value)
