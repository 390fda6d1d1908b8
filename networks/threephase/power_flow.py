"""Three-phase unbalanced power flow of a :class:`ThreePhaseFeeder`, all steps at once.

The network is linear (element primitives and the source admittance give the nodal
admittance ``Y``, ``(K, K)``, siemens); the loads are not. With ``I_s`` the source's Norton
current and ``I_L(V)`` the current the loads draw at voltages ``V``, the power flow solves

    Y V = I_s - I_L(V)

as a fixed point, ``V <- (Y + Y_L)^-1 (I_s - I_L(V) + Y_L V)`` with ``Y_L`` the loads'
constant-impedance equivalent at nominal power and voltage, accelerated by Anderson mixing of
the last three iterates (:func:`_anderson`), every step's right-hand side solved together (one
multi-RHS solve per iteration for all ``T`` steps). ``Y + Y_L`` is factorised once, in per unit:
by block elimination on the bus tree (:mod:`networks.threephase.tree_solve`, no fill, ``O(K)``
per step; on small feeders as two explicit sparse pass operators), or by sparse LU
(:func:`scipy.sparse.linalg.splu`) where the admittance lacks the tree's structure. This is
the fixed point OpenDSS's own "normal" solution iterates (its load currents against a
factorised ``Y``), so it converges wherever OpenDSS's does, in a number of iterations set by
how heavily the feeder is loaded (IEEE 123: 9 at its file's loads to 1e-12 pu, OpenDSS 11).
Where the loads are few it runs on the voltages across the loads alone (:class:`_Reduction`,
a dense ``(m, m)`` transfer impedance), the node voltages recovered once at the end.

Loads per node. ``p_mw``, ``q_mvar`` ``(T, K)`` over :attr:`~ThreePhaseFeeder.bus_phases`
replace the feeder's own: at a node with nominal load, every load entry whose first terminal is
that node is scaled by ``p[t, k] / p_load_mw[k]`` (the same for ``q``), its load model kept; at
a node without, the load is constant power from the node to ground. Called with the feeder's
own loads, the file's loads are reproduced exactly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from threadpoolctl import threadpool_limits

from networks.errors import InputError, PowerFlowError
from networks.threephase.feeder import assemble
from networks.threephase.tree_solve import BlockTreeSolver


@dataclass(frozen=True, eq=False)
class ThreePhaseResult:
    """Result of :func:`power_flow_3ph` over ``T`` steps."""

    bus_phases: tuple[tuple[str, int], ...]
    v: np.ndarray
    """``(T, K)`` complex node voltages (line to neutral), V."""
    v_pu: np.ndarray
    """``(T, K)`` magnitudes over each node's line-to-neutral base."""
    branch_phases: tuple[tuple[str, int], ...]
    i_branch: np.ndarray
    """``(T, M)`` complex current into each branch at its terminal 1, per conductor, A."""
    s_source_mva: np.ndarray
    """``(T,)`` complex three-phase power the source delivers at its bus, MVA."""
    p_load_mw: np.ndarray
    q_load_mvar: np.ndarray
    converged: np.ndarray
    iterations: np.ndarray
    max_mismatch: float
    """Largest nodal current-balance residual at the solution, pu of the feeder's current base."""
    method: str = "three-phase fixed point"
    info: dict = field(default_factory=dict)

    @property
    def i_branch_a(self) -> np.ndarray:
        """``(T, M)`` branch current magnitudes, A."""
        return np.abs(self.i_branch)

    @property
    def p_head_mw(self) -> np.ndarray:
        return self.s_source_mva.real

    @property
    def losses_mw(self) -> np.ndarray:
        """``(T,)`` source power minus the loads' drawn power, MW."""
        return self.info["losses_mw"]


def _operators(feeder):
    """The factorised ``Y`` and the load incidence, kept with the feeder."""
    cached = feeder.__dict__.get("_pf_ops")
    if cached is None:
        y = feeder.y_network_s.tocsc()
        # factorise Y in per unit (scaled by the voltage bases on both sides), without
        # pivoting across buses: by block elimination on the bus tree where Y has its
        # structure (O(K) per solve), else by sparse LU in a symmetric order; pivoting across
        # kV levels costs accuracy (1e-9 pu stalls)
        vb = feeder.v_base_kv * 1e3
        scale = sp.diags(vb)
        operators = _load_and_branch_operators(feeder)
        # the loads' constant-impedance equivalent at nominal power and voltage goes into the
        # factorised matrix (as OpenDSS does); the fixed point then only carries each load's
        # departure from it, which contracts several times faster
        loads = feeder.loads
        y_entry = (loads.p_mw - 1j * loads.q_mvar) * 1e6 / (loads.v_base_kv * 1e3) ** 2
        inc = operators["incidence"]
        y_load = (inc @ sp.diags(y_entry) @ inc.T).tocsc()
        scaled = (scale @ (y + y_load) @ scale).tocsc()
        solver = _tree_solver(feeder, scaled)
        if solver is not None:
            solve = solver.solve
        else:
            solve = _superlu(feeder, scaled).solve
        cached = {"y_load": y_load, "network": _SwitchSplit.of(feeder),
                  "solve": lambda b: vb[:, None] * solve(vb[:, None] * b)}
        cached.update(operators)
        cached["i_source"] = feeder.i_source_a
        feeder.__dict__["_pf_ops"] = cached
    return cached


