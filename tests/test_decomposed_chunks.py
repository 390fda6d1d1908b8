"""The batched DP answered chunk by chunk equals the whole batch at once.

Random chains (2-6 states, a random support with every source keeping at least one
transition, static or varying by step), random ensembles of one chain (initial distributions,
welfare weights in each regime: scalar, per source, per transition), random prices (also 1e4
times larger, where the fast kernels underflow and take the per-source shift) and a random
chunk size: ``rho``, ``p`` and ``V[0]`` of ``respond(xi, chunk=k)`` equal those of
``respond(xi, chunk=E)`` to 1e-12 (absolute: probabilities; relative to the largest ``|V[0]|``
for the values). The fallback count (per chunk and step) is at most the whole batch's. And
:data:`BLAS_THREADS` = ``None`` (OpenBLAS's own threads) answers the same to 1e-12. The
covariance blocks of the dual Hessian (``curvature.hessian_blocks``), formed a chunk of
ensembles at a time, equal the whole batch's to 1e-12 of their largest entry, for random
members and working-set steps.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import networks
from hybrid.decomposed import chains, curvature
from hybrid.decomposed.chains import chain_batches
from hybrid.ensemble import Ensemble
from hybrid.instances import standard_problem
from hybrid.problem import BusEnsemble, HybridProblem

N_STEPS = 6
TOLERANCE = 1e-12


@cache
def _base() -> HybridProblem:
    """The feeder, prices and base loads the random ensembles are placed on."""
    return standard_problem(networks.load("ieee33"), n_steps=N_STEPS, step_minutes=60)


def _chain(rng: np.random.Generator, n_states: int, varying: bool) -> Ensemble:
    """A chain on a random support (every column keeps its diagonal), static or per step."""
    support = rng.random((n_states, n_states)) < 0.5
    support[np.arange(n_states), np.arange(n_states)] = True
    shape = (N_STEPS, n_states, n_states) if varying else (n_states, n_states)
    pbar = np.where(support, rng.uniform(0.05, 1.0, shape), 0.0)
    pbar /= pbar.sum(axis=-2, keepdims=True)
    return Ensemble(pbar, rng.uniform(0.0, 5.0, n_states))


def _problem(rng: np.random.Generator, chain: Ensemble, regime: str, n_ens: int):
    base = _base()
    buses = [item.bus for item in base.ensembles]
    items = []
    for k in range(n_ens):
        initial = rng.dirichlet(np.ones(chain.n_states))
        ensemble = Ensemble(chain.transition, chain.power, initial)
        if regime == "scalar":
            gamma = float(rng.uniform(0.2, 3.0))
        elif regime == "per_source":
            gamma = rng.uniform(0.2, 3.0, chain.n_states)
        else:
            gamma = rng.uniform(0.2, 3.0, (N_STEPS, chain.n_states, chain.n_states))
        items.append(BusEnsemble(f"e{k}", buses[k % len(buses)], ensemble,
                                 float(rng.uniform(1.0, 50.0)), gamma=gamma))
    return HybridProblem(base.feeder, items, 60.0, base.price_per_mwh, base.base_p_mw,
                         base.base_q_mvar)


def _assert_same(one, other):
    np.testing.assert_allclose(one.rho, other.rho, rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(one.p, other.p, rtol=0, atol=TOLERANCE)
    scale = max(1.0, float(np.abs(other.value).max()))
    np.testing.assert_allclose(one.value, other.value, rtol=0, atol=TOLERANCE * scale)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_states=st.integers(2, 6), varying=st.booleans(),
       regime=st.sampled_from(["scalar", "per_source", "per_transition"]),
       n_ens=st.integers(1, 12), chunk=st.integers(1, 14),
       price_scale=st.sampled_from([1.0, 1e4]))
def test_chunked_equals_whole(seed, n_states, varying, regime, n_ens, chunk,
                              price_scale):
    rng = np.random.default_rng(seed)
    problem = _problem(rng, _chain(rng, n_states, varying), regime, n_ens)
    (batch,) = chain_batches(problem)
    xi = price_scale * rng.uniform(0.0, 0.05, (n_ens, N_STEPS))
    whole = batch.respond(xi, chunk=n_ens)
    fallbacks = batch.fallbacks
    chunked = batch.respond(xi, chunk=chunk)
    assert batch.fallbacks - fallbacks <= fallbacks  # counted per chunk-step, not per batch
    _assert_same(chunked, whole)
    np.testing.assert_allclose(chunked.consumption_kw, whole.consumption_kw, rtol=0,
                               atol=TOLERANCE * float(np.abs(batch.power_kw).max()))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_states=st.integers(2, 6),
       regime=st.sampled_from(["scalar", "per_source", "per_transition"]),
       n_ens=st.integers(1, 12), chunk=st.integers(1, 14))
def test_covariance_blocks_chunked_equal_whole(seed, n_states, regime, n_ens, chunk):
    rng = np.random.default_rng(seed)
    (batch,) = chain_batches(_problem(rng, _chain(rng, n_states, False), regime, n_ens))
    response = batch.respond(rng.uniform(0.0, 0.05, (n_ens, N_STEPS)))
    steps = np.flatnonzero(rng.random(N_STEPS) < 0.5)
    steps = steps if steps.size else np.array([N_STEPS - 1])
    rows = np.flatnonzero(rng.random(n_ens) < 0.7)
    rows = rows if rows.size else np.array([0])
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(curvature, "CHUNK_ENSEMBLES", 10**6)
        whole = curvature.hessian_blocks(response, steps, rows)
        patch.setattr(curvature, "CHUNK_ENSEMBLES", chunk)
        chunked = curvature.hessian_blocks(response, steps, rows)
    assert chunked.shape == (rows.size, steps.size, steps.size)
    scale = max(float(np.abs(whole).max()), 1e-300)
    np.testing.assert_allclose(chunked, whole, rtol=0, atol=TOLERANCE * scale)


def test_default_chunk_and_blas_threads(monkeypatch):
    """More ensembles than one default chunk: the default equals the whole batch, on one BLAS
    thread and on the library's own."""
    rng = np.random.default_rng(7)
    n_ens = chains.CHUNK_ENSEMBLES + 37
    (batch,) = chain_batches(_problem(rng, _chain(rng, 8, False), "scalar", n_ens))
    xi = rng.uniform(0.0, 0.05, (n_ens, N_STEPS))
    whole = batch.respond(xi, chunk=n_ens)
    _assert_same(batch.respond(xi), whole)
    monkeypatch.setattr(chains, "BLAS_THREADS", None)
    _assert_same(batch.respond(xi), whole)


def test_chunk_must_be_positive():
    rng = np.random.default_rng(1)
    (batch,) = chain_batches(_problem(rng, _chain(rng, 3, False), "scalar", 2))
    with pytest.raises(ValueError, match="chunk: expected a positive number"):
        batch.respond(np.zeros((2, N_STEPS)), chunk=0)
