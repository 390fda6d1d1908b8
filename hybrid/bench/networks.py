"""``hybrid bench networks``: the branch-flow sweep against a loop of pandapower power flows.

For ``ieee33``, ``ieee69`` and seeded synthetic feeders of 1,000 and 10,000 buses
(:func:`networks.synthetic`, seeds 1) over 96 steps (24 with ``--quick``, and no 10,000-bus
feeder), one random load profile (each bus and step at a uniform 0.3-1.3 of its nominal load,
nominal power factor), up to four ways:

- ``sweep``: :func:`networks.sweep.power_flow`, all steps in one call;
- ``reference``: :func:`networks.reference.reference_power_flow` (pandapower Newton-Raphson on
  its recycled model, the steps after the first batched, tolerance 1e-10 MVA);
- ``reference step by step``: the same with ``batch_buses=0``: one ``runpp`` per step;
- ``reference numba``: the same with pandapower's numba kernels, when numba is installed;
- ``runpp loop``: the plain loop a user would write: set the loads, ``pandapower.runpp(net)``
  with its defaults, read ``res_bus`` (library feeders only).

Then the time to split each multi-feeder library net into its feeders and convert them
(:func:`networks.load_feeders`, the net already built), medians over repeats; then the
three-phase power flow against OpenDSS (:mod:`hybrid.bench.threephase`).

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
import pandapower as pp
from rich.table import Table

import networks.reference as reference_module
from hybrid.bench import write_rows
from hybrid.bench.threephase import format_value as _format
from hybrid.bench.threephase import rows as three_phase_rows
from hybrid.bench.threephase import table as three_phase_table
from hybrid.cli.console import console as make_console
from networks.library import create_net
from networks.load import load, load_feeders
from networks.reference import reference_power_flow
from networks.sweep import power_flow
from networks.synthetic import synthetic

FEEDERS = ("ieee33", "ieee69")
SYNTHETIC = (1000, 10000)
MULTI_FEEDER = ("mv-oberrhein", "lv-schutterwald", "lv-schutterwald-hp")


def _profile(feeder, n_steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """``(n_steps, n)`` loads: uniform 0.3-1.3 of nominal per bus and step, nominal power factor."""
    scale = np.random.default_rng(seed).uniform(0.3, 1.3, size=(n_steps, feeder.n_buses))
    return scale * feeder.p_load_mw, scale * feeder.q_load_mvar


def _runpp_loop(feeder, p_mw: np.ndarray, q_mvar: np.ndarray) -> np.ndarray:
    """Plain pandapower loop: one load per bus, ``runpp`` with defaults at every step."""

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


def _feeder_rows(feeder, n_steps: int, sweep_repeats: int, pandapower_repeats: int,
                 plain_loop: bool = True) -> list[dict]:

    p_mw, q_mvar = _profile(feeder, n_steps)
    power_flow(feeder, p_mw, q_mvar)  # build and cache the tree operators
    sweep_s, sweep_best, sweep = _timed(lambda: power_flow(feeder, p_mw, q_mvar), sweep_repeats)
    common = {"feeder": feeder.name, "n_buses": feeder.n_buses, "steps": n_steps}
    rows = [{**common, "method": "sweep", "repeats": sweep_repeats, "median_s": sweep_s,
             "best_s": sweep_best, "per_step_ms": sweep_s / n_steps * 1e3, "x_sweep": 1.0,
             "iterations_max": int(sweep.iterations.max()), "max_dv_pu": 0.0,
             "max_mismatch_pu": sweep.max_mismatch}]
    variants = [("reference", {"numba": False}),
                ("reference step by step", {"numba": False, "batch_buses": 0})]
    if reference_module.numba_available():
        variants.append(("reference numba", {"numba": True}))
    for method, settings in variants:
        reference_power_flow(feeder, p_mw[:1], q_mvar[:1], **settings)  # numba compiles once
        seconds, best, reference = _timed(
            lambda settings=settings: reference_power_flow(feeder, p_mw, q_mvar, **settings),
            pandapower_repeats)
        rows.append({**common, "method": method, "repeats": pandapower_repeats,
                     "median_s": seconds, "best_s": best,
                     "per_step_ms": seconds / n_steps * 1e3, "x_sweep": seconds / sweep_s,
                     "iterations_max": int(reference.iterations.max()),
                     "max_dv_pu": float(np.abs(reference.v_pu - sweep.v_pu).max()),
                     "max_mismatch_pu": reference.max_mismatch})
    if plain_loop:
        loop_s, loop_best, loop_v = _timed(lambda: _runpp_loop(feeder, p_mw, q_mvar),
                                           pandapower_repeats)
        rows.append({**common, "method": "runpp loop", "repeats": pandapower_repeats,
                     "median_s": loop_s, "best_s": loop_best,
                     "per_step_ms": loop_s / n_steps * 1e3, "x_sweep": loop_s / sweep_s,
                     "iterations_max": None,
                     "max_dv_pu": float(np.abs(loop_v - sweep.v_pu).max()),
                     "max_mismatch_pu": None})
    return rows


def _split_rows(repeats: int) -> list[dict]:
    """Seconds to split and convert each multi-feeder library net (already built)."""

    rows = []
    for name in MULTI_FEEDER:
        net = create_net(name)
        seconds, best, parts = _timed(lambda net=net, name=name: load_feeders(net, name=name),
                                      repeats)
        rows.append({"net": name, "buses": len(net.bus), "feeders": len(parts),
                     "repeats": repeats, "median_s": seconds, "best_s": best})
    return rows


def run(quick: bool = False, json_path: Path | None = None) -> list[dict]:
    """Time the three power flows on each feeder; print a table and return its rows."""


    n_steps = 24 if quick else 96
    sweep_repeats, pandapower_repeats = (5, 1) if quick else (20, 3)
    rows = []
    for name in FEEDERS:
        rows += _feeder_rows(load(name), n_steps, sweep_repeats, pandapower_repeats)
    for n_buses in SYNTHETIC[:1] if quick else SYNTHETIC:
        feeder = load(synthetic(n_buses, seed=1))
        rows += _feeder_rows(feeder, n_steps, max(3, sweep_repeats // 4), 1, plain_loop=False)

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
    console = make_console()
    console.width = max(console.width, 120)
    console.print(table)

    split = _split_rows(1 if quick else 3)
    split_table = Table(title="split and convert (networks.load_feeders), medians")
    for header in ("net", "buses", "feeders", "repeats", "median ms", "best ms"):
        split_table.add_column(header, justify="right")
    for row in split:
        split_table.add_row(row["net"], str(row["buses"]), str(row["feeders"]),
                            str(row["repeats"]), _format(row["median_s"] * 1e3),
                            _format(row["best_s"] * 1e3))
    console.print(split_table)
    rows += [{"kind": "split", **row} for row in split]

    three_phase = three_phase_rows(quick)
    console.print(three_phase_table(three_phase))
    rows += three_phase
    if json_path is not None:
        write_rows(rows, json_path)
    return rows
