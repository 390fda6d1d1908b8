"""What a simulation of a schedule needs, from a result in memory or from a results folder.

A :class:`Schedule` is the planned day of one feeder: its network, the forecast base load, the
prices, the limits, the planned import and the broadcast of every ensemble. It is built from a
:class:`hybrid.results.HybridResult` (:func:`schedule_of_result`) or read back from a results
folder (:func:`read_schedules`): the broadcast from ``signal.json`` and everything else from
``problem.json`` (schema ``hybrid/problem``, written by :func:`problem_document`; columns in
docs/outputs.md), so that a folder alone can be simulated.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from hybrid.errors import InputError
from hybrid.operation.fleet import FleetEnsemble
from hybrid.operation.forecast import ForecastError
from hybrid.problem import sum_by_bus
from hybrid.results import HybridResult
from networks.feeder import Feeder

PROBLEM_FILE = "problem.json"
PROBLEM_SCHEMA = "hybrid/problem"
PROBLEM_SCHEMA_VERSION = 1
_FEEDER_ARRAYS = ("buses", "vn_kv", "parent", "r_pu", "x_pu", "tap", "i_max_pu", "g_pu", "b_pu",
                  "p_load_mw", "q_load_mvar")


@dataclass(frozen=True, eq=False)
class Schedule:
    """One feeder's planned day (see the module docstring); arrays in feeder order.

    ``base_p_mw``, ``base_q_mvar`` ``(T, n)`` the forecast uncontrollable load (other devices'
    planned draw included); ``price_per_mwh``, ``p_head_mw`` (planned import) ``(T,)``;
    ``request_mw`` ``(T,)`` NaN where free (all NaN in price mode); ``v_min_pu``, ``v_max_pu``
    ``(n,)`` the case's limits (a simulation measures violations of these, not of any risk
    margin); ``i_max_pu`` ``(n - 1,)`` enforced ratings, ``inf`` where none.
    """

    name: str
    feeder: Feeder
    step_minutes: float
    start_hour: float
    base_p_mw: np.ndarray
    base_q_mvar: np.ndarray
    price_per_mwh: np.ndarray
    request_mw: np.ndarray
    p_head_mw: np.ndarray
    v_min_pu: np.ndarray
    v_max_pu: np.ndarray
    i_max_pu: np.ndarray
    ensembles: tuple[FleetEnsemble, ...]
    forecast: ForecastError | None = None
    violation_probability: float | None = None

    @property
    def n_steps(self) -> int:
        return int(self.price_per_mwh.shape[0])

    @property
    def step_hours(self) -> float:
        return float(self.step_minutes) / 60.0


def schedule_of_result(result: HybridResult) -> Schedule:
    """The :class:`Schedule` of a solved result (its broadcast, base load and limits)."""
    if not result.solved:
        raise InputError(f"result {result.name!r}: status {result.status.value}, no schedule "
                         f"to simulate")
    feeder = result.feeder
    n = feeder.n_buses
    ensembles = result.ensembles
    positions = [feeder.position(e.bus) for e in ensembles]
    T = result.n_steps
    ensemble_p = sum_by_bus(np.stack([e.p_mw for e in ensembles], axis=1) if ensembles
                            else np.zeros((T, 0)), positions, n)
    ensemble_q = sum_by_bus(np.stack([e.q_mvar for e in ensembles], axis=1) if ensembles
                            else np.zeros((T, 0)), positions, n)
    request = (np.asarray(result.request_mw, float) if result.request_mw is not None
               else np.full(T, np.nan))
    return Schedule(
        name=result.name, feeder=feeder, step_minutes=float(result.step_minutes),
        start_hour=float(result.start_hour), base_p_mw=result.p_mw - ensemble_p,
        base_q_mvar=result.q_mvar - ensemble_q,
        price_per_mwh=np.asarray(result.price_per_mwh, float), request_mw=request,
        p_head_mw=np.asarray(result.p_head_mw, float),
        v_min_pu=np.asarray(result.v_min_pu, float), v_max_pu=np.asarray(result.v_max_pu, float),
        i_max_pu=np.asarray(result.i_max_pu, float),
        ensembles=tuple(FleetEnsemble(
            name=e.name, bus=int(e.bus), position=p, n_devices=float(e.n_devices),
            transitions=np.asarray(e.transitions, float), initial=np.asarray(e.rho[0], float),
            state_power_kw=np.asarray(e.state_power_kw, float), q_per_p=_q_per_p(e))
            for e, p in zip(ensembles, positions, strict=True)),
        forecast=result.forecast, violation_probability=result.violation_probability)


def _q_per_p(ensemble) -> float:
    """Mvar per MW of an ensemble's schedule (its power factor)."""
    p, q = np.asarray(ensemble.p_mw, float), np.asarray(ensemble.q_mvar, float)
    drawing = np.abs(p) > 1e-12
    return float(np.median(q[drawing] / p[drawing])) if drawing.any() else 0.0


