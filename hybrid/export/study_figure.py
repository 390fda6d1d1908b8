"""The figure of a one-axis study: how welfare cost, DLMPs, the request and feasibility move
along the swept value (``study.png`` in a study folder)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

PANELS = (
    ("welfare", "welfare cost (money)"),
    ("dlmp_max_per_mwh", "highest DLMP (money/MWh)"),
    ("request_shortfall_mwh", "request not delivered (MWh)"),
    ("infeasible_bus_steps", "bus-steps that cannot meet the limits"),
    ("unmet_request_steps", "steps of an exact request that cannot be met"),
)


def write_study_figure(table: pd.DataFrame, key: str, path: Path) -> Path | None:
    """Draw the study's headline columns against the swept ``key``; ``None`` when ``key`` is
    not numeric (nothing is drawn)."""
    # lazy: matplotlib is loaded only to draw figures
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # lazy: matplotlib is loaded only to draw figures

    values = pd.to_numeric(table[key], errors="coerce")
    if values.isna().any():
        return None
    request_panels = ("request_shortfall_mwh", "unmet_request_steps")
    with_request = "request_mwh" in table.columns
    panels = [(column, label) for column, label in PANELS if column in table.columns
              and (with_request or column not in request_panels)]
    span = float(values.max() - values.min()) or 1.0
    x_range = (float(values.min()) - 0.05 * span, float(values.max()) + 0.05 * span)
    figure = Figure(figsize=(4.2 * len(panels), 3.6), layout="constrained")
    FigureCanvasAgg(figure)
    feasible = table["status"].isin(["optimal", "acceptable"]).to_numpy()
    order = np.argsort(values.to_numpy())
    for index, (column, label) in enumerate(panels):
        axis = figure.add_subplot(1, len(panels), index + 1)
        y = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=float)
        x = values.to_numpy()
        shown = order[np.isfinite(y[order])]  # an infeasible variant has no DLMP, no request
        axis.plot(x[shown], y[shown], color="0.6", linewidth=1, zorder=1)
        good, bad = feasible & np.isfinite(y), ~feasible & np.isfinite(y)
        axis.scatter(x[good], y[good], color="tab:blue", label="solved", zorder=2)
        axis.scatter(x[bad], y[bad], color="tab:red", marker="x", label="infeasible", zorder=2)
        axis.set_ylim(bottom=min(0.0, float(np.nanmin(y, initial=0.0))))
        axis.set_xlim(*x_range)
        axis.set_xlabel(key)
        axis.set_title(label, fontsize=10)
        axis.grid(alpha=0.3)
        if index == 0:
            axis.legend(fontsize=8)
    figure.suptitle(f"study over {key}")
    figure.savefig(path, dpi=110)
    return path
