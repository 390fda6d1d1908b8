"""``overview.png``: every feeder's import, their sum against the request on it, and the lowest
voltage of each feeder, per step (each feeder's own figures are in its folder)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from hybrid.export.figures import _figure, _hours, _time_axis
from hybrid.results.network import NetworkResult

OVERVIEW_FILE = "overview.png"
MAX_LABELLED_FEEDERS = 16


def overview_figure(result: NetworkResult) -> Figure:
    """Imports (stacked by feeder, the sum and the request) above the lowest voltage of each
    feeder with the lowest limit."""
    figure = _figure(10.0, 7.0)
    top, bottom = figure.subplots(2, 1, sharex=True)
    first = result.feeders[0]
    edges = _hours(first)
    centres = 0.5 * (edges[:-1] + edges[1:])
    imports = np.array([f.p_head_mw for f in result.feeders])
    labels = [f.feeder.name.split("/", 1)[-1] for f in result.feeders]
    show = len(labels) <= MAX_LABELLED_FEEDERS
    top.stackplot(centres, np.maximum(imports, 0.0), labels=labels if show else None,
                  alpha=0.75, step=None)
    top.plot(centres, imports.sum(axis=0), color="black", lw=1.5, label="sum of the imports")
    if result.coupled:
        request = np.asarray(result.request_mw, float)
        top.plot(centres, request, color="crimson", lw=2.0, ls="--", marker="o", ms=3,
                 label="request on the sum")
    top.set_ylabel("import, MW")
    top.set_title(f"{result.name}: {len(result.feeders)} feeders, {result.status.value}")
    top.legend(fontsize=7, ncol=3 if show else 1, loc="upper left")
    for f, label in zip(result.feeders, labels, strict=True):
        bottom.step(edges, np.r_[f.v_pu[:, 1:].min(axis=1), f.v_pu[-1, 1:].min()],
                    where="post", lw=1.0, label=label if show else None)
    v_min = min(float(np.min(f.v_min_pu[1:])) for f in result.feeders)
    bottom.axhline(v_min, color="crimson", ls=":", lw=1.2, label=f"lowest v_min {v_min:g} pu")
    bottom.set_ylabel("lowest voltage, pu")
    bottom.legend(fontsize=7, ncol=3 if show else 1, loc="lower left")
    _time_axis(bottom, first)
    bottom.set_xlabel("time")
    return figure
