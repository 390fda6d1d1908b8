"""pandapower net -> :class:`~networks.feeder.Feeder`: the radial per-unit branch-flow data.

What is modelled, and how (every formula follows pandapower 3's ``build_branch`` and
``build_bus``, so that the feeder reproduces pandapower's ``runpp`` to rounding):

- **Power base**: :func:`per_unit_base_mva`, the power of ten nearest to the feeder's total
  nominal apparent load, whatever ``net.sn_mva`` says (it only scales pandapower's own per-unit
  numbers, which the reference power flow converts back to MW).
- **Buses**: out-of-service buses are dropped with everything attached to them. Buses joined by
  closed bus-bus switches are fused into one (the root's group keeps the root, any other group
  its lowest index); :attr:`Feeder.merged` maps every kept pandapower bus to its position.
- **Lines**: ``r = r_ohm_per_km * length_km / parallel / z_base`` (likewise ``x``); the shunt
  admittance ``(g_us_per_km * 1e-6 + j 2 pi f_hz c_nf_per_km * 1e-9) * length_km * parallel``
  is split half to each end bus. Both buses must have the same ``vn_kv``.
- **Two-winding transformers** (pandapower's branch, hv side = "from"): off-nominal ratio
  ``t = (vn_hv_kv / vn_lv_kv) / (vn_kv[hv] / vn_kv[lv])`` with the tap applied to the
  rated voltage of ``tap_side`` (``* (1 + (tap_pos - tap_neutral) * tap_step_percent / 100)``,
  tap changer types ``Ratio``/``Symmetrical``); short-circuit impedance from ``vk_percent``,
  ``vkr_percent``, ``sn_mva`` and ``parallel`` referred to the (tapped) lv side; magnetising
  admittance from ``pfe_kw`` and ``i0_percent``. With ``trafo_model="t"`` (pandapower's
  default) the T circuit (leakage split by ``leakage_*_ratio_hv``, default 0.5) is turned into
  its exact Pi equivalent by the star-delta transform, as pandapower does. The Pi's shunts are
  then lumped at the end buses: the hv-side one sits behind the ideal ratio, so it appears at
  the hv bus divided by ``t**2``. A transformer whose hv bus is the child is referred to the
  parent (lv) side: ratio ``1 / t``, series impedance ``t**2 (r + jx)``. All of this is exact
  (no approximation) for a real ratio, because shunt power is ``y |V|**2`` at a bus.
  The vector-group ``shift_degree`` only rotates the angles of the subtree behind a
  transformer of a radial feeder and is ignored; a tap changer that shifts the phase is an
  error. Tap-dependent impedance tables are an error.
- **Open line/transformer switches** and lines ending at an out-of-service bus: pandapower keeps
  such an element energised from its connected end (a dangling branch on an auxiliary bus), so
  it is replaced by its exact input admittance at that end, added to the bus shunt ``g, b``.
  A transformer at an out-of-service bus is dropped, as pandapower does.
- **Injections** (consumption positive, summed per bus): ``load`` and ``storage`` ``p, q *
  scaling``; ``motor`` as pandapower computes it (``pn_mech_mw / efficiency * loading *
  scaling``, ``q`` from ``cos_phi``); ``asymmetric_load`` as the sum of its phases (what
  pandapower's balanced ``runpp`` uses); ``sgen`` and ``asymmetric_sgen`` with the opposite
  sign. Voltage-dependent loads (``const_z_*_percent`` or ``const_i_*_percent`` non-zero) are an
  error: the feeder's loads are constant power.
- **Shunts** (``net.shunt``): ``g = p_mw * step * (vn_kv[bus] / vn_kv)**2 / base_mva``,
  ``b = -q_mvar * step * (...)**2 / base_mva``.
- **Root**: the single in-service ``ext_grid``; its ``vm_pu`` is :attr:`Feeder.v_root_pu`, its
  ``va_degree`` is ignored (angles do not enter the branch-flow model).
- **Ratings**: lines ``max_i_ka * df * parallel``, transformers ``sn_mva * df * parallel /
  (sqrt(3) vn_rated_kv)`` on the child side; in per unit of ``base_mva / (sqrt(3) vn_kv[child])``;
  ``inf`` where missing or not positive.

Errors (:class:`networks.errors.InputError`) name the element and index: any in-service element
of a type not listed here (``gen``, ``trafo3w``, ``impedance``, ``ward``, ``xward``, ``dcline``,
``svc``, ``tcsc``, ``ssc``, ``vsc``, DC grids, ...), no or several ``ext_grid``, bus-bus switches
with impedance, lines between different voltage levels; meshes and stranded loaded buses are
reported by :mod:`networks.topology`. Controllers in ``net.controller`` are not run.
"""

from __future__ import annotations

import copy
import math
import warnings

import numpy as np
import pandas as pd

