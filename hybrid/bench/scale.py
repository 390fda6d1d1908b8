"""``hybrid bench scale``: the decomposed solver against the NLP from 33 to thousands of buses.

Instances: :func:`hybrid.instances.standard_problem` (an 8-state AC ensemble at every load bus,
40 % of each bus's peak load controllable, 96 quarter hours) on the library feeders ``ieee33``
and ``ieee69`` and on seeded synthetic MV feeders (:func:`synthetic_feeder`), each with a lower
voltage limit that binds: :func:`binding_v_min` puts it :data:`V_MIN_MARGIN_PU` above the
lowest voltage of the unconstrained optimum.

Every row runs in a fresh process (so that its peak memory is its own): build the problem,
solve (decomposed, or the NLP up to :data:`NLP_BUS_CAP` buses), and verify: the pandapower AC
power flow at the optimal injections (``networks.reference.reference_power_flow``) against the
solver's voltages. ``vs_nlp`` is the NLP's solve time over the decomposed solver's on the same
instance in the same run; ``objective_gap`` their relative objective difference.
"""

from __future__ import annotations

import math

import numpy as np

SYNTHETIC_KV = 20.0
"""Nominal voltage of the synthetic feeders."""

BUSES_PER_FEEDER = 150
"""Buses per radial feeder leaving the synthetic substation (a 20 kV feeder carries a few MW)."""

TARGET_LOWEST_V_PU = 0.93
"""Each synthetic feeder's loads are scaled so that its lowest voltage at nominal load is this."""

V_MIN_MARGIN_PU = 0.004
"""The binding lower limit: this much above the lowest voltage of the unconstrained optimum."""

NLP_BUS_CAP = 1000
"""Largest feeder (buses) on which the NLP runs as the reference."""


def synthetic_net(n_buses: int, seed: int):
    """A seeded radial 20 kV pandapower net of ``n_buses`` buses (the root included).

    A substation bus (the external grid at 1.02 pu) feeds ``ceil((n - 1) / BUSES_PER_FEEDER)``
    feeders. Each feeder is an overhead trunk of ``2 sqrt(size)`` sections (0.5-1.2 km, r 0.31
    ohm/km, x 0.38 ohm/km, 400 A: 95 mm^2 aluminium) with laterals of 2-8 buses hanging off random
    trunk or lateral buses, built of 0.3-0.8 km sections (r 0.45-0.65 ohm/km, x 0.38-0.42
    ohm/km, 200 A: 50-70 mm^2).
    Every non-root bus has a load of 15-90 kW at power factor 0.95; each feeder's loads are then
    scaled so that its lowest voltage at nominal load is :data:`TARGET_LOWEST_V_PU`.
    """
    import pandapower as pp

    if n_buses < 2:
        raise ValueError(f"n_buses: expected at least 2, got {n_buses}")
    rng = np.random.default_rng(seed)
    net = pp.create_empty_network(name=f"synthetic-{n_buses}-s{seed}", sn_mva=10.0)
    n_feeders = math.ceil((n_buses - 1) / BUSES_PER_FEEDER)
    sizes = np.full(n_feeders, (n_buses - 1) // n_feeders)
    sizes[: (n_buses - 1) - sizes.sum()] += 1
    parent = [-1]
    kind = [""]
    feeder_of = [-1]
    for f, size in enumerate(sizes):
        trunk = min(int(size), max(2, int(round(2 * math.sqrt(size)))))
        previous = 0
        trunk_buses = []
        for _ in range(trunk):
            parent.append(previous)
            kind.append("trunk")
            feeder_of.append(f)
            previous = len(parent) - 1
            trunk_buses.append(previous)
        lateral_buses: list[int] = []
        remaining = int(size) - trunk
        while remaining > 0:
            pool = trunk_buses if (not lateral_buses or rng.random() < 0.7) else lateral_buses
            attach = int(pool[int(rng.integers(len(pool)))])
            length = min(remaining, int(rng.integers(2, 9)))
            for _ in range(length):
                parent.append(attach)
                kind.append("lateral")
                feeder_of.append(f)
                attach = len(parent) - 1
                lateral_buses.append(attach)
            remaining -= length
    n = len(parent)
    buses = pp.create_buses(net, n, vn_kv=SYNTHETIC_KV, name=[f"b{j}" for j in range(n)])
    pp.create_ext_grid(net, bus=int(buses[0]), vm_pu=1.02)
    child = np.arange(1, n)
    trunk_line = np.array([kind[j] == "trunk" for j in child])
    length = np.where(trunk_line, rng.uniform(0.5, 1.2, n - 1), rng.uniform(0.3, 0.8, n - 1))
    r = np.where(trunk_line, 0.31, rng.uniform(0.45, 0.65, n - 1))
    x = np.where(trunk_line, 0.38, rng.uniform(0.38, 0.42, n - 1))
    pp.create_lines_from_parameters(
        net, from_buses=buses[np.asarray(parent[1:])], to_buses=buses[child], length_km=length,
        r_ohm_per_km=r, x_ohm_per_km=x, c_nf_per_km=10.0,
        max_i_ka=np.where(trunk_line, 0.4, 0.2))
    p_mw = rng.uniform(0.015, 0.09, n - 1)
    pp.create_loads(net, buses=buses[child], p_mw=p_mw, q_mvar=p_mw * math.tan(math.acos(0.95)))
    _scale_to_target(net, np.asarray(feeder_of[1:]))
    return net


def _scale_to_target(net, feeder_of: np.ndarray) -> None:
    """Scale each feeder's loads so that its lowest voltage at nominal load is the target."""
    from networks.convert import from_pandapower
    from networks.sweep import power_flow

    for _ in range(3):  # the drop is nearly linear in the load: a few fixed-point rounds
        feeder = from_pandapower(net)
        flow = power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
        v = flow.v_pu[0]
        position_of_bus = feeder.merged
        order = np.array([position_of_bus[int(b)] for b in net.load.bus])
        drop = float(feeder.v_root_pu) - v
        for f in np.unique(feeder_of):
            positions = order[feeder_of == f]
            lowest_drop = drop[positions].max()
            factor = (float(feeder.v_root_pu) - TARGET_LOWEST_V_PU) / lowest_drop
            rows = net.load.index[feeder_of == f]
            net.load.loc[rows, "p_mw"] *= factor
            net.load.loc[rows, "q_mvar"] *= factor


def synthetic_feeder(n_buses: int, seed: int = 0):
    """The :class:`~networks.feeder.Feeder` of :func:`synthetic_net`."""
    from networks.load import load

    return load(synthetic_net(n_buses, seed), name=f"synthetic-{n_buses}-s{seed}")