# --------------------------------------------------------------------- problem.json
def problem_document(result: HybridResult) -> dict:
    """The ``problem.json`` of a result: the feeder's per-unit data, the forecast base load,
    prices, request, limits, each ensemble's power factor and the forecast model (JSON-ready;
    ``inf`` ratings as ``null``)."""
    schedule = schedule_of_result(result) if result.solved else None
    feeder = result.feeder
    T, n = result.p_mw.shape
    base_p = schedule.base_p_mw if schedule else np.full((T, n), np.nan)
    base_q = schedule.base_q_mvar if schedule else np.full((T, n), np.nan)
    forecast = result.forecast
    return _json({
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
        "base_p_mw": base_p, "base_q_mvar": base_q,
        "price_per_mwh": np.asarray(result.price_per_mwh, float),
        "request_mw": (np.asarray(result.request_mw, float) if result.request_mw is not None
                       else np.full(T, np.nan)),
        "v_min_pu": result.v_min_pu, "v_max_pu": result.v_max_pu, "i_max_pu": result.i_max_pu,
        "v_margin_pu": result.v_margin_pu,
        "violation_probability": result.violation_probability,
        "forecast": None if forecast is None else {
            key: float(getattr(forecast, key)) for key in
            ("base_load_rel_std", "price_rel_std", "autocorrelation", "bus_correlation")},
        "ensembles": [{"name": e.name, "bus": int(e.bus), "q_per_p": _q_per_p(e)}
                      for e in result.ensembles],
    })


def _json(value):
    """numpy to lists, non-finite numbers to ``None``."""
    if isinstance(value, dict):
        return {k: _json(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _json(value.tolist())
    if isinstance(value, list | tuple):
        return [_json(v) for v in value]
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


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


def read_schedules(out_dir: str | Path) -> list[Schedule]:
    """The schedule of every feeder of a results folder (one for a single-feeder folder):
    ``problem.json`` of each feeder's folder, the broadcast of ``signal.json`` at the top,
    the planned import of ``substation.csv``.

    Raises
    ------
    InputError
        The folder is not a results folder, has no ``signal.json`` (the solve was not
        verified: nothing was broadcast) or no ``problem.json``.
    """
    from hybrid.export.signal import read_signal_json
    from hybrid.network.export import read_network_summary

    out_dir = Path(out_dir)
    if not (out_dir / "summary.json").is_file():
        raise InputError(f"{out_dir}: not a results folder (no summary.json)")
    signal_path = out_dir / "signal.json"
    if not signal_path.is_file():
        raise InputError(f"{out_dir}: no signal.json; only a verified solve has a broadcast to "
                         f"simulate (see summary.json's status and verification)")
    signal = read_signal_json(signal_path)
    folders = read_network_summary(out_dir)["feeder_folders"]
    schedules = []
    for folder in folders.values():
        problem = read_problem(Path(folder) / PROBLEM_FILE)
        feeder = problem["feeder"]
        entries = [e for e in signal["ensembles"]
                   if len(folders) == 1 or e.get("feeder") == feeder.name]
        q_per_p = {e["name"]: float(e["q_per_p"]) for e in problem["ensembles"]}
        substation = pd.read_csv(Path(folder) / "substation.csv")
        ensembles = []
        for e in entries:
            if e["state_power_kw"] is None:
                raise InputError(f"{signal_path}: ensemble {e['name']!r} has no state_power_kw")
            ensembles.append(FleetEnsemble(
                name=e["name"], bus=int(e["bus"]), position=feeder.position(int(e["bus"])),
                n_devices=float(e["n_devices"]), transitions=np.asarray(e["matrices"], float),
                initial=np.asarray(e["initial_distribution"], float),
                state_power_kw=np.asarray(e["state_power_kw"], float),
                q_per_p=q_per_p.get(e["name"], 0.0)))
        schedules.append(Schedule(
            name=problem["case"], feeder=feeder, step_minutes=float(problem["step_minutes"]),
            start_hour=float(problem["start_hour"]), base_p_mw=problem["base_p_mw"],
            base_q_mvar=problem["base_q_mvar"], price_per_mwh=problem["price_per_mwh"],
            request_mw=problem["request_mw"],
            p_head_mw=substation["p_head_mw"].to_numpy(float),
            v_min_pu=problem["v_min_pu"], v_max_pu=problem["v_max_pu"],
            i_max_pu=problem["i_max_pu"], ensembles=tuple(ensembles),
            forecast=problem["forecast"],
            violation_probability=problem.get("violation_probability")))
    return schedules