@dataclass(frozen=True, eq=False)
class _SwitchSplit:
    """``Y v`` with every switch's series admittance applied to its voltage difference.

    An OpenDSS switch is a 1e-7 ohm line: in ``Y v`` its 1e7 S entries multiply voltages of
    1e3-1e4 V whose difference is 1e-5 V, so the sum loses ``eps |Y| |V|`` (5e-6 A, 4e-8 pu);
    a refinement step on that residual leaves the voltages around it 1e-9 pu off. Here the
    rest of the network (``rest``, assembled without the switches' series parts) and each
    switch's ``Z^-1 (v_i - v_j)`` are summed instead, which is exact to rounding.
    """

    rest: sp.csr_matrix
    difference: sp.csr_matrix
    """``(S, K)``: ``v_i - v_j`` per switch conductor."""
    series: sp.csr_matrix
    """``(S, S)`` block-diagonal series admittances of the switches, S."""

    @classmethod
    def of(cls, feeder) -> _SwitchSplit:
        k = feeder.n_nodes
        parts, d_rows, d_cols, series = [], [], [], []
        for element in feeder.elements:
            nodes = element.nodes
            if element.kind == "switch" and (nodes >= 0).all() and element.z_ohm is not None:
                n = element.n_terminal
                first = sum(z.shape[0] for z in series)
                d_rows += [first + np.arange(n)] * 2
                d_cols += [nodes[:n], nodes[n:]]
                series.append(np.linalg.inv(element.z_ohm))
                parts += [(nodes[:n], element.y_shunt_s / 2), (nodes[n:], element.y_shunt_s / 2)]
            else:
                keep = np.flatnonzero(nodes >= 0)
                parts.append((nodes[keep], element.y_prim_s[np.ix_(keep, keep)]))
        parts.append((feeder.source_nodes, np.asarray(feeder.y_source_s)))
        rest = assemble(k, parts).tocsr()
        if not series:
            return cls(rest, sp.csr_matrix((0, k)), sp.csr_matrix((0, 0), dtype=complex))
        m = sum(z.shape[0] for z in series)
        signs = np.concatenate([np.full(r.size, 1.0 - 2 * (i % 2)) for i, r in enumerate(d_rows)])
        difference = sp.csr_matrix((signs, (np.concatenate(d_rows), np.concatenate(d_cols))),
                                   shape=(m, k))
        return cls(rest, difference, sp.block_diag(series, format="csr"))

    def current(self, v: np.ndarray) -> np.ndarray:
        """``Y v`` ``(K, T)``: the current the network draws from each node, A."""
        if self.series.shape[0] == 0:
            return self.rest @ v
        return self.rest @ v + self.difference.T @ (self.series @ (self.difference @ v))


def tree_structure(feeder) -> tuple | None:
    """The bus tree as block elimination takes it: ``(bus_of_node (K,), slot_of_node (K,),
    parent (B,), depth (B,), width)``, buses in breadth-first order from the source (``parent``
    ``-1`` at the root), each node's slot among its bus's nodes and the most nodes of a bus;
    ``None`` where the branches do not form a tree over the buses."""
    order, parent_of, _groups, nodes_of = _tree(feeder)
    if len(order) != feeder.n_buses:
        return None
    position = {bus: i for i, bus in enumerate(order)}
    parent = np.array([-1 if parent_of[b] is None else position[parent_of[b]] for b in order])
    depth = np.zeros(len(order), dtype=int)
    for i in range(1, len(order)):
        depth[i] = depth[parent[i]] + 1
    bus_of_node = np.empty(feeder.n_nodes, dtype=int)
    slot_of_node = np.empty(feeder.n_nodes, dtype=int)
    width = 1
    for bus, nodes in nodes_of.items():
        bus_of_node[nodes] = position[bus]
        slot_of_node[nodes] = np.arange(len(nodes))
        width = max(width, len(nodes))
    return bus_of_node, slot_of_node, parent, depth, width


def _tree_solver(feeder, scaled):
    """The block-tree elimination of ``scaled`` (:mod:`networks.threephase.tree_solve`), or
    ``None`` where the admittance does not have the tree's structure."""
    structure = tree_structure(feeder)
    if structure is None:
        return None
    try:
        return BlockTreeSolver(scaled, *structure)
    except (ValueError, np.linalg.LinAlgError):
        return None


def _superlu(feeder, scaled):
    """Sparse LU of ``scaled`` (no row pivoting first, then with pivoting)."""
    try:
        return splu(scaled, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                    options={"SymmetricMode": True})
    except RuntimeError:  # a zero pivot in that order: pivot after all
        try:
            return splu(scaled, permc_spec="COLAMD")
        except RuntimeError as exc:
            raise InputError(f"feeder {feeder.name!r}: the network admittance is singular "
                             "(a node without a path to ground or the source)") from exc


