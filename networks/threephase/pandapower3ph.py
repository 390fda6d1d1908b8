"""A pandapower net with asymmetric loads -> three-phase feeder, in pandapower's own 3-phase model.

:func:`from_pandapower_3ph` builds the same network as pandapower's ``runpp_3ph`` sees it, so
that its per-phase voltages are the independent reference:

- **Lines** by their sequence impedances: ``Z1 = (r + j x) length / parallel`` and
  ``Z0 = (r0 + j x0) length / parallel`` (``*_ohm_per_km``), the phase matrix
  ``A diag(Z0, Z1, Z1) A^-1`` (self ``(Z0 + 2 Z1)/3``, mutual ``(Z0 - Z1)/3``): a symmetrical
  three-wire line whose neutral and earth return are in ``Z0``; the charging likewise from
  ``c_nf_per_km``, ``c0_nf_per_km``.
- **Transformers** ``Dyn`` (delta hv, grounded wye lv) and ``YNyn``: positive and negative
  sequence the series impedance from ``vk_percent``, ``vkr_percent`` (no magnetising branch:
  ``pfe_kw``, ``i0_percent`` must be 0), referred to the lv side at the tapped ratio. Zero
  sequence as pandapower's T model: seen from the lv side, ``0.1 Z0 + (0.9 Z0 || Zm0)``
  (``si0_hv_partial`` towards the hv side, whose delta shorts it), with ``Z0`` from
  ``vk0_percent``, ``vkr0_percent`` and ``Zm0 = mag0_percent/100 |Z0|`` at ``mag0_rx``; the
  element is the phase-frame delta-wye unit of :func:`~networks.threephase.primitives.
  transformer_yprim` plus the zero-sequence shunt at the lv bus that brings its zero sequence
  to pandapower's.
- **External grid**: the positive sequence held at ``vm_pu`` (an admittance 1e6 times the
  grid's own, which moves the voltages by about 1e-10 pu), negative and zero sequence
  through the grid's short-circuit impedance ``c vn**2 / s_sc_max_mva`` with ``c = 1.1`` and
  ``rx_max`` (``x0x_max``, ``r0x0_max`` for zero sequence), as ``runpp_3ph`` takes it.
- **Loads**: ``asymmetric_load`` (wye: phase to ground; delta: across phase pairs) and
  ``load`` (a third of its power on each phase), constant power, times ``scaling``; static
  generation (``sgen``, ``asymmetric_sgen``) as negative load.

Bus names are the pandapower bus indices (as strings); every bus has phases 1, 2, 3.
Anything else in service (switches, shunts, generators, three-winding transformers, other vector
groups) is an :class:`~networks.errors.InputError` naming the element.
"""

from __future__ import annotations

import copy
import math

import numpy as np

from networks.errors import InputError
from networks.threephase.feeder import Element, PhaseLoads, ThreePhaseFeeder
from networks.threephase.primitives import Winding, line_yprim, transformer_yprim
from networks.threephase.sequence import sequence_to_phase
from networks.threephase.validate import check_topology

_POS_SEQ_STIFFNESS = 1e6
"""Positive-sequence source admittance over the grid's own: a stiff ``vm_pu``."""


def _value(row, column: str, default: float) -> float:
    """``row[column]`` as a float, ``default`` where missing or NaN."""
    value = row.get(column, default)
    try:
        value = float(value)
    except (TypeError, ValueError):
        return default
    return default if math.isnan(value) else value


def _rating_a(line) -> float:
    """A line's per-conductor rating, A: ``max_i_ka`` times ``parallel`` (``inf`` where the
    net gives none, zero or NaN)."""
    value = _value(line, "max_i_ka", math.inf) * float(line["parallel"]) * 1e3
    return value if value > 0 else math.inf


def _live(table):
    return table[table["in_service"].astype(bool)] if len(table) else table


