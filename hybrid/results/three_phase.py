"""The result of a three-phase solve: per node (bus and phase), per branch conductor, per bus's
unbalance.

A :class:`ThreePhaseHybridResult` is a :class:`~hybrid.results.HybridResult` whose network
arrays run over the feeder's nodes ``feeder.bus_phases`` (``K`` columns, phases 1-3 as OpenDSS
numbers them) instead of buses, and whose branches are the terminal-1 conductors
``feeder.branch_phases`` (``M`` columns). Its tables carry a ``phase`` column in their index:
``result.buses`` is indexed by ``feeder``, ``bus``, ``phase``, ``step``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pandas as pd

from hybrid.results.feeder import Check, HybridResult
from hybrid.results.tables import device_table, substation_table

BALANCE_TOLERANCE_PU = 1e-6
"""Largest current-balance residual of the three-phase equations at a result, pu of each
node's current base ``(base_mva / 3) / v_base``."""


@dataclass
class ThreePhaseState:
    """The network's part of a three-phase result.

    ``v`` ``(T, K)`` complex node voltages, V (line to neutral); ``v_pu`` their magnitudes over
    the nodes' bases; ``p_mw``, ``q_mvar`` ``(T, K)`` the node's wye-equivalent load
    ``V conj(I_load)`` (consumption positive); ``ensemble_p_mw`` ``(T, K)`` the ensembles'
    nominal entry powers at the node (a delta entry half at each of its two nodes);
    ``dlmp_per_mwh`` ``(T, K)``; ``p_head_mw`` ``(T,)`` the source's active power at its bus;
    ``i_branch_a`` ``(T, M)`` complex terminal-1 conductor currents, A; ``vuf`` ``(T, B)`` the
    unbalance factor of the three-phase buses ``vuf_bus_names``; ``entry_p_mw``,
    ``entry_q_mvar`` ``(T, n)`` the nominal powers of every load entry (the feeder's, then the
    ensembles'), for the reference power flows; ``balance_residual_pu`` the largest
    current-balance residual; ``load_band_excess_pu`` how far the worst switching load entry
    sits outside its band (0 inside).
    """

    v: np.ndarray
    v_pu: np.ndarray
    p_mw: np.ndarray
    q_mvar: np.ndarray
    ensemble_p_mw: np.ndarray
    dlmp_per_mwh: np.ndarray
    p_head_mw: np.ndarray
    i_branch_a: np.ndarray
    vuf: np.ndarray
    vuf_bus_names: tuple[str, ...]
    entry_p_mw: np.ndarray
    entry_q_mvar: np.ndarray
    balance_residual_pu: float = 0.0
    load_band_excess_pu: float = 0.0
    soc_gap_pu: float = 0.0

    def checks(self) -> dict[str, Check]:
        """The equations' residual and the switching loads' band."""
        return {
            "current_balance_residual": Check.at_most(
                self.balance_residual_pu, BALANCE_TOLERANCE_PU,
                "pu of each node's current base, the source's nodes aside"),
            "load_band": Check.at_most(self.load_band_excess_pu, 1e-9,
                                       "pu outside [Vminpu, Vmaxpu] of a switching load"),
        }


