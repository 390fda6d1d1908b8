"""``hybrid check`` on a case of several feeders: one row per feeder, then the totals."""

from __future__ import annotations

import numpy as np
from rich import box
from rich.table import Table

from hybrid.cases.natural import natural_injections
from hybrid.cli.base_case import BaseCaseReport, clock
from hybrid.cli.console import console as make_console
from networks.sweep import power_flow


def print_network(case, built, reports: list[BaseCaseReport]) -> None:
    """Each feeder with its buses, load, ensembles and base case; the totals; the mode."""


    console = make_console()
    network = built.network
    console.print(f"[bold]{case.name}[/bold]  ({case.path})")
    if case.spec.description:
        console.print(case.spec.description)
    table = Table(title=f"{len(network.feeders)} feeders of {case.spec.feeder.source!r} "
                        f"(base case: base load + natural chains, no optimisation)",
                  title_justify="left", box=box.SIMPLE_HEAD)
    for column in ("feeder", "buses", "load MW", "ensembles", "devices", "lowest v pu",
                   "where", "import MW", "violations"):
        table.add_column(column, justify="left" if column in ("feeder", "where") else "right",
                         no_wrap=column == "feeder")
    totals = {"buses": 0, "load": 0.0, "ensembles": 0, "devices": 0.0, "violations": 0}
    natural_import = np.zeros(network.n_steps)
    for problem, report in zip(built.problems, reports, strict=True):
        feeder = problem.feeder
        p_mw, _ = natural_injections(problem)
        load = float(p_mw.sum(axis=1).max())
        devices = float(sum(e.n_devices for e in problem.ensembles))
        violations = report.under_v_min + report.over_v_max + report.over_rating
        table.add_row(
            feeder.name, str(feeder.n_buses), f"{load:.4g}", str(len(problem.ensembles)),
            f"{devices:.5g}", f"{report.v_min.value:.4f}",
            f"bus {report.v_min.bus}, {clock(built, report.v_min.step)}",
            f"{report.import_min_mw:.4g}..{report.import_max_mw:.4g}", str(violations))
        totals["buses"] += feeder.n_buses
        totals["load"] += load
        totals["ensembles"] += len(problem.ensembles)
        totals["devices"] += devices
        totals["violations"] += violations
        natural_import = natural_import + _import(problem)
    lowest = min(reports, key=lambda r: r.v_min.value)
    table.add_section()
    table.add_row("total", str(totals["buses"]), f"{totals['load']:.4g}",
                  str(totals["ensembles"]), f"{totals['devices']:.5g}",
                  f"{lowest.v_min.value:.4f}", "",
                  f"{natural_import.min():.4g}..{natural_import.max():.4g}",
                  str(totals["violations"]))
    table.caption = ("load MW: the peak of the summed nodal load; import MW: base-case import "
                     "range over the steps (total: of the summed import); violations: "
                     "bus-steps outside the voltage limits and branch-steps over rating.")
    console.print(table)
    console.print(_mode_line(built, natural_import))
    if totals["violations"]:
        console.print("[yellow]Limits are violated in the base case:[/yellow] the optimiser "
                      "must move load to meet them (or the case is infeasible; `hybrid solve` "
                      "says where, feeder by feeder).")
    else:
        console.print("[green]The base case meets every limit.[/green]")
    console.print("[green]Case is valid.[/green]")


def _import(problem) -> np.ndarray:

    p_mw, q_mvar = natural_injections(problem)
    return power_flow(problem.feeder, p_mw, q_mvar, on_failure="flag").p_head_mw


def _mode_line(built, natural_import: np.ndarray) -> str:
    network = built.network
    steps = f"{network.n_steps} x {network.step_minutes:g} min from {clock(built, 1)}"
    if not network.coupled:
        modes = sorted({p.mode for p in network.feeders})
        return f"{steps}; {', '.join(modes)} mode; the feeders are independent (solved apart)"
    requested = network.requested_steps
    penalty = network.deviation_penalty_per_mwh
    shed = 1.0 - network.request_mw[requested] / natural_import[requested]
    return (f"{steps}; demand response: one request on the sum of the imports at "
            f"{requested.size} steps ({clock(built, int(requested[0]) + 1)} .. "
            f"{clock(built, int(requested[-1]) + 1)}), "
            f"{np.nanmin(network.request_mw):.4g}..{np.nanmax(network.request_mw):.4g} MW "
            f"({shed.min():.1%}..{shed.max():.1%} below the natural import), "
            + ("met exactly" if penalty is None else f"deviation {penalty:g} per MWh"))
