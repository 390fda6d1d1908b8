"""The paper's section 5 experiment: cost vs welfare, without and with a transition penalty.

The 8-state chain of :func:`hybrid.tcl.tcl_chain` (4 on, 4 off), ``rho0`` its stationary
distribution, and a cost ``U[k-1, a] = 1 + r_k`` on the on states (``r_k ~ U[0, 1)``, one fresh
draw per step shared by the 4 on states) and 0 on the off states. Two solves:

* ``no_penalty``: ``gamma = 1`` everywhere (the linearly solvable regime; paper figure 2);
* ``penalty``: ``gamma = 10`` on every transition except the one-step-along-the-cycle
  transitions ``b -> (b+1) mod S``, which keep ``gamma = 1`` (per-transition regime; figure 3).
  The paper writes ``gamma_{mod[alpha+1], alpha} = 1, alpha = 1..7``; the ``mod`` implies the
  full cycle, so the wrap-around ``S-1 -> 0`` is included too.

The paper's claim is that the penalty makes the distribution over states more homogeneous. The
measure used here is the time-averaged normalised Shannon entropy
``H = mean_{t=1..T} (-sum_a rho[t, a] log rho[t, a]) / log S`` (1 for the uniform
distribution); the time-averaged spread ``mean_t (max_a rho[t, a] - min_a rho[t, a])`` is
reported beside it. ``t = 0`` is left out: both runs start from the same ``rho0``.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import binom

from hybrid.device_sampling import simulate_devices
from hybrid.dp import solve_mdp
from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.export.atomic import atomic_folder
from hybrid.export.writer import check_destination
from hybrid.solution import MDPSolution
from hybrid.tcl import TCLParameters, along_cycle, on_states, tcl_chain

PENALTY_GAMMA = 10.0
"""Welfare weight of every transition except those along the cycle (paper section 5)."""
CYCLE_GAMMA = 1.0
"""Welfare weight of the one-step-along-the-cycle transitions, and of every transition in the
``no_penalty`` run."""

FIGURES = {"no_penalty": "rho_no_penalty.png", "penalty": "rho_penalty.png"}
SUMMARY = "summary.json"


@dataclass(frozen=True)
class PaperRun:
    """One of the two solves: its solution, homogeneity and device check."""

    name: str
    gamma_description: str
    solution: MDPSolution
    entropy: float
    spread: float
    devices: dict = field(default_factory=dict)


@dataclass(frozen=True)
class PaperExperiment:
    """Inputs and results of the experiment (see the module docstring)."""

    seed: int
    params: TCLParameters
    ensemble: Ensemble
    cost: np.ndarray
    runs: dict[str, PaperRun]

    @property
    def claim_holds(self) -> bool:
        """True when the penalty run has the higher time-averaged normalised entropy."""
        return self.runs["penalty"].entropy > self.runs["no_penalty"].entropy


def paper_cost(n_steps: int, seed: int, n_states: int = 8) -> np.ndarray:
    """``(T, S)`` cost: ``1 + r_k`` on the on states (first half), 0 on the off states."""
    rng = np.random.default_rng(seed)
    draws = rng.random(n_steps)
    return np.where(on_states(n_states)[None, :], 1.0 + draws[:, None], 0.0)


def penalty_gamma(n_steps: int, n_states: int = 8) -> np.ndarray:
    """``(T, S, S)`` gamma: :data:`PENALTY_GAMMA` except :data:`CYCLE_GAMMA` along the cycle."""
    gamma = np.where(along_cycle(n_states), CYCLE_GAMMA, PENALTY_GAMMA)
    return np.broadcast_to(gamma, (n_steps, n_states, n_states)).copy()


def homogeneity(rho: np.ndarray) -> tuple[float, float]:
    """Time-averaged normalised entropy and max-min spread of ``rho[1:]`` (``(T+1, S)``)."""
    shares = rho[1:]
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(shares > 0, shares * np.log(shares), 0.0)
    entropy = -terms.sum(axis=1) / np.log(rho.shape[1])
    spread = shares.max(axis=1) - shares.min(axis=1)
    return float(entropy.mean()), float(spread.mean())


def binomial_tails(counts: np.ndarray, rho: np.ndarray, n_devices: int) -> tuple[float, int]:
    """The smallest two-sided binomial tail probability of simulated ``counts`` (``(T, S)``
    devices per state) under ``rho`` (``(T, S)``), over the ``m`` cells with ``0 < rho < 1``;
    returns ``(smallest tail, m)``.

    The tail of a cell is ``min(1, 2 min(P[X <= x], P[X >= x]))`` for ``X ~ Bin(N, rho)``.
    Devices that follow the broadcast matrices on their own make each count a sum of
    independent indicators, whose tails beyond one device from the mean are at most those of
    the binomial (Hoeffding 1956), so ``smallest tail < alpha / m`` happens with probability at
    most ``alpha`` (union bound; up to the rounding of ``rho[0]`` to whole devices).
    """

    inside = (rho > 0) & (rho < 1)
    x, p = counts[inside], rho[inside]
    tails = 2 * np.minimum(binom.cdf(x, n_devices, p), binom.sf(x - 1, n_devices, p))
    return float(np.minimum(tails, 1.0).min(initial=1.0)), int(inside.sum())


def run_paper_experiment(n_steps: int = 50, seed: int = 0, params: TCLParameters | None = None,
                         n_devices: int = 10_000) -> PaperExperiment:
    """Solve both runs and check each against ``n_devices`` simulated devices (0: no check)."""

    if isinstance(n_steps, bool) or int(n_steps) != n_steps or n_steps < 1:
        raise InputError(f"n_steps: expected an integer >= 1, got {n_steps!r}")
    if isinstance(n_devices, bool) or int(n_devices) != n_devices or n_devices < 0:
        raise InputError(f"n_devices: expected an integer >= 0, got {n_devices!r}")
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise InputError(f"seed: expected an integer >= 0, got {seed!r}")
    params = TCLParameters() if params is None else params
    ensemble = tcl_chain(params)
    n_states = ensemble.n_states
    cost = paper_cost(int(n_steps), seed, n_states)
    settings = {
        "no_penalty": (CYCLE_GAMMA, f"gamma = {CYCLE_GAMMA:g} on every transition"),
        "penalty": (penalty_gamma(int(n_steps), n_states),
                    f"gamma = {PENALTY_GAMMA:g}, except {CYCLE_GAMMA:g} on b -> (b+1) mod "
                    f"{n_states}"),
    }
    runs = {}
    for index, (name, (gamma, description)) in enumerate(settings.items()):
        solution = solve_mdp(ensemble, cost=cost, gamma=gamma)
        entropy, spread = homogeneity(solution.rho)
        devices = {}
        if n_devices:
            sim = simulate_devices(solution.transitions, ensemble.initial, int(n_devices),
                                   power=ensemble.power,
                                   seed=np.random.default_rng([seed, index + 1]))
            se = np.sqrt(solution.rho * (1 - solution.rho) / n_devices)
            error = np.abs(sim.rho - solution.rho)
            tail, cells = binomial_tails(sim.counts[1:], solution.rho[1:], int(n_devices))
            devices = {
                "n_devices": int(n_devices),
                "max_abs_error": float(error.max()),
                "max_standard_errors": float((error / np.where(se > 0, se, np.inf)).max()),
                "min_tail_probability": tail,
                "cells": cells,
            }
        runs[name] = PaperRun(name, description, solution, entropy, spread, devices)
    return PaperExperiment(seed=seed, params=params, ensemble=ensemble, cost=cost, runs=runs)


def summary(experiment: PaperExperiment) -> dict:
    """The JSON-ready summary: inputs, per-run numbers and the verdict on the paper's claim."""
    runs = experiment.runs
    ens = experiment.ensemble
    out_runs = {}
    for name, run in runs.items():
        sol = run.solution
        out_runs[name] = {
            "gamma": run.gamma_description,
            "regime": sol.regime,
            "objective": sol.objective,
            "cost": sol.cost,
            "welfare": sol.welfare,
            "entropy": run.entropy,
            "spread": run.spread,
            "on_share_mean": float(sol.rho[1:, : ens.n_states // 2].sum(axis=1).mean()),
            "mean_stay_probability": np.diagonal(sol.transitions, axis1=1, axis2=2)
            .mean(axis=0).tolist(),
            "figure": FIGURES[name],
            "devices": run.devices,
            "rho": sol.rho.tolist(),
        }
    natural_rho = ens.natural_path(experiment.cost.shape[0])
    natural_entropy, natural_spread = homogeneity(natural_rho)
    entropy = {name: runs[name].entropy for name in runs}
    spread = {name: runs[name].spread for name in runs}
    return {
        "experiment": "paper section 5: cost vs welfare on the 8-state TCL chain",
        "seed": experiment.seed,
        "n_steps": int(experiment.cost.shape[0]),
        "step_minutes": experiment.params.step_minutes,
        "tcl_parameters": asdict(experiment.params),
        "pbar": ens.transition.tolist(),
        "power_kw": ens.power.tolist(),
        "rho0": ens.initial.tolist(),
        "price": experiment.cost[:, 0].tolist(),
        "measures": {
            "entropy": "mean over t = 1..T of -sum_a rho[t,a] log rho[t,a] / log S "
                       "(1 = uniform over states; higher is more homogeneous)",
            "spread": "mean over t = 1..T of max_a rho[t,a] - min_a rho[t,a] "
                      "(0 = uniform; lower is more homogeneous)",
        },
        "natural": {
            "description": "the uncontrolled chain, p = pbar at every step (rho stays at rho0)",
            "cost": float(np.einsum("ka,ka->", experiment.cost, natural_rho[1:])),
            "entropy": natural_entropy,
            "spread": natural_spread,
            "on_share_mean": float(natural_rho[1:, : ens.n_states // 2].sum(axis=1).mean()),
            "stay_probability": np.diag(ens.transition).tolist(),
        },
        "runs": out_runs,
        "claim": {
            "statement": "the penalty makes the distribution over states more homogeneous",
            "measure": "entropy",
            "entropy_no_penalty": entropy["no_penalty"],
            "entropy_penalty": entropy["penalty"],
            "spread_no_penalty": spread["no_penalty"],
            "spread_penalty": spread["penalty"],
            "holds": experiment.claim_holds,
            "holds_by_spread": spread["penalty"] < spread["no_penalty"],
        },
    }


def write_outputs(experiment: PaperExperiment, out_dir: str | Path) -> Path:
    """Write the two figures and ``summary.json`` into ``out_dir``, all or nothing.

    Everything is written into a temporary sibling folder first, which then replaces
    ``out_dir`` (a previous ``out_dir`` is removed only after the new one is in place).
    """
    out_dir = check_destination(out_dir)
    with atomic_folder(out_dir) as staging:
        data = summary(experiment)
        price = experiment.cost[:, 0]
        limit = max(float(run.solution.rho.max()) for run in experiment.runs.values())
        titles = {
            "no_penalty": "Without penalty: gamma = 1 everywhere (paper figure 2)",
            "penalty": "With penalty: gamma = 10 except along the cycle (paper figure 3)",
        }
        for name, run in experiment.runs.items():
            _plot_rho(run.solution.rho, price, titles[name], experiment.params.step_minutes,
                      1.05 * limit, staging / FIGURES[name])
        with open(staging / SUMMARY, "w", encoding="utf-8") as handle:
            json.dump(data, handle, indent=2)
            handle.write("\n")
    return out_dir


def _plot_rho(rho: np.ndarray, price: np.ndarray, title: str, step_minutes: float,
              y_max: float, path: Path) -> None:
    """Price on top, the ``S`` curves ``rho_a(t)`` below (on states solid, off states dashed)."""
    # lazy: matplotlib is loaded only to draw figures
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure  # lazy: matplotlib is loaded only to draw figures

    n_steps, n_states = rho.shape[0] - 1, rho.shape[1]
    half = n_states // 2
    figure = Figure(figsize=(9.0, 6.0), layout="constrained")
    FigureCanvasAgg(figure)
    top, bottom = figure.subplots(2, 1, sharex=True, height_ratios=[1, 3])
    top.stairs(price, np.arange(n_steps + 1), color="black", linewidth=1.2)
    top.set_ylabel("cost of on\nstates U(t)")
    top.set_ylim(0.95, 2.05)
    top.set_title(title)
    top.grid(alpha=0.3)
    times = np.arange(n_steps + 1)
    warm = [_figure_color("Reds", i, half) for i in range(half)]
    cool = [_figure_color("Blues", i, n_states - half) for i in range(n_states - half)]
    for a in range(n_states):
        on = a < half
        bottom.plot(times, rho[:, a], color=(warm[a] if on else cool[a - half]),
                    linestyle="-" if on else "--", linewidth=1.6,
                    label=f"{a + 1} ({'on' if on else 'off'})")
    bottom.set_xlim(0, n_steps)
    bottom.set_ylim(0.0, y_max)
    bottom.set_xlabel(f"time step t ({step_minutes:g} min per step)")
    bottom.set_ylabel(r"share of devices $\rho_\alpha(t)$")
    bottom.grid(alpha=0.3)
    bottom.legend(title=r"state $\alpha$", loc="center left", bbox_to_anchor=(1.01, 0.5),
                  frameon=False)
    figure.savefig(path, dpi=120)


def _figure_color(cmap: str, index: int, count: int) -> tuple:
    """Colour ``index`` of ``count`` from the darker part of a matplotlib colormap."""
    from matplotlib import colormaps  # lazy: matplotlib is loaded only to draw figures

    return colormaps[cmap](0.4 + 0.6 * (index + 1) / count)
