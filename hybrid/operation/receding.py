"""The receding horizon: operate a day step by step from the measured state of a finite fleet.

``operate(problem, options)`` solves the day once (the open-loop plan), then for each run
simulates two copies of the same finite fleet (integer devices per ensemble, each following
the broadcast matrices on its own, :mod:`hybrid.devices`):

* **closed loop**: at each step ``k`` the remaining horizon ``k..T-1`` is re-solved from the
  measured distribution of the fleet (device counts / ``N``,
  :func:`hybrid.operation.horizon.remaining_problem`), warm-started from the previous
  solution's multipliers shifted by one step, and the first step's matrices are broadcast. A
  re-solve that fails (any status but optimal or acceptable) is recorded and the last good
  plan's matrices for that step are broadcast instead.
* **open loop**: the plan's matrices of step ``k`` are broadcast, whatever the fleet does.

The two loops share their random numbers: the initial placement of the devices and, at each
step ``k`` and ensemble ``i``, one generator (:func:`step_rng`) that draws every device's
next state, so their difference is the control's and not the luck's.

Forecasts are perfect here: the realised base load and prices are the problem's.

Fleet size: ensemble ``i`` of ``n_i`` (possibly fractional) devices is simulated by
``N_i = max(1, round(fleet_scale * n_i))`` devices, each standing for ``n_i / N_i`` of them,
so its realised draw is ``n_i * (counts / N_i) @ power``. ``fleet_scale = 1`` is the fleet
itself; a large ``fleet_scale`` approaches the mean field (the plan).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from hybrid.devices import simulate_devices
from hybrid.errors import InputError
from hybrid.operation.horizon import remaining_problem, shift_multipliers
from hybrid.operation.plan import Plan, solve_plan
from hybrid.options import HybridOptions
from hybrid.problem import KW_PER_MW, HybridProblem
from hybrid.solver.status import SolveStatus

StepProgress = Callable[[int, int, int, Plan], None]
"""``progress(run, step, n_steps, plan)`` after each re-solve."""


@dataclass
class LoopRun:
    """One loop (``"closed"`` or ``"open"``) of one run over ``T`` steps.

    Attributes
    ----------
    transitions:
        One ``(T, S_i, S_i)`` array per ensemble: the matrices broadcast at each step.
    counts:
        One ``(T+1, S_i)`` integer array per ensemble: devices per state at ``t = 0..T``.
    ensemble_p_mw:
        ``(T, C)`` realised draw of every ensemble during steps ``1..T``, MW.
    planned_ensemble_p_mw:
        ``(T, C)`` the draw the broadcast plan expected for that step, MW.
    statuses:
        ``T`` solver statuses of the re-solves (closed loop; the plan's for the open loop).
    seconds:
        ``(T,)`` wall-clock seconds of each re-solve (zeros for the open loop).
    fallback:
        ``(T,)`` booleans: the re-solve failed and the last good plan was broadcast.
    messages:
        The solver's words for each failed re-solve, by 0-based step.
    """

    name: str
    transitions: list[np.ndarray]
    counts: list[np.ndarray]
    ensemble_p_mw: np.ndarray
    planned_ensemble_p_mw: np.ndarray
    statuses: list[SolveStatus]
    seconds: np.ndarray
    fallback: np.ndarray
    messages: dict[int, str] = field(default_factory=dict)


@dataclass
class Operation:
    """What :func:`operate` did: the open-loop plan and, per run, both loops.

    ``fleet_sizes`` ``(C,)`` simulated devices per ensemble; ``runs`` a list of
    ``{"closed": LoopRun, "open": LoopRun}``; empty when the plan itself could not be solved
    (read ``plan.status``).
    """

    problem: HybridProblem
    plan: Plan
    method: str
    seed: int
    fleet_scale: float
    fleet_sizes: np.ndarray
    warm_start: bool
    runs: list[dict[str, LoopRun]] = field(default_factory=list)

    @property
    def failed_steps(self) -> list[tuple[int, int, str]]:
        """``(run, 0-based step, status)`` of every closed-loop re-solve that failed."""
        return [(r, int(k), run["closed"].statuses[k].value)
                for r, run in enumerate(self.runs)
                for k in np.flatnonzero(run["closed"].fallback)]


def fleet_sizes(problem: HybridProblem, fleet_scale: float) -> np.ndarray:
    """``(C,)`` simulated devices per ensemble, ``max(1, round(fleet_scale * n_devices))``."""
    if not (np.isfinite(fleet_scale) and fleet_scale > 0):
        raise InputError(f"fleet_scale: expected a positive number, got {fleet_scale}")
    return np.array([max(1, int(round(fleet_scale * item.n_devices)))
                     for item in problem.ensembles], dtype=int)


def operate(problem: HybridProblem, options: HybridOptions | None = None, *,
            method: str = "decomposed", runs: int = 1, seed: int = 0,
            fleet_scale: float = 1.0, warm_start: bool = True,
            progress: StepProgress | None = None) -> Operation:
    """Operate ``problem``'s day ``runs`` times in closed and open loop (module docstring).

    ``method``: the solver of the plan and of every re-solve (``"decomposed"`` or ``"nlp"``);
    ``warm_start``: pass the shifted multipliers of the previous re-solve (decomposed only).
    """
    options = HybridOptions() if options is None else options
    if isinstance(runs, bool) or int(runs) != runs or runs < 1:
        raise InputError(f"runs: expected a positive integer, got {runs!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise InputError(f"seed: expected a non-negative integer, got {seed!r}")
    remaining_problem(problem, 0)  # rejects what cannot be operated before solving anything
    sizes = fleet_sizes(problem, fleet_scale)
    plan = solve_plan(problem, options, method)
    operation = Operation(problem, plan, method, int(seed), float(fleet_scale), sizes,
                          warm_start)
    if not plan.solved:
        return operation
    for run in range(int(runs)):
        initial = _initial_states(problem, sizes, int(seed), run)
        operation.runs.append({
            "closed": _closed_loop(problem, options, method, plan, initial, sizes, int(seed),
                                   run, warm_start, progress),
            "open": _open_loop(problem, plan, initial, sizes, int(seed), run),
        })
    return operation


def step_rng(seed: int, run: int, step: int, ensemble: int) -> np.random.Generator:
    """The generator of ensemble ``ensemble``'s draws at 0-based ``step`` of ``run`` (``step =
    -1``: the initial placement), the same in both loops: ``SeedSequence(seed, spawn_key=(run,
    step + 1, ensemble))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, step + 1,
                                                                          ensemble)))


