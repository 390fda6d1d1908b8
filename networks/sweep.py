"""Branch-flow power flow of a radial feeder: a backward/forward sweep, vectorised over time.

The sweep solves the branch-flow equations of :mod:`networks.feeder` exactly (tap ratios and the
lumped bus shunts ``g``, ``b`` included) as a fixed point on squared voltages ``v`` and squared
series currents ``l``, all ``T`` steps at once:

1. backward: ``P[e] = sum over the buses k below branch e (k = j included) of
   p[k] + g[k] v[k] + r[k] l[k]`` (and the same for ``Q`` with ``q - b v + x l``), one subtree
   sum (:meth:`networks.tree.Tree.subtree_sum`, level by level from the leaves);
2. currents: ``l[e] = (P[e]**2 + Q[e]**2) tap[e]**2 / v[i]``;
3. forward: with ``c[j]`` the product of ``tap**2`` along the path from the root to ``j``,
   ``c[j] v[j] = v[0] - sum over the branches e' on that path of c[j'] d[e']`` where
   ``d = 2 (r P + x Q) - (r**2 + x**2) l``: one path sum (:meth:`~networks.tree.Tree.path_sum`,
   level by level from the root).

Each sweep is ``O(n T)`` work (the feeder's depth only sets the number of numpy calls).

Steps leave the iteration once the voltage magnitudes change by less than the tolerance; a step
whose voltages turn non-positive or non-finite, or that is still moving after ``max_iter``
sweeps, has no solution found (typically a voltage collapse) and is reported as failed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from networks.errors import InputError
from networks.results import (
    PowerFlowResult,
    as_injections,
    check_on_failure,
    finished,
    raise_unless_converged,
)
from networks.tree import Tree


def power_flow(
    feeder,
    p_mw,
    q_mvar,
    *,
    tol_v_pu: float = 1e-12,
    max_iter: int = 500,
    on_failure: str = "raise",
) -> PowerFlowResult:
    """Solve the branch-flow equations of ``feeder`` at ``T`` steps of nodal loads.

    Parameters
    ----------
    feeder:
        A :class:`~networks.feeder.Feeder`.
    p_mw, q_mvar:
        ``(T, n)`` nodal loads in feeder order (consumption positive; negative for net
        generation), MW and Mvar. They replace the feeder's nominal loads. ``(n,)`` is one step.
    tol_v_pu:
        A step has converged when no voltage magnitude moved by more than this in one sweep.
    max_iter:
        Sweeps allowed per step. The fixed point contracts more slowly as the load approaches
        the voltage-collapse point: ``ieee33`` needs 12 sweeps at nominal load, 35 at 3 times
        and 184 at 3.6 times nominal (just below its collapse near 3.7, where pandapower too
        stops converging).
    on_failure:
        ``"raise"`` (default): a step that does not converge raises
        :class:`~networks.errors.PowerFlowError` naming the steps. ``"flag"``: return the
        result with
        ``converged[t] = False`` and NaN in every array of the failed steps.

    Returns
    -------
    PowerFlowResult
        ``method = "sweep"``; ``iterations[t]`` sweeps per step; ``max_mismatch`` the largest
        branch-flow residual at the returned point (per unit).
    """
    check_on_failure(on_failure)
    if not (tol_v_pu > 0 and max_iter >= 1):
        raise InputError(f"tol_v_pu must be > 0 and max_iter >= 1, got {tol_v_pu}, {max_iter}")
    started = time.perf_counter()
    p_load_mw, q_load_mvar = as_injections(feeder, p_mw, q_mvar)
    base = float(feeder.base_mva)
    # internal layout (bus, step): the tree passes act on the leading axis
    p, q = p_load_mw.T / base, q_load_mvar.T / base
    solved = _iterate(_Branches.of(feeder), p, q, tol_v_pu, max_iter)
    result = finished(feeder, _result(feeder, solved, p_load_mw, q_load_mvar,
                                      {"tol_v_pu": tol_v_pu, "max_iter": max_iter}), started)
    raise_unless_converged(feeder, result, on_failure, "branch-flow sweep",
                           f"to {tol_v_pu:g} pu in {max_iter} sweeps",
                           "; the loads are probably beyond the feeder's voltage-collapse point")
    return result


@dataclass(frozen=True)
class _Branches:
    """The sweep's constants of one feeder: per-bus and per-branch columns ``(n or n - 1, 1)``
    that broadcast over the steps, the tree, and ``c[j]`` the product of ``tap**2`` on the path
    from the root to ``j`` (so that ``c[j] v[j] = c[i] v[i] - c[j] d[e]``)."""

    tree: Tree
    r: np.ndarray
    x: np.ndarray
    z2: np.ndarray
    g: np.ndarray
    b: np.ndarray
    tap2: np.ndarray
    c: np.ndarray
    v0: float

    @classmethod
    def of(cls, feeder) -> _Branches:
        tree = feeder.tree
        r, x = feeder.r_pu[:, None], feeder.x_pu[:, None]
        tap2 = np.asarray(feeder.tap, dtype=float)[:, None] ** 2
        c = np.exp(tree.path_sum(np.r_[0.0, np.log(tap2[:, 0])]))[1:, None]
        return cls(tree=tree, r=r, x=x, z2=r**2 + x**2, g=feeder.g_pu[:, None],
                   b=feeder.b_pu[:, None], tap2=tap2, c=c, v0=float(feeder.v_root_pu) ** 2)

    def flat_start(self, n_steps: int) -> np.ndarray:
        """``(n, T)`` squared voltages with no load: ``v0`` behind the taps."""
        v = np.empty((self.c.shape[0] + 1, n_steps))
        v[0] = self.v0
        v[1:] = self.v0 / self.c
        return v

    def backward(self, p: np.ndarray, q: np.ndarray, v: np.ndarray,
                 l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(n - 1, m)`` branch flows ``P``, ``Q``: one subtree sum of each bus's load, shunt
        and series losses (``P`` and ``Q`` side by side in one pass)."""
        n, m = v.shape
        own = np.zeros((n, 2 * m))
        own[1:, :m] = p[1:] + self.g[1:] * v[1:] + self.r * l
        own[1:, m:] = q[1:] - self.b[1:] * v[1:] + self.x * l
        flows = self.tree.subtree_sum(own)[1:]
        return flows[:, :m], flows[:, m:]

    def currents(self, big_p: np.ndarray, big_q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``(n - 1, m)`` squared currents ``l = (P**2 + Q**2) tap**2 / v[i]``."""
        return (big_p**2 + big_q**2) * self.tap2 / v[self.tree.parent[1:]]

    def forward(self, big_p: np.ndarray, big_q: np.ndarray, l: np.ndarray) -> np.ndarray:
        """``(n, m)`` squared voltages: one path sum of the drops ``c d`` from the root."""
        n, m = l.shape[0] + 1, l.shape[1]
        drop = np.zeros((n, m))
        drop[1:] = self.c * (2 * (self.r * big_p + self.x * big_q) - self.z2 * l)
        v = np.empty((n, m))
        v[0] = self.v0
        v[1:] = (self.v0 - self.tree.path_sum(drop)[1:]) / self.c
        return v


@dataclass
class _Solved:
    """The sweep's answer per step (``(n or n - 1, T)`` arrays), filled as steps finish."""

    v: np.ndarray
    l: np.ndarray
    big_p: np.ndarray
    big_q: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray

    @classmethod
    def empty(cls, n: int, n_steps: int) -> _Solved:
        return cls(v=np.empty((n, n_steps)), l=np.empty((n - 1, n_steps)),
                   big_p=np.empty((n - 1, n_steps)), big_q=np.empty((n - 1, n_steps)),
                   iterations=np.zeros(n_steps, dtype=int),
                   converged=np.zeros(n_steps, dtype=bool))

    def store(self, steps: np.ndarray, sweep: int, done: np.ndarray,
              arrays: tuple[np.ndarray, ...]) -> None:
        """Record the finished ``steps`` after ``sweep`` sweeps: ``(v, l, P, Q)`` columns."""
        self.iterations[steps] = sweep
        self.converged[steps] = done
        for target, values in zip((self.v, self.l, self.big_p, self.big_q), arrays, strict=True):
            target[:, steps] = values

    def blank_failed(self) -> None:
        """NaN in every array of the steps that did not converge."""
        failed = ~self.converged
        for array in (self.v, self.l, self.big_p, self.big_q):
            array[:, failed] = np.nan


def _iterate(branches: _Branches, p: np.ndarray, q: np.ndarray, tol_v_pu: float,
             max_iter: int) -> _Solved:
    """Sweep all steps from the flat start until each converges, breaks or runs out of sweeps;
    a step leaves the iteration as soon as it is finished."""
    n, n_steps = p.shape
    solved = _Solved.empty(n, n_steps)
    active = np.arange(n_steps)
    v = branches.flat_start(n_steps)
    l = np.zeros((n - 1, n_steps))
    magnitude = np.sqrt(v)
    for sweep in range(1, max_iter + 1):
        big_p, big_q = branches.backward(p, q, v, l)
        l = branches.currents(big_p, big_q, v)
        v = branches.forward(big_p, big_q, l)
        magnitude, done, broken = _convergence(v, magnitude, tol_v_pu)
        over = done | broken | (sweep == max_iter)
        if over.any():
            solved.store(active[over], sweep, done[over],
                         (v[:, over], l[:, over], big_p[:, over], big_q[:, over]))
            keep = ~over
            active, v, l, p, q = active[keep], v[:, keep], l[:, keep], p[:, keep], q[:, keep]
            magnitude = magnitude[:, keep]
        if active.size == 0:
            break
    solved.blank_failed()
    return solved


def _convergence(v: np.ndarray, magnitude: np.ndarray,
                 tol_v_pu: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The new voltage magnitudes, and per step whether they moved by less than ``tol_v_pu``
    (``done``) or turned non-positive or non-finite (``broken``)."""
    with np.errstate(invalid="ignore"):
        new_magnitude = np.sqrt(v)
        change = np.abs(new_magnitude - magnitude).max(axis=0)
        broken = ~np.isfinite(change) | (v.min(axis=0) <= 0)
    return new_magnitude, (change < tol_v_pu) & ~broken, broken


def _result(feeder, solved: _Solved, p_load_mw: np.ndarray, q_load_mvar: np.ndarray,
            info: dict) -> PowerFlowResult:
    """The :class:`PowerFlowResult` of the sweep's answer (``max_mismatch`` still NaN)."""
    base = float(feeder.base_mva)
    from_root = feeder.tree.parent[1:] == 0
    v = solved.v
    p_head = (p_load_mw[:, 0] / base + feeder.g_pu[0] * v[0]
              + solved.big_p[from_root].sum(axis=0))
    q_head = (q_load_mvar[:, 0] / base - feeder.b_pu[0] * v[0]
              + solved.big_q[from_root].sum(axis=0))
    p_head_mw = p_head * base
    return PowerFlowResult(
        v_pu=np.sqrt(v).T,
        p_mw=solved.big_p.T * base,
        q_mvar=solved.big_q.T * base,
        l_pu=solved.l.T.copy(),
        losses_mw=p_head_mw - p_load_mw.sum(axis=1),
        p_head_mw=p_head_mw,
        q_head_mvar=q_head * base,
        p_load_mw=p_load_mw,
        q_load_mvar=q_load_mvar,
        converged=solved.converged,
        iterations=solved.iterations,
        max_mismatch=float("nan"),
        method="sweep",
        info=info,
    )
