"""``hybrid solve CASE``: solve a case file and write its results folder."""

from __future__ import annotations

import sys
from pathlib import Path

import click

from hybrid.cases import load_case
from hybrid.cli.errors import solver_errors
from hybrid.cli.outcome import (
    input_errors,
    network_exit_code,
    parse_overrides,
    print_network_outcome,
    solver_progress,
    write_progress,
)
from hybrid.export.network import write_network_results
from hybrid.export.writer import check_destination, check_formats
from hybrid.solve import solve_network


@click.command()
@click.argument("case", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Results folder (default results/<case name>/).")
@click.option("--format", "formats", type=click.Choice(["json", "parquet"]), multiple=True,
              help="Broadcast-signal format(s); repeat for both (default json).")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE",
              help="Override a case key for this run, e.g. --set v_min_pu=0.94 (repeatable).")
@click.option("--no-figures", "figures", flag_value="none", default="standard",
              help="Skip the PNG figures (and the report's).")
@click.option("--feeder-figures", "figures", flag_value="feeders",
              help="A case of several feeders: also each feeder's figures in its folder "
                   "(about 3 s per feeder; default only the network's overview).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Dask scheduler for the feeders of a multi-feeder case (default: local "
                   "processes for independent feeders, this process for coupled ones).")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Local worker processes for independent feeders (default: the cores; "
                   "1: one after the other in this process), and for coupled feeders' "
                   "decomposed solves when above 1 (default: this process).")
@click.option("--quiet", is_flag=True, help="No progress display; errors still go to stderr.")
def solve(case: Path, out_dir: Path | None, formats: tuple[str, ...], settings: tuple[str, ...],
          figures: str, scheduler: str | None, workers: int | None, quiet: bool) -> None:
    """Solve CASE (a TOML case file) and write its results.

    A case whose feeder source holds several feeders solves them all: independent feeders in
    parallel, feeders coupled by a request on the sum of their imports as one problem.
    Exit codes: 0 solved and verified; 2 bad input; 3 infeasible (any feeder, or the request
    on the sum; diagnosis printed and written); 4 solver failure or a failed verification.
    A quick look at part of the day: --set window=[1,24].
    """

    with input_errors():
        overrides = parse_overrides(settings)
        loaded = load_case(case)
        network = loaded.network(overrides)
        options = loaded.options(overrides)
        out_dir = check_destination(out_dir or Path("results") / loaded.name)
        formats = check_formats(formats or ("json",))

    with solver_errors():
        with solver_progress(quiet, f"solving {loaded.name}") as progress:
            result = solve_network(network, options, scheduler=scheduler, n_workers=workers,
                                   progress=progress)
        with write_progress(quiet, out_dir) as progress:
            write_network_results(result, out_dir, formats=formats, figures=figures != "none",
                                  feeder_figures=figures == "feeders", progress=progress)
    print_network_outcome(result, out_dir, quiet)
    sys.exit(network_exit_code(result))