from networks.errors import InputError
from networks.feeder import Feeder
from networks.parallel_branches import merge_parallel
from networks.topology import _listing, merge_buses, radial_tree

SUPPORTED = frozenset(
    {"bus", "line", "trafo", "switch", "load", "sgen", "storage", "motor", "asymmetric_load",
     "asymmetric_sgen", "shunt", "ext_grid"}
)
"""Element tables the conversion models."""

IGNORED = frozenset({"controller"})
"""Tables with an ``in_service`` column that a plain ``runpp`` does not use either."""

_WHY_UNSUPPORTED = {
    "gen": "voltage-controlled generator",
    "trafo3w": "three-winding transformer",
    "impedance": "impedance element",
    "ward": "ward equivalent",
    "xward": "extended ward equivalent",
    "dcline": "DC line",
    "svc": "static var compensator",
    "tcsc": "thyristor-controlled series capacitor",
    "ssc": "static synchronous compensator",
    "vsc": "voltage source converter",
}

TRAFO_MODELS = ("t", "pi")


class ConversionWarning(UserWarning):
    """Something was dropped or simplified during conversion (never a modelling error)."""


def from_pandapower(net, name: str | None = None, trafo_model: str = "t") -> Feeder:
    """Convert a pandapower net into a validated radial :class:`Feeder`.

    Parameters
    ----------
    net:
        A ``pandapowerNet``; it is not modified (the feeder keeps a deep copy in ``net``).
    name:
        Feeder name; default ``net.name`` or ``"feeder"``.
    trafo_model:
        ``"t"`` (pandapower's ``runpp`` default) or ``"pi"``: the transformer equivalent circuit
        whose power flow the feeder reproduces.

    Returns
    -------
    Feeder
        Per unit on :func:`per_unit_base_mva` of the net's own loads (not ``net.sn_mva``) and
        each bus's ``vn_kv``; see the module docstring.

    Raises
    ------
    InputError
        Unsupported, meshed, disconnected or multiply-fed input (the message names elements and
        buses).
    """
    f_hz = _check_net(net, trafo_model)
    bus_live, vn = _bus_table(net)
    root_bus, v_root = _root(net, bus_live)
    live = net.bus.index[bus_live.to_numpy()].to_numpy(dtype=np.int64)
    kept = merge_buses(live, _fused_pairs(net, bus_live, vn), prefer=[root_bus])
    p_mw, q_mvar, what = _injections(net, bus_live)
    base_mva = per_unit_base_mva(p_mw.to_numpy(), q_mvar.to_numpy(), _ratings_mva(net, vn))
    branches = pd.concat([_line_branches(net, bus_live, vn, base_mva, f_hz),
                          _trafo_branches(net, bus_live, vn, base_mva, trafo_model)],
                         ignore_index=True)
    linked = branches[branches["live_from"] & branches["live_to"]].reset_index(drop=True)
    linked = merge_parallel(linked, kept)  # parallel lines and trafos: one exact branch each
    tree = _radial(kept, kept[root_bus], linked, what)
    order = tree.order
    position = {int(b): i for i, b in enumerate(order)}
    # the feeder position of each pandapower bus that is kept (-1: dropped)
    at = np.vectorize(lambda b: position.get(kept.get(int(b), -1), -1), otypes=[np.int64])
    chosen = linked.iloc[tree.edge]
    tap, z, y_bus = _series_and_ends(chosen, tree)
    dangling = branches[branches["live_from"] ^ branches["live_to"]]
    near = np.where(dangling["live_from"], dangling["from_bus"], dangling["to_bus"])
    _add_at(y_bus, at(near.astype(np.int64)), _open_end_admittance(dangling))
    shunt_bus, y_shunt = _shunts(net, bus_live, vn, base_mva)
    _add_at(y_bus, at(shunt_bus), y_shunt)
    p_load, q_load = np.zeros(order.shape[0]), np.zeros(order.shape[0])
    _add_at(p_load, at(p_mw.index.to_numpy()), p_mw.to_numpy(dtype=float))
    _add_at(q_load, at(q_mvar.index.to_numpy()), q_mvar.to_numpy(dtype=float))
    vn_kv = vn.loc[order].to_numpy(dtype=float)
    return Feeder(
        name=str(name or getattr(net, "name", "") or "feeder"),
        base_mva=base_mva,
        buses=order.copy(),
        bus_names=_bus_names(net.bus, order),
        vn_kv=vn_kv,
        v_root_pu=v_root,
        parent=tree.parent.copy(),
        r_pu=z.real.copy(),
        x_pu=z.imag.copy(),
        tap=tap,
        i_max_pu=_ratings_pu(chosen, tree.reversed, base_mva, vn_kv[1:]),
        g_pu=y_bus.real.copy(),
        b_pu=y_bus.imag.copy(),
        p_load_mw=p_load,
        q_load_mvar=q_load,
        branch_elements=tuple(
            (str(k), int(i)) for k, i in zip(chosen["kind"], chosen["index"], strict=True)
        ),
        merged={int(b): position[k] for b, k in kept.items() if k in position},
        net=copy.deepcopy(net),
    )


