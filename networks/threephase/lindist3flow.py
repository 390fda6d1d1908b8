"""LinDist3Flow: the linear unbalanced branch-flow model of a :class:`ThreePhaseFeeder`.

Gan and Low's linearisation of the unbalanced branch flow, as Sankur, Dobbe, Arnold and
Callaway write it ("A linearized power flow model for optimization in unbalanced distribution
systems", 2016): flows are lossless (each branch carries the sum of the per-phase powers below
it) and the voltages' angle ratios are held at a nominal point, so that squared magnitudes
``v = |V|^2`` drop linearly along a branch with series impedance ``Z`` (per unit)::

    v_child = v_parent - 2 Re[(Gamma o conj(Z)) S],      Gamma[f, g] = V0_f / V0_g,

``S`` the per-phase complex power into the child bus (consumption positive) and ``Gamma`` the
phase-shift matrix: with nominal phasors ``1, a^-1, a`` (``a = exp(j 2 pi / 3)``) it is the
familiar ``[[1, a, a^2], [a^2, 1, a], [a, a^2, 1]]``.

The nominal point here is the feeder's own no-load solution ``V0`` (exact, from
:class:`~networks.threephase.newton.ThreePhaseNewton` at zero load): its magnitudes are the
model's voltages at no load (capacitors, line charging and the source's voltage included
exactly) and its angles give ``Gamma`` at every bus, through the phase shifts of delta-wye
transformers. Beyond lines (their ``z_ohm``, shunts only in ``V0``), every branch is read from
its primitive in per unit: with ``Y22`` the child terminal's block and ``Y21`` its coupling to
the parent's, the open-circuit voltage transfer ``N = -Y22^-1 Y21`` and the series impedance
``Z = Y22^-1`` (transformers and regulators at their fixed taps; a line with its ideal
``N = I``). Squared magnitudes pass a transformer linearised at ``V0``:
``dv_child[f] = sum_g Re(conj(V0_child[f]) N[f, g] V0_parent[g]) / v0_parent[g] dv_parent[g]``,
and its per-phase powers to the parent's frame as ``S_parent[g] = sum_f conj(N[f, g]) S[f]
V0_parent[g] / V0_child[f]`` (lossless). The source is a branch of ``Z = Y_source^-1`` from its
ideal voltages.

Loads are constant power at their power at ``V0`` (each entry's model evaluated there); a
delta entry across ``(f, g)`` injects ``S V0_f / (V0_f - V0_g)`` at ``f`` and
``-S V0_g / (V0_f - V0_g)`` at ``g``, exact at the nominal angles.

Measured against the exact model and OpenDSS: docs/feeders.md ("LinDist3Flow").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from networks.threephase.feeder import PhaseLoads
from networks.threephase.newton import ThreePhaseNewton, entry_powers
from networks.threephase.power_flow import _tree


@dataclass(frozen=True, eq=False)
class _Branch:
    """One parent -> child bus link: child and parent nodes, the voltage transfer's map of
    squared magnitudes ``(c, p)``, the power map to the parent's frame ``(p, c)`` and the drop
    matrices ``2 Re(Gamma o conj Z)``, ``-2 Im(Gamma o conj Z)`` ``(c, c)``."""

    child: np.ndarray
    parent: np.ndarray
    v_map: np.ndarray
    s_map: np.ndarray
    m_p: np.ndarray
    m_q: np.ndarray


@dataclass(frozen=True, eq=False)
class LinearSystem:
    """The model of :meth:`LinDist3Flow.solve` as sparse ``(K, K)`` matrices over the nodes.

    With ``F`` ``(K, T)`` the complex per-phase power flowing into each node from its bus's
    parent branch (at the source bus: from the source) and ``s`` the nodes' injections (pu of
    the per-phase base, consumption positive)::

        F = s + s_map F                    (each child's flows in its parent's frame)
        dv = v_map dv - m_p Re F - m_q Im F,   v = v0_sq + dv

    ``s_map[parent nodes, child nodes]`` takes a child bus's flows to its parent's frame,
    ``v_map[child nodes, parent nodes]`` passes squared magnitudes down a branch, ``m_p``,
    ``m_q`` are block diagonal (each bus's drop matrices over its parent branch, the source
    bus's over the source impedance). ``parent`` maps each bus to its parent bus (the source
    bus to ``None``), ``nodes_of`` each bus to its nodes.
    """

    v0_sq: np.ndarray
    s_map: sp.csr_matrix
    v_map: sp.csr_matrix
    m_p: sp.csr_matrix
    m_q: sp.csr_matrix
    parent: dict
    nodes_of: dict


class LinDist3Flow:
    """The LinDist3Flow model of ``feeder`` (see the module docstring)."""

    def __init__(self, feeder):
        self.feeder = feeder
        newton = ThreePhaseNewton(feeder)
        zero = np.zeros((1, feeder.n_nodes))
        self.v0 = newton.solve(zero, zero).x[0]                        # (K,) complex pu
        self.v0_sq = np.abs(self.v0) ** 2
        self._s_phase = feeder.base_mva * 1e6 / 3
        self._vb = feeder.v_base_kv * 1e3
        order, parent, groups, nodes_of = _tree(feeder)
        self._order = order
        self._branches = {bus: self._branch(groups[tuple(sorted((bus, parent[bus])))],
                                            np.asarray(nodes_of[bus]),
                                            np.asarray(nodes_of[parent[bus]]))
                          for bus in order[1:]}
        self._parent = parent
        self._nodes = {bus: np.asarray(nodes) for bus, nodes in nodes_of.items()}
        source = feeder.source_nodes
        z_source = np.linalg.inv(np.asarray(feeder.y_source_s) * self._vb[source][:, None]
                                 * self._vb[source][None, :] / self._s_phase)
        self._source = self._drop(source, z_source)

    def _drop(self, child: np.ndarray, z_pu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        gamma = self.v0[child][:, None] / self.v0[child][None, :]
        a = gamma * np.conj(z_pu)
        return 2 * a.real, -2 * a.imag

    def _branch(self, members: list, child: np.ndarray, parent: np.ndarray) -> _Branch:
        """The link of a child bus to its parent through the elements ``members``."""
        vb = self._vb
        if len(members) == 1 and members[0].z_ohm is not None:
            line = members[0]
            n = line.n_terminal
            first_is_child = line.nodes[0] in child
            at_child = line.nodes[:n] if first_is_child else line.nodes[n:]
            at_parent = line.nodes[n:] if first_is_child else line.nodes[:n]
            z_pu = line.z_ohm / (vb[line.nodes[:n]][:, None] * vb[line.nodes[:n]][None, :]
                                 / self._s_phase)
            transfer = np.zeros((child.size, parent.size), dtype=complex)
            rows = [int(np.flatnonzero(child == k)[0]) for k in at_child]
            cols = [int(np.flatnonzero(parent == k)[0]) for k in at_parent]
            transfer[rows, cols] = 1.0
            z_full = np.zeros((child.size, child.size), dtype=complex)
            z_full[np.ix_(rows, rows)] = z_pu
        else:
            transfer, z_full = self._from_primitive(members, child, parent)
        m_p, m_q = self._drop(child, z_full)
        v0c, v0p = self.v0[child], self.v0[parent]
        v_map = (np.conj(v0c)[:, None] * transfer * v0p[None, :]).real / self.v0_sq[parent]
        s_map = (np.conj(transfer) * v0p[None, :] / v0c[:, None]).T
        return _Branch(child, parent, v_map, s_map, m_p, m_q)

    def _from_primitive(self, members: list, child: np.ndarray, parent: np.ndarray):
        """``N`` ``(c, p)`` and ``Z`` ``(c, c)`` of a transformer, regulator or parallel group
        from the sum of its primitives in per unit."""
        nodes = np.r_[parent, child]
        index = {int(k): i for i, k in enumerate(nodes)}
        y = np.zeros((nodes.size, nodes.size), dtype=complex)
        for element in members:
            keep = np.flatnonzero(element.nodes >= 0)
            at = [index[int(k)] for k in element.nodes[keep]]
            scale = self._vb[element.nodes[keep]]
            y[np.ix_(at, at)] += (element.y_prim_s[np.ix_(keep, keep)] * scale[:, None]
                                  * scale[None, :] / self._s_phase)
        p = parent.size
        y22, y21 = y[p:, p:], y[p:, :p]
        z = np.linalg.inv(y22)
        return -z @ y21, z

    def injections(self, loads: PhaseLoads, p_mw: np.ndarray, q_mvar: np.ndarray
                   ) -> np.ndarray:
        """``(T, K)`` per-phase complex injections (consumption positive, pu of the per-phase
        base) of load entries ``loads`` at nominal powers ``p_mw``, ``q_mvar`` ``(T, n)``, each at
        its power at ``V0``, a delta entry split at the nominal angles."""
        v0 = self.v0 * self._vb
        b = loads.node_b
        across = v0[loads.node_a] - np.where(b >= 0, v0[np.maximum(b, 0)], 0.0)
        u0 = np.abs(across) / (loads.v_base_kv * 1e3)
        p_va = np.asarray(p_mw, float).T * 1e6
        q_va = np.asarray(q_mvar, float).T * 1e6
        s, _ds, _fp, _fq = entry_powers(loads, np.repeat(u0[:, None], p_va.shape[1], 1),
                                        p_va, q_va)
        share_a = np.where(b >= 0, v0[loads.node_a] / across, 1.0)
        out = np.zeros((p_va.shape[1], self.feeder.n_nodes), dtype=complex)
        np.add.at(out, (slice(None), loads.node_a), (s * share_a[:, None]).T)
        delta = np.flatnonzero(b >= 0)
        share_b = -v0[b[delta]] / across[delta]
        np.add.at(out, (slice(None), b[delta]), (s[delta] * share_b[:, None]).T)
        return out / self._s_phase

    def solve(self, s_pu: np.ndarray) -> np.ndarray:
        """``(T, K)`` squared voltage magnitudes (pu) at per-phase injections ``s_pu``
        ``(T, K)`` (:meth:`injections`)."""
        flows = {}
        for bus in reversed(self._order):  # leaves first: the power into each bus
            flows[bus] = flows.get(bus, 0) + s_pu[:, self._nodes[bus]]
            if bus in self._branches:
                up = self._parent[bus]
                flows[up] = flows.get(up, 0) + flows[bus] @ self._branches[bus].s_map.T
        dv = np.zeros(s_pu.shape)
        root = self._order[0]
        m_p, m_q = self._source
        total = flows[root]
        dv[:, self._nodes[root]] = -(total.real @ m_p.T + total.imag @ m_q.T)
        for bus in self._order[1:]:
            branch = self._branches[bus]
            s = flows[bus]
            dv[:, branch.child] = (dv[:, branch.parent] @ branch.v_map.T
                                   - s.real @ branch.m_p.T - s.imag @ branch.m_q.T)
        return self.v0_sq[None, :] + dv

    def system(self) -> LinearSystem:
        """The model as sparse matrices (:class:`LinearSystem`): the same branch matrices
        :meth:`solve` walks the tree with, placed at their nodes."""
        k = self.feeder.n_nodes
        s_map = sp.lil_matrix((k, k), dtype=complex)
        v_map, m_p, m_q = (sp.lil_matrix((k, k)) for _ in range(3))
        root = self._nodes[self._order[0]]
        m_p[np.ix_(root, root)], m_q[np.ix_(root, root)] = self._source
        for branch in self._branches.values():
            c, p = branch.child, branch.parent
            s_map[np.ix_(p, c)] = branch.s_map
            v_map[np.ix_(c, p)] = branch.v_map
            m_p[np.ix_(c, c)] = branch.m_p
            m_q[np.ix_(c, c)] = branch.m_q
        return LinearSystem(self.v0_sq.copy(), s_map.tocsr(), v_map.tocsr(), m_p.tocsr(),
                            m_q.tocsr(), dict(self._parent), dict(self._nodes))

    def v_pu(self, loads: PhaseLoads, p_mw: np.ndarray, q_mvar: np.ndarray) -> np.ndarray:
        """``(T, K)`` voltage magnitudes (pu) of load entries at nominal powers ``(T, n)``."""
        return np.sqrt(np.maximum(self.solve(self.injections(loads, p_mw, q_mvar)), 0.0))


def lindist3flow_v_pu(feeder, p_mw=None, q_mvar=None) -> np.ndarray:
    """``(T, K)`` LinDist3Flow voltage magnitudes at nodal loads as
    :func:`~networks.threephase.power_flow.power_flow_3ph` takes them (default the feeder's
    own, one step)."""
    model = LinDist3Flow(feeder)
    newton = ThreePhaseNewton(feeder)
    p_va, q_va = newton.entry_loads(p_mw, q_mvar)
    return model.v_pu(newton.loads, p_va.T / 1e6, q_va.T / 1e6)
