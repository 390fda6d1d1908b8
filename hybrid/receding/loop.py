"""The receding horizon: operate a day step by step from the measured state of a finite fleet.

``operate(problem, options)`` solves the day once (the open-loop plan), then for each run
simulates two copies of the same finite fleet (integer devices per ensemble, each following
the broadcast matrices on its own: :func:`hybrid.operation.fleet.step_fleet`):

* **closed loop**: at each step ``k`` the remaining horizon ``k..T-1`` is re-solved from the
  measured distribution of the fleet (device counts / ``N``,
  :func:`hybrid.receding.horizon.remaining_problem`) and the updated forecasts, warm-started
  from the previous solution's multipliers shifted onto the new horizon, and the first step's
  matrices are broadcast. A re-solve that fails (any status but optimal or acceptable) is
  recorded and the last good plan's matrices for that step are broadcast instead.
* **open loop**: the plan's matrices of step ``k`` are broadcast, whatever the fleet does.

The two loops share their random numbers: at each step ``k`` and ensemble ``i`` one generator
(:func:`step_rng`) draws every device's next state, and one per run draws the forecast errors,
so their difference is the control's and not the luck's.

Forecasts: without a model (``forecast=None``) they are perfect: the realised base load and
price are the problem's. With a :class:`hybrid.forecast.ForecastError` the realised
values are the problem's times ``1 + e`` (its Gaussian AR(1) errors, drawn once per run), and
the forecast at step ``k`` for step ``k + h`` is the conditional mean under that model given
the error observed during step ``k - 1``: the problem's value times ``1 + a^(h+1) e[k-1]``
(``a`` the model's autocorrelation; each bus's error is AR(1) with that coefficient whatever the
bus correlation). The open loop keeps the day-ahead forecast (the problem's values).

Fleet size: ensemble ``i`` of ``n_i`` (possibly fractional) devices is simulated by
``N_i = max(1, round(fleet_scale * n_i))`` devices, each standing for ``n_i / N_i`` of them
(:func:`hybrid.operation.fleet.device_weight`'s convention), so its realised draw is
``n_i * (counts / N_i) @ power``. The initial counts are multinomial ``(N_i, rho0)``, drawn
once per run and shared by both loops (:func:`initial_rng`): every device starts in a state
drawn from ``rho0``, as in :mod:`hybrid.operation.simulate`, so that its state during step ``k``
of the open loop is distributed as ``rho[k]`` exactly, the law that the risk limit
(:mod:`hybrid.operation.risk`) tightens the voltages for; the closed loop measures the drawn
counts before its first broadcast. ``fleet_scale = 1`` is the fleet itself; a large
``fleet_scale`` approaches the mean field (the plan).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from hybrid.errors import InputError
from hybrid.forecast import ForecastError
from hybrid.operation.fleet import step_fleet
from hybrid.options import HybridOptions
from hybrid.problem import KW_PER_MW, HybridProblem
from hybrid.problem.three_phase import ThreePhaseProblem
from hybrid.receding.horizon import remaining_problem, shift_multipliers
from hybrid.receding.plan import Plan, solve_plan
from hybrid.status import SolveStatus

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
    planned_base_p_mw, planned_base_q_mvar:
        ``(T, n)`` the base load that plan expected for that step (its forecast); on a
        three-phase feeder ``(T, m)`` per load entry.
    planned_price_per_mwh:
        ``(T,)`` the price that plan expected for that step.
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
    planned_base_p_mw: np.ndarray
    planned_base_q_mvar: np.ndarray
    planned_price_per_mwh: np.ndarray
    statuses: list[SolveStatus]
    seconds: np.ndarray
    fallback: np.ndarray
    messages: dict[int, str] = field(default_factory=dict)


@dataclass
class Operation:
    """What :func:`operate` did: the open-loop plan and, per run, both loops.

    ``fleet_sizes`` ``(C,)`` simulated devices per ensemble; ``runs`` a list of
    ``{"closed": LoopRun, "open": LoopRun}``; ``realised`` per run the problem with the
    realised base load and price (the problem itself under perfect forecasts). Both empty when
    the plan itself could not be solved (read ``plan.status``).
    """

    problem: HybridProblem
    plan: Plan
    method: str
    seed: int
    fleet_scale: float
    fleet_sizes: np.ndarray
    warm_start: bool
    forecast: ForecastError | None = None
    runs: list[dict[str, LoopRun]] = field(default_factory=list)
    realised: list[HybridProblem] = field(default_factory=list)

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
    return np.array([max(1, int(np.floor(fleet_scale * item.n_devices + 0.5)))
                     for item in problem.ensembles], dtype=int)


def step_rng(seed: int, run: int, step: int, ensemble: int) -> np.random.Generator:
    """The generator of ensemble ``ensemble``'s draws at 0-based ``step`` of ``run``, the same
    in both loops: ``SeedSequence(seed, spawn_key=(run, 1, step, ensemble))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, 1, step,
                                                                          ensemble)))


