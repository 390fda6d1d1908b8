"""Held-out scores of a chain and the choice of the number of bins and of the hour profile.

The score that compares chains, whatever their states, is the held-out log-likelihood of the
**next on/off** given the current state: for every held-out transition from state ``s`` at hour
``h``, ``log P(on at the next sample | s, h)`` (or of off), averaged per transition. A finer state
space predicts the switching better until its counts get too thin; the parameter-built chain is
scored the same way on its own states. Probabilities are clipped to
``[FLOOR, 1 - FLOOR]`` so that one transition a chain calls impossible costs ``log FLOOR``
instead of ``-inf``. The full-state held-out log-likelihood (of the next state itself) is also
reported, for chains on the same states.
"""

from __future__ import annotations

import numpy as np

FLOOR = 1e-4
"""Smallest probability a score gives an observed outcome."""
BIN_CANDIDATES = (2, 3, 4, 6, 8, 10)
"""Dead-band bins tried when ``n_bins`` is not given."""
KAPPA_CANDIDATES = (None, 200.0, 50.0, 10.0)
"""Hour profiles tried when ``profile`` is ``"auto"``: ``None`` is a chain that does not vary
over the day, a number the prior weight of the pooled chain in each hour."""


def switching_log_likelihood(matrices: np.ndarray, on_states: np.ndarray, sources: np.ndarray,
                             blocks: np.ndarray, next_on: np.ndarray) -> float:
    """Mean ``log P(next on/off | source, block)`` per transition.

    ``matrices`` ``(H, S, S)`` (``[h, a, b]``), ``on_states`` ``(S,)`` bool; ``sources``,
    ``blocks`` ``(m,)`` int; ``next_on`` ``(m,)`` bool. ``H = 1``: every block is 0.
    """
    if sources.size == 0:
        return float("nan")
    blocks = blocks if matrices.shape[0] > 1 else np.zeros_like(blocks)
    p_on = matrices[:, on_states, :].sum(axis=1)[blocks, sources]
    p = np.clip(np.where(next_on, p_on, 1.0 - p_on), FLOOR, 1.0 - FLOOR)
    return float(np.log(p).mean())


def state_log_likelihood(matrices: np.ndarray, sources: np.ndarray, targets: np.ndarray,
                         blocks: np.ndarray) -> float:
    """Mean ``log pbar[h, target, source]`` per transition (clipped below at :data:`FLOOR`)."""
    if sources.size == 0:
        return float("nan")
    blocks = blocks if matrices.shape[0] > 1 else np.zeros_like(blocks)
    p = np.clip(matrices[blocks, targets, sources], FLOOR, 1.0)
    return float(np.log(p).mean())


def level_log_likelihood(matrices: np.ndarray, on_states: np.ndarray, high_share: np.ndarray,
                         sources: np.ndarray, blocks: np.ndarray, next_on: np.ndarray,
                         next_high: np.ndarray) -> float:
    """Mean ``log P(next off / on / on at the high level | source, block)`` per transition:
    the switching of :func:`switching_log_likelihood` and, when the next sample is on, its draw
    level. ``high_share`` ``(S,)``: the probability that a device in each state draws at the
    high level (1 and 0 for the states of a chain that knows the level; the training share of
    high-level samples in each state for one that does not); ``next_high`` ``(m,)`` bool:
    the next sample is on at the high level. Clipped to ``[FLOOR, 1 - FLOOR]``."""
    if sources.size == 0:
        return float("nan")
    blocks = blocks if matrices.shape[0] > 1 else np.zeros_like(blocks)
    on = np.asarray(on_states, bool)
    share = np.asarray(high_share, float)[on]
    p_on = matrices[:, on, :].sum(axis=1)[blocks, sources]
    p_high = np.einsum("hab,a->hb", matrices[:, on, :], share)[blocks, sources]
    p = np.where(~next_on, 1.0 - p_on, np.where(next_high, p_high, p_on - p_high))
    return float(np.log(np.clip(p, FLOOR, 1.0 - FLOOR)).mean())
