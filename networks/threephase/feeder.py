"""The three-phase feeder: nodes ``(bus, phase)``, element primitives, loads per phase.

A :class:`ThreePhaseFeeder` is the second formulation of a feeder's data beside the balanced
:class:`networks.feeder.Feeder`: every phase of every bus is its own node, every element keeps
its full (Kron-reduced) coupling between phases, and loads sit on the phases (wye) or phase
pairs (delta) the source connects them to.

Nodes. ``bus_phases[k] = (bus, phase)``, bus names as the source spells them, phases numbered
1-3 as OpenDSS numbers them (a neutral conductor carried explicitly by the source would be 4).
Ground is not a node. ``v_base_kv[k]`` is the node's line-to-neutral voltage base, kV; voltages
in pu are magnitudes over that base (OpenDSS's ``puVmagAngle``).

Elements (:class:`Element`). Each has its terminals' conductors mapped to node indices
(``-1``: ground) and its primitive admittance ``y_prim_s`` in siemens
(:mod:`networks.threephase.primitives`). Branches (two terminals on two buses: lines,
switches, transformers, regulators at fixed taps) must form a tree over the buses once
parallel branches between the same two buses are merged (their primitives add: the merge is
exact); shunts (capacitors) have their second terminal grounded.

Source. A three-phase Thevenin source at ``source_bus``: the ideal voltages ``e_source_v``
(complex, per phase) behind the admittance ``y_source_s`` ``(3, 3)``, so that the network
sees the Norton current ``y_source_s @ e_source_v`` at the source nodes.

Loads (:class:`PhaseLoads`), one entry per load and phase: the entry draws
``S(v) = p0 (sum_k cp_k v**ep_k) + j q0 (sum_k cq_k v**eq_k)`` between node ``node_a`` and node
``node_b`` (``-1``: ground, a wye load; a node: a delta load across the pair), with
``v = |V_a - V_b| / v_base`` (the entry's own base, line-to-neutral for wye, line-to-line for
delta); constant power is ``(0, 0, 1)`` on exponents ``(2, 1, 0)``, constant impedance
``(1, 0, 0)``, constant current ``(0, 1, 0)``, a ZIP load its shares. An entry with
``z_outside`` (OpenDSS's load models 1 and 5) turns into the constant impedance that draws its
model's power at ``v_min_pu`` below it (and at ``v_max_pu`` above), as OpenDSS does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp


@dataclass(frozen=True, eq=False)
class Element:
    """One circuit element: its conductors' nodes and its primitive admittance."""

    name: str
    """As the source names it, e.g. ``"Line.650632"``, ``"Transformer.reg1"``."""
    kind: str
    """``"line"``, ``"switch"``, ``"transformer"``, ``"regulator"`` or ``"capacitor"``."""
    buses: tuple[str, ...]
    """Bus of each terminal (one for a shunt, two for a branch)."""
    nodes: np.ndarray
    """``(n_conductors,)`` node index of each conductor (terminal 1's first), ``-1`` ground."""
    phases: np.ndarray
    """``(n_conductors,)`` phase number of each conductor's node (0 for ground)."""
    y_prim_s: np.ndarray
    """``(n_conductors, n_conductors)`` primitive admittance, S."""
    z_ohm: np.ndarray | None = None
    """Lines: ``(n, n)`` series impedance of the whole length, ohm (Kron-reduced)."""
    y_shunt_s: np.ndarray | None = None
    """Lines: ``(n, n)`` total shunt admittance, S (half at each end)."""
    i_max_a: float = math.inf
    """Current rating of each phase conductor, A (``inf``: the source gives none): OpenDSS's
    ``normamps`` of a line where its definition or its line code's sets it, pandapower's
    ``max_i_ka`` times ``parallel``."""

    @property
    def n_terminal(self) -> int:
        """Conductors of terminal 1."""
        return self.nodes.shape[0] // len(self.buses)


@dataclass(frozen=True, eq=False)
class PhaseLoads:
    """Loads per phase entry (see the module docstring); arrays of shape ``(m,)`` or ``(m, 3)``."""

    names: tuple[str, ...]
    node_a: np.ndarray
    node_b: np.ndarray
    """``-1`` for a wye entry (to ground)."""
    p_mw: np.ndarray
    q_mvar: np.ndarray
    v_base_kv: np.ndarray
    coef_p: np.ndarray
    exp_p: np.ndarray
    coef_q: np.ndarray
    exp_q: np.ndarray
    v_min_pu: np.ndarray
    v_max_pu: np.ndarray
    z_outside: np.ndarray
    """``(m,)`` bool: the entry is constant impedance outside ``[v_min_pu, v_max_pu]``."""
    shape: tuple[str | None, ...] = ()
    """Name of each entry's daily load shape (``None``: none)."""

    @property
    def n_entries(self) -> int:
        return int(self.node_a.shape[0])

    @staticmethod
    def empty() -> PhaseLoads:
        z = np.zeros(0)
        return PhaseLoads((), z.astype(int), z.astype(int), z, z, z, np.zeros((0, 3)),
                          np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), z, z,
                          z.astype(bool), ())


