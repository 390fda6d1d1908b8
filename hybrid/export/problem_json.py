"""``problem.json``: what a results folder keeps of the problem (schema ``hybrid/problem``;
columns in docs/outputs.md).

:func:`problem_document` writes a solved result's feeder (per-unit data), forecast base load,
prices, request, limits, each ensemble's power factor and the forecast model;
:func:`read_problem` reads it back as arrays and a :class:`~networks.feeder.Feeder`; a
three-phase result's (``"three_phase": true``) keeps its
:class:`~networks.threephase.ThreePhaseFeeder` whole and the limits per node, bus and conductor.
"""

from __future__ import annotations

import json
from functools import singledispatch
from pathlib import Path

import numpy as np

from hybrid.errors import InputError
from hybrid.export.feeder_json import (
    phase_loads_document,
    read_phase_loads,
    read_three_phase_feeder,
    three_phase_feeder_document,
)
from hybrid.export.tables import json_ready
from hybrid.forecast import ForecastError
from hybrid.operation.schedule import q_per_p_of, schedule_of_result
from hybrid.operation.three_phase import three_phase_schedule
from hybrid.results import HybridResult
from hybrid.results.three_phase import ThreePhaseHybridResult
from networks.feeder import Feeder

PROBLEM_FILE = "problem.json"
PROBLEM_SCHEMA = "hybrid/problem"
PROBLEM_SCHEMA_VERSION = 1
_FEEDER_ARRAYS = ("buses", "vn_kv", "parent", "r_pu", "x_pu", "tap", "i_max_pu", "g_pu", "b_pu",
                  "p_load_mw", "q_load_mvar")


# --------------------------------------------------------------------- problem.json
@singledispatch
def problem_document(result: HybridResult) -> dict | None:
    """The ``problem.json`` of a solved result: the feeder's per-unit data, the forecast base
    load, prices, request, limits, each ensemble's power factor and the forecast model
    (JSON-ready; ``inf`` ratings as ``null``)."""
    schedule = schedule_of_result(result)
    feeder = result.feeder
    T = result.n_steps
    forecast = result.forecast
    return json_ready({
        "schema": PROBLEM_SCHEMA, "schema_version": PROBLEM_SCHEMA_VERSION,
        "case": result.name, "mode": result.mode, "step_minutes": float(result.step_minutes),
        "start_hour": float(result.start_hour),
        "feeder": {
            "name": feeder.name, "base_mva": float(feeder.base_mva),
            "v_root_pu": float(feeder.v_root_pu), "bus_names": list(feeder.bus_names),
            "branch_elements": [[str(k), int(i)] for k, i in feeder.branch_elements],
            "merged": {str(k): int(v) for k, v in feeder.merged.items()},
            **{key: np.asarray(getattr(feeder, key)) for key in _FEEDER_ARRAYS},
        },
        "base_p_mw": schedule.base_p_mw, "base_q_mvar": schedule.base_q_mvar,
        "price_per_mwh": np.asarray(result.price_per_mwh, float),
        "request_mw": (np.asarray(result.request_mw, float) if result.request_mw is not None
                       else np.full(T, np.nan)),
        "v_min_pu": result.v_min_pu, "v_max_pu": result.v_max_pu, "i_max_pu": result.i_max_pu,
        "v_margin_pu": result.v_margin_pu,
        "violation_probability": result.violation_probability,
        "forecast": None if forecast is None else {
            key: float(getattr(forecast, key)) for key in
            ("base_load_rel_std", "price_rel_std", "autocorrelation", "bus_correlation")},
        "ensembles": [{"name": e.name, "bus": int(e.bus), "q_per_p": q_per_p_of(e)}
                      for e in result.ensembles],
    })


def _array(document: dict, key: str, where: Path, missing: float = np.nan) -> np.ndarray:
    if key not in document:
        raise InputError(f"{where}: key {key!r} missing")
    value = document[key]
    return np.array(_nulls(value, missing), dtype=float)


def _nulls(value, missing: float):
    if isinstance(value, list):
        return [_nulls(v, missing) for v in value]
    return missing if value is None else value


