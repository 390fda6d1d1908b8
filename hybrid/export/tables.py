"""The tabular outputs of a hybrid result: ``summary.json`` and the CSV tables.

Every function takes a :class:`hybrid.results.HybridResult` and returns plain data (a JSON-ready
``dict`` or a pandas ``DataFrame``); writing them is :mod:`hybrid.export.writer`'s job. The
columns and units are documented in ``docs/outputs.md``. Conventions: steps ``k = 1..T`` (the
interval during which devices sit in ``rho[k]``) except in the states table, which keeps the
initial distribution as step 0; buses are pandapower bus indices.
"""

from __future__ import annotations

import datetime as _dt
import math
from functools import singledispatch

import numpy as np
import pandas as pd

from hybrid.results import HybridResult
from hybrid.results.three_phase import ThreePhaseHybridResult

NODE_COLUMNS = ("step", "bus", "p_mw", "q_mvar", "v_pu", "dlmp_per_mwh")
"""The required columns of ``nodes.csv``, in order (extra columns follow them)."""
NODE_EXTRA_COLUMNS = ("base_p_mw", "ensemble_p_mw")
STATE_COLUMNS = ("step", "bus", "ensemble", "state", "probability")
ENSEMBLE_COLUMNS = ("step", "ensemble", "bus", "n_devices", "power_kw", "p_mw")
SUBSTATION_COLUMNS = ("step", "start_hour", "price_per_mwh", "request_mw", "p_head_mw",
                      "load_p_mw", "ensemble_p_mw", "losses_mw")

LIMIT_BAND_PU = 1e-5
"""A bus-step counts as *at* a voltage limit when it is within this distance of it (pu)."""


def step_hours(result: HybridResult) -> float:
    """Length of one step, hours."""
    return float(result.step_minutes) / 60.0


@singledispatch
def nodes_table(result: HybridResult) -> pd.DataFrame:
    """``nodes.csv``: one row per step and bus, the required :data:`NODE_COLUMNS` plus
    ``base_p_mw`` and ``ensemble_p_mw`` (:attr:`HybridResult.buses`); of a three-phase
    result one row per step, bus and phase (:func:`three_phase_nodes_table`)."""
    return _flat(result.buses)[list(NODE_COLUMNS + NODE_EXTRA_COLUMNS)]


@nodes_table.register(ThreePhaseHybridResult)
def three_phase_nodes_table(result: ThreePhaseHybridResult) -> pd.DataFrame:
    """``nodes.csv`` of a three-phase result: ``step, bus, phase`` (1-3), ``p_mw``,
    ``q_mvar`` (the node's wye-equivalent load), ``v_pu``, ``dlmp_per_mwh``, then
    ``ensemble_p_mw``, ``v_min_pu``, ``v_max_pu``."""
    columns = ["step", "bus", "phase", *NODE_COLUMNS[2:], *THREE_PHASE_NODE_EXTRA_COLUMNS]
    return _flat(result.buses)[columns]


THREE_PHASE_NODE_EXTRA_COLUMNS = ("ensemble_p_mw", "v_min_pu", "v_max_pu")


def states_table(result: HybridResult) -> pd.DataFrame:
    """``states.csv``: one row per step ``0..T``, bus, ensemble and state, ``probability``
    (:attr:`HybridResult.states`), step by step in the result's ensemble order."""
    table = _flat(result.states)
    if table.empty:
        return pd.DataFrame(columns=list(STATE_COLUMNS))
    return table.sort_values("step", kind="stable", ignore_index=True)[list(STATE_COLUMNS)]


@singledispatch
def branches_table(result: HybridResult) -> pd.DataFrame:
    """``branches.csv``: one row per step and branch, ``step, from_bus, to_bus, p_mw, q_mvar,
    i_pu, losses_mw`` (a branch is named by its child bus ``to_bus``; :attr:`HybridResult.
    branches`)."""
    table = _flat(result.branches).rename(columns={"branch": "to_bus"})
    return table[["step", "from_bus", "to_bus", "p_mw", "q_mvar", "i_pu", "losses_mw"]]