def from_pandapower_3ph(net, name: str | None = None) -> ThreePhaseFeeder:
    """The three-phase feeder of a pandapower net (see the module docstring)."""
    where = f"pandapower net {name or getattr(net, 'name', '') or ''}".strip()
    for table in ("gen", "shunt", "trafo3w", "impedance", "ward", "xward", "storage", "motor"):
        if table in net and len(_live(net[table])):
            raise InputError(f"{where}: {table} {list(_live(net[table]).index)[:5]} is not "
                             "supported by the three-phase conversion")
    if "switch" in net and len(net.switch):
        raise InputError(f"{where}: switches are not supported by the three-phase conversion "
                         f"(switch {list(net.switch.index)[:5]})")
    grids = _live(net.ext_grid)
    if len(grids) != 1:
        raise InputError(f"{where}: expected one ext_grid in service, found {len(grids)}")
    f_hz = float(net.f_hz)
    buses = _live(net.bus)
    bus_phases, v_base, lookup = [], [], {}
    for bus, vn in zip(buses.index, buses["vn_kv"].astype(float), strict=True):
        for phase in (1, 2, 3):
            lookup[(int(bus), phase)] = len(bus_phases)
            bus_phases.append((str(int(bus)), phase))
            v_base.append(vn / math.sqrt(3.0))

    def nodes_of(bus: int) -> np.ndarray:
        return np.array([lookup[(int(bus), p)] for p in (1, 2, 3)])

    elements: list[Element] = []
    phases = np.array([1, 2, 3, 1, 2, 3])
    for index, line in _live(net.line).iterrows():
        length = float(line["length_km"]) / float(line["parallel"])
        z1 = complex(line["r_ohm_per_km"], line["x_ohm_per_km"]) * length
        z0 = complex(line.get("r0_ohm_per_km", line["r_ohm_per_km"]),
                     line.get("x0_ohm_per_km", line["x_ohm_per_km"])) * length
        w = 2 * math.pi * f_hz * 1e-9 * float(line["length_km"]) * float(line["parallel"])
        y1 = 1j * w * float(line["c_nf_per_km"])
        y0 = 1j * w * _value(line, "c0_nf_per_km", float(line["c_nf_per_km"]))
        z = sequence_to_phase(z0, z1)
        y = sequence_to_phase(y0, y1)
        elements.append(Element(
            f"line {index}", "line", (str(int(line["from_bus"])), str(int(line["to_bus"]))),
            np.r_[nodes_of(line["from_bus"]), nodes_of(line["to_bus"])], phases,
            line_yprim(z, y), z_ohm=z, y_shunt_s=y, i_max_a=_rating_a(line)))
    for index, trafo in _live(net.trafo).iterrows() if "trafo" in net else []:
        elements.extend(_trafo(where, index, trafo, nodes_of, net))
    grid = grids.iloc[0]
    root = int(grid["bus"])
    vn = float(net.bus.at[root, "vn_kv"])
    c = 1.1
    z_mag = c * vn**2 / float(grid["s_sc_max_mva"])
    x1 = z_mag / math.sqrt(float(grid["rx_max"]) ** 2 + 1)
    z2 = complex(float(grid["rx_max"]) * x1, x1)
    x0 = _value(grid, "x0x_max", 1.0) * x1
    z0 = complex(_value(grid, "r0x0_max", 0.1) * x0, x0)
    y2 = 1 / z2
    y_source = sequence_to_phase(1 / z0, _POS_SEQ_STIFFNESS * abs(y2), y2)
    v_ln = float(grid["vm_pu"]) * vn * 1e3 / math.sqrt(3.0)
    angle = math.radians(_value(grid, "va_degree", 0.0))
    e_source = v_ln * np.exp(1j * (angle - 2 * math.pi / 3 * np.arange(3)))
    loads = _loads(net, lookup, np.asarray(v_base))
    total = float(np.hypot(loads.p_mw.sum(), loads.q_mvar.sum()))
    base = 10.0 ** round(math.log10(total)) if total > 0 else 1.0
    feeder = ThreePhaseFeeder(
        name=name or str(getattr(net, "name", "") or "net"), bus_phases=tuple(bus_phases),
        v_base_kv=np.asarray(v_base), source_bus=str(root), source_nodes=nodes_of(root),
        e_source_v=e_source, y_source_s=y_source, elements=tuple(elements), loads=loads,
        base_mva=base, f_hz=f_hz,
        notes=("lines by sequence impedances (3-wire, neutral in Z0)",
               "transformer zero sequence as pandapower's T model",
               "external grid: positive sequence stiff, negative/zero through s_sc_max_mva"))
    check_topology(feeder, where)

    object.__setattr__(feeder, "net", copy.deepcopy(net))
    return feeder