def initial_rng(seed: int, run: int) -> np.random.Generator:
    """The generator of ``run``'s initial fleet: ``SeedSequence(seed, spawn_key=(run, 2))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, 2)))


def forecast_rng(seed: int, run: int) -> np.random.Generator:
    """The generator of ``run``'s forecast errors: ``SeedSequence(seed, spawn_key=(run, 0))``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(run, 0)))


@dataclass(frozen=True)
class OperationSettings:
    """How :func:`operate` runs the day (``runs`` and ``seed`` checked on construction).

    ``method``: the solver of the plan and of every re-solve (``"decomposed"`` or ``"nlp"``);
    ``runs``: how many runs (a positive integer); ``seed``: the non-negative seed of every
    draw; ``fleet_scale``: simulated devices per device (module docstring); ``warm_start``:
    pass the shifted multipliers of the previous re-solve (decomposed only); ``forecast``: the
    forecast-error model (``None``: the problem's own, ``problem.forecast``; perfect forecasts
    when that is ``None`` too).
    """

    method: str = "decomposed"
    runs: int = 1
    seed: int = 0
    fleet_scale: float = 1.0
    warm_start: bool = True
    forecast: ForecastError | None = None

    def __post_init__(self):
        runs, seed = self.runs, self.seed
        if isinstance(runs, bool) or int(runs) != runs or runs < 1:
            raise InputError(f"runs: expected a positive integer, got {runs!r}")
        if isinstance(seed, bool) or int(seed) != seed or seed < 0:
            raise InputError(f"seed: expected a non-negative integer, got {seed!r}")


@dataclass(frozen=True)
class _RunStart:
    """What one run starts from: its index ``run``, the ``initial`` devices per state (one
    ``(S_i,)`` integer array per ensemble) and its forecast ``errors`` (``(T, n)`` relative
    base-load errors, ``(T,)`` price errors)."""

    run: int
    initial: list[np.ndarray]
    errors: tuple[np.ndarray, np.ndarray]


def operate(problem: HybridProblem, options: HybridOptions | None = None, *,
            progress: StepProgress | None = None, **settings) -> Operation:
    """Operate ``problem``'s day ``runs`` times in closed and open loop (module docstring).

    ``settings``: any field of :class:`OperationSettings` (``method``, ``runs``, ``seed``,
    ``fleet_scale``, ``warm_start``, ``forecast``); ``progress`` is called after each
    re-solve (:data:`StepProgress`).
    """
    options = HybridOptions() if options is None else options
    settings = OperationSettings(**settings)
    forecast = problem.forecast if settings.forecast is None else settings.forecast
    if forecast is not None and isinstance(problem, ThreePhaseProblem):
        raise InputError("forecast: a three-phase problem is operated with perfect forecasts "
                         "(--load-error and --price-error 0); it has no forecast-error model")
    remaining_problem(problem, 0)  # rejects what cannot be operated before solving anything
    sizes = fleet_sizes(problem, settings.fleet_scale)
    plan = solve_plan(problem, options, settings.method)
    operation = Operation(problem, plan, settings.method, int(settings.seed),
                          float(settings.fleet_scale), sizes, settings.warm_start, forecast)
    if not plan.solved:
        return operation
    settings = replace(settings, seed=int(settings.seed), forecast=forecast)
    for run in range(int(settings.runs)):
        _operate_run(operation, options, settings, run, progress)
    return operation