def _load_and_branch_operators(feeder) -> dict:
    """Load incidence and the terminal-1 branch-current operator."""
    loads = feeder.loads
    m = loads.n_entries
    k = feeder.n_nodes
    rows = np.r_[loads.node_a, loads.node_b[loads.node_b >= 0]]
    cols = np.r_[np.arange(m), np.flatnonzero(loads.node_b >= 0)]
    vals = np.r_[np.ones(m), -np.ones(int((loads.node_b >= 0).sum()))]
    incidence = sp.csr_matrix((vals, (rows, cols)), shape=(k, m))
    branch_rows = []
    for element in feeder.branches:
        n1 = element.n_terminal
        keep = np.flatnonzero(element.nodes >= 0)
        for c in range(n1):
            if element.nodes[c] >= 0:
                branch_rows.append((element.y_prim_s[c, keep], element.nodes[keep]))
    r = np.repeat(np.arange(len(branch_rows)), [len(n) for _, n in branch_rows])
    cc = np.concatenate([n for _, n in branch_rows]) if branch_rows else np.zeros(0, int)
    vv = np.concatenate([y for y, _ in branch_rows]) if branch_rows else np.zeros(0)
    branch_op = sp.csr_matrix((vv, (r, cc)), shape=(len(branch_rows), k))
    return {"incidence": incidence, "branch": branch_op}


def load_currents(feeder, v: np.ndarray, scale_p: np.ndarray, scale_q: np.ndarray,
                  extra: np.ndarray, ops: dict | None = None) -> np.ndarray:
    """``(K, T)`` current drawn from each node by the loads at node voltages ``v`` ``(K, T)``.

    ``scale_p``, ``scale_q`` ``(m, T)`` scale each entry's nominal power; ``extra`` ``(K, T)``
    complex constant-power load in VA at nodes without nominal load (``None``: none).
    """
    ops = ops or _operators(feeder)
    inc = ops["incidence"]
    i_entry = entry_currents(feeder.loads, inc.T @ v, scale_p, scale_q)
    if extra is None:
        return inc @ i_entry
    return inc @ i_entry + _constant_power_currents(extra, v)


