"""A pandapower net with several radial feeders -> one sub-net per feeder.

How a net is split (what the topology says, after switches and out-of-service elements, with
buses joined by closed bus-bus switches taken as one):

1. **One feeder per external grid**: each connected part of the in-service network holds
   exactly one in-service ``ext_grid`` (its root). A part with two or more is a bus fed twice:
   the error names both feeds and the path between them. A part holding load but no
   ``ext_grid`` is an error naming its loaded buses; a part with neither is dropped.
2. **Per transformer to a separate grid**: the subtrees that hang off the root through a
   transformer are independent of each other (the root voltage is fixed), so each one is its own
   feeder (``cigre-mv``'s two 20 kV feeders under one 110 kV grid). The subtrees that hang off
   the root through lines stay together in one feeder (the root's own voltage level), and a part
   with a single subtree is a single feeder.
3. A part that is meshed is an error naming one cycle (its buses and elements).

Each feeder becomes a **sub-net** of the original net: the feeder's buses (its root included)
with every element attached to them, keeping the net's indices, plus the far end bus of every
line or transformer left dangling by an open switch (pandapower energises such an element from
its connected end, and so does the feeder); the far end buses carry nothing (their loads, static
generators, shunts and external grids stay with the feeder they belong to). When the root is
shared by several feeders, the loads and shunts at the root bus go to the first of them (the
root's line feeder, else the lowest transformer index), so that summing the feeders' imports
gives the net's. Each
sub-net has its own ``ext_grid`` at the root, so the feeder's reference power flow
(:func:`networks.reference.reference_power_flow`, on ``feeder.net``) is pandapower's power flow
of that feeder alone, which equals the whole net's on the feeder's buses.

Feeders are named ``<net>/ext_grid <i>`` (one per external grid) or ``<net>/trafo <k>`` (split
per transformer; ``<net>/ext_grid <i>/trafo <k>`` when the net also has several external grids),
after the net's own indices; the lines of a root shared with transformer feeders keep the prefix
alone. A net that holds a single feeder keeps the net's name.
"""

from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass

import networkx as nx
import numpy as np
import pandas as pd

from networks.convert import (
    ConversionWarning,
    _check_bus_references,
    _check_unsupported,
    _fused_pairs,
    _in_service,
    _injections,
    _line_branches,
    _trafo_branches,
    from_pandapower,
)
from networks.errors import InputError
from networks.parallel_branches import merge_parallel
from networks.topology import _listing, merge_buses, radial_tree

_BUS_ELEMENTS = ("load", "sgen", "storage", "motor", "asymmetric_load", "asymmetric_sgen",
                 "shunt", "ext_grid")
"""Tables of one-bus elements, kept in a sub-net only at the feeder's own buses."""


@dataclass(frozen=True)
class FeederPart:
    """One radial feeder of a net: its name, root bus and buses (pandapower indices)."""

    name: str
    root: int
    """pandapower bus of the root (the ``ext_grid`` bus)."""
    buses: tuple[int, ...]
    """Every pandapower bus of the feeder, the root and fused buses included."""
    far: tuple[int, ...]
    """Far end buses of dangling branches (in the sub-net, with nothing attached)."""
    root_loads: bool
    """Whether the loads and shunts at the root bus belong to this feeder."""


