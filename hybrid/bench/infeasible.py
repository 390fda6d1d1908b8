"""``hybrid bench infeasible``: how long it takes to say "infeasible", against a feasible solve.

Each pair is one shipped case as shipped (feasible) and with one override that makes it
infeasible: obviously (limits that fail even at the devices' extremes, which the certificate of
:mod:`hybrid.feasibility` proves before any NLP) or subtly (only the elastic problem can tell).
Every run is the whole ``solve_hybrid`` (verification included when it runs) with the case's own
options, in a fresh process, ``repeats`` times; ``path`` is how the NLP backend got there
(``certificate``: proven before any NLP, then the elastic problem; ``strict``;
``strict+elastic``: the strict solve failed, then the elastic problem; ``elastic``: elastic
first); ``vs feasible`` is a row's median wall time divided by that of its case's feasible run
in the same command. The target: an infeasible case ends within 1.5 times its feasible twin.
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

from hybrid.bench import print_table, run_isolated, write_rows
from hybrid.cases import load_case
from hybrid.solve import solve_hybrid

CASES = Path(__file__).resolve().parents[2] / "cases"

PAIRS = (
    ("ieee33-voltage-limited-dr", None, "feasible"),
    ("ieee33-voltage-limited-dr", {"v_min_pu": 0.995}, "obvious"),
    ("ieee33-voltage-limited-dr", {"v_min_pu": 0.925}, "subtle"),
    ("ieee33-voltage-limited-dr", {"v_min_pu": 0.925, "solver.elastic_first": False},
     "subtle, strict first"),
    ("ieee33-price-response", None, "feasible"),
    ("ieee33-price-response", {"v_min_pu": 0.95}, "obvious"),
    ("kerber-lv-current-limits", None, "feasible"),
    ("kerber-lv-current-limits", {"load_scale": 3.0}, "obvious"),
    ("kerber-lv-current-limits", {"load_scale": 2.2}, "subtle"),
    ("kerber-lv-current-limits", {"load_scale": 2.2, "solver.elastic_first": False},
     "subtle, strict first"),
)
"""``(case, overrides, kind)``: the feasible twin first, then its infeasible variants (the
subtle ones also with the strict problem first, the policy before ``elastic_first = "auto"``)."""


def _run_one(config: dict) -> dict:

    case = load_case(CASES / f"{config['case']}.toml")
    overrides = config["overrides"]
    if config.get("window"):
        overrides = {**(overrides or {}), "window": config["window"]}
    problem, options = case.problem(overrides), case.options(overrides)
    started = time.perf_counter()
    result = solve_hybrid(problem, options)
    seconds = time.perf_counter() - started
    timings = result.timings
    return {
        "case": config["case"], "kind": config["kind"],
        "override": ", ".join(f"{k}={v}" for k, v in (config["overrides"] or {}).items()) or "-",
        "status": result.status.value, "path": result.solver_stats.get("path", "-"),
        "iterations": result.iterations,
        "certificate_seconds": timings.get("certificate"), "wall_seconds": seconds,
        "diagnosed": 0 if result.diagnosis is None else int(len(result.diagnosis.table)),
    }


def run(quick: bool = False, json_path: Path | None = None, repeats: int | None = None
        ) -> list[dict]:
    """Run every pair ``repeats`` times in fresh processes; print and return the rows."""
    repeats = repeats or 1
    rows = []
    for case, overrides, kind in PAIRS:
        config = {"case": case, "overrides": overrides, "kind": kind,
                  "window": [65, 80] if quick else None}
        runs = run_isolated(_run_one, config, repeats)
        row = dict(runs[-1])
        row["wall_seconds"] = statistics.median(r["wall_seconds"] for r in runs)
        row["repeats"] = repeats
        rows.append(row)
    feasible = {r["case"]: r["wall_seconds"] for r in rows if r["kind"] == "feasible"}
    for row in rows:
        row["vs_feasible"] = row["wall_seconds"] / feasible[row["case"]]
    columns = ["case", "kind", "override", "status", "path", "iterations",
               "certificate_seconds", "wall_seconds", "vs_feasible", "diagnosed"]
    print_table(f"infeasibility against feasibility, medians of {repeats} run(s), "
                f"{os.cpu_count()} cores{' (steps 65-80 only)' if quick else ''}", rows, columns,
                {"certificate_seconds": "certificate s", "wall_seconds": "wall s",
                 "vs_feasible": "vs feasible",
                 "diagnosed": "rows"})
    if json_path is not None:
        write_rows(rows, json_path)
    return rows
