"""The PNG figures of a three-phase result: a voltage heat map per phase, the unbalance factor
over the day, the DLMP per phase, the import and the ensembles' draw (the balanced figures of
:mod:`hybrid.export.figures` that read the result alone).

Rows of the heat maps are the buses that have the phase, in the feeder's node order; the
source's nodes (not limited) are left out.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from hybrid.export.figures import (
    DLMP_CMAP,
    VOLTAGE_CMAP,
    _figure,
    _hatch_cells,
    _hours,
    _time_axis,
    _title,
    devices_figure,
    make_figures,
    substation_figure,
)
from hybrid.export.tables import LIMIT_BAND_PU
from hybrid.results.three_phase import ThreePhaseHybridResult

THREE_PHASE_FIGURES = {
    "voltage": "voltage_heatmap.png",
    "unbalance": "unbalance.png",
    "dlmp": "dlmp_heatmap.png",
    "substation": "substation.png",
    "devices": "devices.png",
}
"""Figure key -> file name of a three-phase result's folder."""
MAX_ROW_TICKS = 30


def voltage_by_phase_figure(result: ThreePhaseHybridResult) -> Figure:
    """Voltage magnitude per node (rows: the buses with that phase) and step, one panel per
    phase, one colour scale; node-steps within :data:`LIMIT_BAND_PU` of a limit hatched."""
    v = np.asarray(result.v_pu)
    limited = result.limited
    phases = result.phase_numbers
    low = min(float(v[:, limited].min()), float(result.v_min_pu[limited].min()))
    high = max(float(v[:, limited].max()), low + 1e-3)
    x_edges = _hours(result)
    figure = _figure(14.0, 5.8)
    axes = figure.subplots(1, 3, sharex=True)
    mesh = None
    at_limit = 0
    for ax, phase in zip(axes, (1, 2, 3), strict=True):
        nodes = np.flatnonzero(limited & (phases == phase))
        values = v[:, nodes].T
        v_min, v_max = result.v_min_pu[nodes, None], result.v_max_pu[nodes, None]
        at_low = values <= v_min + LIMIT_BAND_PU
        at_high = values >= v_max - LIMIT_BAND_PU
        at_limit += int(at_low.sum() + at_high.sum())
        mesh = ax.pcolormesh(x_edges, np.arange(nodes.size + 1), values, cmap=VOLTAGE_CMAP,
                             vmin=low, vmax=high, shading="flat")
        _hatch_cells(ax, x_edges, at_low, "////", "black")
        _hatch_cells(ax, x_edges, at_high, "\\\\\\\\", "black")
        _bus_rows(ax, result, nodes)
        lowest = f", lowest {values.min():.4f}" if values.size else ""
        ax.set_title(f"phase {'abc'[phase - 1]} ({nodes.size} buses{lowest})", fontsize=9)
        _time_axis(ax, result)
    axes[0].set_ylabel("bus (feeder order)")
    figure.colorbar(mesh, ax=axes, label="voltage (pu of line-to-neutral base)")
    figure.suptitle(_title(result, f"voltage per phase (limits {result.v_min_pu[limited].min():g}"
                                   f" to {result.v_max_pu[limited].max():g} pu; {at_limit} "
                                   "node-steps at a limit, hatched)"), fontsize=10)
    return figure


def _bus_rows(ax, result: ThreePhaseHybridResult, nodes: np.ndarray) -> None:
    """Label a phase panel's rows (``nodes``, top to bottom) with their buses, at most
    ``MAX_ROW_TICKS`` labels."""
    every = max(1, int(np.ceil(nodes.size / MAX_ROW_TICKS)))
    rows = np.arange(0, nodes.size, every)
    ax.set_yticks(rows + 0.5, [str(result.bus_indices[nodes[r]]) for r in rows],
                  fontsize=6 if rows.size > 20 else 8)
    ax.set_ylim(nodes.size, 0)


