"""The tabular outputs of a network: every feeder's table with a ``feeder`` column first, the
network's own table per step, and ``summary.json`` with per-feeder entries and totals."""

from __future__ import annotations

import re

import numpy as np
import pandas as pd

from hybrid.export import tables as _tables
from hybrid.export.csv_text import quoted
from hybrid.export.writer import TABLE_FILES, TableText
from hybrid.results.network import NetworkResult

NETWORK_FILE = "network.csv"
NETWORK_COLUMNS = ("step", "start_hour", "price_per_mwh", "request_mw", "p_head_mw",
                   "load_p_mw", "ensemble_p_mw", "losses_mw", "lowest_v_pu")
FEEDERS_FOLDER = "feeders"
"""Subfolder of the results folder that holds one folder per feeder."""


def feeder_folder(name: str) -> str:
    """The folder of feeder ``name`` under :data:`FEEDERS_FOLDER`: the name after the net's
    prefix, characters a folder name cannot hold as ``-`` (``"lv/ext_grid 5"`` ->
    ``"ext_grid-5"``)."""
    tail = name.split("/", 1)[1] if "/" in name else name
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "-", tail).strip("-") or "feeder"


def combined_tables(result: NetworkResult) -> dict[str, pd.DataFrame]:
    """Every table of :data:`hybrid.export.writer.TABLE_FILES` over all feeders, a ``feeder``
    column first, and ``diagnosis.csv`` when a diagnosis was made."""
    tables = {name: combined_table(result, name) for name in TABLE_FILES}
    diagnosis = result.diagnosis_table()
    if diagnosis is not None:
        tables["diagnosis.csv"] = diagnosis
    return tables


def combined_table(result: NetworkResult, name: str) -> pd.DataFrame:
    """Table ``name`` of :data:`hybrid.export.writer.TABLE_FILES` over all feeders, stacked in
    their order, a ``feeder`` column (the feeder's name) first."""
    frames = []
    for feeder in result.feeders:
        frame = TABLE_FILES[name](feeder)
        frame.insert(0, "feeder", feeder.feeder.name)
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def combined_text(names: list[str], texts: list[TableText]) -> str | None:
    """The CSV text of a combined table made of its feeders' own texts (``texts``, one per
    feeder, named ``names``): the header and every row prefixed by the ``feeder`` field, what
    :func:`combined_table` written by :func:`hybrid.export.csv_text.csv_text` gives, without
    formatting every number a second time. ``None`` when the feeders' columns differ in dtype
    (stacking them changes how a column is written) or a field is quoted (a quoted field may
    hold a line break): then the table is to be stacked and written again."""
    dtypes = {item.dtypes for item in texts}
    if len(dtypes) != 1 or any('"' in item.text for item in texts):
        return None
    kinds = next(iter(dtypes))
    if not kinds or not all(isinstance(d, np.dtype) and d.kind in "fiubO" for d in kinds):
        return None  # csv_text hands such a table to pandas: stack it, write it again
    header, _, _ = texts[0].text.partition("\n")
    parts = [f"feeder,{header}\n"]
    for name, item in zip(names, texts, strict=True):
        body = item.text.partition("\n")[2]
        if body:
            prefix = quoted(name) + ","
            parts.append(prefix + body[:-1].replace("\n", "\n" + prefix) + "\n")
    return "".join(parts)


def network_table(result: NetworkResult) -> pd.DataFrame:
    """One row per step: the sum of the imports, of the loads, of the ensembles' draw and of
    the losses, the request on the sum (empty where free or without one) and the lowest
    voltage of any feeder."""
    frames = [_tables.substation_table(f) for f in result.feeders]
    first = frames[0]
    request = (np.asarray(result.request_mw, float) if result.coupled
               else np.full(result.n_steps, np.nan))
    return pd.DataFrame({
        "step": first["step"], "start_hour": first["start_hour"],
        "price_per_mwh": first["price_per_mwh"], "request_mw": request,
        **{key: sum(frame[key].to_numpy() for frame in frames)
           for key in ("p_head_mw", "load_p_mw", "ensemble_p_mw", "losses_mw")},
        "lowest_v_pu": np.min([f.v_pu[:, 1:].min(axis=1) for f in result.feeders], axis=0),
    })[list(NETWORK_COLUMNS)]


TOTALS = ("objective", "energy_cost", "welfare", "request_cost", "import_mwh",
          "ensemble_mwh", "losses_mwh", "bus_steps_at_v_min", "n_buses", "n_ensembles")
"""Figures of the feeders' summaries that the network's summary adds up."""
FEEDER_KEYS = ("status", "return_status", "objective", "energy_cost", "welfare",
               "import_mwh", "peak_import_mw", "lowest_v_pu", "lowest_v_bus", "lowest_v_step",
               "highest_v_pu", "losses_mwh", "n_buses", "n_ensembles", "verified",
               "diagnosis")


def network_summary(result: NetworkResult, feeder_summaries: list[dict]) -> dict:
    """``summary.json`` of a network (JSON-ready): the network's status, mode and checks,
    ``feeders`` (one entry per feeder with its folder and headline figures), ``totals`` (the
    sums of :data:`TOTALS` and the peak of the summed import) and the request on the sum."""
    hours = result.step_minutes / 60.0
    total = result.p_head_mw
    totals = {key: sum(s[key] for s in feeder_summaries if s.get(key) is not None)
              for key in TOTALS}
    totals.update(objective=result.objective, peak_import_mw=float(total.max()),
                  lowest_v_pu=min(s["lowest_v_pu"] for s in feeder_summaries))
    data = {
        "case": result.name, "name": result.name, "status": result.status.value,
        "return_status": result.return_status, "method": result.method, "mode": result.mode,
        "coupled": result.coupled, "n_feeders": len(result.feeders),
        "n_steps": result.n_steps, "step_minutes": float(result.step_minutes),
        "objective": result.objective, "objective_terms": dict(result.objective_terms),
        "verified": result.verified, "ok": result.ok,
        "verification_skipped": result.verification_skipped,
        "verification": {name: {"value": c.value, "tolerance": c.tolerance, "passed": c.passed}
                         for name, c in result.checks.items()},
        "diagnosis": result.infeasible_where or None,
        "timings": dict(result.timings), "iterations": result.iterations,
        "totals": totals,
        "feeders": [{"feeder": f.feeder.name, "folder": f"{FEEDERS_FOLDER}/"
                     f"{feeder_folder(f.feeder.name)}", **{k: s.get(k) for k in FEEDER_KEYS}}
                    for f, s in zip(result.feeders, feeder_summaries, strict=True)],
    }
    if result.coupled:
        given = ~np.isnan(result.request_mw)
        deviation = np.abs(total[given] - result.request_mw[given])
        data.update(request_steps=int(given.sum()),
                    request_deviation_mwh=float(deviation.sum() * hours),
                    request_max_deviation_mw=float(deviation.max(initial=0.0)))
    return _tables.json_ready(data)