@dataclass(frozen=True, eq=False)
class ThreePhaseFeeder:
    """A radial three-phase feeder (see the module docstring)."""

    name: str
    bus_phases: tuple[tuple[str, int], ...]
    """``(K,)`` the nodes: ``(bus, phase)``."""
    v_base_kv: np.ndarray
    """``(K,)`` line-to-neutral voltage base of each node, kV."""
    source_bus: str
    source_nodes: np.ndarray
    """``(3,)`` node index of each phase of the source bus."""
    e_source_v: np.ndarray
    """``(3,)`` complex ideal source voltages, V (line to neutral)."""
    y_source_s: np.ndarray
    """``(3, 3)`` source (Thevenin) admittance, S."""
    elements: tuple[Element, ...]
    loads: PhaseLoads
    base_mva: float = 1.0
    """Power base for per-unit residuals, MVA (per three phases)."""
    f_hz: float = 60.0
    source_file: str | None = None
    load_shapes: dict = field(default_factory=dict)
    """Daily load shapes: name -> ``(mult (N,), interval_h)``."""
    taps: dict = field(default_factory=dict)
    """Regulator name -> per-unit tap of each winding at which the feeder is fixed."""
    notes: tuple[str, ...] = ()
    """What the reader assumed (Kron reduction, merged branches, ...)."""
    balanced: object = field(default=None, repr=False)
    """The balanced :class:`~networks.feeder.Feeder` of the same network, where the source
    has one (a pandapower net read both ways); ``None`` otherwise."""
    net: object = field(default=None, repr=False)
    """The pandapower net read, for :func:`networks.threephase.references.runpp_3ph_reference`."""

    # ---- sizes and node look-ups -------------------------------------------------------------
    @property
    def n_nodes(self) -> int:
        """Number of nodes ``K``."""
        return len(self.bus_phases)

    @property
    def n_buses(self) -> int:
        return len({bus for bus, _ in self.bus_phases})

    @property
    def buses(self) -> tuple[str, ...]:
        """Bus names in node order (each once)."""
        return tuple(dict.fromkeys(bus for bus, _ in self.bus_phases))

    def node(self, bus: str, phase: int) -> int:
        """Index of node ``(bus, phase)``."""
        lookup = self.__dict__.get("_lookup")
        if lookup is None:
            lookup = {(b.lower(), int(p)): k for k, (b, p) in enumerate(self.bus_phases)}
            self.__dict__["_lookup"] = lookup
        try:
            return lookup[(str(bus).lower(), int(phase))]
        except KeyError:
            raise KeyError(f"no node {bus}.{phase} in feeder {self.name!r}") from None

    @property
    def branches(self) -> tuple[Element, ...]:
        """Elements with two terminals (lines, switches, transformers, regulators)."""
        return tuple(e for e in self.elements if len(e.buses) == 2)

    # ---- loads per node ----------------------------------------------------------------------
    @property
    def p_load_mw(self) -> np.ndarray:
        """``(K,)`` nominal active load per node, MW (a delta entry counts at its first node)."""
        return np.bincount(self.loads.node_a, weights=self.loads.p_mw, minlength=self.n_nodes)

    @property
    def q_load_mvar(self) -> np.ndarray:
        """``(K,)`` nominal reactive load per node, Mvar (a delta entry at its first node)."""
        return np.bincount(self.loads.node_a, weights=self.loads.q_mvar, minlength=self.n_nodes)

    def daily_loads(self, n_steps: int = 96) -> tuple[np.ndarray, np.ndarray]:
        """``(T, K)`` nodal loads over a day from the loads' daily shapes (MW, Mvar), each shape
        sampled at ``T = n_steps`` equal steps (step ``t`` takes the shape's point at the start
        of the step, ``t * 24 / T`` hours); entries without a shape stay at nominal."""
        hours = np.arange(n_steps) * 24.0 / n_steps
        mult = np.ones((n_steps, self.loads.n_entries))
        for e, name in enumerate(self.loads.shape):
            if name is None or name not in self.load_shapes:
                continue
            values, interval_h = self.load_shapes[name]
            idx = np.minimum((hours / interval_h).astype(int), len(values) - 1)
            mult[:, e] = np.asarray(values)[idx]
        p = np.zeros((n_steps, self.n_nodes))
        q = np.zeros((n_steps, self.n_nodes))
        for e in range(self.loads.n_entries):
            p[:, self.loads.node_a[e]] += mult[:, e] * self.loads.p_mw[e]
            q[:, self.loads.node_a[e]] += mult[:, e] * self.loads.q_mvar[e]
        return p, q

    # ---- network matrices --------------------------------------------------------------------
    @property
    def y_network_s(self) -> sp.csc_matrix:
        """``(K, K)`` nodal admittance of every element and the source admittance, S."""
        cached = self.__dict__.get("_ynet")
        if cached is None:
            blocks = self._element_blocks() + [(self.source_nodes, np.asarray(self.y_source_s))]
            cached = assemble(self.n_nodes, blocks)
            self.__dict__["_ynet"] = cached
        return cached

    def z_pu(self, element: Element) -> np.ndarray:
        """A line's series impedance matrix in per unit: ``z_ohm`` over the impedance base
        ``v_base_kv**2 / (base_mva / 3)`` (line-to-neutral voltage, per-phase power) of its
        terminal-1 nodes."""
        if element.z_ohm is None:
            raise ValueError(f"{element.name} has no series impedance matrix (not a line)")
        n = element.n_terminal
        v = self.v_base_kv[element.nodes[:n]]
        return element.z_ohm / (v**2 / (self.base_mva / 3))

    def source_power_va(self, v: np.ndarray, i_load_a: np.ndarray) -> np.ndarray:
        """``(T,)`` complex power the source delivers, VA, at node voltages ``v`` ``(K, T)``
        (V) with load currents ``i_load_a`` ``(K, T)`` (A, drawn from the nodes).

        By Kirchhoff's current law the source's current ``Y_s (E - V_s)`` equals what the
        elements and the loads draw at its nodes, ``(Y_elements V)_s + I_load,s``; of the two
        the side with the smaller admittance is used: a stiff source (pandapower's external
        grid at its short-circuit power, ``|Y_s|`` about 7.5e7 S on the European LV feeder)
        turns a 1e-10 pu voltage error into watts on its own side, not on the elements'.
        """
        s = self.source_nodes
        v_s = v[s]
        y_elements = self._y_elements_at_source()
        if np.abs(self.y_source_s).sum(axis=1).max() <= float(abs(y_elements).sum(axis=1).max()):
            i_s = self.y_source_s @ (self.e_source_v[:, None] - v_s)
        else:
            i_s = y_elements @ v + i_load_a[s]
        return (v_s * np.conj(i_s)).sum(axis=0)

    def _element_blocks(self) -> list:
        """Each element's ``(nodes, y_prim_s)`` over its conductors that are not ground."""
        blocks = []
        for element in self.elements:
            keep = np.flatnonzero(element.nodes >= 0)
            blocks.append((element.nodes[keep], element.y_prim_s[np.ix_(keep, keep)]))
        return blocks

    def _y_elements_at_source(self) -> sp.csr_matrix:
        """``(3, K)`` the source nodes' rows of the elements' nodal admittance (no source), S."""
        cached = self.__dict__.get("_y_elements_source")
        if cached is None:
            cached = assemble(self.n_nodes, self._element_blocks()).tocsr()[self.source_nodes]
            self.__dict__["_y_elements_source"] = cached
        return cached

    @property
    def i_source_a(self) -> np.ndarray:
        """``(K,)`` Norton current of the source into the network, A."""
        i = np.zeros(self.n_nodes, dtype=complex)
        i[self.source_nodes] = self.y_source_s @ self.e_source_v
        return i

    @property
    def branch_phases(self) -> tuple[tuple[str, int], ...]:
        """``(M,)`` ``(element, phase)`` of every terminal-1 conductor of every branch that is
        not grounded: the columns of a power-flow result's branch currents."""
        out = []
        for element in self.branches:
            for c in range(element.n_terminal):
                if element.nodes[c] >= 0:
                    out.append((element.name, int(element.phases[c])))
        return tuple(out)

    def describe(self) -> str:
        """One paragraph for ``hybrid check``: size, phases, loads."""
        counts: dict[str, int] = {}
        for element in self.elements:
            counts[element.kind] = counts.get(element.kind, 0) + 1
        kinds = ", ".join(f"{n} {k}{'es' if k.endswith('h') else 's'}"
                          for k, n in sorted(counts.items()))
        return (f"three-phase feeder {self.name!r}: {self.n_buses} buses, {self.n_nodes} nodes "
                f"(bus, phase), {kinds}; {self.loads.n_entries} load phases, "
                f"{self.p_load_mw.sum():.4g} MW + j{self.q_load_mvar.sum():.4g} Mvar nominal")


def assemble(n_nodes: int, blocks) -> sp.csc_matrix:
    """``(K, K)`` sum of dense blocks, each ``(nodes, block)`` adding ``block`` at
    ``(nodes, nodes)``."""
    rows, cols, vals = [], [], []
    for nodes, block in blocks:
        rows.append(np.repeat(nodes, nodes.size))
        cols.append(np.tile(nodes, nodes.size))
        vals.append(np.asarray(block).ravel())
    out = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                        shape=(n_nodes, n_nodes))
    out.sum_duplicates()
    return out
