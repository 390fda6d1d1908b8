"""What the solving commands share: overrides from the command line, the progress display, the
printed outcome and the exit code of a result."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path

from rich.table import Table

from hybrid.cases.overrides import parse_assignment
from hybrid.cli.console import console as make_console
from hybrid.cli.errors import exit_code_for, input_errors
from hybrid.results import HybridResult
from hybrid.status import SolveStatus

__all__ = ["exit_code", "input_errors", "network_exit_code", "parse_overrides",
           "print_network_outcome", "print_outcome", "solver_progress"]

STAGES = {"soc": "SOC relaxation", "nlp": "exact NLP", "elastic": "elastic NLP",
          "decomposed": "decomposed solver (dual value)"}


def parse_overrides(settings: Sequence[str]) -> dict:
    """``["v_min_pu=0.94", ...]`` -> ``{"v_min_pu": 0.94, ...}`` (values in TOML syntax)."""

    return dict(parse_assignment(text) for text in settings)


def exit_code(result: HybridResult) -> int:
    """0 solved and verified; 3 infeasible; 4 solver failure or a failed verification."""
    return exit_code_for(result.status, result.verified or result.verification_skipped)


@contextlib.contextmanager
def solver_progress(quiet: bool, title: str) -> Iterator:
    """A live status line with the solver's stage, iteration and objective (nothing if quiet).

    Yields the ``progress(stage, iteration, objective)`` callback for
    :func:`hybrid.solve.solve_hybrid` (``None`` when quiet).
    """
    if quiet:
        yield None
        return
    console = make_console(stderr=True)
    with console.status(title) as status:
        def progress(stage: str, iteration: int, objective: float) -> None:
            status.update(f"{title}: {STAGES.get(stage, stage)}, iteration {iteration}, "
                          f"objective {objective:.8g}")

        yield progress


@contextlib.contextmanager
def write_progress(quiet: bool, out_dir: Path) -> Iterator:
    """A live status line naming the file being written into ``out_dir`` (nothing if quiet).

    Yields the ``progress(name)`` callback of :func:`hybrid.export.write_results` (``None``
    when quiet)."""
    if quiet:
        yield None
        return
    with make_console(stderr=True).status(f"writing {out_dir}") as status:
        def progress(name: str) -> None:
            status.update(f"writing {out_dir}: {name}")

        yield progress


def print_outcome(result: HybridResult, out_dir: Path | None, quiet: bool) -> None:
    """The headline figures, failed checks and any diagnosis (diagnosis and failures always)."""
    console = make_console(stderr=True)
    failed = {name: check for name, check in result.checks.items() if not check.passed}
    if not quiet:
        table = Table(show_header=False, box=None)
        summary = result.summary()
        for key in ("status", "method", "objective", "energy_cost", "welfare", "iterations",
                    "build_seconds", "setup_seconds", "solve_seconds", "lowest_v_pu",
                    "highest_v_pu", "losses_mwh"):
            value = summary[key]
            table.add_row(key, f"{value:.6g}" if isinstance(value, float) else str(value))
        for name, check in result.checks.items():
            table.add_row(f"check {name}",
                          f"{check.value:.3g} (tolerance {check.tolerance:.3g}) "
                          f"{'ok' if check.passed else 'FAILED'}")
        make_console().print(table)
        if out_dir is not None:
            make_console().print(f"results written to {out_dir}")
    if result.diagnosis is not None and not result.diagnosis.feasible:
        console.print(f"[bold red]infeasible[/]: {result.diagnosis.summary()}")
        for _, rows in result.diagnosis.table.groupby("limit", sort=False):
            console.print(rows.nlargest(10, "shortfall").to_string(index=False))
    elif result.status not in (SolveStatus.OPTIMAL, SolveStatus.ACCEPTABLE):
        console.print(f"[bold red]{result.status.value}[/]: the {result.method} solver ended "
                      f"with {result.return_status}")
    if result.verification_skipped and result.status in (SolveStatus.OPTIMAL,
                                                         SolveStatus.ACCEPTABLE):
        console.print("[yellow]warning[/]: verification was turned off ([solver] verify = "
                      "false): the result is not checked against pandapower")
    for name, check in failed.items():
        console.print(f"[bold red]verification failed[/]: {name} = {check.value:.3g} "
                      f"(tolerance {check.tolerance:.3g}) {check.detail}")


def network_exit_code(result) -> int:
    """The exit code of a :class:`~hybrid.results.network.NetworkResult`: 0 when every feeder
    is solved and verified and the network's checks pass; 3 when any feeder or the request on
    the sum is infeasible; 4 otherwise."""
    if len(result.feeders) == 1 and not result.coupled:
        return exit_code(result.feeders[0])
    return exit_code_for(result.status, result.verified or result.verification_skipped)


def print_network_outcome(result, out_dir: Path | None, quiet: bool) -> None:
    """:func:`print_outcome` for a network: one line per feeder, the network's checks, where
    limits cannot be met (feeder by feeder)."""
    if len(result.feeders) == 1 and not result.coupled:
        print_outcome(result.feeders[0], out_dir, quiet)
        return
    console = make_console(stderr=True)
    if not quiet:
        table = Table(title=f"{result.name}: {len(result.feeders)} feeders"
                            f"{' (coupled by the request on the sum)' if result.coupled else ''}")
        for column in ("feeder", "status", "objective", "lowest v, pu", "import, MWh",
                       "verified"):
            table.add_column(column)
        hours = result.step_minutes / 60.0
        for feeder in result.feeders:
            table.add_row(feeder.feeder.name, feeder.status.value, f"{feeder.objective:.6g}",
                          f"{feeder.v_pu[:, 1:].min():.4f}",
                          f"{feeder.p_head_mw.sum() * hours:.4g}",
                          "yes" if feeder.verified else "no")
        table.add_row("total", result.status.value, f"{result.objective:.6g}",
                      f"{min(f.v_pu[:, 1:].min() for f in result.feeders):.4f}",
                      f"{result.p_head_mw.sum() * hours:.4g}",
                      "yes" if result.verified else "no")
        out = make_console()
        out.print(table)
        for name, check in result.checks.items():
            out.print(f"check {name}: {check.value:.3g} (tolerance {check.tolerance:.3g})"
                      f" {'ok' if check.passed else 'FAILED'}")
        if out_dir is not None:
            out.print(f"results written to {out_dir}")
    if result.infeasible_where:
        console.print(f"[bold red]infeasible[/]: {result.infeasible_where}")
    for feeder in result.feeders:
        if not feeder.solved and (feeder.diagnosis is None or feeder.diagnosis.feasible):
            console.print(f"[bold red]{feeder.status.value}[/]: feeder {feeder.feeder.name!r}: "
                          f"the {feeder.method} solver ended with {feeder.return_status}")
        for name, check in feeder.checks.items():
            if not check.passed:
                console.print(f"[bold red]verification failed[/]: feeder "
                              f"{feeder.feeder.name!r}: {name} = {check.value:.3g} (tolerance "
                              f"{check.tolerance:.3g}) {check.detail}")
    for name, check in result.checks.items():
        if not check.passed:
            console.print(f"[bold red]verification failed[/]: {name} = {check.value:.3g} "
                          f"(tolerance {check.tolerance:.3g}) {check.detail}")
