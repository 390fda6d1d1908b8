"""The balanced equivalent of a three-phase feeder: its positive-sequence single-phase feeder.

:func:`positive_sequence_feeder` turns a :class:`~networks.threephase.feeder.ThreePhaseFeeder`
into a balanced :class:`~networks.feeder.Feeder` (the branch-flow data the optimiser and
:func:`networks.sweep.power_flow` take), the model an engineer uses when the feeder's phases
are not at hand.

What it keeps:

- **Buses and tree**: every bus once, in the order of a breadth-first walk from the source
  (position 0 the root); a bus's voltage base is its nodes' line-to-neutral base times
  ``sqrt(3)`` (line-to-line kV, ``Feeder.vn_kv``); the power base is the feeder's
  ``base_mva``. Bus names stay as ``bus_names``; ``buses`` are the names as integers where
  every name is one (pandapower nets), else each bus's position in ``feeder.buses``.
- **Every element by its positive-sequence admittance**: with ``u`` the balanced phasors of
  the phases an element connects (``1``, ``a^-1``, ``a`` for phases 1, 2, 3 with
  ``a = exp(j 2 pi / 3)``), a block ``Y`` of its per-unit primitive becomes the scalar
  ``u^H Y u / 3``: on three phases exactly the positive-sequence component
  ``(A^-1 Y A)[1, 1]`` (for a transposed line ``1 / Z1``), on one or two phases the admittance
  that draws, at balanced voltages, the same total power as the element does on its phases
  (a one-phase line of impedance ``z`` becomes ``3 z`` on the three-phase power base, so that
  a load on it drops its phase's voltage as far as on the real lateral, to first order).
- **Lines and switches** (and parallel groups of them): a pi section, ``z = -1 / y21`` and the
  remainders of ``y11``, ``y22`` as shunts at the two end buses (the line charging).
  **Transformers and regulators**: series ``z = 1 / y22`` on the child side behind an ideal
  ratio ``tap = |y22 / y21|`` on the parent side (at the fixed taps of the three-phase feeder;
  the phase shift of a delta-wye unit is dropped, as a radial balanced model may), no shunt
  (the three-phase readers give transformers no magnetising branch; what is left of ``y11``
  is the spread of single-phase regulators' taps, a coupling to the other sequences).
  **Shunts** (capacitors, the zero-sequence shunt of a pandapower ``Dyn`` transformer, which
  has no positive sequence) add to the bus's ``g``, ``b``.
- **The source**: the root's voltage is the magnitude of the positive-sequence component of
  the source's ideal voltages (``vm_pu`` of a pandapower external grid). With
  ``source_impedance=True`` the source's positive-sequence Thevenin impedance is a branch
  from a virtual root bus (named ``<source bus>-source``) to the source bus; by default it is
  dropped and the source bus is the root (pandapower's balanced external grid is ideal, and
  the three-phase reader's positive sequence is stiff: about 1e-10 pu).
- **Loads**: each bus's total over its phases at nominal power (``p_load_mw``,
  ``q_load_mvar``; a delta entry counts at its bus), constant power.
- **Ratings**: a line's per-conductor rating, in per unit of the balanced current base, times
  ``n / 3`` for a line of ``n`` phases (the balanced current of a one-phase lateral is a third
  of its phase current); transformers, regulators and parallel groups are unrated.

What it drops: the phases themselves (every load spread evenly, so no unbalance, no voltage
unbalance factor, no neutral shift), the coupling between sequences (zero and negative
sequences, a line's asymmetry beyond its positive-sequence component), the loads' voltage
dependence (ZIP models, OpenDSS's switching to constant impedance), the transformers' phase
shift and the per-phase taps of single-phase regulators beyond their mean (the positive
sequence of a diagonal tap matrix).

On a symmetrical feeder with balanced loads on every phase the balanced equivalent gives the
three-phase power flow's voltages (tested in ``tests/networks/test_threephase_balanced.py``).
"""

from __future__ import annotations

import math

import numpy as np

from networks.feeder import Feeder
from networks.threephase.feeder import Element, ThreePhaseFeeder
from networks.threephase.power_flow import _tree

_A = np.exp(2j * np.pi / 3)
_PHASOR = {1: 1.0 + 0j, 2: _A**2, 3: _A}
"""Balanced positive-sequence phasor of each phase (phase b lags a by 120 degrees)."""

_SERIES_KINDS = ("line", "switch")