@branches_table.register(ThreePhaseHybridResult)
def three_phase_branches_table(result: ThreePhaseHybridResult) -> pd.DataFrame:
    """``branches.csv`` of a three-phase result: one row per step, branch element and
    conductor phase, ``i_a`` (terminal-1 current), ``i_max_a`` (rating; empty where none) and
    ``i_of_rating``."""
    return _flat(result.branches)[["step", "branch", "phase", "i_a", "i_max_a", "i_of_rating"]]


def ensembles_table(result: HybridResult) -> pd.DataFrame:
    """``ensembles.csv``: one row per step ``1..T`` and Markov ensemble, the expected
    ``power_kw`` per device and ``p_mw`` of all its ``n_devices`` devices (on a three-phase
    feeder with its ``phase`` connection after ``bus``)."""
    table = _flat(result.devices).rename(columns={"device": "ensemble"})
    columns = list(ENSEMBLE_COLUMNS)
    if "phase" in table:
        columns.insert(columns.index("bus") + 1, "phase")
    return table[table["kind"] == "markov"].reset_index(drop=True)[columns]


@singledispatch
def extra_tables(result: HybridResult) -> dict[str, pd.DataFrame]:
    """Tables a kind of result writes beside :data:`hybrid.export.writer.TABLE_FILES`: none
    for a balanced feeder; ``unbalance.csv`` for a three-phase one."""
    return {}


@extra_tables.register(ThreePhaseHybridResult)
def _three_phase_tables(result: ThreePhaseHybridResult) -> dict[str, pd.DataFrame]:
    return {"unbalance.csv": _flat(result.unbalance)[["step", "bus", "vuf", "limited"]]}


def substation_table(result: HybridResult) -> pd.DataFrame:
    """``substation.csv``: one row per step (:attr:`HybridResult.substation`)."""
    return _flat(result.substation)[list(SUBSTATION_COLUMNS)]


def _flat(table: pd.DataFrame) -> pd.DataFrame:
    """A result table with its index as columns and without the ``feeder`` level (the
    multi-feeder exports add their own ``feeder`` column)."""
    return table.reset_index().drop(columns="feeder")


def diagnosis_table(result: HybridResult) -> pd.DataFrame | None:
    """The elastic problem's violations of every limit (:attr:`hybrid.results.Diagnosis.table`),
    or ``None``."""
    return None if result.diagnosis is None else result.diagnosis.table.copy()


