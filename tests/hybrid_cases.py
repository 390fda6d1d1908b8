"""Small hybrid problems with known answers, shared by the NLP tests (a catalogue, cvxpy style)."""

from __future__ import annotations

import numpy as np

from hybrid.ensemble import Ensemble
from hybrid.problem import BusEnsemble, HybridProblem
from hybrid.problem.three_phase import PhaseEnsemble, ThreePhaseProblem
from networks.feeder import Feeder


def chain_feeder(parent, r_pu, x_pu, p_load_mw, q_load_mvar=None, name="handmade",
                 base_mva=1.0) -> Feeder:
    """A line-only feeder in feeder order from parent positions and per-unit impedances."""
    parent = np.asarray(parent, dtype=int)
    n = parent.size
    r_pu = np.broadcast_to(np.asarray(r_pu, float), (n - 1,)).copy()
    x_pu = np.broadcast_to(np.asarray(x_pu, float), (n - 1,)).copy()
    p_load = np.asarray(p_load_mw, float)
    q_load = 0.4 * p_load if q_load_mvar is None else np.asarray(q_load_mvar, float)
    return Feeder(
        name=name, base_mva=base_mva, buses=np.arange(n), bus_names=tuple(str(i) for i in range(n)),
        vn_kv=np.full(n, 12.66), v_root_pu=1.0, parent=parent, r_pu=r_pu, x_pu=x_pu,
        tap=np.ones(n - 1), i_max_pu=np.full(n - 1, np.inf), g_pu=np.zeros(n), b_pu=np.zeros(n),
        p_load_mw=p_load, q_load_mvar=q_load,
        branch_elements=tuple(("line", i) for i in range(n - 1)), merged={i: i for i in range(n)},
    )


def cycle_chain(n_states: int = 4, stay: float = 0.6, power_kw: float = 3.0) -> Ensemble:
    """A cyclic chain: each state stays or advances one step; the first half draws power."""
    pbar = np.zeros((n_states, n_states))
    for b in range(n_states):
        pbar[b, b] = stay
        pbar[(b + 1) % n_states, b] = 1.0 - stay
    power = np.where(np.arange(n_states) < n_states // 2, power_kw, 0.0)
    return Ensemble(pbar, power)


def price_curve(n_steps: int) -> np.ndarray:
    return 50.0 + 30.0 * np.sin(2 * np.pi * np.arange(n_steps) / max(n_steps, 1))


def small_problem(feeder: Feeder, n_steps: int = 8, n_devices: float = 100.0, **kwargs
                  ) -> HybridProblem:
    """One cycle-chain ensemble at every non-root bus, base load 60 % of nominal."""
    chain = cycle_chain()
    ensembles = [BusEnsemble(f"e{j}", int(feeder.buses[j]), chain, n_devices)
                 for j in range(1, feeder.n_buses)]
    base_p = np.tile(0.6 * feeder.p_load_mw, (n_steps, 1))
    base_q = np.tile(0.6 * feeder.q_load_mvar, (n_steps, 1))
    return HybridProblem(feeder, ensembles, 15.0, price_curve(n_steps), base_p, base_q,
                         **kwargs)


def window_of(problem: HybridProblem, first: int, last: int, **changes) -> HybridProblem:
    """Steps ``first..last`` (1-based, inclusive) of a price-mode ``problem`` as a problem of
    their own (its clock starting at ``first``), with any field replaced by ``changes``."""
    steps = slice(first - 1, last)
    fields = dict(
        feeder=problem.feeder, ensembles=problem.ensembles, step_minutes=problem.step_minutes,
        price_per_mwh=problem.price_per_mwh[steps], base_p_mw=problem.base_p_mw[steps],
        base_q_mvar=problem.base_q_mvar[steps], v_min_pu=problem.v_min_pu,
        v_max_pu=problem.v_max_pu, current_limits=problem.current_limits, name=problem.name,
        start_hour=(problem.start_hour + (first - 1) * problem.step_hours) % 24.0,
    )
    fields.update(changes)
    return HybridProblem(**fields)


def ieee33_evening(v_min_pu: float = 0.92, first: int = 69, last: int = 80, **changes
                   ) -> HybridProblem:
    """The standard ieee33 day (96 quarter hours) from step ``first`` to ``last``: by default
    17:00-20:00, where 0.92 pu binds at the far ends of the feeder at the evening peak."""
    from hybrid.instances import standard_problem
    from networks.load import load

    day = standard_problem(load("ieee33"), n_steps=96, v_min_pu=v_min_pu)
    return window_of(day, first, last, **changes)


def three_phase_problem(feeder, placements, n_steps: int = 4, n_devices: float = 50.0,
                        base_scale: float = 0.6, **kwargs):
    """A :class:`hybrid.problem.three_phase.ThreePhaseProblem` on a three-phase ``feeder``: one
    cycle-chain ensemble per ``(bus, phase)`` of ``placements``, the feeder's own loads at
    ``base_scale`` of nominal at every step."""
    chain = cycle_chain()
    ensembles = [PhaseEnsemble(f"e{i}_{bus}_{phase}", bus, chain, n_devices, phase=phase)
                 for i, (bus, phase) in enumerate(placements)]
    base_p = np.tile(base_scale * feeder.loads.p_mw, (n_steps, 1))
    base_q = np.tile(base_scale * feeder.loads.q_mvar, (n_steps, 1))
    return ThreePhaseProblem(feeder, ensembles, 15.0, price_curve(n_steps), base_p, base_q,
                             **kwargs)