def positive_sequence_feeder(feeder: ThreePhaseFeeder, *, source_impedance: bool = False,
                             name: str | None = None) -> Feeder:
    """The balanced single-phase equivalent of ``feeder`` (see the module docstring).

    Parameters
    ----------
    feeder:
        A radial three-phase feeder.
    source_impedance:
        Model the source's positive-sequence Thevenin impedance as a branch from a virtual
        root bus (``True``), or hold the source bus at the source's voltage (``False``).
    name:
        The feeder's name; default ``<feeder.name>-balanced``.

    Returns
    -------
    Feeder
        Per unit on ``feeder.base_mva`` and each bus's line-to-line base; no pandapower net
        (``net`` is ``None``).
    """
    order, parent, groups, nodes_of = _tree(feeder)
    if source_impedance:
        order = [f"{feeder.source_bus}-source", *order]
    position = {bus: i for i, bus in enumerate(order)}
    n = len(order)
    vn_kv = np.array([_bus_vn_kv(feeder, nodes_of, bus) for bus in order])
    parent_pos = np.full(n, -1, dtype=int)
    z = np.zeros(n - 1, dtype=complex)
    tap = np.ones(n - 1)
    rating = np.full(n - 1, np.inf)
    y_bus = np.zeros(n, dtype=complex)
    elements = []
    index_of = {id(element): i for i, element in enumerate(feeder.elements)}
    first = 1 if source_impedance else 0
    if source_impedance:
        source = feeder.source_nodes
        y_s = _pu_block(feeder, np.asarray(feeder.y_source_s), source, source)
        parent_pos[1] = 0
        z[0] = 1.0 / _positive(y_s, _phasors(feeder, source), _phasors(feeder, source))
        elements.append(("source", -1))
    for bus in order[first + 1:]:
        j = position[bus]
        up = parent[bus]
        parent_pos[j] = position[up]
        members = groups[tuple(sorted((bus, up)))]
        branch = _branch(feeder, members, np.asarray(nodes_of[up]), np.asarray(nodes_of[bus]))
        z[j - 1], tap[j - 1], y_parent, y_child = branch
        y_bus[position[up]] += y_parent
        y_bus[j] += y_child
        rating[j - 1] = _rating_pu(feeder, members, vn_kv[j])
        elements.append((members[0].kind, index_of[id(members[0])]))
    for element in feeder.elements:
        if len(element.buses) == 1:
            keep = element.nodes[element.nodes >= 0]
            block = _pu_block(feeder, _kept(element), keep, keep)
            y_bus[position[element.buses[0]]] += _positive(block, _phasors(feeder, keep),
                                                           _phasors(feeder, keep))
    p_load, q_load = np.zeros(n), np.zeros(n)
    bus_of_node = np.array([position[bus] for bus, _phase in feeder.bus_phases])
    np.add.at(p_load, bus_of_node, feeder.p_load_mw)
    np.add.at(q_load, bus_of_node, feeder.q_load_mvar)
    source = feeder.source_nodes
    e1 = complex(np.conj(_phasors(feeder, source)) @ feeder.e_source_v) / 3
    ids = _bus_ids(feeder, order)
    return Feeder(
        name=name or f"{feeder.name}-balanced", base_mva=float(feeder.base_mva),
        buses=ids, bus_names=tuple(order), vn_kv=vn_kv,
        v_root_pu=abs(e1) / (feeder.v_base_kv[source[0]] * 1e3),
        parent=parent_pos, r_pu=z.real.copy(), x_pu=z.imag.copy(), tap=tap,
        i_max_pu=rating, g_pu=y_bus.real.copy(), b_pu=y_bus.imag.copy(),
        p_load_mw=p_load, q_load_mvar=q_load, branch_elements=tuple(elements),
        merged={int(b): i for i, b in enumerate(ids)})


def balanced_bus_loads(feeder: ThreePhaseFeeder, balanced: Feeder, p_mw: np.ndarray
                       ) -> np.ndarray:
    """``(T, n)`` per-bus totals (in ``balanced``'s bus order) of per-node values ``p_mw``
    ``(T, K)`` of ``feeder`` (loads in MW or Mvar, or any quantity that adds over phases)."""
    position = {bus: i for i, bus in enumerate(balanced.bus_names)}
    bus_of_node = np.array([position[bus] for bus, _phase in feeder.bus_phases])
    values = np.atleast_2d(np.asarray(p_mw, dtype=float))
    out = np.zeros((values.shape[0], balanced.n_buses))
    np.add.at(out.T, bus_of_node, values.T)
    return out