def _check_net(net, trafo_model: str) -> float:
    """Validate what the conversion needs of ``net`` as a whole; its frequency ``f_hz``."""
    if trafo_model not in TRAFO_MODELS:
        raise InputError(f"trafo_model must be one of {TRAFO_MODELS}, got {trafo_model!r}")
    for table in ("bus", "line", "ext_grid", "switch"):
        if table not in net or not isinstance(net[table], pd.DataFrame):
            raise InputError(f"not a pandapower net: it has no {table!r} table")
    sn_mva = float(net.sn_mva)
    if not (math.isfinite(sn_mva) and sn_mva > 0):
        raise InputError(f"net.sn_mva must be a positive number, got {sn_mva}")
    f_hz = float(net.f_hz)
    _check_unsupported(net)
    _check_bus_references(net)
    return f_hz


def _bus_table(net) -> tuple[pd.Series, pd.Series]:
    """Per pandapower bus: whether it is in service, and its ``vn_kv``."""
    bus = net.bus
    return (pd.Series(bus["in_service"].to_numpy(dtype=bool), index=bus.index),
            bus["vn_kv"].astype(float))


def _bus_names(bus: pd.DataFrame, order: np.ndarray) -> tuple[str, ...]:
    """The name of each feeder bus (its pandapower index where it has none)."""
    names = bus["name"].loc[order]
    return tuple(str(b) if pd.isna(nm) else str(nm) for b, nm in zip(order, names, strict=True))


def _radial(kept: dict[int, int], root: int, linked: pd.DataFrame, what: dict[int, str]):
    """The tree of the live branches between the kept buses (warns of dropped buses)."""
    loaded: dict[int, list[str]] = {}
    for b, text in what.items():
        loaded.setdefault(kept[b], []).append(text)
    edges = list(zip(linked["from_bus"].map(kept), linked["to_bus"].map(kept), strict=True))
    tree = radial_tree(root, sorted(set(kept.values())), edges, list(linked["label"]),
                       {b: ", ".join(v) for b, v in loaded.items()})
    if tree.dropped:
        warnings.warn(
            f"dropped {len(tree.dropped)} bus(es) without load that are not connected to the "
            f"root bus {root}: {_listing(list(tree.dropped))}",
            ConversionWarning,
            stacklevel=3,
        )
    return tree


