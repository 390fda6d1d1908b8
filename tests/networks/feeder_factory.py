"""Hand-built feeders for the power-flow tests: small pandapower nets and their ``Feeder``.

``feeder_from_line_net`` is an independent, minimal conversion (lines only, one external grid,
loads and static generators), so that the sweep and the reference can be tested without
``networks.load``. ``feeder_from_ppc`` builds the exact ``Feeder`` of a radial net of lines and
two-winding transformers from pandapower's own pi-model of every branch (its ``_ppc``), moving
ratios and shunts to where the branch-flow equations of ``networks.feeder`` put them.
``random_tree_net`` makes a random radial net whose pandapower bus indices are shuffled and whose
lines are randomly oriented, so that the feeder order differs from pandapower's.
"""

from __future__ import annotations

import copy
from collections import deque

import numpy as np
import pandapower as pp

from networks.feeder import Feeder


def random_tree_net(
    rng: np.random.Generator,
    n_buses: int,
    *,
    vn_kv: float = 12.66,
    sn_mva: float = 1.0,
    charging: bool = True,
    load_mw: float = 0.15,
) -> pp.pandapowerNet:
    """A random radial net of ``n_buses`` buses: a random recursive tree of overhead lines.

    Line r in [0.05, 0.5] ohm/km, x in [0.05, 0.4] ohm/km, length in [0.2, 1.5] km, capacitance in
    [0, 300] nF/km when ``charging``; loads up to ``load_mw`` MW with power factor >= 0.8 lagging.
    """
    net = pp.create_empty_network(sn_mva=sn_mva)
    labels = rng.permutation(np.arange(100, 100 + 3 * n_buses, 3))[:n_buses]
    for label in labels:
        pp.create_bus(net, vn_kv=vn_kv, index=int(label), name=f"b{label}")
    pp.create_ext_grid(net, bus=int(labels[0]), vm_pu=float(rng.uniform(0.98, 1.04)))
    for j in range(1, n_buses):
        i = int(rng.integers(0, j))
        ends = (int(labels[i]), int(labels[j]))
        if rng.random() < 0.5:
            ends = ends[::-1]
        pp.create_line_from_parameters(
            net, from_bus=ends[0], to_bus=ends[1], length_km=float(rng.uniform(0.2, 1.5)),
            r_ohm_per_km=float(rng.uniform(0.05, 0.5)), x_ohm_per_km=float(rng.uniform(0.05, 0.4)),
            c_nf_per_km=float(rng.uniform(0, 300)) if charging else 0.0, max_i_ka=0.4,
        )
        p = float(rng.uniform(0, load_mw))
        q = p * float(rng.uniform(0, 0.75))
        pp.create_load(net, bus=int(labels[j]), p_mw=p, q_mvar=q)
    return net


def feeder_from_line_net(net: pp.pandapowerNet, name: str = "handmade") -> Feeder:
    """The ``Feeder`` of a radial pandapower net of in-service lines only (no trafos, switches)."""
    base = float(net.sn_mva)
    lines = net.line[net.line.in_service]
    root_bus = int(net.ext_grid.bus.iloc[0])
    neighbours: dict[int, list[tuple[int, int]]] = {int(b): [] for b in net.bus.index}
    for index, row in lines.iterrows():
        neighbours[int(row.from_bus)].append((int(row.to_bus), int(index)))
        neighbours[int(row.to_bus)].append((int(row.from_bus), int(index)))
    order, parent_bus, via = [root_bus], {root_bus: -1}, {}
    queue = deque([root_bus])
    while queue:
        bus = queue.popleft()
        for other, line in neighbours[bus]:
            if other not in parent_bus:
                parent_bus[other], via[other] = bus, line
                order.append(other)
                queue.append(other)
    position = {bus: k for k, bus in enumerate(order)}
    n = len(order)
    vn = net.bus.vn_kv.loc[order].to_numpy(dtype=float)
    z_base = vn**2 / base
    parent = np.array([-1] + [position[parent_bus[b]] for b in order[1:]])
    r = np.empty(n - 1)
    x = np.empty(n - 1)
    i_max = np.empty(n - 1)
    g = np.zeros(n)
    b = np.zeros(n)
    for j, bus in enumerate(order[1:], start=1):
        line = lines.loc[via[bus]]
        length, par = float(line.length_km), float(line.parallel)
        r[j - 1] = line.r_ohm_per_km * length / par / z_base[j]
        x[j - 1] = line.x_ohm_per_km * length / par / z_base[j]
        i_max[j - 1] = line.max_i_ka * line.df * par / (base / (np.sqrt(3) * vn[j]))
        b_half = np.pi * net.f_hz * line.c_nf_per_km * 1e-9 * length * par
        g_half = line.g_us_per_km * 1e-6 * length * par / 2
        for k in (parent[j], j):
            b[k] += b_half * z_base[k]
            g[k] += g_half * z_base[k]
    p_load = np.zeros(n)
    q_load = np.zeros(n)
    for table, sign in ((net.load, 1.0), (net.sgen, -1.0)):
        on = table[table.in_service]
        np.add.at(p_load, [position[int(k)] for k in on.bus],
                  sign * (on.p_mw * on.scaling).to_numpy(dtype=float))
        np.add.at(q_load, [position[int(k)] for k in on.bus],
                  sign * (on.q_mvar * on.scaling).to_numpy(dtype=float))
    return Feeder(
        name=name,
        base_mva=base,
        buses=np.array(order),
        bus_names=tuple(str(net.bus.name.loc[k]) for k in order),
        vn_kv=vn,
        v_root_pu=float(net.ext_grid.vm_pu.iloc[0]),
        parent=parent,
        r_pu=r,
        x_pu=x,
        tap=np.ones(n - 1),
        i_max_pu=i_max,
        g_pu=g,
        b_pu=b,
        p_load_mw=p_load,
        q_load_mvar=q_load,
        branch_elements=tuple(("line", via[k]) for k in order[1:]),
        merged={k: position[k] for k in order},
        net=copy.deepcopy(net),
    )


