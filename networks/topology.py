"""Graph work for feeder conversion: merging buses, checking radiality, ordering a tree.

Everything here works on plain integer bus labels (pandapower bus indices) and lists of edges;
it knows nothing about pandapower. Errors are :class:`networks.errors.InputError` naming buses and
the elements behind the edges.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import networkx as nx
import numpy as np

from networks.errors import InputError

_MAX_LISTED = 12
"""Longest list of buses or elements quoted in full in an error message."""


def _listing(items: Sequence[object], limit: int | None = _MAX_LISTED) -> str:
    """``[a, b, c]``, shortened to the first ``limit`` items with a count (``None``: all)."""
    items = list(items)
    if limit is None or len(items) <= limit:
        return "[" + ", ".join(str(i) for i in items) + "]"
    head = ", ".join(str(i) for i in items[:limit])
    return f"[{head}, ... ({len(items)} in all)]"


def merge_buses(
    buses: Iterable[int], pairs: Iterable[tuple[int, int]], prefer: Iterable[int] = ()
) -> dict[int, int]:
    """Fuse buses joined by closed bus-bus switches.

    Parameters
    ----------
    buses:
        Every bus label taking part (each maps to itself unless fused).
    pairs:
        ``(bus, bus)`` pairs joined by a closed, impedance-free switch.
    prefer:
        Buses to keep when they are in a fused group (the root); otherwise the group keeps its
        lowest label.

    Returns
    -------
    dict
        ``bus -> kept bus`` for every bus in ``buses``.
    """
    graph = nx.Graph()
    graph.add_nodes_from(int(b) for b in buses)
    graph.add_edges_from((int(a), int(b)) for a, b in pairs)
    preferred = [int(b) for b in prefer]
    kept: dict[int, int] = {}
    for group in nx.connected_components(graph):
        chosen = next((b for b in preferred if b in group), min(group))
        for bus in group:
            kept[bus] = chosen
    return kept


@dataclass(frozen=True)
class RadialTree:
    """A radial tree in feeder order.

    Attributes
    ----------
    order:
        ``(n,)`` bus labels, root first, every bus after its parent.
    parent:
        ``(n,)`` position of each bus's parent in ``order``; ``parent[0] == -1``.
    edge:
        ``(n - 1,)`` index (into the edge list given to :func:`radial_tree`) of the edge that
        feeds bus ``order[e + 1]``.
    reversed:
        ``(n - 1,)`` true where that edge was given as ``(child, parent)``.
    dropped:
        Bus labels not connected to the root (none of them carries load).
    """

    order: np.ndarray
    parent: np.ndarray
    edge: np.ndarray
    reversed: np.ndarray
    dropped: tuple[int, ...]


def radial_tree(
    root: int,
    buses: Iterable[int],
    edges: Sequence[tuple[int, int]],
    labels: Sequence[str],
    loaded: Mapping[int, str] | None = None,
) -> RadialTree:
    """Check that the edges form one tree reaching every loaded bus, and order it.

    Parameters
    ----------
    root:
        Label of the root bus.
    buses:
        Every bus label (isolated ones included).
    edges:
        ``(from, to)`` per branch; parallel edges and self-loops are cycles.
    labels:
        A description of each edge for error messages, e.g. ``"line 3 (bus 2 - bus 5)"``.
    loaded:
        ``bus -> description of what it carries`` for buses with load or generation; such a
        bus outside the root's component is an error.

    Returns
    -------
    RadialTree
        Order is the lexicographic topological order by bus label: among the buses whose parent
        is already placed, the lowest label comes first (on a feeder numbered outwards this is
        the numbering itself).

    Raises
    ------
    InputError
        The root's component holds a cycle (the message names its buses and elements), or a
        loaded bus is not connected to the root.
    """
    if len(labels) != len(edges):
        raise InputError(f"radial_tree: {len(edges)} edges but {len(labels)} labels")
    graph = nx.MultiGraph()
    graph.add_nodes_from(int(b) for b in buses)
    root = int(root)
    if root not in graph:
        raise InputError(f"root bus {root} is not among the buses")
    for k, (a, b) in enumerate(edges):
        graph.add_edge(int(a), int(b), key=k)
    reached = nx.node_connected_component(graph, root)
    _check_acyclic(graph, root, reached, edges, labels)
    unreached = sorted(set(graph.nodes) - reached)
    _check_stranded(root, unreached, dict(loaded or {}))
    return _ordered(graph, root, edges, tuple(unreached))


def _check_acyclic(graph: nx.MultiGraph, root: int, reached: set, edges, labels) -> None:
    """Raise the mesh error if the root's component ``reached`` holds a cycle."""
    n_edges = sum(1 for a, _b in edges if int(a) in reached)
    if n_edges == len(reached) - 1:  # a connected graph is a tree iff it has n - 1 edges
        return
    cycle = nx.find_cycle(graph, source=root)  # searches the root's component only
    cycle_buses = [int(u) for u, _v, _k in cycle]
    elements = [labels[k] for _u, _v, k in cycle]
    raise InputError(
        "the in-service network is meshed, not radial: cycle through buses "
        f"{_listing(cycle_buses, None)} via {_listing(elements, None)}; open a switch or set "
        "an element out of service to make it a tree"
    )


def _check_stranded(root: int, unreached: list[int], loaded: dict[int, str]) -> None:
    """Raise if a bus with load or generation is not connected to the root."""
    stranded = [b for b in unreached if b in loaded]
    if stranded:
        described = [f"bus {b} ({loaded[b]})" for b in stranded]
        raise InputError(
            f"{len(stranded)} bus(es) with load or generation are not connected to the root bus "
            f"{root} after switches and out-of-service elements: {_listing(described)}"
        )


def _ordered(graph: nx.MultiGraph, root: int, edges, dropped: tuple[int, ...]) -> RadialTree:
    """The root's component (a tree) in lexicographic topological order by bus label."""
    tree = nx.bfs_tree(graph, root)
    order = np.fromiter(nx.lexicographical_topological_sort(tree), dtype=np.int64)
    position = {int(b): i for i, b in enumerate(order)}
    n = order.shape[0]
    parent = np.full(n, -1, dtype=np.int64)
    edge = np.empty(n - 1, dtype=np.int64)
    flipped = np.zeros(n - 1, dtype=bool)
    # In a tree every edge of the component joins a bus to its parent: one pass sets both ends.
    for k, (a, b) in enumerate(edges):
        a, b = int(a), int(b)
        if a not in position:
            continue
        pa, pb = position[a], position[b]
        child, up = (pb, pa) if pa < pb else (pa, pb)
        parent[child] = up
        edge[child - 1] = k
        flipped[child - 1] = pa > pb
    return RadialTree(order=order, parent=parent, edge=edge, reversed=flipped, dropped=dropped)
