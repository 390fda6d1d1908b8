"""Newton power flow of a :class:`ThreePhaseFeeder` with its real Jacobian, and the exact
sensitivities of the solution: tangent and adjoint passes on the bus tree.

Equations (current injection, rectangular coordinates). With ``x = V / v_base`` the node
voltages in pu of their line-to-neutral bases, the residual of node ``k`` is its current
balance in pu of the feeder's current base ``base_mva / 3 / v_base``:

    R(x) = D (Y D x - I_s + A i(A^T D x)) / s_phase,      D = diag(v_base),

``Y`` the network and source admittance, ``I_s`` the source's Norton current, ``A`` the load
incidence ``(K, m)`` (``+1`` at an entry's first node, ``-1`` at its second for a delta entry)
and ``i_e = conj(S_e(u_e) / v_e)`` the current of load entry ``e`` at the voltage ``v_e``
across it, ``u_e = |v_e| / v_base_e``, with its model exactly as
:func:`~networks.threephase.power_flow.power_flow_3ph` has it (ZIP polynomial, constant
impedance outside ``[v_min_pu, v_max_pu]`` for OpenDSS's models 1 and 5). ``i`` is not
holomorphic (``conj``), so the Jacobian is real: in the real and imaginary parts of ``x``,
``2 x 2`` per complex entry of ``Y`` and per entry's own block

    di = alpha dv + beta conj(dv),   alpha = c conj(v) / 2,
    beta = c v / 2 - conj(S) / conj(v)^2,   c = conj(S'(u)) / (conj(v) |v| v_base).

Loads sit on one bus (wye to ground, delta across two of its phases), so the Jacobian keeps the
tree structure of ``Y``: real ``2W x 2W`` blocks per bus (``W`` its most phases) and its parent.
:class:`TreeFactor` eliminates them leaves to root, no fill, all steps at once (one batched
numpy call per tree level): a factorisation, a solve and a transposed solve are ``O(K)`` per
step and right-hand side. Newton from the no-load voltages converges quadratically (IEEE 123
at its file's loads: 3 steps to 1e-11 pu, then at rounding).

Loads. ``p_mw``, ``q_mvar`` ``(T, K)`` per node as :func:`power_flow_3ph` takes them (each
entry at a node with nominal load scaled by ``p / p_load_mw``, its model kept; elsewhere
constant power to ground), plus optional constant-power (or any model) *extra entries*, a
:class:`~networks.threephase.feeder.PhaseLoads` given at construction whose powers per step
``entry_p_mw``, ``entry_q_mvar`` ``(T, E)`` are set per solve (an optimiser's devices: wye on
one phase, or delta across two).

Sensitivities (consumption positive: the derivatives are per MW or Mvar *drawn*) of

- ``v_pu`` ``(T, K)`` node voltage magnitudes,
- ``vuf`` ``(T, U)`` voltage unbalance factors ``|V_2| / |V_1|`` at ``vuf_buses``,
- ``i_a`` ``(T, M)`` conductor current magnitudes at each branch's terminal 1, A
  (:attr:`ThreePhaseFeeder.branch_phases`),
- ``p_source_mw``, ``q_source_mvar`` ``(T,)`` the substation import (what the source delivers),

in each node's ``p``, ``q`` and each extra entry's power: :meth:`ThreePhaseNewton.tangent`
maps load changes to changes of all of them (one solve), :meth:`ThreePhaseNewton.adjoint` maps
weights on them to their gradient in every load (one transposed solve).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from networks.errors import InputError, PowerFlowError
from networks.threephase.feeder import PhaseLoads
from networks.threephase.power_flow import _as_loads, _operators, tree_structure
from networks.threephase.sequence import A_INVERSE
from networks.threephase.tree_solve import tree_blocks

NEWTON_TOLERANCE_PU = 1e-11
"""The power flow stops after a Newton step no larger than this (pu of voltage): the step is
taken, and by quadratic convergence the next one would be at rounding (5e-13 pu on IEEE 123,
where the current balance's own rounding is 2e-11 pu)."""

ROUNDING_PU = 1e-8
"""Below this a Newton step that no longer shrinks fourfold is taken to be rounding."""

NEWTON_MAX_ITER = 30

W_PER_MW = 1e6


def _realify(blocks: np.ndarray) -> np.ndarray:
    """``(..., w, w)`` complex -> ``(..., 2w, 2w)`` real, each entry ``[[re, -im], [im, re]]``
    on the interleaved (real, imaginary) parts."""
    shape = blocks.shape[:-2]
    w = blocks.shape[-1]
    out = np.zeros(shape + (w, 2, w, 2))
    out[..., :, 0, :, 0] = blocks.real
    out[..., :, 0, :, 1] = -blocks.imag
    out[..., :, 1, :, 0] = blocks.imag
    out[..., :, 1, :, 1] = blocks.real
    return out.reshape(shape + (2 * w, 2 * w))


@dataclass(frozen=True, eq=False)
class TreeShape:
    """The bus tree and the constant off-diagonal blocks of a real tree-structured matrix:
    ``u`` ``(B, W, W)`` the block ``[child, parent]``, ``lo`` ``[parent, child]`` (indexed by
    the child), ``levels`` the buses of each depth, deepest first, ``root`` the root bus."""

    parent: np.ndarray
    levels: tuple[np.ndarray, ...]
    root: np.ndarray
    u: np.ndarray
    lo: np.ndarray


class TreeFactor:
    """Block elimination of ``J_t`` (one per step, diagonal blocks ``d`` ``(T, B, W, W)``, the
    off-diagonal ones of ``shape``), leaves to root; :meth:`solve` and :meth:`solve_transposed`
    are one pass up and one pass down, ``(T, B, W, R)`` right-hand sides."""

    def __init__(self, shape: TreeShape, d: np.ndarray):
        d = d.copy()
        self.shape = shape
        self.dinv = np.empty_like(d)
        self.gain = np.zeros_like(d)  # J[p, c] D_c^-1
        for idx in shape.levels:  # leaves first
            self.dinv[:, idx] = np.linalg.inv(d[:, idx])
            self.gain[:, idx] = shape.lo[idx] @ self.dinv[:, idx]
            np.add.at(d, (slice(None), shape.parent[idx]), -(self.gain[:, idx] @ shape.u[idx]))
        self.dinv[:, shape.root] = np.linalg.inv(d[:, shape.root])

    def steps(self, index: np.ndarray) -> TreeFactor:
        """The factorisation of the steps ``index`` (repeats allowed)."""
        out = object.__new__(TreeFactor)
        out.shape, out.dinv, out.gain = self.shape, self.dinv[index], self.gain[index]
        return out

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``x`` with ``J x = b``, ``b`` ``(T, B, W, R)``."""
        shape = self.shape
        r = b.copy()
        for idx in shape.levels:
            np.add.at(r, (slice(None), shape.parent[idx]), -(self.gain[:, idx] @ r[:, idx]))
        x = np.empty_like(r)
        x[:, shape.root] = self.dinv[:, shape.root] @ r[:, shape.root]
        for idx in reversed(shape.levels):
            x[:, idx] = self.dinv[:, idx] @ (r[:, idx] - shape.u[idx] @ x[:, shape.parent[idx]])
        return x

    def solve_transposed(self, c: np.ndarray) -> np.ndarray:
        """``y`` with ``J^T y = c``, ``c`` ``(T, B, W, R)``: the passes of :meth:`solve`
        transposed, in reverse order."""
        shape = self.shape
        xbar = c.copy()
        rbar = np.empty_like(xbar)
        for idx in shape.levels:  # the backward pass transposed: leaves first
            t = np.swapaxes(self.dinv[:, idx], -1, -2) @ xbar[:, idx]
            rbar[:, idx] = t
            np.add.at(xbar, (slice(None), shape.parent[idx]),
                      -(np.swapaxes(shape.u[idx], -1, -2) @ t))
        rbar[:, shape.root] = np.swapaxes(self.dinv[:, shape.root], -1, -2) @ xbar[:, shape.root]
        for idx in reversed(shape.levels):  # the forward pass transposed: root side first
            rbar[:, idx] -= np.swapaxes(self.gain[:, idx], -1, -2) @ rbar[:, shape.parent[idx]]
        return rbar


@dataclass(frozen=True, eq=False)
class Loading:
    """Every entry's nominal powers ``p_va``, ``q_va`` ``(n, T)`` (W, var) and, optionally,
    the switching entries' fixed regimes ``(n, T)`` (:func:`entry_powers`)."""

    p_va: np.ndarray
    q_va: np.ndarray
    regime: np.ndarray | None = None

    def steps(self, index: np.ndarray) -> Loading:
        return Loading(self.p_va[:, index], self.q_va[:, index],
                       None if self.regime is None else self.regime[:, index])


@dataclass(frozen=True, eq=False)
class NewtonPoint:
    """A solved operating point over ``T`` steps with its factorised Jacobian.

    ``x`` ``(T, K)`` complex voltages in pu of each node's base; ``loading`` every entry's
    nominal powers; ``iterations`` Newton steps taken."""

    x: np.ndarray
    loading: Loading
    factor: TreeFactor
    iterations: int
    max_residual_pu: float

    @property
    def p_va(self) -> np.ndarray:
        return self.loading.p_va

    @property
    def q_va(self) -> np.ndarray:
        return self.loading.q_va

    def steps(self, index: np.ndarray) -> NewtonPoint:
        """The point at the steps ``index`` (``(B,)``, repeats allowed), its factor sliced."""
        return NewtonPoint(self.x[index], self.loading.steps(index),
                           self.factor.steps(index), self.iterations, self.max_residual_pu)

    @property
    def v_pu(self) -> np.ndarray:
        """``(T, K)`` voltage magnitudes, pu."""
        return np.abs(self.x)

    @property
    def n_steps(self) -> int:
        return self.x.shape[0]


@dataclass(frozen=True, eq=False)
class Quantities:
    """Changes (tangent) of the quantities of the module docstring, each with a trailing axis
    of ``R`` directions: ``v_pu`` ``(T, K, R)``, ``vuf`` ``(T, U, R)``, ``i_a`` ``(T, M, R)``,
    ``p_source_mw``, ``q_source_mvar`` ``(T, R)``."""

    v_pu: np.ndarray
    vuf: np.ndarray
    i_a: np.ndarray
    p_source_mw: np.ndarray
    q_source_mvar: np.ndarray


@dataclass(frozen=True, eq=False)
class Gradient:
    """Gradients (adjoint) in the loads, ``R`` weight vectors on the trailing axis: ``p_mw``,
    ``q_mvar`` ``(T, K, R)`` per MW (Mvar) drawn at each node (as :func:`power_flow_3ph`
    scales it), ``entry_p_mw``, ``entry_q_mvar`` ``(T, E, R)`` per MW of each extra entry."""

    p_mw: np.ndarray
    q_mvar: np.ndarray
    entry_p_mw: np.ndarray
    entry_q_mvar: np.ndarray
    wye_p_mw: np.ndarray
    """``(T, K, R)`` per MW of a constant-power wye load at each node (to ground), whatever
    loads the node has: the nodal price of the NLP's DLMP."""
    wye_q_mvar: np.ndarray


def _concatenate(parts: list[PhaseLoads]) -> PhaseLoads:
    """One :class:`PhaseLoads` of the entries of ``parts`` in order."""
    names = ("node_a", "node_b", "p_mw", "q_mvar", "v_base_kv", "coef_p", "exp_p", "coef_q",
             "exp_q", "v_min_pu", "v_max_pu", "z_outside")
    arrays = {name: np.concatenate([getattr(part, name) for part in parts]) for name in names}
    return PhaseLoads(names=sum((tuple(part.names) for part in parts), ()), **arrays)


def _constant_power_wye(feeder) -> PhaseLoads:
    """One constant-power wye entry per node (the loads :func:`power_flow_3ph` puts at nodes
    without nominal load), nominal power zero."""
    k = feeder.n_nodes
    zero = np.zeros(k)
    coef = np.tile([0.0, 0.0, 1.0], (k, 1))
    exp = np.tile([2.0, 1.0, 0.0], (k, 1))
    return PhaseLoads(tuple(f"node{i}" for i in range(k)), np.arange(k), np.full(k, -1), zero,
                      zero, feeder.v_base_kv.copy(), coef, exp, coef.copy(), exp.copy(),
                      zero, zero, np.zeros(k, dtype=bool))


def entry_powers(loads: PhaseLoads, u: np.ndarray, p_va: np.ndarray, q_va: np.ndarray,
                 regime: np.ndarray | None = None):
    """``(S, dS/du, f_p, f_q)`` ``(n, T)`` of every entry at voltages ``u`` (pu of the entry's
    base): the complex power drawn, VA, its derivative in ``u`` and the real factors
    ``S = p_va f_p + j q_va f_q`` (so ``f_p = dS/dp_va``), the model as
    :func:`power_flow_3ph` has it. ``regime`` ``(n, T)`` (-1, 0, +1) fixes where each
    switching entry sits (below, inside, above its band; the NLP's
    ``ThreePhaseProblem.load_regime``) instead of its voltage."""
    def poly(coef, exp, at):
        value = sum(coef[:, k, None] * at ** exp[:, k, None] for k in range(3))
        slope = sum(coef[:, k, None] * exp[:, k, None] * at ** (exp[:, k, None] - 1)
                    for k in range(3))
        return value, slope

    with np.errstate(divide="ignore", invalid="ignore"):
        f_p, g_p = poly(loads.coef_p, loads.exp_p, u)
        f_q, g_q = poly(loads.coef_q, loads.exp_q, u)
        vmin, vmax = loads.v_min_pu[:, None], loads.v_max_pu[:, None]
        if regime is None:
            out = loads.z_outside[:, None] & ((u < vmin) | (u > vmax))
            low = u < vmin
        else:
            out = loads.z_outside[:, None] & (regime != 0)
            low = regime < 0
        if out.any():  # constant impedance at the power the model draws at the edge
            edge = np.where(low, vmin, vmax) * np.ones_like(u)
            e_p, _ = poly(loads.coef_p, loads.exp_p, edge)
            e_q, _ = poly(loads.coef_q, loads.exp_q, edge)
            ratio = (u / edge) ** 2
            f_p = np.where(out, e_p * ratio, f_p)
            f_q = np.where(out, e_q * ratio, f_q)
            g_p = np.where(out, 2 * e_p * u / edge**2, g_p)
            g_q = np.where(out, 2 * e_q * u / edge**2, g_q)
    s = p_va * f_p + 1j * q_va * f_q
    ds = p_va * np.nan_to_num(g_p) + 1j * q_va * np.nan_to_num(g_q)
    return s, ds, f_p, f_q


class ThreePhaseNewton:
    """The Newton power flow of ``feeder`` and its sensitivities (see the module docstring).

    ``entries``: extra load entries (e.g. an optimiser's devices, one per phase or phase pair),
    their powers per step set per solve; ``vuf_buses``: buses whose unbalance factor the
    tangent and adjoint carry (default: every bus with three phases).

    Raises :class:`~networks.errors.InputError` where the feeder's branches do not form a tree
    over its buses, or a load entry or a VUF bus does not sit on one bus's three phases.
    """

    def __init__(self, feeder, entries: PhaseLoads | None = None,
                 vuf_buses: tuple[str, ...] | None = None):
        structure = tree_structure(feeder)
        if structure is None:
            raise InputError(f"feeder {feeder.name!r}: its branches do not form a tree over "
                             "its buses; the three-phase Newton needs one")
        bus_of_node, slot_of_node, parent, depth, width = structure
        self.feeder = feeder
        self.entries = PhaseLoads.empty() if entries is None else entries
        self.loads = _concatenate([feeder.loads, _constant_power_wye(feeder), self.entries])
        self._vb = feeder.v_base_kv * 1e3
        self._s_phase = feeder.base_mva * 1e6 / 3
        self._bus, self._slot, self._width = bus_of_node, slot_of_node, 2 * width
        self._n_bus = parent.shape[0]
        self._check_entries(self.loads)
        ops = _operators(feeder)
        self._ops = ops
        scaled = (sp.diags(self._vb) @ feeder.y_network_s @ sp.diags(self._vb)) / self._s_phase
        d, u, lo = tree_blocks(scaled.tocsc(), bus_of_node, slot_of_node, parent, width)
        levels = tuple(np.flatnonzero(depth == level) for level in range(int(depth.max()), 0, -1))
        self._shape = TreeShape(parent, levels, np.flatnonzero(depth == 0), _realify(u),
                                _realify(lo))
        self._d_network = _realify(d)
        self._maps()
        self._vuf(feeder, vuf_buses)

    # ---- set-up ------------------------------------------------------------------------------
    def _check_entries(self, loads: PhaseLoads) -> None:
        b = loads.node_b
        two = b >= 0
        if (self._bus[loads.node_a[two]] != self._bus[b[two]]).any():
            bad = loads.names[int(np.flatnonzero(two)[np.flatnonzero(
                self._bus[loads.node_a[two]] != self._bus[b[two]])[0]])]
            raise InputError(f"load entry {bad!r}: a delta entry must join two phases of one bus")

    def _maps(self) -> None:
        """Incidence and the maps from nodal loads to the entries' nominal powers."""
        feeder, loads = self.feeder, self.loads
        k, n = feeder.n_nodes, loads.n_entries
        m_own = feeder.loads.n_entries
        rows = np.r_[loads.node_a, loads.node_b[loads.node_b >= 0]]
        cols = np.r_[np.arange(n), np.flatnonzero(loads.node_b >= 0)]
        vals = np.r_[np.ones(n), -np.ones(int((loads.node_b >= 0).sum()))]
        self._incidence = sp.csr_matrix((vals, (rows, cols)), shape=(k, n))
        maps = []
        for nominal, own in ((feeder.p_load_mw, feeder.loads.p_mw),
                             (feeder.q_load_mvar, feeder.loads.q_mvar)):
            node = feeder.loads.node_a
            has = nominal[node] != 0
            share = np.where(has, own / np.where(has, nominal[node], 1.0), 0.0)
            r = np.r_[np.arange(m_own), m_own + np.arange(k)]
            c = np.r_[node, np.arange(k)]
            v = np.r_[share, (nominal == 0).astype(float)]
            maps.append(sp.csr_matrix((v, (r, c)), shape=(n, k)))
        self._map_p, self._map_q = maps
        self._first_entry = m_own + k

    def _vuf(self, feeder, vuf_buses) -> None:
        """The buses whose unbalance factor is carried and their three nodes ``(U, 3)``."""
        names, nodes = [], []
        for bus in (feeder.buses if vuf_buses is None else tuple(vuf_buses)):
            try:
                nodes.append([feeder.node(bus, p) for p in (1, 2, 3)])
            except KeyError:
                if vuf_buses is not None:
                    raise InputError(f"VUF bus {bus!r}: not a bus with three phases of feeder "
                                     f"{feeder.name!r}") from None
                continue
            names.append(bus)
        self.vuf_buses = tuple(names)
        self._vuf_nodes = np.asarray(nodes, dtype=int).reshape(-1, 3)

    # ---- layout ------------------------------------------------------------------------------
    def _to_blocks(self, z: np.ndarray) -> np.ndarray:
        """Complex ``(T, K, R)`` -> real ``(T, B, 2W', R)`` (interleaved parts, zero padding)."""
        t, _k, r = z.shape
        out = np.zeros((t, self._n_bus, self._width // 2, 2, r))
        out[:, self._bus, self._slot, 0] = z.real
        out[:, self._bus, self._slot, 1] = z.imag
        return out.reshape(t, self._n_bus, self._width, r)

    def _from_blocks(self, b: np.ndarray) -> np.ndarray:
        t, _nb, _w, r = b.shape
        parts = b.reshape(t, self._n_bus, self._width // 2, 2, r)[:, self._bus, self._slot]
        return parts[:, :, 0] + 1j * parts[:, :, 1]

    # ---- loads ------------------------------------------------------------------------------
    def entry_loads(self, p_mw=None, q_mvar=None, entry_p_mw=None, entry_q_mvar=None,
                    own_p_mw=None, own_q_mvar=None):
        """``(p_va, q_va)`` ``(n, T)`` of every entry from nodal loads ``(T, K)`` (default the
        feeder's own, one step; zero where ``own_p_mw`` is given), the extra entries' ``(T,
        E)`` MW, Mvar (default zero) and, replacing what the nodal loads give the feeder's own
        entries, their nominal powers ``own_p_mw``, ``own_q_mvar`` ``(T, m)``."""
        feeder = self.feeder
        if own_p_mw is not None:
            n_steps = np.shape(own_p_mw)[0]
            zeros = np.zeros((n_steps, feeder.n_nodes))
            p_mw = zeros if p_mw is None else p_mw
            q_mvar = zeros if q_mvar is None else q_mvar
        p, q = _as_loads(feeder, feeder.p_load_mw if p_mw is None else p_mw,
                         feeder.q_load_mvar if q_mvar is None else q_mvar)
        n_steps, m = p.shape[0], feeder.loads.n_entries
        p_va = W_PER_MW * (self._map_p @ p.T)
        q_va = W_PER_MW * (self._map_q @ q.T)
        n_extra = self.entries.n_entries
        for values, out, rows, what in ((entry_p_mw, p_va, slice(self._first_entry, None),
                                         n_extra), (entry_q_mvar, q_va,
                                                    slice(self._first_entry, None), n_extra),
                                        (own_p_mw, p_va, slice(0, m), m),
                                        (own_q_mvar, q_va, slice(0, m), m)):
            if values is None:
                continue
            values = np.asarray(values, dtype=float)
            if values.shape != (n_steps, what):
                raise InputError(f"entry powers: expected ({n_steps}, {what}) (steps, "
                                 f"entries), got {values.shape}")
            out[rows] = W_PER_MW * values.T
        return p_va, q_va

    def entry_voltages_pu(self, point: NewtonPoint) -> np.ndarray:
        """``(n, T)`` the voltage across every entry (the feeder's, one per node, the extra
        ones), pu of the entry's own base: where a model changes (``v_min_pu``, ``v_max_pu``)."""
        return self._currents(point.x, point.loading)[1]

    def _currents(self, x: np.ndarray, loading: Loading):
        """Entry voltages ``v`` ``(n, T)`` (V), their powers and the currents ``i`` (A)."""
        loads = self.loads
        v_entry = self._incidence.T @ (self._vb[:, None] * x.T)
        u = np.abs(v_entry) / (loads.v_base_kv[:, None] * 1e3)
        s, ds, f_p, f_q = entry_powers(loads, u, loading.p_va, loading.q_va, loading.regime)
        with np.errstate(divide="ignore", invalid="ignore"):
            i = np.where(np.abs(v_entry) > 0, np.conj(s / v_entry), 0.0)
        return v_entry, u, (s, ds, f_p, f_q), i

    # ---- Newton ------------------------------------------------------------------------------
    def residual(self, x: np.ndarray, loading: Loading) -> np.ndarray:
        """``(K, T)`` complex current balance in pu (see the module docstring), the switches'
        currents from their voltage differences (exact to rounding)."""
        v = self._vb[:, None] * x.T
        _v, _u, _s, i = self._currents(x, loading)
        current = (self._ops["network"].current(v) - self._ops["i_source"][:, None]
                   + self._incidence @ i)
        return self._vb[:, None] * current / self._s_phase

    def _jacobian_blocks(self, x: np.ndarray, loading: Loading) -> np.ndarray:
        """``(T, B, 2W, 2W)`` the diagonal blocks of the real Jacobian at ``x``."""
        loads = self.loads
        v_entry, u, (s, ds, _fp, _fq), _i = self._currents(x, loading)
        mag = np.abs(v_entry)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = np.conj(ds) / (np.conj(v_entry) * mag * loads.v_base_kv[:, None] * 1e3)
            alpha = np.nan_to_num(c * np.conj(v_entry) / 2)
            beta = np.nan_to_num(c * v_entry / 2 - np.conj(s) / np.conj(v_entry) ** 2)
        g = np.stack([np.stack([(alpha + beta).real, beta.imag - alpha.imag], -1),
                      np.stack([(alpha + beta).imag, alpha.real - beta.real], -1)], -2)
        g = np.moveaxis(g, 1, 0)  # (T, n, 2, 2) A per V
        d = np.repeat(self._d_network[None], x.shape[0], axis=0)
        scale = self._vb / self._s_phase
        a, b = loads.node_a, loads.node_b
        pairs = [(a, a, 1.0), (a, b, -1.0), (b, a, -1.0), (b, b, 1.0)]
        for row, col, sign in pairs:
            keep = (row >= 0) & (col >= 0)
            rn, cn = row[keep], col[keep]
            factor = sign * scale[rn] * self._vb[cn]
            for i in range(2):
                for j in range(2):
                    np.add.at(d, (slice(None), self._bus[rn], 2 * self._slot[rn] + i,
                                  2 * self._slot[cn] + j), g[:, keep, i, j] * factor)
        return d

    def solve(self, p_mw=None, q_mvar=None, entry_p_mw=None, entry_q_mvar=None,
              start: NewtonPoint | None = None, loading: Loading | None = None) -> NewtonPoint:
        """Newton's method from ``start`` (default the no-load voltages) at the loads of
        :meth:`entry_loads` (or ``loading``, which replaces them). Raises
        :class:`~networks.errors.PowerFlowError` if a step does not converge in
        :data:`NEWTON_MAX_ITER` iterations."""
        if loading is None:
            loading = Loading(*self.entry_loads(p_mw, q_mvar, entry_p_mw, entry_q_mvar))
        n_steps = loading.p_va.shape[1]
        if start is not None and start.n_steps == n_steps:
            x = start.x.copy()
        else:
            if "v_no_load" not in self._ops:
                self._ops["v_no_load"] = self._ops["solve"](self._ops["i_source"][:, None])
            x = np.repeat((self._ops["v_no_load"][:, 0] / self._vb)[None], n_steps, axis=0)
        previous = np.inf
        for iteration in range(NEWTON_MAX_ITER + 1):
            factor = TreeFactor(self._shape, self._jacobian_blocks(x, loading))
            r = self.residual(x, loading)
            step = self._from_blocks(factor.solve(self._to_blocks(r.T[..., None])))[..., 0]
            worst = float(np.abs(step).max(initial=0.0))
            if not np.isfinite(worst):
                break
            x = x - step
            # converged, or at rounding: a stiff source (pandapower's positive sequence, 1e6
            # times the grid's admittance) holds the steps near 1e-10 pu
            at_rounding = worst <= ROUNDING_PU and worst > 0.25 * previous
            previous = worst
            if worst <= NEWTON_TOLERANCE_PU or at_rounding:
                factor = TreeFactor(self._shape, self._jacobian_blocks(x, loading))
                residual = float(np.abs(self.residual(x, loading)).max(initial=0.0))
                return NewtonPoint(x, loading, factor, iteration + 1, residual)
        raise PowerFlowError(f"three-phase Newton power flow of {self.feeder.name!r} did not "
                             f"converge to {NEWTON_TOLERANCE_PU:g} pu in {NEWTON_MAX_ITER} "
                             "iterations; the loads are probably beyond its voltage collapse")

    def quantities(self, point: NewtonPoint) -> Quantities:
        """The quantities themselves at ``point`` (a trailing axis of one): ``v_pu``, ``vuf``,
        ``i_a`` (A), the import ``p_source_mw``, ``q_source_mvar``."""
        x = point.x[..., None]
        v1, v2, _d1, _d2 = self._sequence(point, np.zeros_like(x))
        current = (self._ops["branch"] @ (self._vb[:, None] * point.x.T)).T[..., None]
        _v, _u, _s, i = self._currents(point.x, point.loading)
        v = self._vb[:, None] * point.x.T
        s = self.feeder.source_power_va(v, self._incidence @ i)[:, None] / 1e6
        return Quantities(np.abs(x), np.abs(v2) / np.abs(v1), np.abs(current), s.real, s.imag)

    # ---- sensitivities -----------------------------------------------------------------------
    def _load_directions(self, point: NewtonPoint, dp_va: np.ndarray, dq_va: np.ndarray):
        """``dR`` ``(T, K, R)`` of entry power changes ``(n, T, R)`` (W, var)."""
        v_entry, _u, (_s, _ds, f_p, f_q), _i = self._currents(point.x, point.loading)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(np.abs(v_entry) > 0, 1.0 / np.conj(v_entry), 0.0)
        di = (f_p * inv)[..., None] * dp_va - 1j * (f_q * inv)[..., None] * dq_va
        n, t, r = di.shape
        nodal = (self._incidence @ di.reshape(n, t * r)).reshape(-1, t, r)
        return np.moveaxis((self._vb / self._s_phase)[:, None, None] * nodal, 0, 1)

    def _load_gradient(self, point: NewtonPoint, lam: np.ndarray):
        """``(d/dp_va, d/dq_va)`` ``(n, T, R)`` of ``Re <lam, dR>`` for ``lam`` ``(T, K, R)``."""
        v_entry, _u, (_s, _ds, f_p, f_q), _i = self._currents(point.x, point.loading)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(np.abs(v_entry) > 0, 1.0 / np.conj(v_entry), 0.0)
        t, k, r = lam.shape
        scaled = np.moveaxis(lam, 1, 0) * (self._vb / self._s_phase)[:, None, None]
        per_entry = (self._incidence.T @ scaled.reshape(k, t * r)).reshape(-1, t, r)
        g_p = np.real(np.conj(per_entry) * (f_p * inv)[..., None])
        g_q = np.real(np.conj(per_entry) * (-1j * f_q * inv)[..., None])
        return g_p, g_q

    def _outputs(self, point: NewtonPoint, dx: np.ndarray) -> Quantities:
        """The quantities' changes for voltage changes ``dx`` ``(T, K, R)`` (pu, complex)."""
        x = point.x[..., None]
        dv = np.real(np.conj(x) * dx) / np.abs(x)
        v1, v2, dv1, dv2 = self._sequence(point, dx)
        vuf = np.abs(v2) / np.abs(v1)
        dvuf = vuf * (np.real(np.conj(v2) * dv2) / np.abs(v2) ** 2
                      - np.real(np.conj(v1) * dv1) / np.abs(v1) ** 2)
        branch = self._ops["branch"]
        current = (branch @ (self._vb[:, None] * point.x.T)).T[..., None]        # (T, M, 1)
        t, k, r = dx.shape
        d_current = np.moveaxis((branch @ (self._vb[:, None, None] * np.moveaxis(dx, 1, 0))
                                 .reshape(k, t * r)).reshape(-1, t, r), 0, 1)
        with np.errstate(divide="ignore", invalid="ignore"):
            di = np.nan_to_num(np.real(np.conj(current) * d_current) / np.abs(current))
        ds = self._source_change(point, dx)
        return Quantities(dv, np.nan_to_num(dvuf), di, ds.real, ds.imag)

    def _sequence(self, point: NewtonPoint, dx: np.ndarray):
        nodes = self._vuf_nodes
        a1, a2 = A_INVERSE[1], A_INVERSE[2]
        xs, dxs = point.x[:, nodes][..., None], dx[:, nodes]                     # (T, U, 3, .)
        v1 = np.einsum("j,tujr->tur", a1, xs)
        v2 = np.einsum("j,tujr->tur", a2, xs)
        return v1, v2, np.einsum("j,tujr->tur", a1, dxs), np.einsum("j,tujr->tur", a2, dxs)

    def _source_terms(self, point: NewtonPoint):
        """Source voltages ``(T, 3)`` V, currents ``(T, 3)`` A and the nodes' bases."""
        feeder = self.feeder
        s = feeder.source_nodes
        vs = point.x[:, s] * self._vb[s]
        i_s = (feeder.y_source_s @ (feeder.e_source_v[:, None] - vs.T)).T
        return vs, i_s, self._vb[s]

    def _source_change(self, point: NewtonPoint, dx: np.ndarray) -> np.ndarray:
        """``(T, R)`` complex change of the source's power, MVA."""
        feeder = self.feeder
        vs, i_s, vb = self._source_terms(point)
        dvs = dx[:, feeder.source_nodes] * vb[None, :, None]                      # (T, 3, R)
        dis = -np.einsum("ij,tjr->tir", feeder.y_source_s, dvs)
        return (dvs * np.conj(i_s)[..., None] + vs[..., None] * np.conj(dis)).sum(axis=1) / 1e6

    def _outputs_transposed(self, point: NewtonPoint, weights: Quantities) -> np.ndarray:
        """``c`` ``(T, K, R)`` with ``sum weights * outputs(dx) = Re <c, dx>``."""
        x = point.x[..., None]
        c = weights.v_pu * x / np.abs(x)
        v1, v2, _d1, _d2 = self._sequence(point, np.zeros_like(c[:, :, :1]))
        vuf = np.abs(v2) / np.abs(v1)
        w = weights.vuf * vuf
        nodes = self._vuf_nodes
        a1, a2 = A_INVERSE[1], A_INVERSE[2]
        part = (np.conj(a2)[None, None, :, None] * (w * v2 / np.abs(v2) ** 2)[:, :, None, :]
                - np.conj(a1)[None, None, :, None] * (w * v1 / np.abs(v1) ** 2)[:, :, None, :])
        for j in range(3):
            np.add.at(c, (slice(None), nodes[:, j]), part[:, :, j])
        branch = self._ops["branch"]
        current = (branch @ (self._vb[:, None] * point.x.T)).T[..., None]
        with np.errstate(divide="ignore", invalid="ignore"):
            ci = np.nan_to_num(weights.i_a * current / np.abs(current))          # (T, M, R)
        t, m, r = ci.shape
        back = (branch.conj().T @ np.moveaxis(ci, 1, 0).reshape(m, t * r)).reshape(-1, t, r)
        c += np.moveaxis(back, 0, 1) * self._vb[None, :, None]
        feeder = self.feeder
        vs, i_s, vb = self._source_terms(point)
        ys_h_vs = (feeder.y_source_s.conj().T @ vs.T).T
        c_p = (i_s - ys_h_vs) * vb / 1e6
        c_q = 1j * (i_s + ys_h_vs) * vb / 1e6
        c[:, feeder.source_nodes] += (c_p[..., None] * weights.p_source_mw[:, None, :]
                                      + c_q[..., None] * weights.q_source_mvar[:, None, :])
        return c

    def _powers_of(self, point: NewtonPoint, dp_mw, dq_mvar, d_entry_p, d_entry_q, r: int):
        """Entry power changes ``(n, T, R)`` W from nodal ``(T, K, R)`` and entry ``(T, E, R)``
        MW changes (``None``: zero)."""
        n, t = point.p_va.shape
        out = []
        for nodal, entry, mapping in ((dp_mw, d_entry_p, self._map_p),
                                      (dq_mvar, d_entry_q, self._map_q)):
            change = np.zeros((n, t, r))
            if nodal is not None:
                k = nodal.shape[1]
                flat = np.moveaxis(np.asarray(nodal, float), 1, 0).reshape(k, t * r)
                change += (mapping @ flat).reshape(n, t, r)
            if entry is not None:
                change[self._first_entry:] += np.moveaxis(np.asarray(entry, float), 1, 0)
            out.append(W_PER_MW * change)
        return out

    def tangent(self, point: NewtonPoint, dp_mw=None, dq_mvar=None, d_entry_p_mw=None,
                d_entry_q_mvar=None) -> Quantities:
        """The quantities' changes for load changes (consumption): nodal ``dp_mw``,
        ``dq_mvar`` ``(T, K, R)`` and extra entries' ``(T, E, R)`` (``None``: zero); one
        solve of the Jacobian, ``R`` directions at once."""
        given = [a for a in (dp_mw, dq_mvar, d_entry_p_mw, d_entry_q_mvar) if a is not None]
        r = np.shape(given[0])[2] if given else 1
        dp_va, dq_va = self._powers_of(point, dp_mw, dq_mvar, d_entry_p_mw, d_entry_q_mvar, r)
        d_r = self._load_directions(point, dp_va, dq_va)
        dx = -self._from_blocks(point.factor.solve(self._to_blocks(d_r)))
        return self._outputs(point, dx)

    def adjoint(self, point: NewtonPoint, v_pu=None, vuf=None, i_a=None, p_source_mw=None,
                q_source_mvar=None) -> Gradient:
        """Gradient of ``sum weights * quantities`` in every load: weights ``v_pu`` ``(T, K,
        R)``, ``vuf`` ``(T, U, R)``, ``i_a`` ``(T, M, R)``, ``p_source_mw``, ``q_source_mvar``
        ``(T, R)`` (``None``: zero); one transposed solve, ``R`` weight vectors at once."""
        t, k = point.x.shape
        given = [a for a in (v_pu, vuf, i_a) if a is not None]
        r = (np.shape(given[0])[2] if given else
             np.shape(p_source_mw if p_source_mw is not None else q_source_mvar)[1]
             if (p_source_mw is not None or q_source_mvar is not None) else 1)
        m = self._ops["branch"].shape[0]
        weights = Quantities(
            *(np.zeros(shape) if value is None else np.asarray(value, float)
              for value, shape in ((v_pu, (t, k, r)), (vuf, (t, len(self._vuf_nodes), r)),
                                   (i_a, (t, m, r)), (p_source_mw, (t, r)),
                                   (q_source_mvar, (t, r)))))
        c = self._outputs_transposed(point, weights)
        lam = -self._from_blocks(point.factor.solve_transposed(self._to_blocks(c)))
        g_p, g_q = self._load_gradient(point, lam)                                 # (n, T, R)
        to_nodes = [np.moveaxis((mapping.T @ g.reshape(g.shape[0], -1)).reshape(k, t, r), 0, 1)
                    for mapping, g in ((self._map_p, g_p), (self._map_q, g_q))]
        first, wye = self._first_entry, slice(self._first_entry - k, self._first_entry)
        return Gradient(W_PER_MW * to_nodes[0], W_PER_MW * to_nodes[1],
                        W_PER_MW * np.moveaxis(g_p[first:], 0, 1),
                        W_PER_MW * np.moveaxis(g_q[first:], 0, 1),
                        W_PER_MW * np.moveaxis(g_p[wye], 0, 1),
                        W_PER_MW * np.moveaxis(g_q[wye], 0, 1))