def _trafo(where, index, trafo, nodes_of, net) -> list[Element]:
    group = str(trafo.get("vector_group", "Dyn")).lower()
    if group not in ("dyn", "ynyn"):
        raise InputError(f"{where}: trafo {index} has vector group {trafo.get('vector_group')}; "
                         "the three-phase conversion takes Dyn and YNyn")
    if float(trafo["pfe_kw"]) or float(trafo["i0_percent"]):
        raise InputError(f"{where}: trafo {index}: a magnetising branch (pfe_kw, i0_percent) is "
                         "not supported by the three-phase conversion")
    vn_hv, vn_lv = float(trafo["vn_hv_kv"]), float(trafo["vn_lv_kv"])
    step = _value(trafo, "tap_step_percent", 0.0) / 100
    pos = _value(trafo, "tap_pos", 0.0) - _value(trafo, "tap_neutral", 0.0)
    if step and pos:
        if str(trafo.get("tap_side", "hv")) == "hv":
            vn_hv *= 1 + step * pos
        else:
            vn_lv *= 1 + step * pos
    sn = float(trafo["sn_mva"]) * float(trafo["parallel"])
    vk, vkr = float(trafo["vk_percent"]), float(trafo["vkr_percent"])
    x_pct = math.sqrt(vk**2 - vkr**2)
    conns = ("delta", "wye") if group == "dyn" else ("wye", "wye")
    # in volts and amperes on the (tapped) rated voltages: the buses' vn_kv are only bases
    windings = (Winding(conns[0], vn_hv, r_pct=vkr / 2), Winding(conns[1], vn_lv, r_pct=vkr / 2))
    y = transformer_yprim(3, windings, sn * 1e3, x_pct)
    hv, lv = nodes_of(trafo["hv_bus"]), nodes_of(trafo["lv_bus"])
    nodes = np.r_[hv, -1, lv, -1]
    phases = np.array([1, 2, 3, 0, 1, 2, 3, 0])
    out = [Element(f"trafo {index}", "transformer",
                   (str(int(trafo["hv_bus"])), str(int(trafo["lv_bus"]))), nodes, phases, y)]
    if group == "dyn":
        z_base = vn_lv**2 / sn
        vk0 = _value(trafo, "vk0_percent", vk) or vk
        vkr0 = _value(trafo, "vkr0_percent", vkr) or vkr
        z0 = complex(vkr0, math.sqrt(vk0**2 - vkr0**2)) / 100 * z_base
        mag0 = _value(trafo, "mag0_percent", 100.0) / 100
        rx = _value(trafo, "mag0_rx", 0.0)
        zm_mag = vk0 / 100 * z_base * mag0
        xm = zm_mag / math.sqrt(rx**2 + 1)
        zm = complex(rx * xm, xm)
        si0 = _value(trafo, "si0_hv_partial", 0.9)
        z1, z2 = si0 * z0, (1 - si0) * z0
        z_lv0 = z2 + z1 * zm / (z1 + zm)
        z_series = complex(vkr, x_pct) / 100 * z_base  # the unit's own zero sequence, lv side
        extra = 1 / z_lv0 - 1 / z_series
        shunt = sequence_to_phase(extra, 0.0, 0.0)
        out.append(Element(f"trafo {index} zero sequence", "transformer zero-sequence shunt",
                           (str(int(trafo["lv_bus"])),), np.r_[lv, -1, -1, -1],
                           np.array([1, 2, 3, 0, 0, 0]),
                           np.block([[shunt, -shunt], [-shunt, shunt]])))
    return out


def _loads(net, lookup, v_base_kv) -> PhaseLoads:
    rows: dict[str, list] = {k: [] for k in ("names", "a", "b", "p", "q", "vb")}

    def add(label, bus, phase_a, phase_b, p, q, vb):
        if p == 0 and q == 0:
            return
        rows["names"].append(label)
        rows["a"].append(lookup[(int(bus), phase_a)])
        rows["b"].append(lookup[(int(bus), phase_b)] if phase_b else -1)
        rows["p"].append(p)
        rows["q"].append(q)
        rows["vb"].append(vb)

    for kind, sign in (("asymmetric_load", 1.0), ("asymmetric_sgen", -1.0)):
        if kind not in net:
            continue
        for index, load in _live(net[kind]).iterrows():
            scaling = _value(load, "scaling", 1.0) * sign
            bus = int(load["bus"])
            vb = v_base_kv[lookup[(bus, 1)]]
            delta = str(load.get("type", "wye")).lower() == "delta"
            for phase, letter in zip((1, 2, 3), "abc", strict=True):
                p = float(load[f"p_{letter}_mw"]) * scaling
                q = float(load[f"q_{letter}_mvar"]) * scaling
                if delta:
                    add(f"{kind} {index}", bus, phase, phase % 3 + 1, p, q, vb * math.sqrt(3))
                else:
                    add(f"{kind} {index}", bus, phase, 0, p, q, vb)
    for kind, sign in (("load", 1.0), ("sgen", -1.0)):
        if kind not in net:
            continue
        for index, load in _live(net[kind]).iterrows():
            scaling = _value(load, "scaling", 1.0) * sign
            bus = int(load["bus"])
            for phase in (1, 2, 3):
                add(f"{kind} {index}", bus, phase, 0, float(load["p_mw"]) * scaling / 3,
                    float(load["q_mvar"]) * scaling / 3, v_base_kv[lookup[(bus, 1)]])
    m = len(rows["a"])
    const = np.tile([0.0, 0.0, 1.0], (m, 1))
    exps = np.tile([2.0, 1.0, 0.0], (m, 1))
    return PhaseLoads(
        names=tuple(rows["names"]), node_a=np.asarray(rows["a"], dtype=int),
        node_b=np.asarray(rows["b"], dtype=int), p_mw=np.asarray(rows["p"], dtype=float),
        q_mvar=np.asarray(rows["q"], dtype=float), v_base_kv=np.asarray(rows["vb"], float),
        coef_p=const, exp_p=exps, coef_q=const.copy(), exp_q=exps.copy(),
        v_min_pu=np.zeros(m), v_max_pu=np.full(m, np.inf), z_outside=np.zeros(m, dtype=bool),
        shape=(None,) * m)
