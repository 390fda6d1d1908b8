"""Rows of ``hybrid bench networks`` for the three-phase power flow against OpenDSS.

Two feeders over 96 steps (24 with ``--quick``), the load of every node scaled at step ``t`` by
one day curve ``m_t = 0.6 + 0.5 sin(2 pi t / T)**2`` (so that OpenDSS's ``Set LoadMult`` gives
the same loads):

- ``ieee123`` (the library feeder, regulators at OpenDSS's settled taps);
- a 10,000-bus synthetic three-phase feeder (:func:`networks.threephase.synthetic.synthetic_3ph`,
  seed 1; 1,000 buses with ``--quick``), given to OpenDSS as the same circuit written by
  :func:`~networks.threephase.synthetic.synthetic_dss`.

Methods: ``three-phase`` is :func:`networks.power_flow` on the three-phase feeder, all steps in
one call (tolerance 1e-12 pu); ``OpenDSS 1e-12`` and ``OpenDSS default`` are OpenDSS's own
snapshot solves through OpenDSSDirect, one per step (``Set LoadMult``, ``Solve``), at
tolerance 1e-12 and at OpenDSS's default 1e-4; only the solves are timed. Medians over repeats
in this process; ``x 3ph`` is a method's median over the three-phase power flow's;
``max |dv|`` the largest per-phase voltage difference from it.
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.table import Table

import networks
from networks import power_flow
from networks.threephase.references import opendss_reference
from networks.threephase.synthetic import synthetic_3ph, synthetic_dss


def _day(n_steps: int) -> np.ndarray:
    return 0.6 + 0.5 * np.sin(2 * np.pi * np.arange(n_steps) / n_steps) ** 2


def _median(function, repeats: int):
    seconds, value = [], None
    for _ in range(repeats):
        started = time.perf_counter()
        value = function()
        seconds.append(time.perf_counter() - started)
    return statistics.median(seconds), min(seconds), value


def _rows_for(feeder, n_steps: int, repeats: int) -> list[dict]:

    mult = _day(n_steps)
    p, q = mult[:, None] * feeder.p_load_mw, mult[:, None] * feeder.q_load_mvar
    power_flow(feeder, p[:1], q[:1])  # build and cache the factorisation
    ours_s, ours_best, ours = _median(lambda: power_flow(feeder, p, q), repeats)
    common = {"kind": "three-phase", "feeder": feeder.name, "n_buses": feeder.n_buses,
              "n_nodes": feeder.n_nodes, "steps": n_steps}
    rows = [{**common, "method": "three-phase", "repeats": repeats, "median_s": ours_s,
             "best_s": ours_best, "x_3ph": 1.0, "iterations_max": int(ours.iterations.max()),
             "max_dv_pu": 0.0}]
    for method, tolerance in (("OpenDSS 1e-12", 1e-12), ("OpenDSS default", 1e-4)):
        runs = [opendss_reference(feeder, mult, tolerance=tolerance, currents=False)
                for _ in range(repeats)]
        seconds = [run["seconds"] for run in runs]
        rows.append({**common, "method": method, "repeats": repeats,
                     "median_s": statistics.median(seconds), "best_s": min(seconds),
                     "x_3ph": statistics.median(seconds) / ours_s,
                     "iterations_max": int(runs[-1]["iterations"].max()),
                     "max_dv_pu": float(np.abs(runs[-1]["v_pu"] - ours.v_pu).max())})
    return rows


def rows(quick: bool = False) -> list[dict]:
    """The three-phase rows (see the module docstring)."""

    n_steps = 24 if quick else 96
    repeats = 3 if quick else 5
    out = _rows_for(networks.load("ieee123"), n_steps, repeats)
    n_buses = 1000 if quick else 10000
    feeder = synthetic_3ph(n_buses, seed=1)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "synthetic.dss"
        path.write_text(synthetic_dss(n_buses, seed=1), encoding="utf-8")
        feeder = dataclasses.replace(feeder, source_file=str(path))
        out += _rows_for(feeder, n_steps, 1)
    return out


def table(rows_: list[dict]):
    """A rich table of the rows."""

    table_ = Table(title="three-phase power flow against OpenDSS, medians")
    columns = {"feeder": "feeder", "n_buses": "buses", "n_nodes": "nodes", "steps": "steps",
               "method": "method", "repeats": "repeats", "median_s": "median ms",
               "best_s": "best ms", "x_3ph": "x 3ph", "iterations_max": "max iter",
               "max_dv_pu": "max |dv| pu"}
    for header in columns.values():
        table_.add_column(header, justify="right")
    for row in rows_:
        table_.add_row(*(format_value(row[c] * 1e3 if c.endswith("_s") else row[c])
                         for c in columns))
    return table_


def format_value(value) -> str:
    """A table cell: ``-`` for none, three significant digits for a float."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}"
    return str(value)
