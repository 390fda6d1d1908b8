"""The PNG figures of a hybrid result (matplotlib, Agg canvas, no pyplot state).

Each ``*_figure`` function returns a :class:`matplotlib.figure.Figure`; :func:`write_figures`
renders them all into a folder under the names of :data:`FIGURE_FILES`. Time axes are hours
from the start of the horizon: step ``k`` spans ``[(k-1) dt, k dt)`` and ``rho[t]`` sits at
``t dt``. Bus axes are in feeder order (root first) labelled with pandapower bus indices.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import singledispatch
from pathlib import Path

import networkx as nx
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from hybrid.errors import InputError
from hybrid.export.tables import LIMIT_BAND_PU, step_hours
from hybrid.results import HybridResult

FIGURE_FILES = {
    "voltage": "voltage_heatmap.png",
    "substation": "substation.png",
    "states": "states.png",
    "dlmp": "dlmp_heatmap.png",
    "feeder": "feeder_voltage.png",
    "devices": "devices.png",
}
"""Figure key -> file name in the results folder."""
DPI = 110
DEFAULT_STATE_BUSES = 3
VOLTAGE_CMAP = "RdYlBu"
DLMP_CMAP = "viridis"
MAX_BUS_TICKS = 40
EXTRA_FIGURE_FILES = {"unbalance": "unbalance.png"}
"""Figures of other kinds of result (three phases: the unbalance factor over the day)."""


def figure_file(key: str) -> str:
    """The file name of figure ``key``."""
    return FIGURE_FILES.get(key) or EXTRA_FIGURE_FILES[key]


def _figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _hours(result: HybridResult) -> np.ndarray:
    """``(T+1,)`` step edges in clock hours (from the start hour; past midnight keeps counting)."""
    return result.start_hour + np.arange(result.n_steps + 1) * step_hours(result)


def _time_axis(ax, result: HybridResult) -> None:
    """Label the x axis in clock time, ticks every 1/4, 1/2, 1, 2, 3, 6, 12 or 24 hours."""
    start = result.start_hour
    total = result.n_steps * step_hours(result)
    every = next((h for h in (0.25, 0.5, 1, 2, 3, 6, 12) if total / h <= 12), 24)
    ticks = np.arange(np.ceil(start / every - 1e-9) * every, start + total + 1e-9, every)
    ax.set_xticks(ticks)
    ax.set_xticklabels([f"{int(t % 24):02d}:{int(round(t % 1 * 60)):02d}" for t in ticks])
    ax.set_xlabel(f"time of day ({result.step_minutes:g} min per step)")


def _bus_axis(ax, buses: np.ndarray) -> None:
    """Label rows ``0..len(buses)-1`` (drawn top to bottom) with bus indices, thinned."""
    every = max(1, int(np.ceil(len(buses) / MAX_BUS_TICKS)))
    rows = np.arange(0, len(buses), every)
    ax.set_yticks(rows + 0.5, [b if isinstance(b, str) else str(int(b)) for b in buses[rows]],
                  fontsize=7 if len(rows) > 20 else 9)
    ax.set_ylim(len(buses), 0)
    ax.set_ylabel("bus (feeder order)")


def _title(result: HybridResult, text: str) -> str:
    """``text`` prefixed with the case name, and flagged when the result is not a solution."""
    flag = "" if result.ok else f"\n[status {result.status.value}: not a verified solution]"
    return f"{result.name}: {text}{flag}"


def _limits(values: np.ndarray) -> str:
    """A uniform limit as one number, per-bus limits as their range."""
    low, high = float(np.min(values)), float(np.max(values))
    return f"{low:g}" if low == high else f"{low:g}..{high:g}"


def _hatch_cells(ax, x_edges: np.ndarray, mask: np.ndarray, hatch: str, color: str) -> None:
    """Hatch the cells ``mask[row, step]`` of a heatmap drawn on ``x_edges`` x rows."""
    if not mask.any():
        return
    y_edges = np.arange(mask.shape[0] + 1)
    ax.pcolor(x_edges, y_edges, np.ma.masked_where(~mask, np.ones(mask.shape)), hatch=hatch,
              facecolor="none", edgecolor=color, linewidth=0.0, zorder=3)


# ------------------------------------------------------------------------------- voltage
def voltage_figure(result: HybridResult) -> Figure:
    """Voltage magnitude per bus (rows, root excluded) and step (columns), pu, with the cells
    within :data:`LIMIT_BAND_PU` of the lower (``//``) or upper (``\\\\``) limit hatched, cells
    beyond a limit (only at an infeasible problem's least-violation point) cross-hatched, and the
    limits marked on the colour bar."""
    v = np.asarray(result.v_pu)[:, 1:].T  # (n-1, T)
    v_min = np.asarray(result.v_min_pu)[1:, None]
    v_max = np.asarray(result.v_max_pu)[1:, None]
    below = v < v_min - LIMIT_BAND_PU  # only an infeasible (least-violation) point has these
    above = v > v_max + LIMIT_BAND_PU
    at_low = (v <= v_min + LIMIT_BAND_PU) & ~below
    at_high = (v >= v_max - LIMIT_BAND_PU) & ~above
    low = min(float(v.min()), float(v_min.min()))
    high = max(float(v.max()), low + 1e-3)
    x_edges = _hours(result)
    figure = _figure(10.0, 5.6)
    ax = figure.subplots()
    mesh = ax.pcolormesh(x_edges, np.arange(v.shape[0] + 1), v, cmap=VOLTAGE_CMAP,
                         vmin=low, vmax=high, shading="flat")
    _hatch_cells(ax, x_edges, at_low, "////", "black")
    _hatch_cells(ax, x_edges, at_high, "\\\\\\\\", "black")
    _hatch_cells(ax, x_edges, below | above, "xxxx", "magenta")
    _bus_axis(ax, np.asarray(result.bus_indices)[1:])
    _time_axis(ax, result)
    ax.set_title(_title(result, f"voltage magnitude (limits {_limits(v_min)} to "
                 f"{_limits(v_max)} pu; lowest {v.min():.4f} pu, {int(at_low.sum())} bus-steps "
                 f"at v_min" + (f", {int((below | above).sum())} beyond a limit"
                                if (below | above).any() else "") + ")"), fontsize=10)
    bar = figure.colorbar(mesh, ax=ax, label="voltage (pu)")
    for value, style in ((np.unique(v_min), "-"), (np.unique(v_max), "--")):
        for limit in value[(value >= low) & (value <= high)][:4]:
            bar.ax.axhline(limit, color="black", linewidth=1.5, linestyle=style)
    handles = []
    if at_low.any():
        handles.append(Patch(facecolor="none", edgecolor="black", hatch="////",
                             label=f"at v_min (within {LIMIT_BAND_PU:g} pu)"))
    if at_high.any():
        handles.append(Patch(facecolor="none", edgecolor="black", hatch="\\\\\\\\",
                             label="at v_max"))
    if (below | above).any():
        handles.append(Patch(facecolor="none", edgecolor="magenta", hatch="xxxx",
                             label="beyond a limit (diagnosis.csv)"))
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.09), ncol=2,
                  frameon=False, fontsize=8)
    return figure


# ---------------------------------------------------------------------------- substation
def substation_figure(result: HybridResult) -> Figure:
    """Import at the substation, stacked as base load + ensembles + losses, against the price
    (price mode) or the request (demand-response mode, the price on the right axis)."""
    edges = _hours(result)
    ensemble = result.substation["ensemble_p_mw"].to_numpy()
    load = np.asarray(result.p_mw).sum(axis=1)
    base = load - ensemble
    head = np.asarray(result.p_head_mw)
    figure = _figure(10.0, 4.8)
    ax = figure.subplots()
    ax.stairs(base, edges, fill=True, color="#c9ced6", label="base load")
    ax.stairs(load, edges, baseline=base, fill=True, color="#f4a259", label="ensembles")
    ax.stairs(head, edges, baseline=load, fill=True, color="#bc4b51", label="losses")
    ax.stairs(head, edges, baseline=None, color="black", linewidth=1.4,
              label="substation import")
    if result.mode == "demand_response":
        request = np.asarray(result.request_mw, float)
        given = np.isfinite(request)
        starts, widths = edges[:-1][given], np.full(given.sum(), step_hours(result))
        ax.hlines(request[given], starts, starts + widths, color="#1d4e89", linewidth=3.0,
                  label="request", zorder=4)
        for start in starts:
            ax.axvspan(start, start + step_hours(result), color="#1d4e89", alpha=0.08,
                       linewidth=0, zorder=0)
        title = "substation import against the request"
    else:
        title = "substation import against the price"
    ax.set_xlim(edges[0], edges[-1])
    top = float(head.max())
    request = np.asarray(result.request_mw, float) if result.mode == "demand_response" else None
    if request is not None and np.isfinite(request).any():  # a feeder of a request on a sum
        top = max(top, float(np.nanmax(request)))  # has none of its own
    ax.set_ylim(0.0, 1.08 * top)
    _time_axis(ax, result)
    ax.set_ylabel("power (MW)")
    ax.grid(alpha=0.3)
    price_ax = ax.twinx()
    price_ax.stairs(np.asarray(result.price_per_mwh), edges, baseline=None, color="#2a9d8f",
                    linewidth=1.6, linestyle="--", label="price")
    price_ax.set_ylabel("price (money/MWh)", color="#2a9d8f")
    price_ax.tick_params(axis="y", colors="#2a9d8f")
    price_ax.set_ylim(bottom=0.0)
    handles, labels = ax.get_legend_handles_labels()
    more_handles, more_labels = price_ax.get_legend_handles_labels()
    ax.legend(handles + more_handles, labels + more_labels, loc="upper left", fontsize=8,
              ncol=3, framealpha=0.9)
    ax.set_title(_title(result, title))
    return figure


# ------------------------------------------------------------------------------- devices
def devices_figure(result: HybridResult) -> Figure:
    """Each kind of device (ensemble group) on a panel of its own: what its devices would
    draw uncontrolled (their natural dynamics, which may follow the weather or the households'
    habits) against their schedule, summed over the feeder, with the price (or the request)."""
    groups: dict[str, list] = {}
    for e in result.ensembles:
        groups.setdefault(e.group or e.name, []).append(e)
    edges = _hours(result)
    figure = _figure(10.0, 1.2 + 2.4 * max(len(groups), 1))
    axes = np.atleast_1d(figure.subplots(max(len(groups), 1), 1, sharex=True, squeeze=False)[:, 0])
    for ax, (name, members) in zip(axes, groups.items()):
        natural = np.sum([e.natural_p_mw for e in members], axis=0)
        scheduled = np.sum([e.p_mw for e in members], axis=0)
        ax.stairs(natural, edges, baseline=None, color="#6c757d", linewidth=1.4,
                  linestyle="--", label="natural (uncontrolled)")
        ax.stairs(scheduled, edges, baseline=None, color="#f4a259", linewidth=1.8,
                  label="scheduled")
        ax.set_ylabel("power (MW)")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        ax.set_title(f"{name}: {len(members)} ensembles, "
                     f"{sum(e.n_devices for e in members):.4g} devices", fontsize=9)
        price_ax = ax.twinx()
        price_ax.stairs(np.asarray(result.price_per_mwh), edges, baseline=None,
                        color="#2a9d8f", linewidth=1.0, linestyle=":", label="price")
        price_ax.set_ylabel("price (money/MWh)", color="#2a9d8f", fontsize=8)
        price_ax.tick_params(axis="y", colors="#2a9d8f", labelsize=7)
        price_ax.set_ylim(bottom=0.0)
        handles, labels = ax.get_legend_handles_labels()
        more_handles, more_labels = price_ax.get_legend_handles_labels()
        ax.legend(handles + more_handles, labels + more_labels, loc="upper left", fontsize=8,
                  ncol=3, framealpha=0.9)
    axes[-1].set_xlim(edges[0], edges[-1])
    _time_axis(axes[-1], result)
    figure.suptitle(_title(result, "natural draw and schedule of each kind of device"))
    return figure


# -------------------------------------------------------------------------------- states
def default_state_buses(result: HybridResult, count: int = DEFAULT_STATE_BUSES) -> list[int]:
    """The ``count`` buses with ensembles whose lowest voltage over the horizon is lowest."""
    hosts = sorted({int(e.bus) for e in result.ensembles})
    if not hosts:
        return []
    column = {int(bus): j for j, bus in enumerate(result.bus_indices)}
    lowest = np.asarray(result.v_pu).min(axis=0)[[column[b] for b in hosts]]
    order = np.argsort(lowest, kind="stable")[:count]
    return [hosts[i] for i in order]


def _state_styles(power: np.ndarray | None, n_states: int) -> list[tuple]:
    """Colour and line style per state: drawing states warm and solid, idle ones cool and
    dashed (the paper's figures); a qualitative palette when the state powers are unknown."""
    from matplotlib import colormaps  # lazy: matplotlib is loaded only to draw figures

    if power is None:
        palette = colormaps["tab10" if n_states <= 10 else "tab20"]
        return [(palette(a % palette.N), "-") for a in range(n_states)]
    on = np.asarray(power) > 0
    n_on, n_off = int(on.sum()), int((~on).sum())
    styles, seen_on, seen_off = [], 0, 0
    for a in range(n_states):
        if on[a]:
            seen_on += 1
            styles.append((colormaps["Reds"](0.4 + 0.6 * seen_on / n_on), "-"))
        else:
            seen_off += 1
            styles.append((colormaps["Blues"](0.4 + 0.6 * seen_off / n_off), "--"))
    return styles


def states_figure(result: HybridResult, buses: Sequence[int] | None = None) -> Figure:
    """``rho_a(t)`` of the ensembles at ``buses`` (pandapower indices; default
    :func:`default_state_buses`), one panel per bus and ensemble, under the price (or the
    import and the request in demand-response mode)."""
    chosen = default_state_buses(result) if buses is None else [int(b) for b in buses]
    by_bus: dict[int, list[int]] = {}
    for index, e in enumerate(result.ensembles):
        by_bus.setdefault(int(e.bus), []).append(index)
    missing = [b for b in chosen if b not in by_bus]
    if missing:
        raise InputError(f"states_buses: bus(es) {missing} host no ensemble; buses with "
                         f"ensembles: {sorted(by_bus)}")
    panels = [(bus, index) for bus in chosen for index in by_bus[bus]]
    column = {int(bus): j for j, bus in enumerate(result.bus_indices)}
    edges = _hours(result)
    figure = _figure(10.0, 1.8 + 2.4 * max(len(panels), 1))
    if not panels:
        ax = figure.subplots()
        ax.text(0.5, 0.5, "no ensembles in this result", ha="center", va="center")
        ax.set_axis_off()
        return figure
    axes = figure.subplots(len(panels) + 1, 1, sharex=True,
                           height_ratios=[1.0] + [2.2] * len(panels))
    top = axes[0]
    if result.mode == "demand_response":
        request = np.asarray(result.request_mw, float)
        top.stairs(np.asarray(result.p_head_mw), edges, baseline=None, color="black",
                   label="import")
        top.stairs(np.where(np.isfinite(request), request, np.nan), edges, baseline=None,
                   color="#1d4e89", linewidth=2.5, label="request")
        top.set_ylabel("MW")
        top.legend(loc="upper left", fontsize=8, ncol=2)
    else:
        top.stairs(np.asarray(result.price_per_mwh), edges, baseline=None, color="black")
        top.set_ylabel("price\n(money/MWh)")
    top.grid(alpha=0.3)
    top.set_title(_title(result, "share of devices per state"
                         + (", lowest-voltage buses" if buses is None else "")))
    legends = []
    for ax, (bus, index) in zip(axes[1:], panels, strict=True):
        e = result.ensembles[index]
        power = result.ensembles[index].state_power_kw
        rho = np.asarray(e.rho)
        for a, (color, style) in enumerate(_state_styles(power, rho.shape[1])):
            label = f"{a}" if power is None else f"{a} ({power[a]:g} kW)"
            ax.plot(edges, rho[:, a], color=color, linestyle=style, linewidth=1.4, label=label)
        ax.set_ylabel(r"$\rho_a(t)$")
        ax.set_title(f"bus {bus}, {e.name} ({e.n_devices:.4g} devices); lowest voltage at the "
                     f"bus {np.asarray(result.v_pu)[:, column[bus]].min():.4f} pu",
                     fontsize=10, loc="left")
        ax.set_ylim(bottom=0.0)
        ax.grid(alpha=0.3)
        labels = tuple(ax.get_legend_handles_labels()[1])
        if labels not in legends:  # one legend per distinct set of states
            legends.append(labels)
            ax.legend(title="state a", loc="center left", bbox_to_anchor=(1.01, 0.5),
                      frameon=False, fontsize=8)
    axes[-1].set_xlim(edges[0], edges[-1])
    _time_axis(axes[-1], result)
    return figure


# ---------------------------------------------------------------------------------- DLMP
def dlmp_figure(result: HybridResult) -> Figure:
    """Distribution locational marginal price per bus (rows, root = the substation price) and
    step, money per MWh; below it, each bus's premium over the substation (DLMP minus the root's
    DLMP), where the network's losses and binding limits show."""
    dlmp = np.asarray(result.dlmp_per_mwh).T  # (n, T)
    premium = dlmp - dlmp[:1]
    x_edges = _hours(result)
    y_edges = np.arange(dlmp.shape[0] + 1)
    figure = _figure(10.0, 8.0)
    top, bottom = figure.subplots(2, 1, sharex=True)
    for ax, values, cmap, label in ((top, dlmp, DLMP_CMAP, "DLMP (money/MWh)"),
                                    (bottom, premium, "magma", "premium (money/MWh)")):
        finite = values[np.isfinite(values)]
        low, high = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
        mesh = ax.pcolormesh(x_edges, y_edges, values, cmap=cmap, vmin=low,
                             vmax=max(high, low + 1e-6), shading="flat")
        _bus_axis(ax, np.asarray(result.bus_indices))
        figure.colorbar(mesh, ax=ax, label=label)
    top.set_title(_title(result, "distribution locational marginal prices"), fontsize=11)
    bottom.set_title(f"premium over the substation (largest "
                     f"{np.nanmax(premium, initial=0.0):.2f} money/MWh)", fontsize=10,
                     loc="left")
    _time_axis(bottom, result)
    return figure


# -------------------------------------------------------------------------------- feeder
def tree_layout(parent: np.ndarray) -> np.ndarray:
    """``(n, 2)`` positions of a rooted tree (``parent[0] == -1``, parents before children):
    ``x`` = depth, ``y`` = minus the leaf rank, leaves at consecutive integers in depth-first
    order (largest subtree first), each parent centred on its children's span."""
    parent = np.asarray(parent, int)
    n = parent.shape[0]
    size = np.ones(n)
    depth = np.zeros(n)
    for j in range(n - 1, 0, -1):  # parents come before children: sizes accumulate upwards
        size[parent[j]] += size[j]
    for j in range(1, n):
        depth[j] = depth[parent[j]] + 1
    children: list[list[int]] = [[] for _ in range(n)]
    for j in range(1, n):
        children[parent[j]].append(j)
    graph = nx.DiGraph()
    graph.add_nodes_from(range(n))
    for j in range(n):  # successors keep insertion order: largest subtree first
        graph.add_edges_from((j, c) for c in sorted(children[j], key=lambda c: (-size[c], c)))
    y = np.zeros(n)
    leaves = [j for j in nx.dfs_preorder_nodes(graph, source=0) if not children[j]]
    y[leaves] = np.arange(len(leaves), dtype=float)
    for j in range(n - 1, -1, -1):
        if children[j]:
            span = y[children[j]]
            y[j] = 0.5 * (span.min() + span.max())
    return np.column_stack([depth, -y])


def feeder_figure(result: HybridResult) -> Figure:
    """The feeder as a tree (root at the left), each bus coloured by its lowest voltage over
    the horizon; buses with ensembles drawn with a black ring, buses at their lower limit with
    a thick red one."""
    parent = np.asarray(result.feeder.parent)
    position = tree_layout(parent)
    lowest = np.asarray(result.v_pu).min(axis=0)
    at_low = np.zeros(lowest.shape, bool)
    at_low[1:] = lowest[1:] <= np.asarray(result.v_min_pu)[1:] + LIMIT_BAND_PU
    hosts = np.isin(np.asarray(result.bus_indices), [int(e.bus) for e in result.ensembles])
    width = 3.0 + 0.32 * (position[:, 0].max() + 1)
    height = 2.0 + 0.3 * (np.ptp(position[:, 1]) + 1)
    figure = _figure(min(max(width, 7.0), 16.0), min(max(height, 4.0), 11.0))
    ax = figure.subplots()
    segments = np.stack([position[parent[1:]], position[1:]], axis=1)
    ax.add_collection(LineCollection(segments, colors="#7a7a7a", linewidths=1.6, zorder=1))
    low = min(float(lowest.min()), float(np.asarray(result.v_min_pu)[1:].min()))
    norm = Normalize(vmin=low, vmax=max(float(lowest.max()), low + 1e-3))
    size = 220.0 if len(parent) <= 40 else 90.0
    edge_colors = np.where(at_low, "#d62828", np.where(hosts, "black", "#9a9a9a"))
    line_widths = np.where(at_low, 2.6, np.where(hosts, 1.2, 0.6))
    markers = ax.scatter(position[1:, 0], position[1:, 1], c=lowest[1:], cmap=VOLTAGE_CMAP,
                         norm=norm, s=size, edgecolors=edge_colors[1:],
                         linewidths=line_widths[1:], zorder=2)
    ax.scatter(position[:1, 0], position[:1, 1], c=lowest[:1], cmap=VOLTAGE_CMAP, norm=norm,
               s=size * 1.5, marker="s", edgecolors="black", linewidths=1.5, zorder=2)
    if len(parent) <= 80:
        for j, bus in enumerate(result.bus_indices):
            ax.annotate(str(int(bus)), position[j], xytext=(0, 8.5), textcoords="offset points",
                        ha="center", fontsize=7)
    ax.set_xlim(position[:, 0].min() - 0.8, position[:, 0].max() + 0.8)
    ax.set_ylim(position[:, 1].min() - 0.9, position[:, 1].max() + 0.9)
    ax.set_axis_off()
    bar = figure.colorbar(markers, ax=ax, label="lowest voltage over the horizon (pu)",
                          shrink=0.85)
    for limit in np.unique(np.asarray(result.v_min_pu)[1:])[:4]:
        if norm.vmin <= limit <= norm.vmax:
            bar.ax.axhline(limit, color="black", linewidth=1.5)
    ax.legend(handles=[
        Patch(facecolor="white", edgecolor="black", label="substation (square) / ensemble bus"),
        Patch(facecolor="white", edgecolor="#d62828", linewidth=2.4,
              label=f"reaches v_min ({int(at_low.sum())} of {len(parent) - 1} buses)"),
    ], loc="lower left", fontsize=8, frameon=False)
    ax.set_title(_title(result, f"lowest voltage per bus of {result.feeder.name} over the "
                        "horizon"))
    return figure


# --------------------------------------------------------------------------------- write
@singledispatch
def make_figures(result: HybridResult, states_buses: Sequence[int] | None = None
                 ) -> dict[str, Figure]:
    """Every figure of :data:`FIGURE_FILES` (a three-phase result's:
    :mod:`hybrid.export.figures_three_phase`, registered there)."""
    return {
        "voltage": voltage_figure(result),
        "substation": substation_figure(result),
        "states": states_figure(result, states_buses),
        "dlmp": dlmp_figure(result),
        "feeder": feeder_figure(result),
        "devices": devices_figure(result),
    }


def write_figures(result: HybridResult, folder: str | Path,
                  states_buses: Sequence[int] | None = None, dpi: int = DPI) -> list[Path]:
    """Render the figures as PNGs into ``folder``; returns the paths written."""
    folder = Path(folder)
    paths = []
    for key, figure in make_figures(result, states_buses).items():
        path = folder / figure_file(key)
        figure.savefig(path, dpi=dpi)
        paths.append(path)
    return paths