def _series_and_ends(chosen: pd.DataFrame, tree) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Branches in feeder order, referred so that the ideal ratio sits on the parent side: the
    ratio and series impedance of each, and their end shunts summed per feeder bus."""
    flip = tree.reversed
    t = chosen["tap"].to_numpy(dtype=float)
    z = chosen["r_pu"].to_numpy(dtype=float) + 1j * chosen["x_pu"].to_numpy(dtype=float)
    y_from = chosen["y_from"].to_numpy(dtype=complex)
    y_to = chosen["y_to"].to_numpy(dtype=complex)
    tap = np.where(flip, 1.0 / t, t)
    z = np.where(flip, t**2 * z, z)
    n = tree.order.shape[0]
    y_bus = np.zeros(n, dtype=complex)
    np.add.at(y_bus, tree.parent[1:], np.where(flip, y_to, y_from))
    np.add.at(y_bus, np.arange(1, n), np.where(flip, y_from, y_to))
    return tap, z, y_bus


def _add_at(total: np.ndarray, at: np.ndarray, values: np.ndarray) -> None:
    """Add ``values`` into ``total`` at the feeder positions ``at``, skipping those at ``-1``."""
    np.add.at(total, at[at >= 0], values[at >= 0])


def _ratings_pu(chosen: pd.DataFrame, flip: np.ndarray, base_mva: float,
                vn_kv_child: np.ndarray) -> np.ndarray:
    """Current rating of each branch on its child side, per unit; ``inf`` where unknown."""
    i_base_ka = base_mva / (math.sqrt(3.0) * vn_kv_child)
    i_max_ka = np.where(flip, chosen["i_max_from_ka"], chosen["i_max_to_ka"]).astype(float)
    return np.where(np.isfinite(i_max_ka) & (i_max_ka > 0), i_max_ka / i_base_ka, np.inf)


def per_unit_base_mva(p_mw, q_mvar, ratings_mva=()) -> float:
    """The power base of a feeder, chosen from its own loads: the power of ten nearest (on a
    logarithmic scale) to the total nominal apparent load ``sum_j |p_j + j q_j|`` (MVA, net load
    per bus), so that the import at nominal load is between 0.32 and 3.2 pu and each bus's load
    and squared current are O(1e-2..1) on a feeder of tens to hundreds of loaded buses.

    Without load (all zero), the power of ten nearest to the largest finite positive rating in
    ``ratings_mva``; without either, 1 MVA. ``net.sn_mva`` plays no part: it is often a
    transmission-level 100 MVA on a 0.1 MVA low-voltage feeder.
    """
    total = float(np.abs(np.asarray(p_mw, dtype=float) + 1j * np.asarray(q_mvar, dtype=float)
                         ).sum())
    if not (math.isfinite(total) and total > 0):
        ratings = np.asarray(ratings_mva, dtype=float)
        ratings = ratings[np.isfinite(ratings) & (ratings > 0)]
        total = float(ratings.max()) if ratings.size else 1.0
    return float(10.0 ** round(math.log10(total)))


def _ratings_mva(net, vn: pd.Series) -> np.ndarray:
    """Apparent-power ratings (MVA) of the in-service lines and transformers of ``net``."""
    ratings = []
    if "trafo" in net and len(net.trafo):
        trafo = net.trafo[_in_service(net.trafo)]
        ratings.append((trafo["sn_mva"] * trafo["parallel"]).to_numpy(dtype=float))
    if len(net.line):
        line = net.line[_in_service(net.line)]
        kv = vn.loc[line["from_bus"]].to_numpy(dtype=float)
        ratings.append(math.sqrt(3.0) * kv * (line["max_i_ka"] * line["parallel"]).to_numpy(
            dtype=float))
    return np.concatenate(ratings) if ratings else np.zeros(0)


def _in_service(table: pd.DataFrame) -> np.ndarray:
    return table["in_service"].to_numpy(dtype=bool)


def _check_unsupported(net) -> None:
    """Raise for any in-service element of a table the conversion does not model."""
    found = []
    for key in net.keys():
        if key.startswith(("res_", "_")) or key in SUPPORTED or key in IGNORED:
            continue
        table = net[key]
        if not isinstance(table, pd.DataFrame) or "in_service" not in table.columns:
            continue
        idx = table.index[_in_service(table)].tolist()
        if idx:
            why = _WHY_UNSUPPORTED.get(key, "element type not modelled")
            found.append(f"{key} {_listing(idx)} ({why})")
    if found:
        raise InputError(
            "unsupported in-service element(s): " + "; ".join(found)
            + "; a radial branch-flow feeder has only lines, two-winding transformers, switches, "
            "loads, static generators, storage, motors, shunts and one ext_grid: remove these or "
            "set them out of service"
        )


_BUS_COLUMNS = {
    "line": ("from_bus", "to_bus"), "trafo": ("hv_bus", "lv_bus"), "ext_grid": ("bus",),
    "load": ("bus",), "sgen": ("bus",), "storage": ("bus",), "motor": ("bus",),
    "asymmetric_load": ("bus",), "asymmetric_sgen": ("bus",), "shunt": ("bus",),
}


def _check_bus_references(net) -> None:
    """Every element must refer to buses that exist in ``net.bus``."""
    known = net.bus.index
    for table, columns in _BUS_COLUMNS.items():
        if table not in net or len(net[table]) == 0:
            continue
        for column in columns:
            unknown = ~net[table][column].isin(known).to_numpy()
            if unknown.any():
                idx = net[table].index[unknown].tolist()
                raise InputError(f"{table} {_listing(idx)}: {column} is not a bus of net.bus")
    sw = net.switch
    bad = ~sw["bus"].isin(known).to_numpy() | (
        (sw["et"] == "b").to_numpy() & ~sw["element"].isin(known).to_numpy())
    if bad.any():
        raise InputError(f"switch {_listing(sw.index[bad].tolist())}: refers to a bus not in "
                         "net.bus")


def _root(net, bus_live: pd.Series) -> tuple[int, float]:
    """The bus and voltage set-point of the single in-service ext_grid."""
    grids = net.ext_grid
    active = grids[_in_service(grids) & bus_live.loc[grids["bus"]].to_numpy(dtype=bool)]
    if len(active) == 0:
        raise InputError("no in-service ext_grid at an in-service bus: the feeder needs one root")
    if len(active) > 1:
        listed = [f"ext_grid {i} at bus {b}" for i, b in zip(active.index, active["bus"],
                                                             strict=True)]
        raise InputError(
            f"multiply-fed: {len(active)} in-service ext_grids {_listing(listed)}; a radial "
            "feeder has exactly one external grid. If they feed separate grids, "
            "networks.load_feeders(net) splits the net into its radial feeders"
        )
    vm = float(active["vm_pu"].iloc[0])
    if not (math.isfinite(vm) and vm > 0):
        raise InputError(f"ext_grid {active.index[0]} has vm_pu {vm}; expected a positive number")
    return int(active["bus"].iloc[0]), vm


def _fused_pairs(net, bus_live: pd.Series, vn: pd.Series) -> list[tuple[int, int]]:
    """Bus pairs joined by closed bus-bus switches between in-service buses."""
    sw = net.switch
    closed_bb = sw[(sw["et"] == "b") & sw["closed"].astype(bool)]
    if "z_ohm" in closed_bb.columns:
        with_z = closed_bb[closed_bb["z_ohm"].fillna(0.0) > 0]
        if len(with_z):
            raise InputError(
                f"closed bus-bus switch(es) {_listing(with_z.index.tolist())} have z_ohm > 0 "
                "(pandapower models them as impedance branches, which the feeder does not): set "
                "z_ohm to 0 or replace them by lines"
            )
    a = closed_bb["bus"].to_numpy(dtype=np.int64)
    b = closed_bb["element"].to_numpy(dtype=np.int64)
    both = bus_live.loc[a].to_numpy(dtype=bool) & bus_live.loc[b].to_numpy(dtype=bool)
    bad = both & ~np.isclose(vn.loc[a].to_numpy(), vn.loc[b].to_numpy())
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"closed bus-bus switch {closed_bb.index[k]} joins bus {a[k]} ({vn.loc[a[k]]} kV) and "
            f"bus {b[k]} ({vn.loc[b[k]]} kV): fused buses must have the same vn_kv"
        )
    return list(zip(a[both].tolist(), b[both].tolist(), strict=True))


def _open_ends(net, et: str, index: pd.Index, bus_at_end: np.ndarray) -> np.ndarray:
    """True where an open switch of type ``et`` sits at that element's end ``bus_at_end``."""
    sw = net.switch
    opened = sw[(sw["et"] == et) & ~sw["closed"].astype(bool)]
    keys = pd.MultiIndex.from_arrays([opened["element"].astype(np.int64), opened["bus"]
                                      .astype(np.int64)])
    ends = pd.MultiIndex.from_arrays([index.to_numpy(dtype=np.int64), bus_at_end])
    return np.asarray(ends.isin(keys), dtype=bool)


