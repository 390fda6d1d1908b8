"""Tracking a consumption target at least welfare cost (paper section 6, "ancillary services").

:func:`track` (:mod:`hybrid.tracking.solve`) minimises the welfare penalty subject to
``eps @ rho[k] = s[k-1]`` for ``k = 1..T``. It first decides by linear programming whether a
chain on the support of ``pbar`` can follow ``s`` at all (:mod:`hybrid.tracking.reachability`),
then maximises the concave Lagrange dual by regularised Newton ascent
(:mod:`hybrid.tracking.newton`), each dual evaluation being one DP solve at the cost
``U[k-1, a] = xi[k-1] * eps[a]`` (:mod:`hybrid.tracking.dual`).
"""

from hybrid.errors import BoundaryTarget
from hybrid.tracking.solve import TOLERANCE, TrackingSettings, track

__all__ = ["TOLERANCE", "BoundaryTarget", "TrackingSettings", "track"]
