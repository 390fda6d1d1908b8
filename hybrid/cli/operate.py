"""``hybrid operate CASE``: run the case's day step by step in closed and open loop."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from hybrid.cases import load_case
from hybrid.cli.errors import (
    EXIT_INFEASIBLE,
    EXIT_SOLVED,
    EXIT_SOLVER_FAILURE,
    fail,
    solver_errors,
)
from hybrid.cli.outcome import input_errors, parse_overrides
from hybrid.export.writer import check_destination
from hybrid.forecast import ForecastError
from hybrid.receding.export import write_operation
from hybrid.receding.loop import operate as run_operation
from hybrid.receding.tables import summary


@click.command()
@click.argument("case", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Operation folder (default results/<case name>-operation/).")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the fleet's random draws (the same for both loops).")
@click.option("--runs", type=click.IntRange(min=1), default=1, show_default=True,
              help="Days operated, each with its own draws.")
@click.option("--method", type=click.Choice(["decomposed", "nlp"]), default="decomposed",
              show_default=True, help="Solver of the plan and of every re-solve.")
@click.option("--fleet-scale", type=click.FloatRange(min=0, min_open=True), default=1.0,
              show_default=True,
              help="Simulated devices per device of the case (large: near the mean field).")
@click.option("--load-error", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Relative standard deviation of the base-load forecast error per step "
                   "(0 with --price-error 0: perfect forecasts).")
@click.option("--price-error", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Relative standard deviation of the price forecast error per step.")
@click.option("--autocorrelation", type=click.FloatRange(min=0, max=1, max_open=True),
              default=0.9, show_default=True,
              help="Step-to-step correlation of the forecast errors (Gaussian AR(1)).")
@click.option("--cold", is_flag=True, help="Re-solve without the shifted previous solution.")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE",
              help="Override a case key for this run (repeatable).")
@click.option("--no-figures", is_flag=True, help="Skip operation.png.")
@click.option("--quiet", is_flag=True, help="No progress or summary; errors still on stderr.")
def operate(case: Path, out_dir: Path | None, seed: int, runs: int, method: str,
            fleet_scale: float, load_error: float, price_error: float, autocorrelation: float,
            cold: bool, settings: tuple[str, ...], no_figures: bool,
            quiet: bool) -> None:
    """Operate CASE's day step by step: at each step re-solve the rest of the day from the
    measured state of a simulated finite fleet and broadcast the first step (closed loop),
    against broadcasting the day's plan (open loop) under the same random draws.

    Exit codes: 0 every re-solve succeeded; 2 bad input; 3 the plan is infeasible (nothing
    written), or some re-solve was infeasible; 4 the plan failed (nothing written), or some
    re-solve failed. A failed re-solve broadcasts the last good plan's step; the folder is
    written either way.
    """

    with input_errors():
        overrides = parse_overrides(settings)
        loaded = load_case(case)
        problem = loaded.problem(overrides)
        options = loaded.options(overrides)
        out_dir = check_destination(out_dir or Path("results") / f"{loaded.name}-operation")
        forecast = None
        if load_error or price_error:
            forecast = ForecastError(base_load_rel_std=load_error, price_rel_std=price_error,
                                     autocorrelation=autocorrelation)

    with solver_errors(), input_errors():
        progress = None if quiet else _progress
        operation = run_operation(problem, options, method=method, runs=runs, seed=seed,
                                  fleet_scale=fleet_scale, warm_start=not cold,
                                  forecast=forecast, progress=progress)
        if not operation.plan.solved:
            status = operation.plan.status
            fail(f"the plan of the day is {status.value} ({operation.plan.message}): nothing "
                 f"to operate", EXIT_INFEASIBLE if status.name == "INFEASIBLE"
                 else EXIT_SOLVER_FAILURE)
        write_operation(operation, out_dir, figures=not no_figures)
    facts = summary(operation)
    if not quiet:
        _print(facts, out_dir)
    failed = operation.failed_steps
    for run, step, status in failed:
        click.echo(f"warning: run {run}, step {step + 1}: the re-solve ended {status}; the "
                   f"last good plan's step was broadcast", err=True)
    if not failed:
        sys.exit(EXIT_SOLVED)
    infeasible = all(status == "infeasible" for _, _, status in failed)
    sys.exit(EXIT_INFEASIBLE if infeasible else EXIT_SOLVER_FAILURE)


def _progress(run: int, step: int, n_steps: int, plan) -> None:
    """One line per re-solve, rewritten in place on a terminal."""
    line = f"run {run}: step {step + 1}/{n_steps} {plan.status.value} {plan.seconds:.2f} s"
    if click.get_text_stream("stderr").isatty():
        click.echo(f"\r{line}", nl=step + 1 == n_steps, err=True)
    else:
        click.echo(line, err=True)


def _print(facts: dict, out_dir: Path) -> None:
    seconds = facts["resolve_seconds"]
    click.echo(f"{facts['case']}: {facts['n_steps']} steps, {facts['runs']} run(s), "
               f"{facts['simulated_devices']} devices, method {facts['method']}"
               f"{'' if facts['warm_start'] else ' (cold)'}; re-solve median "
               f"{seconds['median']:.3f} s, max {seconds['max']:.3f} s")
    click.echo(f"{'':>8} {'energy cost':>12} {'welfare':>10} {'request dev MWh':>16} "
               f"{'violations':>11} {'max viol pu':>12}")
    for name in ("closed", "open"):
        row = facts[name]["mean"]
        click.echo(f"{name:>8} {row['energy_cost']:>12.2f} {row['welfare_cost']:>10.2f} "
                   f"{row['request_deviation_mwh']:>16.4f} {row['violations']:>11.1f} "
                   f"{row['max_violation_pu']:>12.2e}")
    click.echo(f"written to {out_dir}")
