"""How a feeder's import answers a price on it: the sensitivity the coupled feeders' top
iteration (:mod:`hybrid.decomposed.coupled`) takes its Newton steps with.

At a solved linearisation with multipliers ``mu``, the dual's Hessian
(:func:`hybrid.decomposed.dual.dual_hessian`) over the imports at the requested steps ``r``
and the limits whose multipliers are off their bounds ``a`` (active: they stay met with
equality as the price moves a little) is ``[[H_rr, H_ra], [H_ar, H_aa]]``; ``H_rr`` is the
imports' answer to their price with the multipliers fixed, and with the active limits held

    d p_head[r] / d price[r] = H_rr - H_ra H_aa^+ H_ar,

the Schur complement (negative semidefinite). It is the linearisation's sensitivity (the
curvature of the losses in the loads is left out, as in the dual Newton steps), which is what
a Newton step needs; the coupled answer's exactness rests on its residual, not on this.
"""

from __future__ import annotations

import numpy as np

from hybrid.decomposed.curvature import hessian_blocks
from hybrid.decomposed.dual import (
    Evaluation,
    Linearisation,
    dual_hessian,
    limit_sensitivities,
    located_sensitivities,
)
from hybrid.decomposed.reduced import ReducedProblem

PINV_RCOND = 1e-10
"""Relative cut-off of the active limits' block's pseudo-inverse (dependent active limits)."""


def import_response(reduced: ReducedProblem, lin: Linearisation, ev: Evaluation,
                    steps: np.ndarray) -> np.ndarray:
    """``(R, R)`` the derivative of the import at the 0-based ``steps`` ``(R,)`` in the price
    of the import there, pu per (money per pu over one step), at ``lin`` with the evaluation
    ``ev`` (its answer and multipliers), active limits held (see the module docstring)."""
    steps = np.asarray(steps, dtype=np.intp)
    limits = reduced.limits
    mu = ev.mu
    active = np.flatnonzero((mu > limits.lower) & (mu < limits.upper))
    _, active_steps, _, _ = limits.locate(active)
    size = steps.size
    head = np.full(size, -1, dtype=np.intp)
    sensitivity = np.hstack([
        located_sensitivities(reduced, lin.factor, head, steps, head, np.ones(size)),
        limit_sensitivities(reduced, lin.factor, active)])
    every = np.concatenate([steps, active_steps])
    needed = np.unique(every)
    blocks = [hessian_blocks(response, needed) for response in ev.answer.responses]
    hessian = dual_hessian(reduced, every, sensitivity, needed, blocks)
    response = hessian[:size, :size]
    if active.size:
        across = hessian[:size, size:]
        held = np.linalg.pinv(hessian[size:, size:], rcond=PINV_RCOND, hermitian=True)
        response = response - across @ held @ across.T
    return 0.5 * (response + response.T)