def _operate_run(operation: Operation, options: HybridOptions, settings: OperationSettings,
                 run: int, progress: StepProgress | None) -> None:
    """Run ``run`` of both loops from one multinomial draw of the initial counts; appends to
    ``operation``'s ``realised`` and ``runs``."""
    problem = operation.problem
    errors = _forecast_errors(problem, settings.forecast, settings.seed, run)
    rng = initial_rng(settings.seed, run)
    initial = [rng.multinomial(int(n), item.ensemble.initial / item.ensemble.initial.sum())
               for item, n in zip(problem.ensembles, operation.fleet_sizes, strict=True)]
    operation.realised.append(_realised(problem, errors))
    operation.runs.append({
        "closed": _closed_loop(problem, options, operation.plan, settings,
                               _RunStart(run, initial, errors), progress),
        "open": _open_loop(problem, operation.plan, initial, settings.seed, run),
    })


def _forecast_errors(problem: HybridProblem, forecast: ForecastError | None, seed: int,
                     run: int) -> tuple[np.ndarray, np.ndarray]:
    """``(T, n)`` relative base-load errors and ``(T,)`` price errors of ``run``."""
    T, n = problem.n_steps, problem.feeder.n_buses
    if forecast is None:
        return np.zeros((T, n)), np.zeros(T)
    rng = forecast_rng(seed, run)
    return (forecast.base_load_errors(rng, 1, T, n)[0], forecast.price_errors(rng, 1, T)[0])


def _realised(problem: HybridProblem, errors: tuple[np.ndarray, np.ndarray]) -> HybridProblem:
    load, price = errors
    if not (load.any() or price.any()):
        return problem
    return replace(problem, base_p_mw=problem.base_p_mw * (1 + load),
                   base_q_mvar=problem.base_q_mvar * (1 + load),
                   price_per_mwh=problem.price_per_mwh * (1 + price))


def forecast_at(problem: HybridProblem, errors: tuple[np.ndarray, np.ndarray],
                forecast: ForecastError | None, step: int) -> HybridProblem:
    """The day as forecast at 0-based ``step``: steps ``step..T-1`` of the base load and price
    scaled by ``1 + a^(h+1) e[step-1]`` (module docstring); the problem itself at step 0 or
    without a model. Steps before ``step`` keep the day-ahead values (they are past)."""
    if forecast is None or step == 0:
        return problem
    load, price = errors
    decay = np.ones(problem.n_steps)
    decay[step:] = forecast.autocorrelation ** np.arange(1, problem.n_steps - step + 1)
    decay[:step] = 0.0
    return replace(problem,
                   base_p_mw=problem.base_p_mw * (1 + decay[:, None] * load[step - 1]),
                   base_q_mvar=problem.base_q_mvar * (1 + decay[:, None] * load[step - 1]),
                   price_per_mwh=problem.price_per_mwh * (1 + decay * price[step - 1]))


def _step(counts: list[np.ndarray], matrices: list[np.ndarray], seed: int, run: int,
          step: int) -> list[np.ndarray]:
    """Every ensemble's devices per state after the broadcast ``matrices``."""
    return [step_fleet(c, matrix, seed=step_rng(seed, run, step, i))
            for i, (c, matrix) in enumerate(zip(counts, matrices, strict=True))]


def _distributions(counts: list[np.ndarray]) -> list[np.ndarray]:
    return [c / c.sum() for c in counts]


def _draw_mw(problem: HybridProblem, rho: list[np.ndarray]) -> np.ndarray:
    """``(C,)`` draw of every ensemble at distributions ``rho``, MW."""
    return np.array([item.n_devices * float(item.ensemble.power @ r) / KW_PER_MW
                     for item, r in zip(problem.ensembles, rho, strict=True)])


class _Recorder:
    """The arrays of one loop, filled step by step."""

    def __init__(self, name: str, problem: HybridProblem, initial: list[np.ndarray]):
        T, n = problem.base_p_mw.shape  # buses, or a three-phase feeder's load entries
        self.problem = problem
        self.name = name
        self.transitions = [np.empty((T, e.ensemble.n_states, e.ensemble.n_states))
                            for e in problem.ensembles]
        self.counts = [np.empty((T + 1, e.ensemble.n_states), dtype=np.int64)
                       for e in problem.ensembles]
        for c, start in zip(self.counts, initial, strict=True):
            c[0] = start
        C = len(problem.ensembles)
        self.p_mw = np.empty((T, C))
        self.planned = np.empty((T, C))
        self.base_p = np.empty((T, n))
        self.base_q = np.empty((T, n))
        self.price = np.empty(T)
        self.statuses: list[SolveStatus] = []
        self.seconds = np.zeros(T)
        self.fallback = np.zeros(T, dtype=bool)
        self.messages: dict[int, str] = {}

    def record(self, k: int, matrices: list[np.ndarray], planned_mw: np.ndarray,
               counts: list[np.ndarray], expected: HybridProblem) -> None:
        for i, (matrix, c) in enumerate(zip(matrices, counts, strict=True)):
            self.transitions[i][k] = matrix
            self.counts[i][k + 1] = c
        self.planned[k] = planned_mw
        self.p_mw[k] = _draw_mw(self.problem, _distributions(counts))
        self.base_p[k] = expected.base_p_mw[k]
        self.base_q[k] = expected.base_q_mvar[k]
        self.price[k] = expected.price_per_mwh[k]

    def done(self) -> LoopRun:
        return LoopRun(self.name, self.transitions, self.counts, self.p_mw, self.planned,
                       self.base_p, self.base_q, self.price, self.statuses, self.seconds,
                       self.fallback, self.messages)