def _line_branches(net, bus_live: pd.Series, vn: pd.Series, base_mva: float,
                   f_hz: float) -> pd.DataFrame:
    """In-service lines as branches: series ``r, x`` and end shunts in pu, liveness of ends."""
    line = net.line[_in_service(net.line)]
    fb = line["from_bus"].to_numpy(dtype=np.int64)
    tb = line["to_bus"].to_numpy(dtype=np.int64)
    live_f = bus_live.loc[fb].to_numpy(dtype=bool)
    live_t = bus_live.loc[tb].to_numpy(dtype=bool)
    vn_f = vn.loc[fb].to_numpy()
    vn_t = vn.loc[tb].to_numpy()
    bad = live_f & live_t & ~np.isclose(vn_f, vn_t)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"line {line.index[k]} joins bus {fb[k]} ({vn_f[k]} kV) and bus {tb[k]} "
            f"({vn_t[k]} kV): a line must connect buses of the same vn_kv (use a trafo)"
        )
    length = line["length_km"].to_numpy(dtype=float)
    parallel = line["parallel"].to_numpy(dtype=float)
    z_base = vn_f**2 / base_mva
    r = line["r_ohm_per_km"].to_numpy(dtype=float) * length / parallel / z_base
    x = line["x_ohm_per_km"].to_numpy(dtype=float) * length / parallel / z_base
    g_us = line["g_us_per_km"].to_numpy(dtype=float) if "g_us_per_km" in line else 0.0
    y_total = (g_us * 1e-6 + 1j * 2 * math.pi * f_hz * line["c_nf_per_km"].to_numpy(dtype=float)
               * 1e-9) * length * parallel * z_base
    i_max = (line["max_i_ka"].to_numpy(dtype=float) * line["df"].to_numpy(dtype=float)
             * parallel)
    out = pd.DataFrame({
        "kind": "line",
        "index": line.index.to_numpy(dtype=np.int64),
        "label": [f"line {i} (bus {a} - bus {b})" for i, a, b in zip(line.index, fb, tb,
                                                                      strict=True)],
        "from_bus": fb,
        "to_bus": tb,
        "live_from": live_f & ~_open_ends(net, "l", line.index, fb),
        "live_to": live_t & ~_open_ends(net, "l", line.index, tb),
        "tap": 1.0,
        "r_pu": r,
        "x_pu": x,
        "y_from": y_total / 2,
        "y_to": y_total / 2,
        "i_max_from_ka": i_max,
        "i_max_to_ka": i_max,
    })
    _check_finite(out, "line")
    return out


