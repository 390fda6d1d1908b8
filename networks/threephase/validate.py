"""Checks of a three-phase feeder's topology: a tree over the buses, every node reached.

Branches between the same two buses are *parallel* and count as one edge (their primitives add
in the nodal admittance, which is the exact merge); any other cycle is a mesh. A node
``(bus, phase)`` that no element connects to the source through the phases it couples is an
isolated phase. Both are :class:`~networks.errors.InputError` naming the elements and buses.
"""

from __future__ import annotations

from collections import defaultdict, deque

import numpy as np

from networks.errors import InputError


def check_topology(feeder, where: str = "") -> list[str]:
    """Raise :class:`InputError` on a mesh, a bus or a phase not connected to the source.

    Returns notes on what was merged: one line per pair of buses joined by parallel branches.
    ``where`` (e.g. the file name) prefixes every message.
    """
    prefix = f"{where}: " if where else ""
    buses = feeder.buses
    index = {b.lower(): i for i, b in enumerate(buses)}
    pairs: dict[tuple[int, int], list[str]] = defaultdict(list)
    for element in feeder.branches:
        a, b = (index[element.buses[0].lower()], index[element.buses[1].lower()])
        if a == b:
            continue
        pairs[(min(a, b), max(a, b))].append(element.name)
    notes = [f"parallel branches merged between buses {buses[a]} and {buses[b]}: "
             f"{', '.join(names)}" for (a, b), names in pairs.items() if len(names) > 1]
    # union-find over the unique bus pairs: an edge within one component closes a cycle
    parent = list(range(len(buses)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    adjacency: dict[int, list[tuple[int, str]]] = defaultdict(list)
    for (a, b), names in pairs.items():
        ra, rb = find(a), find(b)
        if ra == rb:
            path = _bus_path(adjacency, a, b)
            cycle = " - ".join(buses[i] for i in path)
            raise InputError(
                f"{prefix}the circuit is meshed: {names[0]} closes the loop of buses {cycle} "
                f"- {buses[a]}; a radial feeder needs every loop opened (open a switch or "
                "disable an element)")
        parent[ra] = rb
        adjacency[a].append((b, names[0]))
        adjacency[b].append((a, names[0]))
    # node-level reachability from the source through each element's coupling
    k = feeder.n_nodes
    neighbours: list[set[int]] = [set() for _ in range(k)]
    for element in feeder.elements:
        nodes = element.nodes
        y = element.y_prim_s
        live = np.flatnonzero(nodes >= 0)
        for i in live:
            for j in live:
                if i != j and y[i, j] != 0:
                    neighbours[nodes[i]].add(int(nodes[j]))
    seen = np.zeros(k, dtype=bool)
    queue = deque(int(s) for s in feeder.source_nodes)
    seen[list(queue)] = True
    while queue:
        i = queue.popleft()
        for j in neighbours[i]:
            if not seen[j]:
                seen[j] = True
                queue.append(j)
    if not seen.all():
        missing = [feeder.bus_phases[i] for i in np.flatnonzero(~seen)]
        shown = ", ".join(f"{b}.{p}" for b, p in missing[:8]) + (", ..." if len(missing) > 8
                                                                  else "")
        at = sorted({e.name for e in feeder.elements
                     if any(feeder.bus_phases[n] in missing for n in e.nodes if n >= 0)}
                    | {name for name, a in zip(feeder.loads.names, feeder.loads.node_a)
                       if feeder.bus_phases[a] in missing})
        raise InputError(
            f"{prefix}{len(missing)} node(s) are not connected to the source through any "
            f"phase (isolated phase) {shown}; elements at them: {', '.join(at[:8]) or 'none'}")
    return notes


def _bus_path(adjacency, start: int, goal: int) -> list[int]:
    """Bus indices on the tree path from ``start`` to ``goal`` (breadth-first)."""
    previous = {start: -1}
    queue = deque([start])
    while queue:
        i = queue.popleft()
        if i == goal:
            break
        for j, _name in adjacency[i]:
            if j not in previous:
                previous[j] = i
                queue.append(j)
    path = [goal]
    while previous.get(path[-1], -1) != -1:
        path.append(previous[path[-1]])
    return path[::-1]