def _open_loop(problem: HybridProblem, plan: Plan, initial: list[np.ndarray], seed: int,
               run: int) -> LoopRun:
    loop = _Recorder("open", problem, initial)
    counts = initial
    for k in range(problem.n_steps):
        matrices = [t[k] for t in plan.transitions]
        counts = _step(counts, matrices, seed, run, k)
        loop.record(k, matrices, plan.ensemble_p_mw[k], counts, problem)
        loop.statuses.append(plan.status)
    return loop.done()


def _resolve(problem: HybridProblem, options: HybridOptions, method: str,
             start: dict | None) -> Plan:
    """One re-solve; a solver that raises (anything but bad input) is a failed plan, so that
    the run goes on with the last good one."""
    started = time.perf_counter()
    try:
        return solve_plan(problem, options, method, start)
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - a failed re-solve must not lose the run
        return Plan([], np.zeros((problem.n_steps, 0)), SolveStatus.SOLVER_ERROR,
                    time.perf_counter() - started, message=f"{type(exc).__name__}: {exc}")


@dataclass(frozen=True)
class _LastGood:
    """The state of the closed loop: the last plan that solved (``plan``), the 0-based step
    it was made at (``first``), the forecast day it was made for (``day``) and the requested
    steps of its horizon (``requested``, for shifting its multipliers)."""

    plan: Plan
    first: int
    day: HybridProblem
    requested: np.ndarray


def _closed_loop(problem: HybridProblem, options: HybridOptions, plan: Plan,
                 settings: OperationSettings, start: _RunStart,
                 progress: StepProgress | None) -> LoopRun:
    """One run's closed loop: at each step the remaining horizon re-solved from the measured
    fleet (:func:`_closed_step`), the last good plan's matrices broadcast."""
    loop = _Recorder("closed", problem, start.initial)
    counts = start.initial
    good = _LastGood(plan, 0, problem, problem.requested_steps)
    for k in range(problem.n_steps):
        current, good = _closed_step(problem, options, settings, start, counts, good, k)
        loop.statuses.append(current.status)
        loop.seconds[k] = current.seconds
        if not current.solved:
            loop.fallback[k] = True
            loop.messages[k] = current.message
        matrices = [t[k - good.first] for t in good.plan.transitions]
        counts = _step(counts, matrices, settings.seed, start.run, k)
        loop.record(k, matrices, good.plan.ensemble_p_mw[k - good.first], counts, good.day)
        if progress is not None:
            progress(start.run, k, problem.n_steps, current)
    return loop.done()


def _closed_step(problem: HybridProblem, options: HybridOptions, settings: OperationSettings,
                 start: _RunStart, counts: list[np.ndarray], good: _LastGood, k: int
                 ) -> tuple[Plan, _LastGood]:
    """The re-solve at 0-based step ``k`` of the remaining horizon from the measured ``counts``
    and the forecast at ``k`` (warm-started from ``good``'s shifted multipliers if asked), and
    the loop's next state (``good`` itself if the re-solve failed)."""
    day = forecast_at(problem, start.errors, settings.forecast, k)
    remaining = remaining_problem(day, k, _distributions(counts))
    warm = None
    if settings.warm_start and good.plan.multipliers:
        warm = shift_multipliers(good.plan.multipliers, good.requested, k - good.first)
    current = _resolve(remaining, options, settings.method, warm)
    if current.solved:
        good = _LastGood(current, k, day, remaining.requested_steps)
    return current, good
