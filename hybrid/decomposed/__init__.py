"""A decomposed solver for the hybrid problem: nodal prices, closed-form DPs, exact branch flow.

``solve_decomposed(problem, settings)`` solves the same :class:`~hybrid.problem.HybridProblem`
as the NLP of :mod:`hybrid.model.maths.hybrid_nlp` and returns its variable blocks, nodal prices
and multipliers (:class:`DecomposedSolution`). The method, its convergence argument and its
measured behaviour are in ``docs/decomposed.md``. The level order of the feeder's tree and the
branch-flow equations it sweeps are :mod:`networks.tree` and :mod:`networks.residuals`. Modules:

* :mod:`~hybrid.decomposed.branch_flow`: Newton power flow, the Jacobian's forward (tangent) and
  adjoint solves along the tree;
* :mod:`~hybrid.decomposed.chains`: the ensembles of one chain answered by one batched DP;
* :mod:`~hybrid.decomposed.curvature`: their consumption covariance (the dual Hessian blocks);
* :mod:`~hybrid.decomposed.limits`: the limits as one flat constraint vector, multiplier boxes;
* :mod:`~hybrid.decomposed.reduced`: consumptions to nodal loads, nodal to device prices;
* :mod:`~hybrid.decomposed.dual`: the dual of one linearisation and its projected Newton method;
* :mod:`~hybrid.decomposed.solve`: the outer loop of linearisations and its stopping test;
* :mod:`~hybrid.decomposed.assemble`: the solution's blocks, prices, costs and diagnosis;
* :mod:`~hybrid.decomposed.response`: a feeder's import response to its price (active limits
  held);
* :mod:`~hybrid.decomposed.coupled`: feeders coupled by a request on the sum of their imports,
  coordinated by the request's price;
* :mod:`~hybrid.decomposed.distributed`: the ensembles' answers on Dask workers;
* :mod:`~hybrid.decomposed.settings`: settings and statuses.
"""

from hybrid.decomposed.settings import DECOMPOSED_STATUS, DecomposedSettings
from hybrid.decomposed.solution import DecomposedSolution
from hybrid.decomposed.solve import solve_decomposed

__all__ = ["DECOMPOSED_STATUS", "DecomposedSettings", "DecomposedSolution", "solve_decomposed"]