@singledispatch
def summary_dict(result: HybridResult) -> dict:
    """:meth:`HybridResult.summary` plus the figures an export adds (JSON-ready, no NaN).

    Added: ``case``, ``mode``, ``n_steps``, ``step_minutes``, ``n_buses``, ``n_ensembles``,
    ``import_mwh``, ``peak_import_mw``, ``ensemble_mwh``, where the lowest voltage occurs
    (``lowest_v_bus``, ``lowest_v_step``), ``buses_at_v_min`` (bus-steps within
    :data:`LIMIT_BAND_PU` of their lower limit), the request deviation in demand-response mode,
    and ``written_at`` (UTC). ``verification`` always has a ``pandapower_max_voltage_mismatch_pu``
    entry: ``null`` figures with a ``detail`` when the check was not run (an unsolved result).
    """
    data = result.summary()
    hours = step_hours(result)
    v = np.asarray(result.v_pu)[:, 1:]
    step_index, bus_index = np.unravel_index(int(np.argmin(v)), v.shape)
    at_low = v <= np.asarray(result.v_min_pu)[None, 1:] + LIMIT_BAND_PU
    data.update({
        "case": result.name,
        "mode": result.mode,
        "n_steps": result.n_steps,
        "step_minutes": float(result.step_minutes),
        "n_buses": int(np.asarray(result.bus_indices).shape[0]),
        "n_ensembles": len(result.ensembles),
        "import_mwh": float(np.sum(result.p_head_mw) * hours),
        "peak_import_mw": float(np.max(result.p_head_mw)),
        "ensemble_mwh": float(sum(np.sum(e.p_mw) for e in result.ensembles) * hours),
        "lowest_v_bus": int(np.asarray(result.bus_indices)[1:][bus_index]),
        "lowest_v_step": int(step_index + 1),
        "bus_steps_at_v_min": int(at_low.sum()),
        "written_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    })
    if data["mode"] == "demand_response":
        request = np.asarray(result.request_mw, float)
        given = np.isfinite(request)
        deviation = np.abs(np.asarray(result.p_head_mw)[given] - request[given])
        data["request_steps"] = int(given.sum())
        data["request_deviation_mwh"] = float(deviation.sum() * hours)
        data["request_max_deviation_mw"] = float(deviation.max(initial=0.0))
    if "risk" in result.solver_stats:  # risk-limited voltages: the iteration of the margins
        data["risk"] = {"violation_probability": result.violation_probability,
                        **result.solver_stats["risk"]}
    verification = data.setdefault("verification", {})
    verification.setdefault("pandapower_max_voltage_mismatch_pu", {
        "value": None, "tolerance": None, "passed": None,
        "detail": f"not run: the solve ended with status {result.status.value!r}",
    })
    return json_ready(data)


@summary_dict.register(ThreePhaseHybridResult)
def three_phase_summary_dict(result: ThreePhaseHybridResult) -> dict:
    """:func:`summary_dict` of a three-phase result: per node instead of per bus
    (``lowest_v_bus`` and ``lowest_v_phase``, ``node_steps_at_v_min``), with ``largest_vuf``
    and the nodes ``n_nodes``."""
    data = result.summary()
    hours = step_hours(result)
    v = np.where(result.limited[None, :], result.v_pu, np.inf)
    step_index = int(np.unravel_index(int(np.argmin(v)), v.shape)[0])
    at_low = (v <= result.v_min_pu[None, :] + LIMIT_BAND_PU) & result.limited[None, :]
    data.update({
        "case": result.name, "mode": result.mode, "n_steps": result.n_steps,
        "step_minutes": float(result.step_minutes), "n_buses": int(result.feeder.n_buses),
        "n_nodes": int(result.feeder.n_nodes), "n_ensembles": len(result.ensembles),
        "import_mwh": float(np.sum(result.p_head_mw) * hours),
        "peak_import_mw": float(np.max(result.p_head_mw)),
        "ensemble_mwh": float(sum(np.sum(e.p_mw) for e in result.ensembles) * hours),
        "lowest_v_step": step_index + 1, "node_steps_at_v_min": int(at_low.sum()),
        "written_at": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    })
    if result.mode == "demand_response":
        request = np.asarray(result.request_mw, float)
        given = np.isfinite(request)
        deviation = np.abs(np.asarray(result.p_head_mw)[given] - request[given])
        data.update(request_steps=int(given.sum()),
                    request_deviation_mwh=float(deviation.sum() * hours),
                    request_max_deviation_mw=float(deviation.max(initial=0.0)))
    return json_ready(data)


def json_ready(value):
    """``value`` with numpy scalars/arrays turned into Python ones and NaN/inf into ``None``
    (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, np.ndarray):
        return _array_ready(value)
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        value = float(value)
        return value if math.isfinite(value) else None
    return value


def _array_ready(values: np.ndarray):
    """:func:`json_ready` of an array, whole numeric arrays at once (``problem.json`` of a
    1,000-bus day holds 200,000 numbers: element by element took a second): nested lists of
    Python numbers, non-finite floats as ``None``."""
    if values.dtype.kind in "biu":
        return values.tolist()
    if values.dtype.kind == "f":
        finite = np.isfinite(values)
        if finite.all():
            return values.tolist()
        return np.where(finite, values.astype(object), None).tolist()
    return json_ready(values.tolist())
