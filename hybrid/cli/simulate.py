"""``hybrid simulate RESULT_DIR``: Monte Carlo validation of a solved schedule."""

from __future__ import annotations

from pathlib import Path

import click

from hybrid.cli.errors import input_errors, solver_errors
from hybrid.export.read import read_schedules
from hybrid.export.simulation import write_simulation
from hybrid.operation.simulate import simulate_schedule


@click.command()
@click.argument("result_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--runs", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Simulated days (fleets and forecast errors).")
@click.option("--seed", type=int, default=None, help="Seed of every draw (default: fresh).")
@click.option("--forecast/--no-forecast", default=True, show_default=True,
              help="Draw forecast errors of base load and price when the case has a "
                   "[forecast] table.")
@click.option("--no-figures", is_flag=True, help="Skip the two PNG figures.")
@click.option("--quiet", is_flag=True, help="Print nothing but errors.")
def simulate(result_dir: Path, runs: int, seed: int | None, forecast: bool, no_figures: bool,
             quiet: bool) -> None:
    """Simulate RESULT_DIR's schedule with integer fleets following its broadcast signal.

    Writes simulation.csv (per step and bus, on a three-phase feeder per step, bus and phase:
    violation probability and its standard error),
    simulation_import.csv, simulation.json, simulation_heatmap.png and import_fan.png into the
    folder and a section into its report.html; nothing else there changes.
    Exit codes: 0 simulated; 2 bad input (not a results folder, no signal.json or
    problem.json); 4 a failure while simulating or writing.
    """

    with input_errors():
        schedules = read_schedules(result_dir)
    with input_errors(), solver_errors():
        simulations = [simulate_schedule(s, runs=runs, seed=None if seed is None else seed + i,
                                         forecast=s.forecast if forecast else None)
                       for i, s in enumerate(schedules)]
        write_simulation(simulations, result_dir, figures=not no_figures)
    if not quiet:
        for s in simulations:
            summary = s.summary()
            click.echo(f"{summary['feeder']}: {runs} runs; largest violation probability "
                       f"{summary['max_violation_probability']:.4f} ± "
                       f"{summary['max_violation_probability_se']:.4f} (bus "
                       f"{summary['max_violation_bus']}{_phase(summary)}, step "
                       f"{summary['max_violation_step']}); "
                       f"runs with any violation {summary['any_violation_share']:.3f}; energy "
                       f"cost {summary['energy_cost_mean']:.6g} ± {summary['energy_cost_se']:.3g}")
        click.echo(f"simulation written to {result_dir}")


def _phase(summary: dict) -> str:
    """`` phase N`` for a three-phase feeder's worst node, else nothing."""
    phase = summary.get("max_violation_phase")
    return "" if phase is None else f" phase {phase}"