def _initial_states(problem: HybridProblem, sizes: np.ndarray, seed: int, run: int
                    ) -> list[np.ndarray]:
    """Each ensemble's devices placed by counts ``round(N rho0)`` in random order."""
    states = []
    for i, (item, n) in enumerate(zip(problem.ensembles, sizes, strict=True)):
        natural = item.ensemble.transitions(problem.n_steps)[:1]
        rng = step_rng(seed, run, -1, i)
        states.append(simulate_devices(natural, item.ensemble.initial, int(n),
                                       seed=rng).states[0].astype(np.intp))
    return states


def _step(problem: HybridProblem, states: list[np.ndarray], matrices: list[np.ndarray],
          seed: int, run: int, step: int) -> list[np.ndarray]:
    """Every device's next state under the broadcast ``matrices`` (one per ensemble)."""
    moved = []
    for i, (current, matrix) in enumerate(zip(states, matrices, strict=True)):
        rng = step_rng(seed, run, step, i)
        moved.append(simulate_devices(matrix[None], current, seed=rng).states[1]
                     .astype(np.intp))
    return moved


def _distributions(problem: HybridProblem, states: list[np.ndarray]) -> list[np.ndarray]:
    return [np.bincount(s, minlength=item.ensemble.n_states) / s.size
            for item, s in zip(problem.ensembles, states, strict=True)]


