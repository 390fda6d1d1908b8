"""Tracking rows of ``hybrid bench engine``: Newton on the dual against the paper's outer loop.

Chain: :func:`hybrid.tcl.tcl_chain` (the paper's 8 states, 4 on / 4 off, stationary ``rho0``).
Targets (per device, kW):

* ``sine 20%``: the natural consumption times ``1 + 0.2 sin(2 pi k / 24)``;
* ``random``: the consumption of a random controlled chain ``p = pbar exp(z)``, ``|z| <= 1``
  (seed 0), comfortably inside the reachable set;
* ``tight``: the same with ``|z| <= 12``, whose flows come within about 1e-4 of zero
  (``margin`` is the LP's largest achievable minimum flow as a fraction of the uniform chain's).

Gamma: ``1`` (scalar) and ``paper`` (10, and 1 along the cycle: per transition).

``newton`` rows are :func:`hybrid.track` (reachability LP included). ``ascent`` rows are the
paper's section-6 outer loop read literally, ``xi <- xi + step * (eps @ rho - s)`` (fixed-step
gradient ascent on the same dual, from the same start), with ``step = f / L``, ``L`` the largest
eigenvalue of ``-H`` at ``xi = 0`` and ``f`` in :data:`ASCENT_FRACTIONS`, capped at
:data:`ASCENT_MAX_ITER` iterations. ``x_dp`` is the median time over the median time of one DP
solve of the same problem at ``xi = 0``; ``lp_ms`` the part of ``median_ms`` spent in the
reachability LP.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

import hybrid
from hybrid.dp import solve_mdp
from hybrid.experiments.paper import penalty_gamma
from hybrid.gamma import resolve_gamma
from hybrid.tcl import tcl_chain
from hybrid.tracking.dual import DualHessian, evaluate, make_problem
from hybrid.tracking.reachability import random_chain_consumption

ASCENT_FRACTIONS = (1.0, 1.9)
"""Fixed steps of the baseline, as fractions of ``1 / L``."""
ASCENT_MAX_ITER = 2000
TOLERANCE = 1e-9


def _targets(ensemble, n_steps: int) -> dict[str, np.ndarray]:
    natural = float(ensemble.power @ ensemble.initial)
    k = np.arange(1, n_steps + 1)
    targets = {"sine 20%": natural * (1 + 0.2 * np.sin(2 * np.pi * k / 24))}
    for name, spread in (("random", 1.0), ("tight", 12.0)):
        targets[name] = random_chain_consumption(ensemble, n_steps, seed=0, spread=spread)
    return targets


def _gammas(n_states: int, n_steps: int) -> dict[str, object]:

    return {"1": 1.0, "paper": penalty_gamma(n_steps, n_states)}


def _median_seconds(function, repeats: int):
    seconds, value = [], None
    for _ in range(repeats):
        started = time.perf_counter()
        value = function()
        seconds.append(time.perf_counter() - started)
    return statistics.median(seconds), value


def _ascent(ensemble, target, gamma, fraction: float) -> dict:
    """The fixed-step outer loop; returns iterations, final relative residual, convergence."""

    full = resolve_gamma(gamma, target.size, ensemble.support).full
    problem = make_problem(ensemble, gamma, full, target, solve_mdp)
    point = evaluate(problem, np.zeros(target.size))
    sol = point.solution
    hessian = DualHessian.at(sol.transitions, sol.rho, full, problem.eps_hat).dense()
    step = fraction / float(np.linalg.eigvalsh(-hessian).max())
    tol = TOLERANCE * np.abs(ensemble.power).max() / problem.scale
    iterations = 0
    with np.errstate(over="ignore", invalid="ignore"):
        while iterations < ASCENT_MAX_ITER:
            residual = float(np.abs(point.gradient).max())
            if not np.isfinite(residual) or residual <= tol:
                break
            point = evaluate(problem, point.xi_hat + step * point.gradient)
            iterations += 1
    residual = float(np.abs(point.gradient).max()) * problem.scale
    return {"iterations": iterations, "dp_solves": iterations + 1,
            "rel_residual": residual / np.abs(ensemble.power).max(),
            "converged": bool(residual <= TOLERANCE * np.abs(ensemble.power).max())}


def tracking_table(quick: bool) -> list[dict]:
    """Rows (dicts with the same keys) of tracking iterations and times, S = 8.

    ``quick``: T = 96 only, 3 repeats, no ascent baseline at T > 96 (there never is one at
    T = 1000: it does not converge within the cap at T = 96 already for most targets).
    """

    ensemble = tcl_chain()
    horizons = (96,) if quick else (96, 1000)
    repeats = 3
    rows = []
    for n_steps in horizons:
        for gamma_name, gamma in _gammas(ensemble.n_states, n_steps).items():
            zero = np.zeros((n_steps, ensemble.n_states))
            solve_mdp(ensemble, zero, gamma)
            dp_seconds, _ = _median_seconds(lambda g=gamma, z=zero: solve_mdp(ensemble, z, g),
                                            max(repeats, 5))
            for target_name, target in _targets(ensemble, n_steps).items():
                seconds, solution = _median_seconds(
                    lambda t=target, g=gamma: hybrid.track(ensemble, t, g), repeats)
                info = solution.info
                base = {"method": "newton", "target": target_name, "gamma": gamma_name,
                        "steps": n_steps, "margin": info["reachability_margin"]}
                rows.append({
                    **base, "iterations": info["iterations"], "dp_solves": info["dp_solves"],
                    "hessian": info["hessian"], "rel_residual": info["relative_residual"],
                    "converged": True, "median_ms": 1e3 * seconds,
                    "lp_ms": 1e3 * info["seconds_reachability"], "x_dp": seconds / dp_seconds,
                })
                if n_steps > 96 or quick:
                    continue
                for fraction in ASCENT_FRACTIONS:
                    seconds, outcome = _median_seconds(
                        lambda t=target, g=gamma, f=fraction: _ascent(ensemble, t, g, f), 1)
                    rows.append({
                        **base, "method": f"ascent {fraction:g}/L",
                        "iterations": outcome["iterations"], "dp_solves": outcome["dp_solves"],
                        "hessian": "-", "rel_residual": outcome["rel_residual"],
                        "converged": outcome["converged"], "median_ms": 1e3 * seconds,
                        "lp_ms": None, "x_dp": seconds / dp_seconds,
                    })
    return rows
