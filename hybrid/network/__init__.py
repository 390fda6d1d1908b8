"""Networks of several radial feeders solved as one case (docs/architecture.md, "Networks").

:class:`NetworkProblem` holds one :class:`~hybrid.problem.HybridProblem` per feeder and, in
demand-response mode, possibly one request on the sum of their imports;
:func:`solve_network` solves independent feeders in parallel and coupled ones as one problem,
verifies every feeder against pandapower and returns a :class:`NetworkResult`.
"""

# The modules that register the network's methods of the generic functions
# (specification, start_values, read_result, the certificate, the method's choice).
from hybrid.network import components, feasibility, readback  # noqa: F401
from hybrid.network.problem import NetworkProblem
from hybrid.network.results import NetworkResult
from hybrid.network.solve import solve_network

__all__ = ["NetworkProblem", "NetworkResult", "solve_network"]
