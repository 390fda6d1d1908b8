"""Dynamic programming for one ensemble (paper appendix A): ``solve_mdp`` and its regimes.

* :mod:`hybrid.dp.scalar`: one gamma, linearly solvable, matrix-vector products in a scaled /
  log domain;
* :mod:`hybrid.dp.per_source`: gamma per (step and) source state, closed-form soft-min;
* :mod:`hybrid.dp.per_transition`: gamma per transition, Newton for the multiplier ``lambda``
  (:mod:`hybrid.dp.lambda_root`, which also holds the paper's gradient descent baseline);
* :mod:`hybrid.dp.forward`: the master equation.
"""

from hybrid.dp.solve import REGIMES, solve_mdp

__all__ = ["REGIMES", "solve_mdp"]
