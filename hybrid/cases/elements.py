"""Per-bus powers of one kind of pandapower element of a feeder's net: the static generators
(for ``[generation]``) and the loads of one ``net.load.type`` (for ``buses = "loads:HP"``).

Both read ``feeder.net`` (a multi-feeder net's feeder: its own sub-net) and count what the
conversion counts: in-service elements at the feeder's in-service buses, ``p_mw * scaling``,
summed per feeder position (merged buses pooled).
"""

from __future__ import annotations

import numpy as np

from networks.feeder import Feeder


def _per_bus(feeder: Feeder, table, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray,
                                                                          np.ndarray]:
    p_mw, q_mvar = np.zeros(feeder.n_buses), np.zeros(feeder.n_buses)
    live_bus = feeder.net.bus["in_service"].astype(bool)
    for bus, p_value, q_value, live in zip(table["bus"], p, q, table["in_service"],
                                           strict=True):
        if bool(live) and int(bus) in feeder.merged and bool(live_bus.get(int(bus), False)):
            j = feeder.position(int(bus))
            p_mw[j] += p_value
            q_mvar[j] += q_value
    return p_mw, q_mvar


def generation_mw(feeder: Feeder, scaled: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` injection ``p_mw``, ``q_mvar`` of the static generators (``sgen`` and
    ``asymmetric_sgen``, all phases) at each feeder bus, generation positive: as the feeder's
    nominal load counts them (``p_mw * scaling``), or with ``scaled=False`` their rated
    ``p_mw`` (pandapower's ``scaling`` left out: a profile takes its place)."""
    p_mw, q_mvar = np.zeros(feeder.n_buses), np.zeros(feeder.n_buses)
    if feeder.net is None:
        return p_mw, q_mvar
    net = feeder.net
    for kind in ("sgen", "asymmetric_sgen"):
        if kind not in net or not len(net[kind]):
            continue
        table = net[kind]
        factor = table["scaling"].to_numpy(float) if scaled else np.ones(len(table))
        if kind == "sgen":
            p, q = table["p_mw"].to_numpy(float), table["q_mvar"].to_numpy(float)
        else:
            p = table[["p_a_mw", "p_b_mw", "p_c_mw"]].to_numpy(float).sum(axis=1)
            q = table[["q_a_mvar", "q_b_mvar", "q_c_mvar"]].to_numpy(float).sum(axis=1)
        p, q = _per_bus(feeder, table, p * factor, q * factor)
        p_mw, q_mvar = p_mw + p, q_mvar + q
    return p_mw, q_mvar


def loads_of_type(feeder: Feeder, load_type: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(n,)`` nominal ``p_mw``, ``q_mvar`` and count of the loads whose ``net.load.type`` is
    ``load_type`` at each feeder bus."""
    n = feeder.n_buses
    if feeder.net is None or "type" not in feeder.net.load:
        return np.zeros(n), np.zeros(n), np.zeros(n)
    table = feeder.net.load[feeder.net.load["type"].astype(str) == load_type]
    scaling = table["scaling"].to_numpy(float)
    p, q = _per_bus(feeder, table, table["p_mw"].to_numpy(float) * scaling,
                    table["q_mvar"].to_numpy(float) * scaling)
    count, _ = _per_bus(feeder, table, np.ones(len(table)), np.zeros(len(table)))
    return p, q, count


def load_types(feeder: Feeder) -> list[str]:
    """The ``net.load.type`` values present on the feeder's net."""
    if feeder.net is None or "type" not in feeder.net.load:
        return []
    return sorted({str(t) for t in feeder.net.load["type"]})
