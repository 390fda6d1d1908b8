"""Figures of a simulated schedule: the violation-probability heatmap and the import fan chart.

Both take the :class:`hybrid.operation.simulate.Simulation` of every feeder of a results folder
(one for a single feeder) and return a :class:`matplotlib.figure.Figure` (Agg canvas, no
pyplot state). Time axes are clock hours as in :mod:`hybrid.export.figures`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure

from hybrid.export.figures import _bus_axis, _figure, _time_axis
from hybrid.operation.simulate import IMPORT_QUANTILES, Simulation

MAX_HEIGHT_IN = 16.0
"""The heat map's height is capped (inches): a row per node of the 907-bus European LV feeder
in three phases would otherwise be 36,000 pixels tall."""
FAN_BANDS = ((0, 4, 0.18), (1, 3, 0.35))
"""(lower, upper quantile index of IMPORT_QUANTILES, opacity): 5-95 % and 25-75 % bands."""


def _edges(simulation: Simulation) -> np.ndarray:
    s = simulation.schedule
    return s.start_hour + np.arange(s.n_steps + 1) * s.step_hours


def violation_figure(simulations: Sequence[Simulation]) -> Figure:
    """Violation probability per bus (rows, roots left out; feeders stacked; on three phases
    per node ``bus.phase``, the source's left out) and step, with the runs and the largest
    probability in the title."""
    first = simulations[0]
    parts = [s.heatmap_rows() for s in simulations]
    rows = np.concatenate([values.T for values, _ in parts])
    buses = np.concatenate([labels for _, labels in parts])
    figure = _figure(10, min(MAX_HEIGHT_IN, max(3.5, 0.12 * rows.shape[0] + 1.5)))
    ax = figure.add_subplot()
    mesh = ax.pcolormesh(_edges(first), np.arange(rows.shape[0] + 1), rows, cmap="magma_r",
                         vmin=0.0, vmax=max(0.05, float(rows.max())), shading="flat")
    ax.invert_yaxis()
    _bus_axis(ax, buses)
    _time_axis(ax, first.schedule)
    figure.colorbar(mesh, ax=ax, label="probability of a violation")
    worst = max(float(s.violation_probability.max()) for s in simulations)
    ax.set_title(f"{first.schedule.name}: violation probability per bus and step "
                 f"({first.runs} runs; largest {worst:.3f})")
    return figure


def import_fan_figure(simulations: Sequence[Simulation]) -> Figure:
    """The realised import (summed over the feeders): median, 25-75 % and 5-95 % bands, the
    plan and the request."""
    first = simulations[0]
    schedule = first.schedule
    p_head = sum(s.p_head_mw for s in simulations)
    planned = sum(s.schedule.p_head_mw for s in simulations)
    edges = _edges(first)
    centres = 0.5 * (edges[:-1] + edges[1:])
    with np.errstate(invalid="ignore"):
        quantiles = np.nanquantile(p_head, IMPORT_QUANTILES, axis=0)
    figure = _figure(10, 4)
    ax = figure.add_subplot()
    for low, high, alpha in FAN_BANDS:
        ax.fill_between(centres, quantiles[low], quantiles[high], color="tab:blue", alpha=alpha,
                        lw=0, label=f"{IMPORT_QUANTILES[low]:.0%}-{IMPORT_QUANTILES[high]:.0%}")
    ax.plot(centres, quantiles[2], color="tab:blue", lw=1.2, label="median")
    ax.plot(centres, planned, color="black", lw=1.0, ls="--", label="planned")
    request = schedule.request_mw
    if len(simulations) == 1 and np.isfinite(request).any():
        ax.plot(centres, request, color="tab:red", lw=0, marker="_", ms=8, label="request")
    _time_axis(ax, schedule)
    ax.set_ylabel("import at the substation, MW")
    ax.legend(loc="upper left", fontsize=8, ncols=3)
    ax.set_title(f"{schedule.name}: realised import over {first.runs} runs")
    return figure
