"""The ensembles' consumption covariance at a few steps, batched: blocks of the dual Hessian.

For one ensemble at its optimal path for per-device prices ``xi`` (cost ``xi[k] eps``), the
derivative of its consumption ``y[k] = eps @ rho[k+1]`` in the prices is the closed-form,
semiseparable matrix of :class:`hybrid.tracking.dual.DualHessian`:

    dy[s] / dxi[s'] = eps^T Phi(s+1, s'+1) M[s'+1] eps      (s' <= s, symmetric),
    M[m+1] = p[m] M[m] p[m]^T + L[m],   L[t] = q diag(rho[t] / sum_a q) q^T - diag(q rho[t]),

with ``q = p[t] / gamma[t]`` and ``Phi(n, m) = p[n-1] ... p[m]`` (negative semidefinite: minus
a covariance of the consumption along the optimal path measure, weighted by ``1 / gamma``).
The dual Newton method needs it only at the ``K`` distinct steps of its working set, for every
ensemble: :func:`hessian_blocks` forms ``(E, K, K)`` in ``O(E S^3 s_K + E K S^2 (s_K - s_1))``
work, the recursion for ``M`` up to the last step plus one propagation per working-set step
over the window it spans, never a ``T x T`` matrix per ensemble.
"""

from __future__ import annotations

import numpy as np

from hybrid.decomposed.chains import BatchResponse


def _full(edge_values: np.ndarray, response: BatchResponse) -> np.ndarray:
    """``(E, S, S)`` matrices from ``(E, m)`` values on the support edges."""
    edges = response.batch.edges
    out = np.zeros((edge_values.shape[0], edges.n_states, edges.n_states))
    out[:, edges.dst, edges.src] = edge_values
    return out


def hessian_blocks(response: BatchResponse, steps: np.ndarray) -> np.ndarray:
    """``(E, K, K)`` ``d y[s_i] / d xi[s_j]`` for the sorted distinct ``steps`` ``(K,)``.

    Units: kW per device per (money per kW per device), i.e. kW^2 per money.
    """
    batch = response.batch
    eps = batch.power_kw
    steps = np.asarray(steps, dtype=np.intp)
    n_ens = response.xi.shape[0]
    last = int(steps[-1])
    index = np.arange(batch.n_states)
    weights = np.empty((n_ens, last + 1, batch.n_states))
    moment = None
    for t in range(last + 1):
        p = _full(response.p[:, t], response)
        q_edges = response.p[:, t] / batch.gamma_edges[:, t]
        q = _full(q_edges, response)
        rho = response.rho[:, t]
        q_sum = np.add.reduceat(q_edges, batch.starts, axis=1)
        block = np.einsum("eab,eb,ecb->eac", q, rho / q_sum, q)
        block[:, index, index] -= np.einsum("eab,eb->ea", q, rho)
        moment = block if moment is None else p @ moment @ np.swapaxes(p, 1, 2) + block
        weights[:, t] = moment @ eps
    k = steps.shape[0]
    out = np.zeros((n_ens, k, k))
    carried = np.zeros((n_ens, k, batch.n_states))
    position = {int(s): i for i, s in enumerate(steps)}
    active = 0
    for t in range(int(steps[0]), last + 1):
        if active:
            p = _full(response.p[:, t], response)
            carried[:, :active] = carried[:, :active] @ np.swapaxes(p, 1, 2)
        if t in position:
            i = position[t]
            carried[:, i] = weights[:, t]
            active = i + 1
            out[:, :active, i] = carried[:, :active] @ eps
    upper = np.triu_indices(k, 1)
    out[:, upper[1], upper[0]] = out[:, upper[0], upper[1]]
    return out
