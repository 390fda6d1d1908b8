"""``hybrid bench command``: ``hybrid solve`` end to end against its own solve and verification.

The instance is a case file written for the run: the seeded synthetic 20 kV net of
:func:`hybrid.bench.scale.synthetic_net` (1,000 buses; 300 with ``--quick``) as a pandapower
JSON file, an air-conditioner ensemble at every load bus (40 % of the bus's peak load, the
shipped residential load shape and summer prices, 96 quarter hours), price mode, solved by
the decomposed solver, and a lower voltage limit that binds: :data:`V_MIN_MARGIN_PU` above the
lowest voltage of the same day solved without it.

Each repeat runs ``hybrid solve CASE --out DIR --quiet`` in a fresh process and times it from
outside (``wall``: the interpreter's start, the imports, reading the case and the feeder, the
solve, the pandapower verification, writing the whole results folder with its figures).
``solve`` (build plus solve) and ``verify`` are what that run's ``summary.json`` records;
``rest = wall - solve - verify``; ``x solve`` is ``wall / (solve + verify)``, the cost of the
command over the work it exists for. ``cpu`` is the processor time of the command and its
children (the figures' process), user plus system, and ``load`` the one-minute load average
when the run started: on a shared machine, read ``wall`` against them. Medians over the
repeats.
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandapower as pp
import pandas as pd

from hybrid.bench import print_table, write_rows
from hybrid.bench.scale import synthetic_net
from hybrid.cases import load_case
from hybrid.decomposed import solve_decomposed

V_MIN_MARGIN_PU = 0.004
"""The binding lower limit: this much above the lowest voltage of the day without it."""

CASES_DIR = Path(__file__).resolve().parents[2] / "cases"

CASE_TEMPLATE = """\
name = "bench-command-{n}"
description = "synthetic {n}-bus 20 kV net, an AC ensemble at every load bus, binding v_min"
[feeder]
source = "net.json"
[horizon]
steps = 96
step_minutes = 15
start_hour = 0.0
[prices]
profile = "{cases}/prices-summer-day.csv"
[base_load]
profile = "{cases}/load-residential-day.csv"
column = "shape"
[[ensembles]]
name = "ac"
buses = "all-loaded"
share_of_peak_load = 0.4
welfare_weight_per_nat = 0.05
[ensembles.chain.tcl]
rated_power_kw = 5.6
ambient_degc = 32.0
[limits]
v_min_pu = {v_min}
v_max_pu = 1.10
[mode]
kind = "price"
[solver]
method = "decomposed"
"""


def write_case(folder: Path, n_buses: int, v_min_pu: float) -> Path:
    """The case file (and its ``net.json``) of the module docstring in ``folder``."""
    case = folder / "case.toml"
    case.write_text(CASE_TEMPLATE.format(n=n_buses, cases=CASES_DIR.as_posix(),
                                         v_min=f"{v_min_pu:.6f}"), encoding="utf-8")
    return case


def binding_case(folder: Path, n_buses: int) -> tuple[Path, float]:
    """Write the instance with a limit :data:`V_MIN_MARGIN_PU` above the free day's lowest
    voltage; returns the case file and that limit, pu (to the 6 decimals written)."""
    pp.to_json(synthetic_net(n_buses, seed=0), str(folder / "net.json"))
    free = load_case(write_case(folder, n_buses, 0.8)).problem()
    solution = solve_decomposed(free)
    if solution.status != "optimal":
        raise RuntimeError(f"the free day is {solution.status}: {solution.message}")
    v_min = round(float(np.sqrt(solution.values["v"]).min()) + V_MIN_MARGIN_PU, 6)
    return write_case(folder, n_buses, v_min), v_min


def time_command(case: Path, out: Path, v_min_pu: float) -> dict:
    """One ``hybrid solve`` in a fresh process: wall time and the run's own solve and
    verification times (s), its status and the bus-steps at the lower limit (within 1e-7 pu)."""
    load = os.getloadavg()[0]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    started = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "hybrid", "solve", str(case), "--out", str(out),
                          "--quiet"], capture_output=True, text=True, check=False)
    wall = time.perf_counter() - started
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if run.returncode != 0:
        raise RuntimeError(f"hybrid solve exited {run.returncode}: {run.stderr[-2000:]}")
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    solve = float(summary["build_seconds"]) + float(summary["solve_seconds"])
    verify = float(summary["verify_seconds"])
    v_pu = pd.read_csv(out / "nodes.csv", usecols=["v_pu"])["v_pu"].to_numpy()
    return {"wall_s": wall, "solve_s": solve, "verify_s": verify,
            "rest_s": wall - solve - verify, "x_solve": wall / (solve + verify),
            "cpu_s": cpu, "load": load,
            "status": summary["status"], "method": summary["method"],
            "at_v_min": int((v_pu <= v_min_pu + 1e-7).sum()),
            "folder_mb": sum(p.stat().st_size for p in out.iterdir()) / 1e6}


def run(quick: bool = False, json_path: Path | None = None, repeats: int | None = None
        ) -> list[dict]:
    """Time the command (module docstring), print the table and return the rows (one per
    repeat, then the median row)."""
    n_buses = 300 if quick else 1000
    with tempfile.TemporaryDirectory(prefix="hybrid-bench-command-") as tmp:
        folder = Path(tmp)
        case, v_min = binding_case(folder, n_buses)
        rows = [dict(time_command(case, folder / f"out{r}", v_min), repeat=r + 1,
                     buses=n_buses, v_min_pu=v_min) for r in range(repeats or 1)]
    median = {key: statistics.median(row[key] for row in rows)
              for key in ("wall_s", "solve_s", "verify_s", "rest_s", "x_solve", "cpu_s", "load",
                          "folder_mb")}
    rows.append(dict(median, repeat="median", buses=n_buses, v_min_pu=v_min,
                     status=rows[0]["status"], method=rows[0]["method"],
                     at_v_min=rows[0]["at_v_min"]))
    print_table(f"hybrid solve end to end: {n_buses} buses x 96 steps, binding v_min "
                f"{v_min:.4f} pu", rows,
                ["repeat", "status", "method", "wall_s", "solve_s", "verify_s", "rest_s",
                 "x_solve", "cpu_s", "load", "at_v_min", "folder_mb"])
    if json_path is not None:
        write_rows(rows, json_path)
    return rows