def _bfs(net, edges: list[tuple[int, int, tuple[str, int]]]):
    root_bus = int(net.ext_grid.bus.iloc[0])
    neighbours: dict[int, list[tuple[int, tuple[str, int]]]] = {int(b): [] for b in net.bus.index}
    for a, b, element in edges:
        neighbours[a].append((b, element))
        neighbours[b].append((a, element))
    order, parent_bus, via = [root_bus], {root_bus: -1}, {}
    queue = deque([root_bus])
    while queue:
        bus = queue.popleft()
        for other, element in neighbours[bus]:
            if other not in parent_bus:
                parent_bus[other], via[other] = bus, element
                order.append(other)
                queue.append(other)
    return order, parent_bus, via


def feeder_from_ppc(net: pp.pandapowerNet, name: str = "from-ppc", base_mva: float | None = None
                    ) -> Feeder:
    """The exact ``Feeder`` of a radial net of lines and two-winding transformers (no switches).

    Runs pandapower once to get its branch model. For a branch whose from end (the ratio side)
    is the parent: ``tap = |a|``, ``r + jx = 1 / ys``, the from-side shunt ``yf / 2`` (after the
    ratio) goes to the parent bus divided by ``|a|**2``, ``yt / 2`` to the child bus. Oriented the
    other way: ``tap = 1 / |a|``, ``r + jx = |a|**2 / ys``, ``yt / 2`` to the parent bus and
    ``yf / (2 |a|**2)`` to the child bus. Admittances are rescaled from ``net.sn_mva`` to
    ``base_mva`` (default ``net.sn_mva``).
    """
    from pandapower.pypower import idx_brch as ib

    pp.runpp(net, numba=False)
    base = float(net.sn_mva if base_mva is None else base_mva)
    scale = float(net.sn_mva) / base  # y_pu(base) = y_pu(sn) * scale, z_pu(base) = z_pu(sn) / scale
    lookup = net._pd2ppc_lookups["branch"]
    branch = net._ppc["branch"]
    edges, rows = [], {}
    for kind, ends in (("line", ("from_bus", "to_bus")), ("trafo", ("hv_bus", "lv_bus"))):
        table = net[kind]
        for index in table.index[table.in_service.to_numpy(dtype=bool)]:
            a, b = (int(table.at[index, c]) for c in ends)
            edges.append((a, b, (kind, int(index))))
            rows[(kind, int(index))] = (lookup[kind][0] + table.index.get_loc(index), a)
    order, parent_bus, via = _bfs(net, edges)
    position = {bus: k for k, bus in enumerate(order)}
    n = len(order)
    vn = net.bus.vn_kv.loc[order].to_numpy(dtype=float)
    parent = np.array([-1] + [position[parent_bus[b]] for b in order[1:]])
    r, x, tap = np.empty(n - 1), np.empty(n - 1), np.empty(n - 1)
    g, b = np.zeros(n), np.zeros(n)
    for j, bus in enumerate(order[1:], start=1):
        row, first = rows[via[bus]]
        data = branch[row].real
        ratio = data[ib.TAP] if data[ib.TAP] != 0 else 1.0
        z = (data[ib.BR_R] + 1j * data[ib.BR_X]) / scale
        yf = (data[ib.BR_G] + 1j * data[ib.BR_B]) / 2 * scale
        yt = yf + (data[ib.BR_G_ASYM] + 1j * data[ib.BR_B_ASYM]) / 2 * scale
        i = parent[j]
        if position[first] == i:
            tap[j - 1], zc, y_parent, y_child = ratio, z, yf / ratio**2, yt
        else:
            tap[j - 1], zc, y_parent, y_child = 1 / ratio, z * ratio**2, yt, yf / ratio**2
        r[j - 1], x[j - 1] = zc.real, zc.imag
        g[i] += y_parent.real
        b[i] += y_parent.imag
        g[j] += y_child.real
        b[j] += y_child.imag
    p_load, q_load = np.zeros(n), np.zeros(n)
    for table, sign in ((net.load, 1.0), (net.sgen, -1.0)):
        on = table[table.in_service]
        at = [position[int(k)] for k in on.bus]
        np.add.at(p_load, at, sign * (on.p_mw * on.scaling).to_numpy(dtype=float))
        np.add.at(q_load, at, sign * (on.q_mvar * on.scaling).to_numpy(dtype=float))
    return Feeder(
        name=name, base_mva=base, buses=np.array(order),
        bus_names=tuple(str(net.bus.name.loc[k]) for k in order), vn_kv=vn,
        v_root_pu=float(net.ext_grid.vm_pu.iloc[0]), parent=parent, r_pu=r, x_pu=x, tap=tap,
        i_max_pu=np.full(n - 1, np.inf), g_pu=g, b_pu=b, p_load_mw=p_load, q_load_mvar=q_load,
        branch_elements=tuple(via[k] for k in order[1:]),
        merged={k: position[k] for k in order}, net=copy.deepcopy(net),
    )


