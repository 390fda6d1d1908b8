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

import numpy as np

from networks.errors import InputError, PowerFlowError
from networks.residuals import result_residuals
from networks.results import PowerFlowResult, as_injections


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
    if on_failure not in ("raise", "flag"):
        raise InputError(f"on_failure: expected 'raise' or 'flag', got {on_failure!r}")
    if not (tol_v_pu > 0 and max_iter >= 1):
        raise InputError(f"tol_v_pu must be > 0 and max_iter >= 1, got {tol_v_pu}, {max_iter}")
    started = time.perf_counter()
    p_load_mw, q_load_mvar = as_injections(feeder, p_mw, q_mvar)
    tree = feeder.tree
    base = float(feeder.base_mva)
    n_steps, n = p_load_mw.shape
    # internal layout (bus, step): the tree passes act on the leading axis
    p = p_load_mw.T / base
    q = q_load_mvar.T / base
    r, x = feeder.r_pu[:, None], feeder.x_pu[:, None]
    z2 = r**2 + x**2
    g, b = feeder.g_pu[:, None], feeder.b_pu[:, None]
    tap2 = np.asarray(feeder.tap, dtype=float)[:, None] ** 2
    send = tree.parent[1:]
    from_root = send == 0
    # c[j]: product of tap**2 on the path root -> j, so that c[j] v[j] = c[i] v[i] - c[j] d[e]
    c = np.exp(tree.path_sum(np.r_[0.0, np.log(tap2[:, 0])]))[1:, None]
    v0 = float(feeder.v_root_pu) ** 2

    v_all = np.empty((n, n_steps))
    l_all = np.empty((n - 1, n_steps))
    big_p_all = np.empty((n - 1, n_steps))
    big_q_all = np.empty((n - 1, n_steps))
    iterations = np.zeros(n_steps, dtype=int)
    converged = np.zeros(n_steps, dtype=bool)

    active = np.arange(n_steps)
    v = np.empty((n, n_steps))
    v[0] = v0
    v[1:] = v0 / c
    l = np.zeros((n - 1, n_steps))
    magnitude = np.sqrt(v)
    pa, qa = p, q
    for sweep in range(1, max_iter + 1):
        m = active.size
        own = np.zeros((n, 2 * m))
        own[1:, :m] = pa[1:] + g[1:] * v[1:] + r * l
        own[1:, m:] = qa[1:] - b[1:] * v[1:] + x * l
        flows = tree.subtree_sum(own)[1:]
        big_p, big_q = flows[:, :m], flows[:, m:]
        l = (big_p**2 + big_q**2) * tap2 / v[send]
        drop = np.zeros((n, m))
        drop[1:] = c * (2 * (r * big_p + x * big_q) - z2 * l)
        v = np.empty_like(v)
        v[0] = v0
        v[1:] = (v0 - tree.path_sum(drop)[1:]) / c
        with np.errstate(invalid="ignore"):
            new_magnitude = np.sqrt(v)
            change = np.abs(new_magnitude - magnitude).max(axis=0)
            broken = ~np.isfinite(change) | (v.min(axis=0) <= 0)
        magnitude = new_magnitude
        done = (change < tol_v_pu) & ~broken
        finished = done | broken | (sweep == max_iter)
        if finished.any():
            steps = active[finished]
            iterations[steps] = sweep
            converged[steps] = done[finished]
            v_all[:, steps] = v[:, finished]
            l_all[:, steps] = l[:, finished]
            big_p_all[:, steps] = big_p[:, finished]
            big_q_all[:, steps] = big_q[:, finished]
            keep = ~finished
            active, v, l, pa, qa = active[keep], v[:, keep], l[:, keep], pa[:, keep], qa[:, keep]
            magnitude = magnitude[:, keep]
        if active.size == 0:
            break

    failed = ~converged
    for array in (v_all, l_all, big_p_all, big_q_all):
        array[:, failed] = np.nan
    p_head = p[0] + feeder.g_pu[0] * v_all[0] + big_p_all[from_root].sum(axis=0)
    q_head = q[0] - feeder.b_pu[0] * v_all[0] + big_q_all[from_root].sum(axis=0)
    p_head_mw = p_head * base
    result = PowerFlowResult(
        v_pu=np.sqrt(v_all).T,
        p_mw=big_p_all.T * base,
        q_mvar=big_q_all.T * base,
        l_pu=l_all.T.copy(),
        losses_mw=p_head_mw - p_load_mw.sum(axis=1),
        p_head_mw=p_head_mw,
        q_head_mvar=q_head * base,
        p_load_mw=p_load_mw,
        q_load_mvar=q_load_mvar,
        converged=converged,
        iterations=iterations,
        max_mismatch=float("nan"),
        method="sweep",
        info={"tol_v_pu": tol_v_pu, "max_iter": max_iter},
    )
    mismatch = result_residuals(feeder, result).max if converged.any() else float("nan")
    object.__setattr__(result, "max_mismatch", mismatch)
    result.info["seconds"] = time.perf_counter() - started
    if failed.any() and on_failure == "raise":
        steps = np.flatnonzero(failed)
        shown = ", ".join(str(int(s)) for s in steps[:10]) + (", ..." if steps.size > 10 else "")
        raise PowerFlowError(
            f"branch-flow sweep on feeder {feeder.name!r}: {steps.size} of {n_steps} steps did "
            f"not converge to {tol_v_pu:g} pu in {max_iter} sweeps (steps {shown}); the loads "
            "are probably beyond the feeder's voltage-collapse point. Pass on_failure='flag' to "
            "get the converged steps with NaN in the failed ones."
        )
    return result