def _trafo_branches(net, bus_live: pd.Series, vn: pd.Series, base_mva: float,
                    trafo_model: str) -> pd.DataFrame:
    """In-service two-winding transformers as branches in pandapower's form (hv = from).

    ``tap`` is the off-nominal ratio on the hv side, ``r_pu + j x_pu`` the series impedance,
    ``y_from`` the hv-side Pi shunt already divided by ``tap**2`` (so it is a bus shunt at the
    hv bus) and ``y_to`` the lv-side Pi shunt, all in pu on ``base_mva``.
    """
    trafo = net.trafo[_in_service(net.trafo)] if "trafo" in net else pd.DataFrame()
    if len(trafo) == 0:
        return pd.DataFrame()
    hv = trafo["hv_bus"].to_numpy(dtype=np.int64)
    lv = trafo["lv_bus"].to_numpy(dtype=np.int64)
    both = bus_live.loc[hv].to_numpy(dtype=bool) & bus_live.loc[lv].to_numpy(dtype=bool)
    trafo, hv, lv = trafo[both], hv[both], lv[both]  # pandapower drops them too
    if len(trafo) == 0:
        return pd.DataFrame()

    dependent = trafo.get("tap_dependency_table")
    if dependent is not None and dependent.fillna(False).astype(bool).any():
        idx = trafo.index[dependent.fillna(False).astype(bool).to_numpy()].tolist()
        raise InputError(f"trafo {_listing(idx)}: tap-dependent impedance (tap_dependency_table) "
                         "is not supported")
    vn_hv, vn_lv = _tapped_voltages(trafo)
    vn_hv_bus = vn.loc[hv].to_numpy()
    vn_lv_bus = vn.loc[lv].to_numpy()
    ratio = (vn_hv / vn_lv) / (vn_hv_bus / vn_lv_bus)

    parallel = trafo["parallel"].to_numpy(dtype=float)
    sn = trafo["sn_mva"].to_numpy(dtype=float)
    refer = (vn_lv / vn_lv_bus) ** 2 * base_mva
    z_sc = trafo["vk_percent"].to_numpy(dtype=float) / 100.0 / sn * refer
    r_sc = trafo["vkr_percent"].to_numpy(dtype=float) / 100.0 / sn * refer
    x_sc = np.sign(z_sc) * np.sqrt(z_sc**2 - r_sc**2)
    z_series = (r_sc + 1j * x_sc) / parallel

    # Magnetising admittance, referred to the lv bus base as pandapower does.
    z_base_lv = vn_lv_bus**2 / base_mva
    pfe_mw = trafo["pfe_kw"].to_numpy(dtype=float) * 1e-3
    ym_mva = trafo["i0_percent"].to_numpy(dtype=float) / 100.0 * sn
    b_mva = -np.sqrt(np.maximum(ym_mva**2 - pfe_mw**2, 0.0))
    y_m = (pfe_mw + 1j * b_mva) / vn_lv**2 * z_base_lv * parallel

    if trafo_model == "pi":
        y_f = y_m / 2
        y_t = y_m / 2
    else:
        r_ratio = _column(trafo, "leakage_resistance_ratio_hv", 0.5)
        x_ratio = _column(trafo, "leakage_reactance_ratio_hv", 0.5)
        z_series, y_f, y_t = _star_delta(z_series, y_m, r_ratio, x_ratio)

    rated = trafo["df"].to_numpy(dtype=float) * sn * parallel / math.sqrt(3.0)
    out = pd.DataFrame({
        "kind": "trafo",
        "index": trafo.index.to_numpy(dtype=np.int64),
        "label": [f"trafo {i} (bus {a} - bus {b})" for i, a, b in zip(trafo.index, hv, lv,
                                                                       strict=True)],
        "from_bus": hv,
        "to_bus": lv,
        "live_from": ~_open_ends(net, "t", trafo.index, hv),
        "live_to": ~_open_ends(net, "t", trafo.index, lv),
        "tap": ratio,
        "r_pu": z_series.real,
        "x_pu": z_series.imag,
        "y_from": y_f / ratio**2,
        "y_to": y_t,
        "i_max_from_ka": rated / trafo["vn_hv_kv"].to_numpy(dtype=float),
        "i_max_to_ka": rated / trafo["vn_lv_kv"].to_numpy(dtype=float),
    })
    _check_finite(out, "trafo")
    return out


def _column(table: pd.DataFrame, column: str, default: float) -> np.ndarray:
    if column not in table.columns:
        return np.full(len(table), default)
    return table[column].astype(float).fillna(default).to_numpy()