@dataclass
class ThreePhaseHybridResult(HybridResult):
    """A hybrid result on a three-phase feeder (see the module docstring).

    Beyond :class:`HybridResult`: ``vuf_max`` and ``vuf_buses`` (the unbalance limit and where
    it held), ``i_max_a`` ``(M,)`` the conductor ratings enforced (``inf`` where none), and
    ``v_min_pu``, ``v_max_pu`` ``(K,)`` per node; the source's nodes are not limited.
    """

    vuf_max: float | None = None
    vuf_buses: tuple[str, ...] = ()
    i_max_a: np.ndarray | None = field(default=None, repr=False)
    limited: np.ndarray | None = field(default=None, repr=False)
    """``(K,)`` bool: the nodes whose voltage is limited."""
    all_loads: object = field(default=None, repr=False)
    """The load entries (:class:`networks.threephase.PhaseLoads`): the feeder's, then the
    ensembles', in the columns of ``network.entry_p_mw``."""

    @property
    def bus_phases(self) -> tuple[tuple[str, int], ...]:
        return self.feeder.bus_phases

    @property
    def bus_indices(self) -> np.ndarray:
        """``(K,)`` bus name of each node."""
        return np.array([bus for bus, _ in self.feeder.bus_phases], dtype=object)

    @property
    def phase_numbers(self) -> np.ndarray:
        """``(K,)`` phase (1-3) of each node."""
        return np.array([phase for _, phase in self.feeder.bus_phases], dtype=int)

    @property
    def branch_i_a(self) -> np.ndarray:
        """``(T, M)`` conductor current magnitudes, A."""
        return np.abs(self.network.i_branch_a)

    @property
    def branch_i_pu(self) -> np.ndarray:
        """``(T, M)`` conductor currents as a share of their rating (NaN where unrated)."""
        ratings = np.where(np.isfinite(self.i_max_a), self.i_max_a, np.nan)
        return self.branch_i_a / ratings[None, :]

    @property
    def l_pu(self) -> np.ndarray:
        return self.branch_i_pu ** 2

    @property
    def vuf(self) -> np.ndarray:
        """``(T, B)`` voltage unbalance factor of every three-phase bus."""
        return self.network.vuf

    @property
    def losses_mwh(self) -> float:
        hours = self.step_minutes / 60.0
        return float((self.p_head_mw - self.p_mw.sum(axis=1)).sum() * hours)

    @property
    def v_min_by_step_pu(self) -> np.ndarray:
        return np.broadcast_to(self.v_min_pu, (self.n_steps, self.v_min_pu.size)).copy()

    @property
    def v_max_by_step_pu(self) -> np.ndarray:
        return np.broadcast_to(self.v_max_pu, (self.n_steps, self.v_max_pu.size)).copy()

    def voltage_excess_pu(self) -> float:
        """The largest violation of the voltage limits at the limited nodes, pu."""
        v = self.v_pu[:, self.limited]
        low = float(np.max(self.v_min_pu[self.limited] - v, initial=0.0))
        high = float(np.max(v - self.v_max_pu[self.limited], initial=0.0))
        return max(low, high, 0.0)

    def summary(self) -> dict:
        """:meth:`HybridResult.summary` over the limited nodes, with the worst phase and the
        largest unbalance factor."""
        out = super().summary()
        v = np.where(self.limited[None, :], self.v_pu, np.nan)
        k_low = int(np.nanargmin(v.min(axis=0)))
        bus, phase = self.feeder.bus_phases[k_low]
        out.update(lowest_v_pu=float(np.nanmin(v)), highest_v_pu=float(np.nanmax(v)),
                   lowest_v_bus=str(bus), lowest_v_phase=int(phase),
                   three_phase=True, vuf_max=self.vuf_max, vuf_buses=list(self.vuf_buses),
                   largest_vuf=float(self.vuf.max(initial=0.0)),
                   largest_vuf_at_limited=float(self._limited_vuf().max(initial=0.0)))
        return out

    def _limited_vuf(self) -> np.ndarray:
        names = list(self.network.vuf_bus_names)
        cols = [names.index(bus) for bus in self.vuf_buses if bus in names]
        return self.vuf[:, cols]

    # ------------------------------------------------------------------------- tables
    @cached_property
    def buses(self) -> pd.DataFrame:
        """Per bus, phase and step: ``p_mw``, ``q_mvar`` (the node's wye-equivalent load),
        ``v_pu``, ``dlmp_per_mwh``, ``ensemble_p_mw``, ``v_min_pu``, ``v_max_pu`` (NaN where
        not limited)."""
        T, K = self.n_steps, self.feeder.n_nodes
        low = np.where(self.limited, self.v_min_pu, np.nan)
        high = np.where(self.limited, self.v_max_pu, np.nan)
        return pd.DataFrame({
            "p_mw": self.p_mw.ravel(), "q_mvar": self.q_mvar.ravel(),
            "v_pu": self.v_pu.ravel(), "dlmp_per_mwh": self.dlmp_per_mwh.ravel(),
            "ensemble_p_mw": self.network.ensemble_p_mw.ravel(),
            "v_min_pu": np.tile(low, T), "v_max_pu": np.tile(high, T),
        }, index=_index(self.feeder.name, [("bus", self.bus_indices),
                                           ("phase", self.phase_numbers)], K, T))

    @cached_property
    def branches(self) -> pd.DataFrame:
        """Per branch, conductor phase and step: the terminal-1 current ``i_a``, its rating
        ``i_max_a`` (``inf`` where none) and ``i_of_rating``."""
        T = self.n_steps
        phases = self.feeder.branch_phases
        names = np.array([name for name, _ in phases], dtype=object)
        numbers = np.array([phase for _, phase in phases], dtype=int)
        return pd.DataFrame({
            "i_a": self.branch_i_a.ravel(), "i_max_a": np.tile(self.i_max_a, T),
            "i_of_rating": self.branch_i_pu.ravel(),
        }, index=_index(self.feeder.name, [("branch", names), ("phase", numbers)], len(phases),
                        T))

    @cached_property
    def devices(self) -> pd.DataFrame:
        """:func:`hybrid.results.tables.device_table` with each ensemble's ``phase``."""
        table = device_table(self)
        phases = [getattr(d, "phase", "") for d in self.device_results]
        table.insert(3, "phase", np.tile(np.asarray(phases, dtype=object), self.n_steps))
        return table

    @cached_property
    def substation(self) -> pd.DataFrame:
        ensemble = np.sum([np.asarray(d.p_mw, float) for d in self.device_results], axis=0) \
            if self.device_results else np.zeros(self.n_steps)
        return substation_table(self, ensemble, self.feeder.source_bus)

    @cached_property
    def unbalance(self) -> pd.DataFrame:
        """Per three-phase bus and step: ``vuf`` (negative over positive sequence) and whether
        the limit holds there (``limited``)."""
        names = np.array(self.network.vuf_bus_names, dtype=object)
        limited = np.isin(names, np.array(self.vuf_buses, dtype=object))
        T = self.n_steps
        index = pd.MultiIndex.from_arrays(
            [np.full(T * names.size, self.feeder.name, dtype=object), np.tile(names, T),
             np.repeat(np.arange(1, T + 1), names.size)], names=["feeder", "bus", "step"])
        return pd.DataFrame({"vuf": self.vuf.ravel(), "limited": np.tile(limited, T)},
                            index=index)


def _index(feeder: str, levels: list, n: int, n_steps: int) -> pd.MultiIndex:
    """``(feeder, *levels, step)`` for every step and element, step-major."""
    arrays = [np.full(n_steps * n, feeder, dtype=object)]
    arrays += [np.tile(np.asarray(values), n_steps) for _, values in levels]
    arrays.append(np.repeat(np.arange(1, n_steps + 1), n))
    return pd.MultiIndex.from_arrays(arrays, names=["feeder", *[name for name, _ in levels],
                                                    "step"])
