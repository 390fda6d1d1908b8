"""``hybrid bench conditioning``: the NLP on LV feeders, per unit of the feeder's own base
against per unit of ``net.sn_mva``.

The feeders' power base is chosen from their own loads (:func:`networks.convert.per_unit_base_mva`,
a power of ten near the total nominal load); pandapower nets often carry a transmission-level
``sn_mva`` instead (100 MVA on the 0.2 MVA IEEE European LV feeder), which leaves loads of 1e-5
pu and squared currents of 1e-10 pu next to their bounds. Each row is the standard instance
(:func:`hybrid.instances.standard_problem`, air conditioners at 40 % of each load, v_min 0.9 pu)
on one feeder and horizon, solved by the NLP in a fresh process, with the feeder converted
either way; runs are capped at ``MAX_WALL_SECONDS``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import networks.convert
from hybrid.bench import print_table, run_isolated, write_rows
from hybrid.instances import standard_problem
from hybrid.ipopt_settings import IpoptSettings
from hybrid.options import HybridOptions, NLPSettings
from hybrid.solve import solve_hybrid
from networks.library import create_net

FEEDERS = ("kerber-landnetz", "dickert-lv", "ieee-european-lv")
MAX_WALL_SECONDS = 600.0


def _run_one(config: dict) -> dict:

    sn_mva = float(create_net(config["feeder"]).sn_mva)
    if config["base"] == "net.sn_mva":
        networks.convert.per_unit_base_mva = lambda *args, **kwargs: sn_mva
    feeder = networks.load(config["feeder"])
    problem = standard_problem(feeder, n_steps=config["steps"], step_minutes=1440 / config["steps"],
                               v_min_pu=0.9, v_max_pu=1.1)
    options = HybridOptions(method="nlp", verify=False, nlp=NLPSettings(
        ipopt=IpoptSettings(max_wall_time=MAX_WALL_SECONDS)))
    started = time.perf_counter()
    result = solve_hybrid(problem, options)
    return {
        "feeder": config["feeder"], "buses": feeder.n_buses, "steps": config["steps"],
        "base": config["base"], "base_mva": feeder.base_mva, "status": result.status.value,
        "iterations": result.iterations, "wall_seconds": time.perf_counter() - started,
        "objective": result.objective,
    }


def run(quick: bool = False, json_path: Path | None = None, repeats: int | None = None
        ) -> list[dict]:
    """Every feeder, horizon and base once in a fresh process; print and return the rows."""
    steps = (24,) if quick else (24, 96)
    rows = []
    for n_steps in steps:  # every feeder's short day first: the 96-step rows are the long ones
        for feeder in FEEDERS[:2] if quick else FEEDERS:
            for base in ("own", "net.sn_mva"):
                config = {"feeder": feeder, "steps": n_steps, "base": base}
                rows.append(run_isolated(_run_one, config, repeats or 1)[-1])
                print(" ".join(f"{key}={value}" for key, value in rows[-1].items()), flush=True)
    own = {(r["feeder"], r["steps"]): r["wall_seconds"] for r in rows if r["base"] == "own"}
    for row in rows:
        row["vs_own"] = row["wall_seconds"] / own[(row["feeder"], row["steps"])]
    columns = ["feeder", "buses", "steps", "base", "base_mva", "status", "iterations",
               "wall_seconds", "vs_own", "objective"]
    print_table(f"NLP per unit of the feeder's own base and of net.sn_mva, {os.cpu_count()} "
                f"cores, capped at {MAX_WALL_SECONDS:g} s", rows, columns,
                {"base_mva": "base MVA", "wall_seconds": "wall s", "vs_own": "vs own base"})
    if json_path is not None:
        write_rows(rows, json_path)
    return rows
