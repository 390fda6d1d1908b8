"""``hybrid bench networks``: the branch-flow sweep against a loop of pandapower power flows.

For ``ieee33`` and ``ieee69`` over 96 steps (24 with ``--quick``), one random load profile (each
bus and step at a uniform 0.3-1.3 of its nominal load, nominal power factor), three ways:

- ``sweep``: :func:`networks.sweep.power_flow`, all steps in one call;
- ``reference``: :func:`networks.reference.reference_power_flow` (pandapower Newton-Raphson, one
  step after the other, recycling pandapower's internal model, tolerance 1e-10 MVA);
- ``runpp loop``: the plain loop a user would write: set the loads, ``pandapower.runpp(net)``
  with its defaults, read ``res_bus``.

Timings are medians (and the best) over repeats in this process; ``x sweep`` is a method's
median divided by the sweep's. ``max |dv|`` is the largest voltage difference of the method
from the sweep.
"""

from __future__ import annotations

import copy
import os
import statistics
import time
from pathlib import Path

import numpy as np

from hybrid.bench import write_rows

FEEDERS = ("ieee33", "ieee69")


def _profile(feeder, n_steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(n_steps, n)`` loads: uniform 0.3-1.3 of nominal per bus and step, nominal power factor."""
    scale = np.random.default_rng(seed).uniform(0.3, 1.3, size=(n_steps, feeder.n_buses))
    return scale * feeder.p_load_mw, scale * feeder.q_load_mvar


def _runpp_loop(feeder, p_mw: np.ndarray, q_mvar: np.ndarray) -> np.ndarray:
    """Plain pandapower loop: one load per bus, ``runpp`` with defaults at every step."""
    import pandapower as pp

    net = copy.deepcopy(feeder.net)
    net.load["in_service"] = False
    net.sgen["in_service"] = False
    loads = pp.create_loads(net, buses=[int(b) for b in feeder.buses], p_mw=p_mw[0],
                            q_mvar=q_mvar[0])
    v_pu = np.empty_like(p_mw)
    for t in range(p_mw.shape[0]):
        net.load.loc[loads, "p_mw"] = p_mw[t]
        net.load.loc[loads, "q_mvar"] = q_mvar[t]
        pp.runpp(net, numba=False)
        v_pu[t] = net.res_bus.vm_pu.loc[feeder.buses].to_numpy()
    return v_pu


def _timed(function, repeats: int):
    """``(median seconds, best seconds, last value)`` over ``repeats`` calls."""
    seconds = []
    for _ in range(repeats):
        started = time.perf_counter()
        value = function()
        seconds.append(time.perf_counter() - started)
    return statistics.median(seconds), min(seconds), value


def _feeder_rows(feeder, n_steps: int, sweep_repeats: int, pandapower_repeats: int
                 ) -> list[dict]:
    from networks.reference import reference_power_flow
    from networks.sweep import power_flow

    p_mw, q_mvar = _profile(feeder, n_steps)
    power_flow(feeder, p_mw, q_mvar)  # build and cache the tree operators
    sweep_s, sweep_best, sweep = _timed(lambda: power_flow(feeder, p_mw, q_mvar), sweep_repeats)
    reference_s, reference_best, reference = _timed(
        lambda: reference_power_flow(feeder, p_mw, q_mvar), pandapower_repeats)
    loop_s, loop_best, loop_v = _timed(lambda: _runpp_loop(feeder, p_mw, q_mvar),
                                       pandapower_repeats)
    common = {"feeder": feeder.name, "n_buses": feeder.n_buses, "steps": n_steps}
    return [
        {**common, "method": "sweep", "repeats": sweep_repeats, "median_s": sweep_s,
         "best_s": sweep_best,
         "per_step_ms": sweep_s / n_steps * 1e3, "x_sweep": 1.0,
         "iterations_max": int(sweep.iterations.max()), "max_dv_pu": 0.0,
         "max_mismatch_pu": sweep.max_mismatch},
        {**common, "method": "reference", "repeats": pandapower_repeats, "median_s": reference_s,
         "best_s": reference_best,
         "per_step_ms": reference_s / n_steps * 1e3, "x_sweep": reference_s / sweep_s,
         "iterations_max": int(reference.iterations.max()),
         "max_dv_pu": float(np.abs(reference.v_pu - sweep.v_pu).max()),
         "max_mismatch_pu": reference.max_mismatch},
        {**common, "method": "runpp loop", "repeats": pandapower_repeats, "median_s": loop_s,
         "best_s": loop_best,
         "per_step_ms": loop_s / n_steps * 1e3, "x_sweep": loop_s / sweep_s,
         "iterations_max": None, "max_dv_pu": float(np.abs(loop_v - sweep.v_pu).max()),
         "max_mismatch_pu": None},
    ]


def run(quick: bool = False, json_path: Path | None = None) -> list[dict]:
    """Time the three power flows on each feeder; print a table and return its rows."""
    from rich.console import Console
    from rich.table import Table

    from networks.load import load

    n_steps = 24 if quick else 96
    sweep_repeats, pandapower_repeats = (5, 1) if quick else (50, 3)
    rows = []
    for name in FEEDERS:
        rows += _feeder_rows(load(name), n_steps, sweep_repeats, pandapower_repeats)

    table = Table(title=f"power flow over {n_steps} steps, medians, {os.cpu_count()} cores")
    columns = {"feeder": "feeder", "n_buses": "buses", "steps": "steps", "method": "method",
               "repeats": "repeats", "median_s": "median ms", "best_s": "best ms",
               "x_sweep": "x sweep",
               "iterations_max": "max iter", "max_dv_pu": "max |dv| pu",
               "max_mismatch_pu": "residual pu"}
    for header in columns.values():
        table.add_column(header, justify="right")
    for row in rows:
        table.add_row(*(_format(row[c] * 1e3 if c.endswith("_s") else row[c]) for c in columns))
    console = Console()
    console.width = max(console.width, 120)
    console.print(table)
    if json_path is not None:
        write_rows(rows, json_path)
    return rows


def _format(value) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)
