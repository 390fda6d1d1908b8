"""The ensembles' consumption covariance at a few steps, batched: blocks of the dual Hessian.

For one ensemble at its optimal path for per-device prices ``xi`` (cost ``xi[k] eps``), the
derivative of its consumption ``y[k] = eps @ rho[k+1]`` in the prices is the closed-form,
semiseparable matrix of :class:`hybrid.tracking.dual.DualHessian`:

    dy[s] / dxi[s'] = eps^T Phi(s+1, s'+1) M[s'+1] eps      (s' <= s, symmetric),
    M[m+1] = p[m] M[m] p[m]^T + L[m],   L[t] = q diag(rho[t] / sum_a q) q^T - diag(q rho[t]),

with ``q = p[t] / gamma[t]`` and ``Phi(n, m) = p[n-1] ... p[m]``: minus a covariance of the
consumption along the optimal path measure, weighted by ``1 / gamma`` (negative semidefinite).
The dual Newton method needs it only at the ``K`` distinct steps of its working set, for every
ensemble: :func:`hessian_blocks` forms ``(E, K, K)`` by the recursion for ``M`` up to the last
of those steps and one forward propagation per step over the window the steps span, all
ensembles at once as stacked ``S x S`` products: ``O(E S^3 s_K + E K S^2 (s_K - s_1))`` work,
never a ``T x T`` matrix per ensemble.
"""

from __future__ import annotations

import numpy as np

from hybrid.decomposed.chains import CHUNK_ENSEMBLES, BatchResponse, blas_limit

CHUNK = 16
"""Steps whose transition matrices are stacked at once (bounds the temporaries to
``CHUNK * E * S^2`` numbers)."""


def _stacked(response: BatchResponse, start: int, stop: int, rows: np.ndarray
             ) -> tuple[np.ndarray, ...]:
    """``(t, E', S, S)`` transition matrices ``p[a, b]`` of steps ``start..stop-1`` of the
    batch's members ``rows``, the same divided by the welfare weights, ``q = p / gamma``, and
    both transposed (``p_t``, ``q_t``): ``(p, q, p_t, q_t)``.

    One copy per support edge into each matrix (the fancy-index assignment of all edges at
    once and the transposing copies it needed took 70 % of :func:`hessian_blocks`)."""
    batch = response.batch
    edges = batch.edges
    n_states = edges.n_states
    contiguous = rows.size > 0 and np.array_equal(rows, np.arange(rows[0], rows[0] + rows.size))
    take = slice(int(rows[0]), int(rows[0]) + rows.size) if contiguous else rows
    flows = response.p[start:stop][:, :, take]                              # (t, m, E')
    ratios = flows / batch.gamma_edges[start:stop][:, :, take]
    shape = (stop - start, flows.shape[2], n_states, n_states)
    p, q, p_t, q_t = (np.zeros(shape) for _ in range(4))
    for e, (a, b) in enumerate(zip(edges.dst.tolist(), edges.src.tolist())):
        p[:, :, a, b] = p_t[:, :, b, a] = flows[:, e]
        q[:, :, a, b] = q_t[:, :, b, a] = ratios[:, e]
    return p, q, p_t, q_t


def hessian_blocks(response: BatchResponse, steps: np.ndarray, rows: np.ndarray | None = None
                   ) -> np.ndarray:
    """``(E, K, K)`` ``d y[s_i] / d xi[s_j]`` for the sorted distinct ``steps`` ``(K,)``, of the
    batch's members ``rows`` (batch-local, default all: ``E`` is their count).

    Units: kW per device per (money per kW per device), i.e. kW^2 per money. BLAS is held to
    one thread, as in :meth:`~hybrid.decomposed.chains.ChainBatch.respond` (the stacked
    ``S x S`` products of a 1,000-bus day took several times their one-thread time on a loaded
    2-core machine), and the members are taken
    :data:`~hybrid.decomposed.chains.CHUNK_ENSEMBLES` at a time.
    """
    rows = (np.arange(response.xi.shape[0]) if rows is None
            else np.asarray(rows, dtype=np.intp))
    with blas_limit():
        if rows.shape[0] <= CHUNK_ENSEMBLES:
            return _hessian_blocks(response, steps, rows)
        # Every ensemble's block is its own: a chunk at a time, the per-step (E', S, S)
        # arrays stay in the cache (the whole batch's do not beyond a few thousand ensembles)
        return np.concatenate([
            _hessian_blocks(response, steps, rows[start:start + CHUNK_ENSEMBLES])
            for start in range(0, rows.shape[0], CHUNK_ENSEMBLES)])


def _hessian_blocks(response: BatchResponse, steps: np.ndarray, rows: np.ndarray | None
                    ) -> np.ndarray:
    """:func:`hessian_blocks` (on the calling thread's BLAS settings)."""
    batch = response.batch
    eps = batch.power_kw
    steps = np.asarray(steps, dtype=np.intp)
    rows = np.arange(response.xi.shape[0]) if rows is None else np.asarray(rows, np.intp)
    n_ens = rows.shape[0]
    last = int(steps[-1])
    n_states = batch.n_states
    diagonal = np.arange(n_states)
    k = steps.shape[0]
    out = np.zeros((n_ens, k, k))
    # Products write into buffers allocated once: fresh (E, S, S) temporaries every step would
    # cost more in page faults than the products themselves.
    moment = np.zeros((n_ens, n_states, n_states))
    half = np.empty_like(moment)
    block = np.empty_like(moment)
    carried = np.zeros((n_ens, k, n_states))
    moved = np.empty_like(carried)
    position = {int(s): i for i, s in enumerate(steps)}
    active = 0
    for start in range(0, last + 1, CHUNK):
        stop = min(start + CHUNK, last + 1)
        p, q, p_t, q_t = _stacked(response, start, stop, rows)
        rho = np.ascontiguousarray(np.swapaxes(response.rho[start:stop][:, :, rows], 1, 2))
        share = rho / q.sum(axis=2)
        for t in range(start, stop):
            i = t - start
            np.multiply(q[i], share[i][:, None, :], out=half)
            np.matmul(half, q_t[i], out=block)
            block[:, diagonal, diagonal] -= np.matmul(q[i], rho[i][:, :, None])[:, :, 0]
            np.matmul(p[i], moment, out=half)
            np.matmul(half, p_t[i], out=moment)
            moment += block
            if active:
                np.matmul(carried[:, :active], p_t[i], out=moved[:, :active])
                carried, moved = moved, carried
            if t in position:
                j = position[t]
                np.matmul(moment, eps, out=carried[:, j])
                active = j + 1
                out[:, :active, j] = carried[:, :active] @ eps
    upper = np.triu_indices(k, 1)
    out[:, upper[1], upper[0]] = out[:, upper[0], upper[1]]
    return out
