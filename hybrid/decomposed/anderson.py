"""Anderson acceleration of the outer fixed point ``y = Phi(y)``.

``Phi`` maps the consumptions at which the branch flow is linearised to the ensembles' answer
of that linearisation's dual. Its Jacobian at the fixed point is ``G = H_Y S^T B S``: the
ensembles' price response ``H_Y`` (negative semidefinite) times the curvature ``B`` of the
import and of the limits in the nodal loads (marginal losses changing with the loads), which the
linearisation leaves out. Its eigenvalues are real and non-positive; a few of them can be
below -1 when the devices are very price-responsive (on ``ieee33`` over 96 steps: -1.28 and
-1.22, then 16 between -0.52 and -0.1, the rest near 0), so the plain iteration ``y <- Phi(y)``
oscillates. Anderson's method (type II, the secant form of GMRES for a linear map) removes the
few large modes from the last ``depth`` residuals:

    y_next = y + r - (dY + dR) c,   c = argmin || r - dR c ||,

with ``r = Phi(y) - y`` and ``dY``, ``dR`` the differences of the stored iterates and residuals.
"""

from __future__ import annotations

from collections import deque

import numpy as np

RIDGE = 1e-10
"""Tikhonov regularisation of the least-squares problem, relative to ``||dR||^2``."""


class Anderson:
    """Anderson mixing on vectors of any shape (flattened); ``depth`` differences kept."""

    def __init__(self, depth: int):
        self.depth = int(depth)
        self._points: deque[np.ndarray] = deque(maxlen=self.depth + 1)
        self._residuals: deque[np.ndarray] = deque(maxlen=self.depth + 1)

    def reset(self) -> None:
        """Forget the history (e.g. after the working set changed the map)."""
        self._points.clear()
        self._residuals.clear()

    def step(self, point: np.ndarray, image: np.ndarray) -> np.ndarray:
        """The next point from ``point`` and its image ``Phi(point)``."""
        shape = point.shape
        x = point.ravel().copy()
        r = image.ravel() - x
        self._points.append(x)
        self._residuals.append(r)
        if len(self._points) < 2 or self.depth == 0:
            return (x + r).reshape(shape)
        points = np.stack(self._points, axis=1)
        residuals = np.stack(self._residuals, axis=1)
        d_points = np.diff(points, axis=1)
        d_residuals = np.diff(residuals, axis=1)
        normal = d_residuals.T @ d_residuals
        normal += RIDGE * np.trace(normal) * np.eye(normal.shape[0])
        coefficients = np.linalg.solve(normal, d_residuals.T @ r)
        return (x + r - (d_points + d_residuals) @ coefficients).reshape(shape)