def split_net(net, name: str) -> list[FeederPart]:
    """The radial feeders of ``net`` (see the module docstring), in the order of their
    ``ext_grid`` index, then transformer index.

    Raises
    ------
    InputError
        A bus fed twice, a meshed part, load without an external grid, or an element the
        conversion does not support.
    """
    for table in ("bus", "line", "ext_grid", "switch"):
        if table not in net or not isinstance(net[table], pd.DataFrame):
            raise InputError(f"not a pandapower net: it has no {table!r} table")
    _check_unsupported(net)
    _check_bus_references(net)
    bus_live = pd.Series(net.bus["in_service"].to_numpy(dtype=bool), index=net.bus.index)
    live = net.bus.index[bus_live.to_numpy()].to_numpy(dtype=np.int64)
    vn = net.bus["vn_kv"].astype(float)
    grids = net.ext_grid[_in_service(net.ext_grid)
                         & bus_live.loc[net.ext_grid["bus"]].to_numpy(dtype=bool)]
    kept = merge_buses(live, _fused_pairs(net, bus_live, vn), prefer=grids["bus"].tolist())
    members: dict[int, list[int]] = {}
    for bus, keeper in kept.items():
        members.setdefault(keeper, []).append(bus)

    branches = pd.concat([_line_branches(net, bus_live, vn, 1.0, float(net.f_hz)),
                          _trafo_branches(net, bus_live, vn, 1.0, "t")], ignore_index=True)
    linked = merge_parallel(branches[branches["live_from"] & branches["live_to"]], kept)
    dangling = branches[branches["live_from"] ^ branches["live_to"]]
    graph = nx.MultiGraph()
    graph.add_nodes_from(set(kept.values()))
    for a, b, kind, index, label in zip(linked["from_bus"].map(kept), linked["to_bus"].map(kept),
                                        linked["kind"], linked["index"], linked["label"],
                                        strict=True):
        graph.add_edge(int(a), int(b), kind=str(kind), index=int(index), label=str(label))
    _p, _q, what = _injections(net, bus_live)
    loaded: dict[int, list[str]] = {}
    for bus, text in what.items():
        loaded.setdefault(kept[int(bus)], []).append(text)

    roots = {}
    for index, bus in zip(grids.index, grids["bus"], strict=True):
        roots.setdefault(kept[int(bus)], []).append(int(index))
    several = len(grids) > 1
    parts: list[tuple[tuple[int, int], FeederPart]] = []
    idle: list[int] = []
    for component in nx.connected_components(graph):
        fed = sorted((i, r) for r in component if r in roots for i in roots[r])
        if not fed:
            stranded = sorted(b for b in component if b in loaded)
            if stranded:
                described = [f"bus {b} ({', '.join(loaded[b])})" for b in stranded]
                raise InputError(
                    f"{len(stranded)} bus(es) with load or generation are connected to no "
                    f"ext_grid after switches and out-of-service elements: {_listing(described)}"
                )
            idle.extend(component)
            continue
        if len(fed) > 1:
            raise InputError(_fed_twice(graph, fed))
        grid, root = fed[0]
        _check_radial(graph, component, root, loaded)
        pieces = _per_transformer(graph, component, root,
                                  f"{name}/ext_grid {grid}" if several else name)
        for k, (order, piece_name, piece) in enumerate(pieces):
            buses = sorted(b for keeper in piece for b in members[keeper])
            parts.append(((grid, order), FeederPart(
                name=piece_name, root=root, buses=tuple(buses),
                far=_far_ends(dangling, set(buses)), root_loads=k == 0)))
    if idle:
        warnings.warn(f"dropped {len(idle)} bus(es) without load that are connected to no "
                      f"ext_grid: {_listing(sorted(idle))}", ConversionWarning, stacklevel=2)
    parts.sort(key=lambda item: item[0])
    return [part for _key, part in parts]


def _fed_twice(graph: nx.MultiGraph, fed: list[tuple[int, int]]) -> str:
    (first, a), (second, b) = fed[0], fed[1]
    path = nx.shortest_path(graph, a, b)
    elements = [next(iter(graph.get_edge_data(u, v).values()))["label"]
                for u, v in zip(path[:-1], path[1:], strict=True)]
    more = f" ({len(fed)} ext_grids in all in this part)" if len(fed) > 2 else ""
    return (
        f"bus fed twice: ext_grid {first} at bus {a} and ext_grid {second} at bus {b} are "
        f"connected through buses {_listing(path)} via {_listing(elements)}{more}; a radial "
        "feeder has one external grid: open a switch between them or set an element out of "
        "service"
    )