def _constant_power_currents(s_va: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``conj(s / v)``, zero where ``v`` is."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(v) > 0, np.conj(s_va / v), 0)


def entry_currents(loads, v_entry: np.ndarray, scale_p: np.ndarray,
                   scale_q: np.ndarray) -> np.ndarray:
    """``(m, T)`` current each load entry draws at the voltage ``v_entry`` ``(m, T)`` across
    it (its model; ``scale_p``, ``scale_q`` ``(m, T)`` scale its nominal power)."""
    if not loads.n_entries:
        return np.zeros_like(v_entry)
    return _entry_currents_va(loads, v_entry, loads.p_mw[:, None] * 1e6 * scale_p,
                              loads.q_mvar[:, None] * 1e6 * scale_q)


def _entry_currents_va(loads, v_entry: np.ndarray, p_va: np.ndarray, q_va: np.ndarray,
                       zip_va: tuple | None = None) -> np.ndarray:
    """:func:`entry_currents` with each entry's nominal ``P`` and ``Q`` ``(m, T)`` in W, var;
    ``zip_va`` (:func:`_zip_powers`) the same powers as one complex ZIP polynomial."""
    mag = np.abs(v_entry)
    u = mag / (loads.v_base_kv[:, None] * 1e3)
    if zip_va is not None:
        s_z, s_i, s_p = zip_va
        s = (s_z * u + s_i) * u + s_p
    else:
        s = p_va * _polynomial(loads.coef_p, loads.exp_p, u) \
            + 1j * q_va * _polynomial(loads.coef_q, loads.exp_q, u)
    # constant power turns constant impedance outside [v_min, v_max]
    if loads.z_outside.any():
        vmin, vmax = loads.v_min_pu[:, None], loads.v_max_pu[:, None]
        out = loads.z_outside[:, None] & ((u < vmin) | (u > vmax))
        if out.any():
            rows = np.flatnonzero(out.any(axis=1))
            uo = u[rows]
            edge = np.where(uo < vmin[rows], vmin[rows], vmax[rows])
            # the power the entry's own model draws at the edge, then constant impedance
            at = edge[..., None]
            s_edge = (p_va[rows] * (loads.coef_p[rows, None, :]
                                    * at ** loads.exp_p[rows, None, :]).sum(-1)
                      + 1j * q_va[rows] * (loads.coef_q[rows, None, :]
                                           * at ** loads.exp_q[rows, None, :]).sum(-1))
            s[rows] = np.where(out[rows], s_edge * (uo / edge) ** 2, s[rows])
    with np.errstate(divide="ignore", invalid="ignore"):
        i_entry = np.conj(s / v_entry)
    if not mag.all():
        i_entry[mag == 0] = 0
    return i_entry


_STANDARD_EXPONENTS = np.array([2.0, 1.0, 0.0])


def _polynomial(coef: np.ndarray, exp: np.ndarray, u: np.ndarray) -> np.ndarray:
    """``(m, T)`` ``sum_k coef[:, k] u**exp[:, k]``, fast for the ZIP exponents (2, 1, 0)."""
    standard = (exp == _STANDARD_EXPONENTS).all(axis=1)
    out = coef[:, 0:1] * u * u + coef[:, 1:2] * u + coef[:, 2:3]
    if not standard.all():
        rows = np.flatnonzero(~standard)
        uo = u[rows]
        out[rows] = sum(coef[rows, k:k + 1] * uo ** exp[rows, k:k + 1] for k in range(3))
    return out


def _as_loads(feeder, p_mw, q_mvar):
    k = feeder.n_nodes
    p = np.atleast_2d(np.asarray(p_mw, dtype=float))
    q = np.atleast_2d(np.asarray(q_mvar, dtype=float))
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != k:
        raise InputError(f"p_mw and q_mvar must be (T, {k}) arrays over the feeder's nodes "
                         f"(bus_phases); got {np.shape(p_mw)} and {np.shape(q_mvar)}")
    if not (np.isfinite(p).all() and np.isfinite(q).all()):
        raise InputError("p_mw and q_mvar must be finite")
    return p, q


def power_flow_3ph(feeder, p_mw=None, q_mvar=None, *, tol_v_pu: float = 1e-12,
                   max_iter: int = 200, on_failure: str = "raise",
                   anderson: bool = True) -> ThreePhaseResult:
    """Solve the unbalanced power flow of ``feeder`` at ``T`` steps of nodal loads.

    Parameters
    ----------
    feeder:
        A :class:`~networks.threephase.feeder.ThreePhaseFeeder`.
    p_mw, q_mvar:
        ``(T, K)`` loads per node (consumption positive), MW and Mvar, see the module
        docstring; ``(K,)`` is one step; default the feeder's own loads (one step).
    tol_v_pu:
        A step has converged once no node voltage moves by more than this (pu of its base).
    max_iter:
        Fixed-point iterations allowed.
    on_failure:
        ``"raise"`` (default) or ``"flag"`` (failed steps get ``converged = False`` and NaN).
    anderson:
        Accelerate the fixed point by Anderson mixing of its last three iterates (default; it
        roughly halves the iterations), or plain fixed-point iteration.

    Returns
    -------
    ThreePhaseResult
    """
    if on_failure not in ("raise", "flag"):
        raise InputError(f"on_failure: expected 'raise' or 'flag', got {on_failure!r}")
    started = time.perf_counter()
    steps = _steps(feeder, feeder.p_load_mw if p_mw is None else p_mw,
                   feeder.q_load_mvar if q_mvar is None else q_mvar)
    ops = _operators(feeder)
    how = _Iteration(tol_v_pu, max_iter, anderson)
    reduced = _reduction(feeder, ops, steps)
    with threadpool_limits(limits=1, user_api="blas"):  # small products: one thread is fastest
        if reduced is None:
            v, iterations, converged = _iterate(feeder, ops, steps, how)
        else:
            v, iterations, converged = _iterate_reduced(reduced, steps, how)
    result = _read_back(feeder, ops, steps, v, (iterations, converged, reduced is None))
    result.info.update({"tol_v_pu": tol_v_pu, "max_iter": max_iter,
                        "seconds": time.perf_counter() - started})
    if (~converged).any() and on_failure == "raise":
        failed = np.flatnonzero(~converged)
        raise PowerFlowError(
            f"three-phase power flow of {feeder.name!r}: {failed.size} of {steps.n_steps} steps "
            f"did not converge to {tol_v_pu:g} pu in {max_iter} iterations (steps "
            f"{', '.join(str(int(s)) for s in failed[:10])}); the loads are probably beyond the "
            "feeder's voltage-collapse point")
    return result


@dataclass(frozen=True)
class _Iteration:
    """How :func:`_iterate` iterates: tolerance in pu of |V|, iterations allowed, Anderson
    mixing or plain fixed point."""

    tol_v_pu: float
    max_iter: int
    anderson: bool


@dataclass(frozen=True, eq=False)
class _Steps:
    """The loads of ``T`` steps as the fixed point uses them: per load entry the scale of its
    nominal ``P`` and ``Q`` ``(m, T)``, and constant-power load at nodes without nominal load
    ``(K, T)`` VA (``None``: none)."""

    p: np.ndarray
    q: np.ndarray
    scale_p: np.ndarray
    scale_q: np.ndarray
    extra: np.ndarray | None

    @property
    def n_steps(self) -> int:
        return self.p.shape[0]

    def extra_at(self, cols):
        return None if self.extra is None else self.extra[:, cols]


def _steps(feeder, p_mw, q_mvar) -> _Steps:
    """Set-up: the ``(T, K)`` nodal loads as per-entry scales and extra nodal loads."""
    p, q = _as_loads(feeder, p_mw, q_mvar)
    loads = feeder.loads
    p_nom, q_nom = feeder.p_load_mw, feeder.q_load_mvar
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio_p = np.where(p_nom != 0, p / np.where(p_nom != 0, p_nom, 1), 0.0)
        ratio_q = np.where(q_nom != 0, q / np.where(q_nom != 0, q_nom, 1), 0.0)
    extra = (np.where(p_nom == 0, p, 0.0) + 1j * np.where(q_nom == 0, q, 0.0)).T * 1e6
    return _Steps(p, q, ratio_p[:, loads.node_a].T, ratio_q[:, loads.node_a].T,
                  extra if extra.any() else None)


def _iterate(feeder, ops: dict, steps: _Steps, how: _Iteration):
    """Iteration: the fixed point from the no-load voltages, all steps together, each leaving
    once converged. ``(K, T)`` voltages, iterations and convergence per step."""
    n_steps = steps.n_steps
    i_s = ops["i_source"][:, None]
    vb = feeder.v_base_kv[:, None] * 1e3
    if "v_no_load" not in ops:  # the start: the no-load voltages (transformer shifts in)
        ops["v_no_load"] = ops["solve"](i_s)
    v = np.repeat(ops["v_no_load"], n_steps, axis=1)
    iterations = np.zeros(n_steps, dtype=int)
    converged = np.zeros(n_steps, dtype=bool)
    active = np.arange(n_steps)
    history: list[tuple[np.ndarray, np.ndarray]] = []  # (f, g) of the last iterations
    for it in range(1, how.max_iter + 1):
        x = v[:, active]
        i_l = load_currents(feeder, x, steps.scale_p[:, active], steps.scale_q[:, active],
                            steps.extra_at(active), ops)
        g = ops["solve"](i_s - i_l + ops["y_load"] @ x)
        f = (g - x) / vb  # the fixed point's residual, pu
        change = np.abs(f).max(axis=0)
        v[:, active] = _anderson(history, f, g / vb) * vb if how.anderson else g
        bad = ~np.isfinite(change)
        done = (change < how.tol_v_pu) & ~bad
        finish = done | bad | (it == how.max_iter)
        if finish.any():
            leaving = active[finish]
            v[:, leaving] = g[:, finish]
            iterations[leaving] = it
            converged[leaving] = done[finish]
            active = active[~finish]
            history = [(hf[:, ~finish], hg[:, ~finish]) for hf, hg in history]
        if active.size == 0:
            break
    return v, iterations, converged


REDUCED_LIMIT = 1500
"""Largest number of load entries (plus nodes with loads but no nominal load) for which the
fixed point iterates on the load voltages alone, with a dense ``(m, m)`` transfer impedance
(and ``(K, m)`` up to ``1000 * REDUCED_LIMIT`` entries)."""


@dataclass(frozen=True, eq=False)
class _OneThread:
    """A dense complex matrix whose products with ``(n, T)`` blocks run on one BLAS thread.

    OpenBLAS threads even a small product (IEEE 123: 95 x 95 times 95 x 96), and on a shared
    2-core machine, once its thread pool is awake, its hand-over costs up to 100 times the
    product. :func:`power_flow_3ph` therefore holds BLAS to one thread while it iterates
    (``threadpoolctl``), and the product is numpy's dense complex one.
    """

    a: np.ndarray
    rows: int

    @classmethod
    def of(cls, a: np.ndarray) -> _OneThread:
        return cls(np.ascontiguousarray(a), a.shape[0])

    def __matmul__(self, b: np.ndarray) -> np.ndarray:
        return self.a @ b


@dataclass(frozen=True, eq=False)
class _Reduction:
    """The fixed point on the ``m`` load voltages: ``A`` ``(K, m)`` maps the load currents
    (load entries, then the nodes that carry only extra constant power) to nodes,
    ``x = A^T V`` are the voltages across them, and with ``Z = (Y + Y_L)^-1``

        x <- x_0 - A^T Z A (i(x) - y_L x)        V = V_0 - Z A (i(x) - y_L x)

    (``x_0 = A^T V_0``, ``V_0`` the no-load voltages, ``y_L`` the entries' admittances in
    ``Y_L``, zero for the extra nodes). One small dense product per iteration for all steps."""

    loads: object
    v_no_load: np.ndarray
    """``(K,)`` V."""
    transfer: _OneThread
    """``Z A`` ``(K, m)``, ohm."""
    z_rr: _OneThread
    """``A^T Z A`` ``(m, m)``, ohm."""
    y_entry: np.ndarray
    """``(m,)`` S."""
    v_base: np.ndarray
    """``(m,)`` the entries' voltage bases, V."""
    extra_nodes: np.ndarray
    """Nodes of the extra columns."""
    x_no_load: np.ndarray
    """``(m,)`` ``A^T V_0``, V."""


def _reduction(feeder, ops: dict, steps: _Steps) -> _Reduction | None:
    """The load-voltage form of the fixed point (:class:`_Reduction`), or ``None`` where the
    loads are too many for its dense transfer impedance."""
    loads = feeder.loads
    extra_nodes = (np.zeros(0, dtype=int) if steps.extra is None
                   else np.flatnonzero(np.abs(steps.extra).max(axis=1) > 0))
    m = loads.n_entries + extra_nodes.size
    if m > REDUCED_LIMIT or m == 0 or m * feeder.n_nodes > REDUCED_LIMIT * 1000:
        return None
    if not extra_nodes.size and "reduction" in ops:
        return ops["reduction"]
    reduction = _build_reduction(feeder, ops, extra_nodes)
    if not extra_nodes.size:
        ops["reduction"] = reduction
    return reduction


def _build_reduction(feeder, ops: dict, extra_nodes: np.ndarray) -> _Reduction:
    loads = feeder.loads
    if "v_no_load" not in ops:  # the start: the no-load voltages (transformer shifts in)
        ops["v_no_load"] = ops["solve"](ops["i_source"][:, None])
    if "z_entry" not in ops:  # both refined once: no refinement step per call on this path
        ops["v_no_load"] = _refined(ops, ops["i_source"][:, None], ops["v_no_load"])
        unit = ops["incidence"].toarray().astype(complex)
        ops["z_entry"] = _refined(ops, unit, ops["solve"](unit))
    transfer = ops["z_entry"]
    a_t = ops["incidence"].T
    if extra_nodes.size:
        unit = np.zeros((feeder.n_nodes, extra_nodes.size), dtype=complex)
        unit[extra_nodes, np.arange(extra_nodes.size)] = 1.0
        transfer = np.hstack([transfer, ops["solve"](unit)])
        a_t = sp.vstack([a_t, sp.csr_matrix(unit.real.T)]).tocsr()
    y_entry = (loads.p_mw - 1j * loads.q_mvar) * 1e6 / (loads.v_base_kv * 1e3) ** 2
    return _Reduction(
        loads=loads, v_no_load=ops["v_no_load"][:, 0], transfer=_OneThread.of(transfer),
        z_rr=_OneThread.of(np.asarray(a_t @ transfer)),
        y_entry=np.r_[y_entry, np.zeros(extra_nodes.size)],
        v_base=np.r_[loads.v_base_kv * 1e3, feeder.v_base_kv[extra_nodes] * 1e3],
        extra_nodes=extra_nodes, x_no_load=np.asarray(a_t @ ops["v_no_load"])[:, 0])


def _refined(ops: dict, b: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``x`` after one step of iterative refinement of ``(Y + Y_L) x = b``, the residual with
    the switches' currents from their voltage differences (:class:`_SwitchSplit`)."""
    return x + ops["solve"](b - ops["network"].current(x) - ops["y_load"] @ x)


def _zip_powers(loads, p_va: np.ndarray, q_va: np.ndarray) -> tuple | None:
    """The complex ``S_Z, S_I, S_P`` ``(m, T)`` of ``S(u) = (S_Z u + S_I) u + S_P`` where every
    entry's exponents are the ZIP ones (2, 1, 0), else ``None``."""
    if not (loads.exp_p == _STANDARD_EXPONENTS).all() or \
            not (loads.exp_q == _STANDARD_EXPONENTS).all():
        return None
    return tuple(p_va * loads.coef_p[:, k:k + 1] + 1j * q_va * loads.coef_q[:, k:k + 1]
                 for k in range(3))


def _iterate_reduced(red: _Reduction, steps: _Steps, how: _Iteration):
    """:func:`_iterate` on the load voltages (:class:`_Reduction`): the same fixed point, its
    convergence tested on the voltages it iterates (pu of their bases); ``(K, T)`` voltages
    (the map's last value), iterations and convergence per step. The steps still iterating
    are kept packed (their columns copied once each time some leave)."""
    n_steps = steps.n_steps
    loads = red.loads
    m_load = loads.n_entries
    vb = red.v_base[:, None]
    y = red.y_entry[:, None]
    x = np.repeat(red.x_no_load[:, None], n_steps, axis=1)
    p_va = loads.p_mw[:, None] * 1e6 * steps.scale_p
    q_va = loads.q_mvar[:, None] * 1e6 * steps.scale_q
    zip_va = _zip_powers(loads, p_va, q_va)
    s_extra = None if not red.extra_nodes.size else steps.extra[red.extra_nodes]  # VA
    c_last = np.zeros_like(x)
    iterations = np.zeros(n_steps, dtype=int)
    converged = np.zeros(n_steps, dtype=bool)
    active = np.arange(n_steps)
    history: list[tuple[np.ndarray, np.ndarray]] = []
    for it in range(1, how.max_iter + 1):
        i_r = _entry_currents_va(loads, x[:m_load], p_va, q_va, zip_va)
        if s_extra is not None:
            i_r = np.vstack([i_r, _constant_power_currents(s_extra, x[m_load:])])
        c = i_r - y * x
        g = red.x_no_load[:, None] - red.z_rr @ c
        f = (g - x) / vb
        change = np.abs(f).max(axis=0)
        x = _anderson(history, f, g / vb) * vb if how.anderson else g
        bad = ~np.isfinite(change)
        done = (change < how.tol_v_pu) & ~bad
        finish = done | bad | (it == how.max_iter)
        if finish.any():
            # the node voltages from the map's last value g: one more evaluation of the load
            # currents, as the refinement step of the full form
            g_out = g[:, finish]
            i_out = _entry_currents_va(loads, g_out[:m_load], p_va[:, finish], q_va[:, finish])
            if s_extra is not None:
                i_out = np.vstack([i_out, _constant_power_currents(s_extra[:, finish],
                                                                   g_out[m_load:])])
            c_last[:, active[finish]] = i_out - y * g_out
            iterations[active[finish]] = it
            converged[active[finish]] = done[finish]
            keep = ~finish
            active = active[keep]
            if active.size == 0:
                break
            x, p_va, q_va = x[:, keep], p_va[:, keep], q_va[:, keep]
            zip_va = None if zip_va is None else tuple(k[:, keep] for k in zip_va)
            s_extra = None if s_extra is None else s_extra[:, keep]
            history = [(hf[:, keep], hg[:, keep]) for hf, hg in history]
    return red.v_no_load[:, None] - red.transfer @ c_last, iterations, converged


def _read_back(feeder, ops: dict, steps: _Steps, v: np.ndarray, counts: tuple):
    """Read-back: one refinement step (unless ``v`` comes refined), then the residual, branch
    currents, source power and losses of the solution ``v`` ``(K, T)``; ``counts`` the
    iterations, convergence and whether to refine."""
    iterations, converged, refine = counts
    i_s = ops["i_source"][:, None]
    vb = feeder.v_base_kv[:, None] * 1e3
    every = steps.extra_at(slice(None))
    v_all = v
    if refine:
        # one last iteration, as a step of iterative refinement, its residual with the
        # switches' currents from their voltage differences (_SwitchSplit): exact where the
        # nodal Y v loses the last digits to near-zero impedances
        b = i_s - load_currents(feeder, v, steps.scale_p, steps.scale_q, every, ops) \
            + ops["y_load"] @ v
        v_all = _refined(ops, b, v)
    v_all[:, ~converged] = np.nan
    i_l = load_currents(feeder, v_all, steps.scale_p, steps.scale_q, every, ops)
    mismatch = ops["network"].current(v_all) - i_s + i_l
    i_base = feeder.base_mva * 1e6 / 3 / vb
    max_mismatch = float(np.nanmax(np.abs(mismatch) / i_base)) if converged.any() else np.nan
    s_source = feeder.source_power_va(v_all, i_l) / 1e6
    s_load = (v_all * np.conj(i_l)).sum(axis=0) / 1e6
    return ThreePhaseResult(
        bus_phases=feeder.bus_phases, v=v_all.T, v_pu=(np.abs(v_all) / vb).T,
        branch_phases=feeder.branch_phases, i_branch=(ops["branch"] @ v_all).T,
        s_source_mva=s_source, p_load_mw=steps.p, q_load_mvar=steps.q, converged=converged,
        iterations=iterations, max_mismatch=max_mismatch,
        info={"losses_mw": (s_source - s_load).real})


def _tree(feeder):
    """Buses in breadth-first order from the source, each with its parent bus and the
    elements (a parallel group) that feed it; cached on the feeder."""
    cached = feeder.__dict__.get("_bf_tree")
    if cached is None:
        groups: dict[tuple[str, str], list] = {}
        adjacency: dict[str, list[str]] = {}
        for element in feeder.branches:
            a, b = element.buses
            if a == b:
                continue
            groups.setdefault(tuple(sorted((a, b))), []).append(element)
            adjacency.setdefault(a, []).append(b)
            adjacency.setdefault(b, []).append(a)
        order, parent = [feeder.source_bus], {feeder.source_bus: None}
        for bus in order:
            for other in adjacency.get(bus, []):
                if other not in parent:
                    parent[other] = bus
                    order.append(other)
        nodes_of: dict[str, list[int]] = {}
        for k, (bus, _p) in enumerate(feeder.bus_phases):
            nodes_of.setdefault(bus, []).append(k)
        cached = (order, parent, groups, nodes_of)
        feeder.__dict__["_bf_tree"] = cached
    return cached


ANDERSON_MEMORY = 3


def _real_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(T,)`` per column ``sum_k Re a Re b + Im a Im b`` of complex ``(K, T)`` arrays, on
    their real views (one product and one sum)."""
    k, t = a.shape
    a_re = np.ascontiguousarray(a).view(float)
    b_re = np.ascontiguousarray(b).view(float)
    return (a_re * b_re).sum(axis=0).reshape(t, 2).sum(axis=1)


def _anderson(history: list, f: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Anderson mixing, per step (column): the next iterate from the map's values ``g`` and
    residuals ``f`` ``(K, T)``; ``history`` (updated in place) holds the last pair and the
    differences ``(dF, dG)`` of consecutive pairs.

    The real coefficients ``gamma`` minimise ``|f - dF gamma|`` (least squares per column, on
    the real and imaginary parts) and the iterate is ``g - dG gamma``.
    """
    if not history:
        history.append((f, g))
        return g
    last_f, last_g = history[0]
    history[0] = (f, g)
    history.append((f - last_f, g - last_g))
    if len(history) > ANDERSON_MEMORY + 1:
        del history[1]
    d_f = [pair[0] for pair in history[1:]]
    d_g = [pair[1] for pair in history[1:]]
    m = len(d_f)
    gram = np.empty((f.shape[1], m, m))
    rhs = np.empty((f.shape[1], m))
    for i in range(m):  # real inner products over the nodes, per step
        rhs[:, i] = _real_dot(d_f[i], f)
        for j in range(i, m):
            gram[:, i, j] = gram[:, j, i] = _real_dot(d_f[i], d_f[j])
    ridge = 1e-12 * np.trace(gram, axis1=1, axis2=2)[:, None, None] * np.eye(m) + 1e-300
    try:
        gamma = np.linalg.solve(gram + ridge, rhs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return g
    if not np.isfinite(gamma).all():
        return g
    out = g.copy()
    for i in range(m):
        out -= d_g[i] * gamma[:, i]
    return out


def branch_flow_residuals(feeder, result: ThreePhaseResult, step: int = 0) -> dict:
    """Residuals of the three-phase branch-flow equations at ``result``'s step ``step``.

    The branch currents are the branch-flow variables: swept from the leaves by current
    balance (each bus passes up its loads' and shunts' currents and its children's), so that
    current balance holds by construction; the equations checked are then each branch's own:

    - ``voltage_drop`` (lines and switches): ``V_i - V_j - Z I_series`` per phase, with
      ``I_series = I_j + Y_sh/2 V_j`` and ``I_j`` the swept current into bus ``j`` (pu of the
      line's voltage base);
    - ``current_balance`` (transformers, regulators, parallel groups): the current the
      element's primitive passes at its child terminal against the swept current (pu of the
      feeder's current base ``base_mva / 3 / v_base``);
    - ``source_balance``: at the source bus, the source's current ``Y_s (E - V_s)`` against
      the current the feeder takes (same base). A stiff source (pandapower's positive
      sequence, an admittance 1e6 times the grid's) resolves its current only to
      ``eps |Y_s| |V|``: 2e-5 pu on the European LV feeder, where the voltages still agree
      with ``runpp_3ph`` to 2e-10.

    Returns the maxima as floats. Near-zero impedances (OpenDSS switches, 1e-7 ohm) make the
    nodal form ``Y V - I`` lose digits (``|Y| |V|`` is large); this form does not.
    """
    v = result.v[step]
    loads = feeder.loads
    p_nom, q_nom = feeder.p_load_mw, feeder.q_load_mvar
    p, q = result.p_load_mw[step], result.q_load_mvar[step]
    with np.errstate(divide="ignore", invalid="ignore"):
        rp = np.where(p_nom != 0, p / np.where(p_nom != 0, p_nom, 1), 0.0)
        rq = np.where(q_nom != 0, q / np.where(q_nom != 0, q_nom, 1), 0.0)
    extra = (np.where(p_nom == 0, p, 0.0) + 1j * np.where(q_nom == 0, q, 0.0)) * 1e6
    down = load_currents(feeder, v[:, None], rp[loads.node_a][:, None],
                         rq[loads.node_a][:, None], extra[:, None])[:, 0]
    for element in feeder.elements:
        if len(element.buses) == 1:
            keep = element.nodes >= 0
            vc = np.zeros(element.nodes.size, dtype=complex)
            vc[keep] = v[element.nodes[keep]]
            np.add.at(down, element.nodes[keep], (element.y_prim_s @ vc)[keep])
    order, parent, groups, _nodes_of = _tree(feeder)
    i_base = feeder.base_mva * 1e6 / 3 / (feeder.v_base_kv * 1e3)
    drop = 0.0
    balance = 0.0
    for bus in reversed(order[1:]):
        up = parent[bus]
        members = groups[tuple(sorted((bus, up)))]
        if len(members) == 1 and members[0].z_ohm is not None:
            line = members[0]
            n = line.n_terminal
            child_first = line.buses[0] == bus
            at_child = line.nodes[:n] if child_first else line.nodes[n:]
            at_parent = line.nodes[n:] if child_first else line.nodes[:n]
            if (at_child < 0).any() or (at_parent < 0).any():
                raise InputError(f"{line.name}: a grounded line conductor is not supported")
            vj, vi = v[at_child], v[at_parent]
            series = down[at_child] + line.y_shunt_s @ vj / 2
            r = vi - vj - line.z_ohm @ series
            drop = max(drop, float(np.max(np.abs(r) / (feeder.v_base_kv[at_child] * 1e3))))
            down[at_parent] += series + line.y_shunt_s @ vi / 2
            continue
        for element in members:
            keep = element.nodes >= 0
            vc = np.zeros(element.nodes.size, dtype=complex)
            vc[keep] = v[element.nodes[keep]]
            i_terminal = element.y_prim_s @ vc
            n = element.n_terminal
            child_first = element.buses[0] == bus
            child = np.zeros(element.nodes.size, dtype=bool)
            child[:n] = child_first
            child[n:] = not child_first
            # the element's current out of its child terminal feeds the child bus
            np.add.at(down, element.nodes[child & keep], i_terminal[child & keep])
            np.add.at(down, element.nodes[~child & keep], i_terminal[~child & keep])
        nodes = np.asarray(_nodes_of[bus])
        balance = max(balance, float(np.max(np.abs(down[nodes]) / i_base[nodes])))
        down[nodes] = 0.0
    s = feeder.source_nodes
    i_source = feeder.y_source_s @ (feeder.e_source_v - v[s])
    source = float(np.max(np.abs(i_source - down[s]) / i_base[s]))
    return {"current_balance": balance, "voltage_drop": drop, "source_balance": source}
