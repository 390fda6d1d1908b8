"""The validated radial feeder in per unit, as the optimiser and the power flows use it.

Bus order is the feeder's own: position 0 is the root (the external-grid bus, fixed voltage),
and every bus comes after its parent (a topological order). Branch ``e`` (``e = 0..n-2``) feeds
bus ``e + 1`` from bus ``parent[e + 1]``, so branch arrays have length ``n - 1`` and branch ``e``
is indexed by its child bus ``j = e + 1``.

Per-unit bases: power ``base_mva`` for the whole feeder; voltage ``vn_kv[j]`` per bus; impedance
``vn_kv[j]**2 / base_mva`` on the child side of each branch. Squared voltages ``v`` and squared
currents ``l`` are in these bases.

Branch-flow equations (DistFlow with an ideal tap changer on the parent side of each branch,
``tap[e]`` the off-nominal ratio; lines have ``tap = 1``)::

    P[e] = p[j] + g[j] v[j] + sum_{e' out of j} P[e'] + r[e] l[e]
    Q[e] = q[j] - b[j] v[j] + sum_{e' out of j} Q[e'] + x[e] l[e]
    v[j] = v[i] / tap[e]**2 - 2 (r[e] P[e] + x[e] Q[e]) + (r[e]**2 + x[e]**2) l[e]
    l[e] v[i] / tap[e]**2 = P[e]**2 + Q[e]**2

with ``p``, ``q`` the nodal loads (consumption positive) and ``g``, ``b`` the bus shunts.
At the root, the import is ``P_head = p[0] + g[0] v[0] + sum_{e out of 0} P[e]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from networks.tree import Tree


@dataclass(frozen=True, eq=False)
class Feeder:
    """A radial feeder in per unit (see the module docstring for the bases and equations).

    Bus arrays have shape ``(n,)`` in feeder order; branch arrays have shape ``(n - 1,)``.
    """

    name: str
    base_mva: float
    buses: np.ndarray
    """``(n,)`` pandapower bus index of each feeder bus (for merged buses: the kept one)."""
    bus_names: tuple[str, ...]
    vn_kv: np.ndarray
    """``(n,)`` nominal voltage of each bus, kV (the voltage base)."""
    v_root_pu: float
    """Voltage magnitude set-point of the root (external grid), pu."""
    parent: np.ndarray
    """``(n,)`` position of each bus's parent; ``parent[0] == -1``."""
    r_pu: np.ndarray
    x_pu: np.ndarray
    tap: np.ndarray
    """``(n - 1,)`` off-nominal voltage ratio on the parent side; 1 for lines."""
    i_max_pu: np.ndarray
    """``(n - 1,)`` current rating in per unit of the child-side base; ``inf`` where unknown."""
    g_pu: np.ndarray
    b_pu: np.ndarray
    """``(n,)`` shunt conductance and susceptance at each bus (line charging, magnetising)."""
    p_load_mw: np.ndarray
    q_load_mvar: np.ndarray
    """``(n,)`` nominal net load at each bus (loads minus static generation), MW and Mvar."""
    branch_elements: tuple[tuple[str, int], ...]
    """``(n - 1,)`` pandapower element behind each branch: ``("line", i)`` or ``("trafo", i)``."""
    merged: dict = field(default_factory=dict)
    """pandapower bus index -> feeder position, for every bus (merged ones included)."""
    net: object = field(default=None, repr=False)
    """The pandapower net the feeder was made from (a deep copy), for reference power flows."""

    @property
    def n_buses(self) -> int:
        """Number of buses ``n``, the root included."""
        return int(self.buses.shape[0])

    @property
    def n_branches(self) -> int:
        """Number of branches ``n - 1``."""
        return self.n_buses - 1

    @property
    def branch_from(self) -> np.ndarray:
        """``(n - 1,)`` parent position of each branch."""
        return self.parent[1:]

    @property
    def branch_to(self) -> np.ndarray:
        """``(n - 1,)`` child position of each branch (``e + 1``)."""
        return np.arange(1, self.n_buses)

    @property
    def z_base_ohm(self) -> np.ndarray:
        """``(n,)`` impedance base of each bus, ohm."""
        return self.vn_kv**2 / self.base_mva

    @property
    def tree(self) -> Tree:
        """The level-by-level tree operators of :attr:`parent` (:mod:`networks.tree`), built on
        first use and kept with the feeder."""
        cached = self.__dict__.get("_tree")
        if cached is None or not np.array_equal(cached.parent, self.parent):
            cached = Tree.from_parent(self.parent, name=self.name)
            self.__dict__["_tree"] = cached
        return cached

    def position(self, bus: int) -> int:
        """Feeder position of a pandapower bus index (merged buses map to their kept bus)."""
        try:
            return self.merged[int(bus)]
        except KeyError:
            raise KeyError(f"bus {bus} is not part of feeder {self.name!r}") from None