def trafo_tree_net(rng: np.random.Generator, n_lv: int, *, reversed_trafo: bool = False,
                   sn_mva: float = 1.0) -> pp.pandapowerNet:
    """A 20 kV external grid, one 0.63 MVA 20/0.4 kV transformer (random tap position, with
    iron losses and magnetising current) and a random tree of ``n_lv`` low-voltage buses.

    With ``reversed_trafo`` the external grid sits on a 0.4 kV bus and the transformer steps up
    to a 20 kV tree (the ratio then sits on the child side of the branch).
    """
    net = pp.create_empty_network(sn_mva=sn_mva)
    hv = pp.create_bus(net, vn_kv=20.0, name="hv")
    lv = pp.create_bus(net, vn_kv=0.4, name="lv")
    pp.create_ext_grid(net, bus=lv if reversed_trafo else hv, vm_pu=float(rng.uniform(0.99, 1.03)))
    trafo = pp.create_transformer(net, hv_bus=hv, lv_bus=lv, std_type="0.63 MVA 20/0.4 kV")
    net.trafo.loc[trafo, "tap_pos"] = int(rng.integers(-2, 3))
    top, vn_kv = (hv, 20.0) if reversed_trafo else (lv, 0.4)
    buses = [top]
    for k in range(n_lv):
        bus = pp.create_bus(net, vn_kv=vn_kv, name=f"t{k}")
        other = buses[int(rng.integers(0, len(buses)))]
        ends = (other, bus) if rng.random() < 0.5 else (bus, other)
        pp.create_line_from_parameters(
            net, from_bus=ends[0], to_bus=ends[1], length_km=float(rng.uniform(0.02, 0.1)),
            r_ohm_per_km=float(rng.uniform(0.1, 0.6)), x_ohm_per_km=float(rng.uniform(0.07, 0.1)),
            c_nf_per_km=float(rng.uniform(0, 300)), max_i_ka=0.3,
        )
        buses.append(bus)
        p = float(rng.uniform(0, 0.3 / n_lv))
        pp.create_load(net, bus=bus, p_mw=p, q_mvar=p * float(rng.uniform(0, 0.5)))
    return net


def random_load_profiles(feeder: Feeder, n_steps: int, rng: np.random.Generator
                         ) -> tuple[np.ndarray, np.ndarray]:
    """``(n_steps, n)`` random loads around the feeder's nominal ones (the acceptance profiles).

    Active power: ``p[t, j] = s[t, j] p_nom[j]`` with ``s`` uniform in [0.3, 1.3], independent per
    bus and step. Reactive power: the load angle ``phi[t, j]`` is uniform between the smallest
    and largest nominal load angle ``atan(|q_nom| / |p_nom|)`` over the buses with ``p_nom != 0``
    (the nominal power-factor range), and ``q[t, j] = sign(q_nom[j]) |p[t, j]| tan(phi[t, j])``;
    at buses with ``p_nom == 0``, ``q[t, j] = s[t, j] q_nom[j]``.
    """
    p_nom, q_nom = feeder.p_load_mw, feeder.q_load_mvar
    scale = rng.uniform(0.3, 1.3, size=(n_steps, feeder.n_buses))
    p = scale * p_nom
    active = p_nom != 0
    angles = np.arctan2(np.abs(q_nom[active]), np.abs(p_nom[active]))
    low, high = (angles.min(), angles.max()) if angles.size else (0.0, 0.0)
    phi = rng.uniform(low, high, size=p.shape)
    q = np.where(active, np.sign(q_nom) * np.abs(p) * np.tan(phi), scale * q_nom)
    return p, q
