"""A result's element tables, built once: buses, branches, devices, the substation, states.

pandapower's ``res_*`` tables are the model: one row per element and step, units in the column
names. Every table is indexed by ``feeder`` (the feeder's name), the element (``bus``: its
pandapower bus index; ``branch``: the child bus that names it; ``device``: the device's name)
and ``step`` (1-based; the states table starts at step 0, the initial distribution). Rows run
step by step, elements in the feeder's order within a step, as the CSV files of a results
folder do (docs/outputs.md). :class:`~hybrid.results.HybridResult` caches them as
``result.buses``, ``result.branches``, ``result.devices``, ``result.substation`` and
``result.states``; a network's result stacks its feeders' tables.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from hybrid.problem import sum_by_bus

if TYPE_CHECKING:
    from hybrid.results.feeder import HybridResult

BUS_COLUMNS = ("p_mw", "q_mvar", "v_pu", "dlmp_per_mwh", "base_p_mw", "ensemble_p_mw")
BRANCH_COLUMNS = ("from_bus", "p_mw", "q_mvar", "i_pu", "losses_mw")
DEVICE_COLUMNS = ("kind", "group", "bus", "n_devices", "power_kw", "p_mw", "q_mvar")
SUBSTATION_COLUMNS = ("start_hour", "price_per_mwh", "request_mw", "p_head_mw", "load_p_mw",
                      "ensemble_p_mw", "losses_mw")
STATE_COLUMNS = ("bus", "probability")


def _index(feeder: str, element: str, elements: np.ndarray, n_steps: int,
           first_step: int = 1) -> pd.MultiIndex:
    """``(feeder, element, step)`` for every step of ``first_step..`` and element, step-major."""
    steps = np.arange(first_step, first_step + n_steps)
    return pd.MultiIndex.from_arrays(
        [np.full(n_steps * len(elements), feeder, dtype=object),
         np.tile(np.asarray(elements), n_steps), np.repeat(steps, len(elements))],
        names=["feeder", element, "step"])


def bus_labels(buses) -> np.ndarray:
    """Bus labels as a column: pandapower indices as ints, a three-phase feeder's bus names as
    they are."""
    if all(isinstance(bus, (int, np.integer)) for bus in buses):
        return np.array([int(bus) for bus in buses], dtype=int)
    return np.array([str(bus) for bus in buses], dtype=object)


def device_p_by_bus(result: HybridResult) -> np.ndarray:
    """``(T, n)`` MW drawn by all devices (ensembles and other kinds) at each bus."""
    devices = result.device_results
    values = (np.stack([np.asarray(d.p_mw, float) for d in devices], axis=1) if devices
              else np.zeros((result.n_steps, 0)))
    positions = [result.feeder.position(d.bus) for d in devices]
    return sum_by_bus(values, positions, result.feeder.n_buses)


def bus_table(result: HybridResult) -> pd.DataFrame:
    """Per bus and step: nodal load ``p_mw``, ``q_mvar`` (consumption positive), ``v_pu``,
    ``dlmp_per_mwh``, and its parts ``base_p_mw`` (uncontrollable) and ``ensemble_p_mw`` (the
    devices at the bus), so that ``p_mw = base_p_mw + ensemble_p_mw``."""
    T = result.n_steps
    ensemble = device_p_by_bus(result).ravel()
    return pd.DataFrame({
        "p_mw": result.p_mw.ravel(), "q_mvar": result.q_mvar.ravel(),
        "v_pu": result.v_pu.ravel(), "dlmp_per_mwh": result.dlmp_per_mwh.ravel(),
        "base_p_mw": result.p_mw.ravel() - ensemble, "ensemble_p_mw": ensemble,
    }, index=_index(result.feeder.name, "bus", result.bus_indices, T))


def branch_table(result: HybridResult) -> pd.DataFrame:
    """Per branch (named by its child bus) and step: ``from_bus``, the flow ``p_mw``,
    ``q_mvar`` entering it at the parent end, the series current ``i_pu`` (child-side base)
    and the series losses ``losses_mw``."""
    T = result.n_steps
    buses = result.bus_indices
    parents = buses[np.asarray(result.feeder.parent)[1:]]
    return pd.DataFrame({
        "from_bus": np.tile(parents, T), "p_mw": result.branch_p_mw.ravel(),
        "q_mvar": result.branch_q_mvar.ravel(), "i_pu": result.branch_i_pu.ravel(),
        "losses_mw": result.branch_losses_mw.ravel(),
    }, index=_index(result.feeder.name, "branch", buses[1:], T))


def device_table(result: HybridResult) -> pd.DataFrame:
    """Per device block and step: ``kind`` (``"markov"`` for an ensemble), ``group``, ``bus``,
    ``n_devices``, the expected ``power_kw`` per device (ensembles; NaN for other kinds) and
    ``p_mw``, ``q_mvar`` of the whole block."""
    T = result.n_steps
    devices = result.device_results
    names = np.array([d.name for d in devices], dtype=object)

    def column(values) -> np.ndarray:  # (k, T) per-device values, step-major
        return np.asarray(values, float).reshape(len(devices), T).T.ravel() if devices \
            else np.zeros(0)

    def repeated(values) -> np.ndarray:
        return np.tile(np.asarray(values, dtype=object), T)

    return pd.DataFrame({
        "kind": repeated([getattr(d, "kind", type(d).__name__) for d in devices]),
        "group": repeated([getattr(d, "group", "") or d.name for d in devices]),
        "bus": np.tile(bus_labels([d.bus for d in devices]), T),
        "n_devices": np.tile(np.array([float(getattr(d, "n_devices", np.nan))
                                       for d in devices]), T),
        "power_kw": column([getattr(d, "power_kw", np.full(T, np.nan)) for d in devices]),
        "p_mw": column([d.p_mw for d in devices]),
        "q_mvar": column([d.q_mvar for d in devices]),
    }, index=_index(result.feeder.name, "device", names, T))


def substation_table(result: HybridResult, ensemble_p_mw: np.ndarray | None = None,
                     root=None) -> pd.DataFrame:
    """Per step (the element is the feeder's root bus): clock ``start_hour``, the price, the
    request (NaN where free or in price mode), the import ``p_head_mw``, the total nodal load,
    the devices' share of it (``ensemble_p_mw`` ``(T,)``, default summed by bus), and the
    losses (import minus load). ``root``: the root's label (default its bus index)."""
    T = result.n_steps
    if ensemble_p_mw is None:
        ensemble_p_mw = device_p_by_bus(result).sum(axis=1)
    root = result.bus_indices[:1] if root is None else np.asarray([root], dtype=object)
    load = result.p_mw.sum(axis=1)
    request = (np.asarray(result.request_mw, float) if result.mode == "demand_response"
               else np.full(T, np.nan))
    p_head = np.asarray(result.p_head_mw, float)
    return pd.DataFrame({
        "start_hour": (result.start_hour + np.arange(T) * result.step_minutes / 60.0) % 24.0,
        "price_per_mwh": np.asarray(result.price_per_mwh, float), "request_mw": request,
        "p_head_mw": p_head, "load_p_mw": load,
        "ensemble_p_mw": ensemble_p_mw, "losses_mw": p_head - load,
    }, index=_index(result.feeder.name, "bus", root, T))


def state_table(result: HybridResult) -> pd.DataFrame:
    """Per ensemble, state and step ``0..T``: the share of its devices in the state
    (``probability``, ``rho[k, a]``) and the ensemble's ``bus``. Indexed by ``feeder``,
    ``ensemble``, ``state``, ``step`` (ensemble by ensemble in the result's order, step-major
    within one).

    One index for all ensembles, built from its levels and codes: a 1,000-bus day has about
    800,000 rows, and one ``MultiIndex.from_arrays`` per ensemble took 10 s of it."""
    ensembles = list(result.ensembles)
    names = ["feeder", "ensemble", "state", "step"]
    if not ensembles:
        empty = pd.MultiIndex.from_arrays([[], [], [], []], names=names)
        return pd.DataFrame({"bus": pd.Series(dtype=int),
                             "probability": pd.Series(dtype=float)}, index=empty)
    shapes = [e.rho.shape for e in ensembles]
    sizes = np.array([steps * n_states for steps, n_states in shapes])
    n_states_max = max(n_states for _, n_states in shapes)
    steps_max = max(steps for steps, _ in shapes)
    labels = pd.unique(np.array([e.name for e in ensembles], dtype=object))
    ensemble_code = pd.Index(labels).get_indexer([e.name for e in ensembles])
    index = pd.MultiIndex(
        levels=[[result.feeder.name], labels, np.arange(n_states_max), np.arange(steps_max)],
        codes=[np.zeros(sizes.sum(), dtype=np.intp), np.repeat(ensemble_code, sizes),
               np.concatenate([np.tile(np.arange(n_states), steps) for steps, n_states in shapes]),
               np.concatenate([np.repeat(np.arange(steps), n_states)
                               for steps, n_states in shapes])],
        names=names, verify_integrity=False)
    return pd.DataFrame({"bus": np.repeat(bus_labels([e.bus for e in ensembles]), sizes),
                         "probability": np.concatenate([e.rho.ravel() for e in ensembles])},
                        index=index)