def _check_radial(graph: nx.MultiGraph, component: set[int], root: int,
                  loaded: dict[int, list[str]]) -> None:
    """Raise the mesh error of :func:`networks.topology.radial_tree` for a meshed part."""
    sub = graph.subgraph(component)
    if sub.number_of_edges() == len(component) - 1:
        return
    edges = [(u, v) for u, v, _k in sub.edges(keys=True)]
    labels = [data["label"] for _u, _v, data in sub.edges(data=True)]
    radial_tree(root, component, edges, labels, {b: ", ".join(v) for b, v in loaded.items()})


def _per_transformer(graph: nx.MultiGraph, component: set[int], root: int, prefix: str
                     ) -> list[tuple[int, str, set[int]]]:
    """``(order, name, kept buses)`` of each feeder of a radial part: the lines leaving the root
    (order -1, named ``prefix``), then one per transformer leaving it (order = its index); or
    the whole part when it has a single subtree."""
    line_side: set[int] = set()
    by_trafo: dict[int, set[int]] = {}
    for piece in nx.connected_components(graph.subgraph(component - {root})):
        (edge,) = [data for bus in graph[root] if bus in piece
                   for data in graph[root][bus].values()]
        if edge["kind"] == "trafo":
            by_trafo[edge["index"]] = set(piece)
        else:
            line_side |= piece
    if len(by_trafo) + bool(line_side) <= 1:
        return [(-1, prefix, set(component))]
    parts = [(index, f"{prefix}/trafo {index}", {root} | piece)
             for index, piece in sorted(by_trafo.items())]
    if line_side:
        parts.insert(0, (-1, prefix, {root} | line_side))
    return parts


def _far_ends(dangling: pd.DataFrame, buses: set[int]) -> tuple[int, ...]:
    """Far end buses of the dangling branches whose connected end is one of ``buses``."""
    near = np.where(dangling["live_from"], dangling["from_bus"], dangling["to_bus"])
    far = np.where(dangling["live_from"], dangling["to_bus"], dangling["from_bus"])
    return tuple(sorted({int(f) for n, f in zip(near, far, strict=True)
                         if int(n) in buses and int(f) not in buses}))


def sub_net(net, part: FeederPart):
    """The pandapower sub-net of one feeder (see the module docstring); ``net`` is not modified
    (the sub-net shares its tables' other data, such as ``std_types``, until it is copied)."""
    keep = set(part.buses) | set(part.far)
    drop = set(part.far) | (set() if part.root_loads else {part.root})
    sub = copy.copy(net)
    for key, table in net.items():
        if not isinstance(table, pd.DataFrame):
            continue
        if key.startswith("res_") or key == "controller":
            sub[key] = table.iloc[0:0].copy()
            continue
        rows = np.ones(len(table), dtype=bool)
        for columns in (("bus",), ("from_bus", "to_bus"), ("hv_bus", "lv_bus"),
                        ("hv_bus", "mv_bus", "lv_bus")):
            if all(c in table.columns for c in columns):
                rows = np.logical_and.reduce([table[c].isin(keep).to_numpy() for c in columns])
                break
        if key == "bus":
            rows = table.index.isin(keep)
        if key in _BUS_ELEMENTS:
            at = table["bus"].isin(drop).to_numpy()
            if key == "ext_grid":
                at &= (table["bus"] != part.root).to_numpy()
            rows &= ~at
        sub[key] = table[rows].copy()
    switch = sub["switch"]
    kept_element = np.select(
        [switch["et"] == "b", switch["et"] == "l", switch["et"] == "t"],
        [switch["element"].isin(keep), switch["element"].isin(sub["line"].index),
         switch["element"].isin(sub["trafo"].index)], default=False)
    sub["switch"] = switch[kept_element]
    sub.name = part.name
    return sub


def feeder_nets(net, name: str) -> list[tuple[str, object]]:
    """``(name, sub-net)`` of every radial feeder of ``net``, in :func:`split_net` order."""
    return [(part.name, sub_net(net, part)) for part in split_net(net, name)]


def convert_parts(parts, trafo_model: str):
    """Convert ``(name, sub-net)`` pairs to feeders; far end buses are dropped quietly."""

    feeders = []
    for name, sub in parts:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConversionWarning)
            feeders.append(from_pandapower(sub, name=name, trafo_model=trafo_model))
    return feeders