# ------------------------------------------------------------------------------ helpers
def _bus_vn_kv(feeder: ThreePhaseFeeder, nodes_of: dict, bus: str) -> float:
    """A bus's line-to-line voltage base, kV (a virtual source bus takes the source's)."""
    nodes = nodes_of.get(bus, feeder.source_nodes)
    return float(feeder.v_base_kv[nodes[0]]) * math.sqrt(3.0)


def _bus_ids(feeder: ThreePhaseFeeder, order: list[str]) -> np.ndarray:
    """Integer ids of the buses: their names where every real bus's name is an integer, else
    their positions in ``feeder.buses``; a virtual source bus gets the largest id plus one."""
    real = [bus for bus in order if bus in set(feeder.buses)]
    if all(bus.lstrip("-").isdigit() for bus in real):
        known = {bus: int(bus) for bus in real}
    else:
        known = {bus: feeder.buses.index(bus) for bus in real}
    extra = max(known.values(), default=-1) + 1
    return np.array([known.get(bus, extra) for bus in order], dtype=np.int64)


def _phasors(feeder: ThreePhaseFeeder, nodes: np.ndarray) -> np.ndarray:
    """``(len(nodes),)`` balanced phasor of each node's phase."""
    return np.array([_PHASOR[int(feeder.bus_phases[k][1])] for k in nodes])


def _positive(block: np.ndarray, u_rows: np.ndarray, u_cols: np.ndarray) -> complex:
    """``u_rows^H block u_cols / 3``: the block's positive-sequence (total-power) scalar."""
    return complex(np.conj(u_rows) @ block @ u_cols) / 3.0


def _kept(element: Element) -> np.ndarray:
    """The element's primitive over its conductors that are not ground."""
    keep = np.flatnonzero(element.nodes >= 0)
    return element.y_prim_s[np.ix_(keep, keep)]


def _pu_block(feeder: ThreePhaseFeeder, y_s: np.ndarray, rows: np.ndarray, cols: np.ndarray
              ) -> np.ndarray:
    """An admittance block in S between nodes ``rows`` and ``cols`` in per unit of the
    per-phase power base ``base_mva / 3`` and the nodes' line-to-neutral bases."""
    vb = feeder.v_base_kv * 1e3
    return y_s * vb[rows][:, None] * vb[cols][None, :] / (feeder.base_mva * 1e6 / 3)


def _branch(feeder: ThreePhaseFeeder, members: list, parent: np.ndarray, child: np.ndarray
            ) -> tuple[complex, float, complex, complex]:
    """``(z, tap, y_parent, y_child)`` of the balanced branch of a parallel group: series
    impedance (pu, child side), ideal ratio on the parent side, shunts at the two ends (none
    for a transformer or regulator)."""
    nodes = np.r_[parent, child]
    index = {int(k): i for i, k in enumerate(nodes)}
    y = np.zeros((nodes.size, nodes.size), dtype=complex)
    for element in members:
        keep = element.nodes[element.nodes >= 0]
        at = [index[int(k)] for k in keep]
        y[np.ix_(at, at)] += _pu_block(feeder, _kept(element), keep, keep)
    p = parent.size
    u_p, u_c = _phasors(feeder, parent), _phasors(feeder, child)
    y11 = _positive(y[:p, :p], u_p, u_p)
    y22 = _positive(y[p:, p:], u_c, u_c)
    y21 = _positive(y[p:, :p], u_c, u_p)
    if all(element.kind in _SERIES_KINDS for element in members):
        return -1.0 / y21, 1.0, y11 + y21, y22 + y21
    return 1.0 / y22, abs(y22 / y21), 0.0j, 0.0j


def _rating_pu(feeder: ThreePhaseFeeder, members: list, vn_kv: float) -> float:
    """A one-line branch's rating in per unit of ``base_mva / (sqrt(3) vn_kv)``, times the
    share ``n / 3`` of its phases; ``inf`` for anything else."""
    if len(members) != 1 or members[0].kind not in _SERIES_KINDS:
        return math.inf
    line = members[0]
    if not math.isfinite(line.i_max_a):
        return math.inf
    n_phases = int((line.nodes[:line.n_terminal] >= 0).sum())
    base_ka = feeder.base_mva / (math.sqrt(3.0) * vn_kv)
    return line.i_max_a / 1e3 / base_ka * n_phases / 3.0