def read_problem(path: str | Path) -> dict:
    """``problem.json`` as a dict with its arrays as numpy arrays and ``feeder`` a
    :class:`~networks.feeder.Feeder` (without a pandapower net)."""
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: not found; results folders written before problem.json "
                         f"existed cannot be simulated: solve the case again") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if document.get("schema") != PROBLEM_SCHEMA or \
            document.get("schema_version") != PROBLEM_SCHEMA_VERSION:
        raise InputError(f"{path}: expected schema {PROBLEM_SCHEMA!r} version "
                         f"{PROBLEM_SCHEMA_VERSION}, got {document.get('schema')!r} version "
                         f"{document.get('schema_version')!r}")
    try:
        if document.get("three_phase"):
            return _three_phase_arrays(document, path)
        return _problem_arrays(document, path)
    except InputError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: damaged ({type(exc).__name__}: {exc})") from None


def _problem_arrays(document: dict, path: Path) -> dict:
    f = document["feeder"]
    arrays = {key: _array(f, key, path, np.inf) for key in _FEEDER_ARRAYS}
    feeder = Feeder(
        name=f["name"], base_mva=float(f["base_mva"]),
        buses=arrays["buses"].astype(int), bus_names=tuple(f["bus_names"]),
        vn_kv=arrays["vn_kv"], v_root_pu=float(f["v_root_pu"]),
        parent=arrays["parent"].astype(int), r_pu=arrays["r_pu"], x_pu=arrays["x_pu"],
        tap=arrays["tap"], i_max_pu=arrays["i_max_pu"], g_pu=arrays["g_pu"], b_pu=arrays["b_pu"],
        p_load_mw=arrays["p_load_mw"], q_load_mvar=arrays["q_load_mvar"],
        branch_elements=tuple((str(k), int(i)) for k, i in f["branch_elements"]),
        merged={int(k): int(v) for k, v in f["merged"].items()})
    out = dict(document)
    out["feeder"] = feeder
    for key in ("base_p_mw", "base_q_mvar", "price_per_mwh", "request_mw", "v_min_pu",
                "v_max_pu"):
        out[key] = _array(document, key, path)
    out["i_max_pu"] = _array(document, "i_max_pu", path, np.inf)
    forecast = document.get("forecast")
    out["forecast"] = None if forecast is None else ForecastError(**forecast)
    return out


@problem_document.register(ThreePhaseHybridResult)
def three_phase_problem_document(result: ThreePhaseHybridResult) -> dict:
    """The ``problem.json`` of a solved three-phase result (``"three_phase": true``): the
    feeder (:mod:`hybrid.export.feeder_json`), the base loads per load entry, the ensembles'
    load entries, prices, request, the limits per node, bus and conductor, each ensemble's
    bus, phase and power factor."""
    schedule = three_phase_schedule(result)
    return json_ready({
        "schema": PROBLEM_SCHEMA, "schema_version": PROBLEM_SCHEMA_VERSION,
        "three_phase": True, "case": result.name, "mode": result.mode,
        "step_minutes": schedule.step_minutes, "start_hour": schedule.start_hour,
        "feeder": three_phase_feeder_document(result.feeder),
        "ensemble_entries": phase_loads_document(schedule.entries.loads),
        "base_p_mw": schedule.base_p_mw, "base_q_mvar": schedule.base_q_mvar,
        "price_per_mwh": schedule.price_per_mwh, "request_mw": schedule.request_mw,
        "v_min_pu": schedule.v_min_pu, "v_max_pu": schedule.v_max_pu,
        "limited": schedule.limited, "i_max_a": schedule.i_max_a,
        "vuf_max": schedule.vuf_max, "vuf_buses": list(schedule.vuf_buses),
        "forecast": None,
        "ensembles": [{"name": e.name, "bus": str(e.bus), "phase": phase,
                       "q_per_p": e.q_per_p}
                      for e, phase in zip(schedule.ensembles, schedule.phases, strict=True)],
    })


def _three_phase_arrays(document: dict, path: Path) -> dict:
    """``read_problem`` of a three-phase document: ``feeder`` a
    :class:`~networks.threephase.ThreePhaseFeeder`, ``ensemble_entries`` its
    :class:`~networks.threephase.PhaseLoads`, the arrays as numpy arrays."""
    out = dict(document)
    out["feeder"] = read_three_phase_feeder(document["feeder"])
    out["ensemble_entries"] = read_phase_loads(document["ensemble_entries"])
    for key in ("base_p_mw", "base_q_mvar", "price_per_mwh", "request_mw", "v_min_pu",
                "v_max_pu"):
        out[key] = _array(document, key, path)
    out["i_max_a"] = _array(document, "i_max_a", path, np.inf)
    out["limited"] = np.asarray(document["limited"], dtype=bool)
    out["vuf_buses"] = tuple(document["vuf_buses"])
    out["forecast"] = None
    return out