def _tapped_voltages(trafo: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """Rated hv and lv voltages with the tap applied, as pandapower's ``_calc_tap_from_dataframe``.

    Only ``Ratio``/``Symmetrical`` tap changers change a magnitude (pandapower ignores
    ``tap_pos`` when ``tap_changer_type`` is empty); a tap position that shifts the phase
    (``Ideal`` changers, or a non-zero ``tap_step_degree``) is an error.
    """
    vnh = trafo["vn_hv_kv"].to_numpy(dtype=float).copy()
    vnl = trafo["vn_lv_kv"].to_numpy(dtype=float).copy()
    for t in ("", "2"):
        if f"tap{t}_pos" not in trafo.columns:
            continue
        pos = trafo[f"tap{t}_pos"].to_numpy(dtype=float)
        neutral = _column(trafo, f"tap{t}_neutral", np.nan)
        diff = np.nan_to_num(pos - neutral, nan=0.0)
        step = _column(trafo, f"tap{t}_step_percent", 0.0)
        degree = _column(trafo, f"tap{t}_step_degree", 0.0)
        side = trafo.get(f"tap{t}_side", pd.Series(None, index=trafo.index)).fillna("")
        side = side.astype(str).to_numpy()
        kind_col = f"tap{t}_changer_type"
        if kind_col in trafo.columns:
            kind = trafo[kind_col].fillna("").astype(str).to_numpy()
            ratio_type = np.isin(kind, ("Ratio", "Symmetrical"))
            ideal = kind == "Ideal"
        else:  # pre-3.0 tables: a tap with a finite step is a ratio changer
            shifter = trafo.get(f"tap{t}_phase_shifter", pd.Series(False, index=trafo.index))
            ideal = shifter.fillna(False).astype(bool).to_numpy()
            ratio_type = ~ideal
        shifts = (diff != 0) & ((ideal & ((step != 0) | (degree != 0)))
                                | (ratio_type & (degree != 0)))
        shifts &= np.isin(side, ("hv", "lv"))
        if shifts.any():
            idx = trafo.index[shifts].tolist()
            raise InputError(
                f"trafo {_listing(idx)}: the tap changer (tap{t}_*) shifts the phase at its "
                "current position; phase-shifting transformers are not supported"
            )
        factor = 1.0 + diff * step / 100.0
        vnh = np.where(ratio_type & (side == "hv"), vnh * factor, vnh)
        vnl = np.where(ratio_type & (side == "lv"), vnl * factor, vnl)
    return vnh, vnl


def _star_delta(z: np.ndarray, y_m: np.ndarray, r_ratio: np.ndarray,
                x_ratio: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """T circuit (``z`` split hv/lv, ``y_m`` in the middle) -> exact Pi: series, hv and lv shunts.

    Same transform as pandapower's ``_wye_delta``; elements with ``y_m == 0`` keep ``z``.
    """
    z = z.astype(complex).copy()
    y_f = np.zeros_like(z)
    y_t = np.zeros_like(z)
    m = y_m != 0
    za = z[m].real * r_ratio[m] + 1j * z[m].imag * x_ratio[m]
    zb = z[m].real * (1 - r_ratio[m]) + 1j * z[m].imag * (1 - x_ratio[m])
    zc = 1.0 / y_m[m]
    total = za * zb + za * zc + zb * zc
    z[m] = total / zc
    y_f[m] = zb / total
    y_t[m] = za / total
    return z, y_f, y_t


def _open_end_admittance(branches: pd.DataFrame) -> np.ndarray:
    """Input admittance, at its connected end, of a branch whose other end is open.

    With the bus shunts ``y_from``, ``y_to`` (the hv one already divided by ``tap**2``) and the
    series admittance ``y_s`` seen from the connected end: ``y_near + y_s y_far / (y_s + y_far)``,
    where the series admittance seen from the hv side is ``1 / (tap**2 z)``.
    """
    if len(branches) == 0:
        return np.zeros(0, dtype=complex)
    from_live = branches["live_from"].to_numpy(dtype=bool)
    t2 = branches["tap"].to_numpy(dtype=float) ** 2
    z = branches["r_pu"].to_numpy(dtype=float) + 1j * branches["x_pu"].to_numpy(dtype=float)
    y_from = branches["y_from"].to_numpy(dtype=complex)
    y_to = branches["y_to"].to_numpy(dtype=complex)
    # Refer everything to the connected end: seen from hv, lv quantities scale by 1 / tap**2.
    y_s = np.where(from_live, 1.0 / (t2 * z), 1.0 / z)
    y_near = np.where(from_live, y_from, y_to)
    y_far = np.where(from_live, y_to / t2, y_from * t2)
    return y_near + y_s * y_far / (y_s + y_far)


def _check_finite(table: pd.DataFrame, kind: str) -> None:
    values = table[["tap", "r_pu", "x_pu"]].to_numpy(dtype=float)
    shunts = table[["y_from", "y_to"]].to_numpy(dtype=complex)
    bad = ~(np.isfinite(values).all(axis=1) & np.isfinite(shunts).all(axis=1))
    if bad.any():
        idx = table["index"].to_numpy()[bad].tolist()
        raise InputError(f"{kind} {_listing(idx)}: parameters give non-finite per-unit values "
                         "(check for NaN or zero ratings, lengths, voltages)")


def _live_rows(table: pd.DataFrame, bus_live: pd.Series) -> pd.DataFrame:
    if len(table) == 0:
        return table
    mask = _in_service(table) & bus_live.loc[table["bus"]].to_numpy(dtype=bool)
    return table[mask]


def _injections(net, bus_live: pd.Series) -> tuple[pd.Series, pd.Series, dict[int, str]]:
    """Net consumption per pandapower bus (MW, Mvar) and a description of what sits there."""
    parts_p, parts_q, buses, labels = [], [], [], []

    def add(kind: str, table: pd.DataFrame, p: np.ndarray, q: np.ndarray) -> None:
        parts_p.append(np.asarray(p, dtype=float))
        parts_q.append(np.asarray(q, dtype=float))
        buses.append(table["bus"].to_numpy(dtype=np.int64))
        labels.extend(f"{kind} {i}" for i in table.index)

    for kind, sign in (("load", 1.0), ("storage", 1.0), ("sgen", -1.0)):
        if kind not in net:
            continue
        table = _live_rows(net[kind], bus_live)
        if kind == "load":
            _check_constant_power(table)
        scaling = table["scaling"].to_numpy(dtype=float)
        add(kind, table, sign * table["p_mw"].to_numpy(dtype=float) * scaling,
            sign * table["q_mvar"].to_numpy(dtype=float) * scaling)
    if "motor" in net and len(net.motor):
        table = _live_rows(net.motor, bus_live)
        scale = table["loading_percent"].to_numpy(dtype=float) / 100 * table["scaling"].to_numpy(
            dtype=float)
        p = table["pn_mech_mw"].to_numpy(dtype=float) / table["efficiency_percent"].to_numpy(
            dtype=float) * 100 * scale
        s = p / table["cos_phi"].to_numpy(dtype=float)
        add("motor", table, p, np.sqrt(s**2 - p**2))
    for kind, sign in (("asymmetric_load", 1.0), ("asymmetric_sgen", -1.0)):
        if kind not in net or len(net[kind]) == 0:
            continue
        table = _live_rows(net[kind], bus_live)
        scaling = table["scaling"].to_numpy(dtype=float)
        p = table[["p_a_mw", "p_b_mw", "p_c_mw"]].to_numpy(dtype=float).sum(axis=1)
        q = table[["q_a_mvar", "q_b_mvar", "q_c_mvar"]].to_numpy(dtype=float).sum(axis=1)
        add(kind, table, sign * p * scaling, sign * q * scaling)

    bus = np.concatenate(buses) if buses else np.zeros(0, dtype=np.int64)
    p = np.concatenate(parts_p) if parts_p else np.zeros(0)
    q = np.concatenate(parts_q) if parts_q else np.zeros(0)
    bad = ~(np.isfinite(p) & np.isfinite(q))
    if bad.any():
        culprits = [labels[k] for k in np.flatnonzero(bad)]
        raise InputError(f"non-finite power in {_listing(culprits)}")
    frame = pd.DataFrame({"bus": bus, "p": p, "q": q})
    summed = frame.groupby("bus").sum()
    described: dict[int, list[str]] = {}
    for b, label in zip(bus.tolist(), labels, strict=True):
        described.setdefault(b, []).append(label)
    return summed["p"], summed["q"], {b: ", ".join(v) for b, v in described.items()}


def _check_constant_power(load: pd.DataFrame) -> None:
    columns = [c for c in ("const_z_p_percent", "const_i_p_percent", "const_z_q_percent",
                           "const_i_q_percent", "const_z_percent", "const_i_percent")
               if c in load.columns]
    if not columns:
        return
    dependent = (load[columns].fillna(0.0).to_numpy(dtype=float) != 0).any(axis=1)
    if dependent.any():
        raise InputError(
            f"load {_listing(load.index[dependent].tolist())}: voltage-dependent loads "
            f"({', '.join(columns)} non-zero) are not supported; the feeder's loads are constant "
            "power (set those percentages to 0)"
        )


def _shunts(net, bus_live: pd.Series, vn: pd.Series, base_mva: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """Bus and admittance (pu on ``base_mva``) of every in-service ``net.shunt``."""
    if "shunt" not in net or len(net.shunt) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=complex)
    table = _live_rows(net.shunt, bus_live)
    if "step_dependency_table" in table.columns:
        stepped = table["step_dependency_table"].fillna(False).astype(bool).to_numpy()
        if stepped.any():
            raise InputError(f"shunt {_listing(table.index[stepped].tolist())}: "
                             "step_dependency_table shunts are not supported")
    bus = table["bus"].to_numpy(dtype=np.int64)
    vn_bus = vn.loc[bus].to_numpy()
    vn_shunt = table["vn_kv"].astype(float).to_numpy()
    vn_shunt = np.where(np.isnan(vn_shunt), vn_bus, vn_shunt)
    scale = table["step"].to_numpy(dtype=float) * (vn_bus / vn_shunt) ** 2 / base_mva
    y = (table["p_mw"].to_numpy(dtype=float) - 1j * table["q_mvar"].to_numpy(dtype=float)) * scale
    if not np.isfinite(y).all():
        raise InputError(f"shunt {_listing(table.index.tolist())}: non-finite parameters")
    return bus, y
