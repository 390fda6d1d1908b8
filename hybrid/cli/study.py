"""``hybrid study CASE --sweep KEY=VALUES ...``: solve a grid of variants of a case."""

from __future__ import annotations

import contextlib
import math
import signal
import sys
import threading
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import click
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
from rich.table import Table

from hybrid.cases import load_case
from hybrid.cases.overrides import resolve_key
from hybrid.cli.console import console as make_console
from hybrid.cli.errors import (
    EXIT_INTERRUPTED,
    EXIT_SOLVED,
    EXIT_SOLVER_FAILURE,
    fail,
    solver_errors,
)
from hybrid.cli.outcome import input_errors, parse_overrides
from hybrid.errors import InputError
from hybrid.export import write_results
from hybrid.export.study_figure import write_study_figure
from hybrid.export.study_folder import StudyFolder
from hybrid.export.writer import check_destination, check_formats
from hybrid.study import run_study, summary_row, variant_fingerprint, variants_from_sweeps

STUDY_FIGURE = "study.png"


@click.command()
@click.argument("case", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--sweep", "sweeps", multiple=True, required=True, metavar="KEY=V1,V2,...",
              help="A case key and its values; several sweeps make a grid (repeatable).")
@click.option("--set", "settings", multiple=True, metavar="KEY=VALUE",
              help="Override a case key in every variant (repeatable).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Study folder (default results/<case name>-study/).")
@click.option("--resume", is_flag=True,
              help="Continue the study in --out: keep its finished variants, solve the rest.")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="An existing Dask scheduler (tcp://host:8786); default: local processes.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="Local worker processes (default: the number of cores, at most one per "
                   "variant); not used with --scheduler.")
@click.option("--format", "formats", type=click.Choice(["json", "parquet"]), multiple=True,
              help="Broadcast-signal format(s) of each variant (default json).")
@click.option("--elastic/--strict", "elastic", default=True, show_default=True,
              help="Solve each variant's elastic problem directly (one solve also diagnoses "
                   "infeasible variants) or the strict problem first.")
@click.option("--no-figures", is_flag=True, help="Skip each variant's figures.")
@click.option("--quiet", is_flag=True, help="No progress display.")
def study(case: Path, sweeps: tuple[str, ...], settings: tuple[str, ...], out_dir: Path | None,
          resume: bool, scheduler: str | None, workers: int | None, formats: tuple[str, ...],
          elastic: bool, no_figures: bool, quiet: bool) -> None:
    """Solve every combination of the sweeps of CASE and write one summary table.

    The folder holds summary.csv and summary.json (a row per finished variant: its values,
    status, objective, welfare, voltages, DLMPs, request shortfall, infeasible bus-steps),
    study.png (one sweep: those figures against the swept value) and variants/<name>/ with
    each variant's full results. Each variant is written as it finishes, and the summary
    after it, so an interrupted study keeps what it finished; --resume continues it.
    Infeasible variants are results of a study (their diagnosis is in their folder). Exit
    codes: 0 every variant solved or was diagnosed infeasible; 2 bad input; 4 a variant
    failed (solver error or verification); 130 interrupted (Ctrl-C or SIGTERM).
    """


    with input_errors():
        base = parse_overrides(settings)
        loaded = load_case(case)
        variants = variants_from_sweeps(sweeps)
        swept = {resolve_key(key) for key in variants[0].overrides}
        both = sorted(key for key in base if resolve_key(key) in swept)
        if both:
            raise InputError(f"--set {both}: also swept; give each key either to --set or to "
                             f"--sweep")
        formats = check_formats(formats or ("json",))
        problems, fingerprints = [], {}
        for variant in variants:
            overrides = {**base, **variant.overrides}
            options = loaded.options(overrides)
            if elastic:
                options = replace(options, elastic_first=True)
            problems.append((variant, loaded.problem(overrides), options))
            fingerprints[variant.name] = variant_fingerprint(loaded, overrides)
        out_dir = check_destination(out_dir or Path("results") / f"{loaded.name}-study")
        identity = {"case": loaded.name, "sweeps": list(sweeps), "settings": list(settings),
                    "elastic": elastic, "variant_names": [v.name for v in variants]}
        folder = StudyFolder(out_dir, identity, fingerprints, resume)

    todo = [item for item in problems if item[0].name not in folder.rows]
    if folder.rows and not quiet:
        click.echo(f"resuming {out_dir}: {len(folder.rows)} of {len(problems)} variants done",
                   err=True)

    def finished(variant, result) -> None:
        folder.add(variant.name, summary_row(variant, result),
                   failed=not (result.ok or result.status.value == "infeasible"),
                   write_variant=lambda path: write_results(
                       result, path, formats=formats, figures=not no_figures))

    try:
        with solver_errors(), stop_on_sigterm():
            _solve_all(todo, scheduler, workers, quiet, finished)
    except KeyboardInterrupt:
        folder.write_summary()
        done = len(folder.rows)
        kept = f", kept in {out_dir}; continue with --resume" if done else ""
        fail(f"interrupted: {done} of {len(problems)} variants finished{kept}",
             EXIT_INTERRUPTED)

    table = folder.table()
    with solver_errors():
        if len(sweeps) == 1 and not no_figures:

            write_study_figure(table, next(iter(variants[0].overrides)), out_dir / STUDY_FIGURE)
    if not quiet:
        _print_table(table)
        click.echo(f"study written to {out_dir}")
    failed = sorted(folder.failed)
    if failed:
        click.echo(f"variants that failed: {failed}", err=True)
    sys.exit(EXIT_SOLVER_FAILURE if failed else EXIT_SOLVED)


@contextlib.contextmanager
def stop_on_sigterm() -> Iterator[None]:
    """SIGTERM raises ``KeyboardInterrupt`` in the block, as Ctrl-C does (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _solve_all(problems, scheduler, workers, quiet, finished):
    """Solve ``problems`` on Dask; ``finished(variant, result)`` as each one ends."""

    if quiet:
        return run_study(problems, scheduler=scheduler, n_workers=workers, on_done=finished)

    with Progress("[progress.description]{task.description}", BarColumn(),
                  MofNCompleteColumn(), TimeElapsedColumn(), transient=False,
                  console=make_console(stderr=True)) as progress:
        task = progress.add_task("variants", total=len(problems))

        def done(variant, result):
            finished(variant, result)
            progress.console.print(f"{variant.name}: {result.status.value}, "
                                   f"objective {result.objective:.8g}")
            progress.advance(task)

        return run_study(problems, scheduler=scheduler, n_workers=workers, on_done=done)


SHOWN = ("variant", "status", "objective", "welfare", "lowest_v_pu", "dlmp_max_per_mwh",
         "request_shortfall_mwh", "infeasible_bus_steps", "worst_shortfall_pu",
         "unmet_request_steps", "solve_seconds")
"""Columns printed at the end of a study (summary.csv has them all)."""


def _print_table(table) -> None:

    shown = [column for column in SHOWN if column in table.columns]
    out = Table(title="study summary (all columns in summary.csv)")
    for column in shown:
        out.add_column(column.replace("_", " "), justify="right", no_wrap=column == "variant")
    for _, row in table.iterrows():
        out.add_row(*(_fmt(row[column]) for column in shown))
    make_console(width=max(120, 14 * len(shown))).print(out)


def _fmt(value) -> str:
    if isinstance(value, float):
        return "-" if math.isnan(value) else f"{value:.6g}"
    return str(value)