def _draw_mw(problem: HybridProblem, rho: list[np.ndarray]) -> np.ndarray:
    """``(C,)`` draw of every ensemble at distributions ``rho``, MW."""
    return np.array([item.n_devices * float(item.ensemble.power @ r) / KW_PER_MW
                     for item, r in zip(problem.ensembles, rho, strict=True)])


class _Recorder:
    """The arrays of one loop, filled step by step."""

    def __init__(self, name: str, problem: HybridProblem, initial: list[np.ndarray]):
        T = problem.n_steps
        self.problem = problem
        self.name = name
        self.transitions = [np.empty((T, e.ensemble.n_states, e.ensemble.n_states))
                            for e in problem.ensembles]
        self.counts = [np.empty((T + 1, e.ensemble.n_states), dtype=np.int64)
                       for e in problem.ensembles]
        for c, s, e in zip(self.counts, initial, problem.ensembles, strict=True):
            c[0] = np.bincount(s, minlength=e.ensemble.n_states)
        C = len(problem.ensembles)
        self.p_mw = np.empty((T, C))
        self.planned = np.empty((T, C))
        self.statuses: list[SolveStatus] = []
        self.seconds = np.zeros(T)
        self.fallback = np.zeros(T, dtype=bool)
        self.messages: dict[int, str] = {}

    def record(self, k: int, matrices: list[np.ndarray], planned_mw: np.ndarray,
               states: list[np.ndarray]) -> None:
        for i, (matrix, s) in enumerate(zip(matrices, states, strict=True)):
            self.transitions[i][k] = matrix
            self.counts[i][k + 1] = np.bincount(s, minlength=matrix.shape[0])
        self.planned[k] = planned_mw
        self.p_mw[k] = _draw_mw(self.problem, _distributions(self.problem, states))

    def done(self) -> LoopRun:
        return LoopRun(self.name, self.transitions, self.counts, self.p_mw, self.planned,
                       self.statuses, self.seconds, self.fallback, self.messages)


def _open_loop(problem: HybridProblem, plan: Plan, initial: list[np.ndarray],
               sizes: np.ndarray, seed: int, run: int) -> LoopRun:
    loop = _Recorder("open", problem, initial)
    states = initial
    for k in range(problem.n_steps):
        matrices = [t[k] for t in plan.transitions]
        states = _step(problem, states, matrices, seed, run, k)
        loop.record(k, matrices, plan.ensemble_p_mw[k], states)
        loop.statuses.append(plan.status)
    return loop.done()


def _closed_loop(problem: HybridProblem, options: HybridOptions, method: str, plan: Plan,
                 initial: list[np.ndarray], sizes: np.ndarray, seed: int, run: int,
                 warm_start: bool, progress: StepProgress | None) -> LoopRun:
    loop = _Recorder("closed", problem, initial)
    states = initial
    good, good_first = plan, 0  # the last plan that solved, and the step it starts at
    previous, previous_first, previous_requested = plan, 0, problem.requested_steps
    for k in range(problem.n_steps):
        remaining = remaining_problem(problem, k, _distributions(problem, states))
        start = None
        if warm_start and previous.multipliers:
            start = shift_multipliers(previous.multipliers, previous_requested,
                                      k - previous_first)
        current = solve_plan(remaining, options, method, start)
        loop.statuses.append(current.status)
        loop.seconds[k] = current.seconds
        if current.solved:
            good, good_first = current, k
            previous, previous_first = current, k
            previous_requested = remaining.requested_steps
        else:
            loop.fallback[k] = True
            loop.messages[k] = current.message
        matrices = [t[k - good_first] for t in good.transitions]
        states = _step(problem, states, matrices, seed, run, k)
        loop.record(k, matrices, good.ensemble_p_mw[k - good_first], states)
        if progress is not None:
            progress(run, k, problem.n_steps, current)
    return loop.done()
