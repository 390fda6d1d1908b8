"""The operation folder: ``operation.csv``, ``import.csv``, ``summary.json`` and
``operation.png``, written all or nothing (:func:`hybrid.export.atomic.atomic_folder`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hybrid.export.atomic import atomic_folder
from hybrid.receding.loop import Operation
from hybrid.receding.tables import import_table, operation_table, outcomes, summary

FILES = ("operation.csv", "import.csv", "summary.json", "operation.png")
"""What :func:`write_operation` writes (the figure only with ``figures=True``)."""


def write_operation(operation: Operation, out_dir: str | Path, figures: bool = True) -> Path:
    """Write the operation folder ``out_dir`` (replacing an existing one only on success)."""
    results = outcomes(operation)
    with atomic_folder(out_dir) as folder:
        operation_table(operation, results).to_csv(folder / "operation.csv", index=False)
        import_table(operation, results).to_csv(folder / "import.csv", index=False)
        (folder / "summary.json").write_text(
            json.dumps(summary(operation, results), indent=2, allow_nan=False) + "\n",
            encoding="utf-8")
        if figures and operation.runs:
            operation_figure(operation, results).savefig(folder / "operation.png", dpi=110)
    return Path(out_dir)


def operation_figure(operation: Operation, results: list | None = None) -> Figure:
    """Run 0: the import planned by the plan against what each loop realised (with the request),
    the lowest voltage of the feeder per step in each loop against ``v_min``, and the seconds of
    each closed-loop re-solve."""
    problem = operation.problem
    results = outcomes(operation) if results is None else results
    pair = results[0]
    limited = getattr(pair["open"][1], "limited", None)  # a three-phase feeder's limited nodes
    if limited is None:
        limited = np.arange(1, problem.feeder.n_buses)
    hours = problem.start_hour + (np.arange(problem.n_steps) + 0.5) * problem.step_hours
    figure = Figure(figsize=(9, 8), layout="constrained")
    FigureCanvasAgg(figure)
    top, middle, bottom = figure.subplots(3, 1, sharex=True)
    top.plot(hours, pair["open"][0].p_head_mw, color="0.4", lw=2, label="plan (mean field)")
    for name, color in (("open", "tab:orange"), ("closed", "tab:blue")):
        top.plot(hours, pair[name][1].p_head_mw, color=color, lw=1, label=f"{name} loop")
        middle.plot(hours, np.nanmin(pair[name][1].v_pu[:, limited], axis=1), color=color,
                    lw=1, label=f"{name} loop")
    if problem.mode == "demand_response":
        top.plot(hours, problem.request_mw, "k.", ms=5, label="request")
    middle.axhline(float(np.min(np.asarray(problem.v_min_pu)[limited])), color="tab:red",
                   ls="--", lw=1, label="v_min")
    bottom.plot(hours, operation.runs[0]["closed"].seconds, "o", ms=3, color="tab:blue")
    fallback = operation.runs[0]["closed"].fallback
    if fallback.any():
        bottom.plot(hours[fallback], operation.runs[0]["closed"].seconds[fallback], "x",
                    color="tab:red", label="failed: last plan broadcast")
        bottom.legend(fontsize=8)
    top.set_ylabel("substation import, MW")
    middle.set_ylabel("lowest voltage, pu")
    bottom.set_ylabel(f"re-solve, s ({operation.method})")
    bottom.set_xlabel("hour of the day")
    top.legend(fontsize=8, ncols=2)
    middle.legend(fontsize=8)
    figure.suptitle(f"{problem.name}: receding horizon, {int(operation.fleet_sizes.sum())} "
                    f"devices, seed {operation.seed}")
    return figure