def unbalance_figure(result: ThreePhaseHybridResult) -> Figure:
    """The voltage unbalance factor over the horizon: the largest over all three-phase buses,
    over the limited buses, and the limit."""
    x_edges = _hours(result)
    centres = 0.5 * (x_edges[1:] + x_edges[:-1])
    vuf = 100.0 * np.asarray(result.vuf)
    figure = _figure(10.0, 4.2)
    ax = figure.subplots()
    if vuf.size:
        ax.fill_between(centres, vuf.min(axis=1), vuf.max(axis=1), color="#bcd4e6",
                        label="range over the three-phase buses")
        ax.plot(centres, vuf.max(axis=1), color="#1d3557", label="largest")
    limited = 100.0 * result._limited_vuf()
    if limited.size and result.vuf_max is not None:
        ax.plot(centres, limited.max(axis=1), color="#e76f51",
                label=f"largest at the {limited.shape[1]} limited buses")
        ax.axhline(100.0 * result.vuf_max, color="black", linestyle="--",
                   label=f"vuf_max {100 * result.vuf_max:g} %")
    ax.set_ylabel("voltage unbalance |V2| / |V1| (%)")
    _time_axis(ax, result)
    ax.legend(fontsize=8, frameon=False)
    ax.set_title(_title(result, "voltage unbalance factor"), fontsize=10)
    return figure


def dlmp_by_phase_figure(result: ThreePhaseHybridResult) -> Figure:
    """The DLMP per node (rows: the buses with that phase, the source's nodes left out) and
    step, one panel per phase on one colour scale, money per MWh; the title gives the largest
    premium over the source bus's DLMP and where."""
    dlmp = np.asarray(result.dlmp_per_mwh, float)
    limited = result.limited
    phases = result.phase_numbers
    shown = dlmp[:, limited]
    finite = shown[np.isfinite(shown)]
    low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    source = np.nanmean(dlmp[:, ~limited], axis=1) if (~limited).any() else np.zeros(len(dlmp))
    premium = np.where(limited[None, :], dlmp - source[:, None], np.nan)
    x_edges = _hours(result)
    figure = _figure(14.0, 5.8)
    axes = figure.subplots(1, 3, sharex=True)
    mesh = None
    for ax, phase in zip(axes, (1, 2, 3), strict=True):
        nodes = np.flatnonzero(limited & (phases == phase))
        values = dlmp[:, nodes].T
        mesh = ax.pcolormesh(x_edges, np.arange(nodes.size + 1), values, cmap=DLMP_CMAP,
                             vmin=low, vmax=max(high, low + 1e-6), shading="flat")
        _bus_rows(ax, result, nodes)
        top = f", highest {np.nanmax(values):.2f}" if values.size else ""
        ax.set_title(f"phase {'abc'[phase - 1]} ({nodes.size} buses{top})", fontsize=9)
        _time_axis(ax, result)
    axes[0].set_ylabel("bus (feeder order)")
    figure.colorbar(mesh, ax=axes, label="DLMP (money/MWh)")
    where = ""
    if np.isfinite(premium).any():
        t, k = np.unravel_index(int(np.nanargmax(premium)), premium.shape)
        bus, phase = result.feeder.bus_phases[k]
        where = (f"; largest premium over the source {premium[t, k]:.2f} money/MWh at bus "
                 f"{bus} phase {'abc'[phase - 1]}, step {t + 1}")
    figure.suptitle(_title(result, f"distribution locational marginal price per phase{where}"),
                    fontsize=10)
    return figure


def three_phase_figures(result: ThreePhaseHybridResult) -> dict[str, Figure]:
    """Every figure of :data:`THREE_PHASE_FIGURES`."""
    return {"voltage": voltage_by_phase_figure(result), "unbalance": unbalance_figure(result),
            "dlmp": dlmp_by_phase_figure(result),
            "substation": substation_figure(result), "devices": devices_figure(result)}


__all__ = ["THREE_PHASE_FIGURES", "Patch", "dlmp_by_phase_figure", "three_phase_figures",
           "unbalance_figure", "voltage_by_phase_figure"]


@make_figures.register(ThreePhaseHybridResult)
def _three_phase_make_figures(result: ThreePhaseHybridResult, states_buses=None
                              ) -> dict[str, Figure]:
    return three_phase_figures(result)
