"""``hybrid check CASE``: validate a case and show its feeder, ensembles and base-case power flow.

Nothing is optimised: the base case is the base load plus every ensemble left to its natural
chain, run through the branch-flow sweep. It tells whether the limits would hold without
control (if not, the optimiser has to move load, or the case may be infeasible).
Exit codes: 0 valid, 2 invalid (the message names the file, the key and the CSV line).
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
from rich import box
from rich.table import Table

from hybrid.cases import load_case, parse_assignment
from hybrid.cases.natural import natural_power_kw
from hybrid.cases.schema import ALL_LOADED
from hybrid.cli.base_case import BaseCaseReport, Extreme, base_case_report, clock
from hybrid.cli.check_network import print_network
from hybrid.cli.check_threephase import (
    is_three_phase_source,
    preview_three_phase,
    print_three_phase_case,
)
from hybrid.cli.console import console as make_console
from hybrid.cli.errors import handle_input_errors
from hybrid.problem import KW_PER_MW


def bus_ranges(buses) -> str:
    """``[1, 2, 3, 5, 7, 8]`` -> ``"1-3, 5, 7-8"`` (sorted)."""
    ordered = sorted(int(b) for b in buses)
    parts, start = [], None
    for index, bus in enumerate(ordered):
        if start is None:
            start = bus
        if index + 1 == len(ordered) or ordered[index + 1] != bus + 1:
            parts.append(str(bus) if bus == start else f"{start}-{bus}")
            start = None
    return ", ".join(parts)


@click.command()
@click.argument("case_path", metavar="CASE", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--set", "assignments", multiple=True, metavar="KEY=VALUE",
              help="Override a key of the case (TOML value syntax), e.g. --set v_min_pu=0.93; "
                   "repeatable. See docs/case-files.md, 'Overrides'.")
@click.option("--per-bus", is_flag=True, help="Also list every bus's ensembles.")
@click.option("--quiet", is_flag=True, help="Print nothing; the exit code says whether the "
                                            "case is valid.")
@handle_input_errors
def check(case_path: Path, assignments: tuple[str, ...], per_bus: bool, quiet: bool) -> None:
    """Validate CASE (a TOML case file) and show its feeder, ensembles and base-case power flow.

    A case of several feeders lists each feeder (buses, load, ensembles, base-case voltages
    and import) and the totals.

    Exit code 0 when the case is valid, 2 when it is not (the message names the file, the key
    and, for a CSV profile, the line).
    """
    preview_three_phase(case_path, quiet)  # a three-phase source: shown before the case
    overrides = dict(parse_assignment(text) for text in assignments)
    case = load_case(case_path).with_overrides(overrides)
    case.options()  # the solver's settings too (Ipopt options Ipopt refuses are bad input)
    built = case.build()
    if is_three_phase_source(case.spec.feeder.source):
        print_three_phase_case(case, built, quiet)
        return
    if len(built.network.feeders) > 1:

        reports = [base_case_report(problem) for problem in built.problems]
        if not quiet:
            print_network(case, built, reports)
        return
    report = base_case_report(built.problem)
    if not quiet:
        _print(case, built, report, per_bus)


def _print(case, built, report: BaseCaseReport, per_bus: bool) -> None:

    console = make_console()
    spec, problem = case.spec, built.problem
    console.print(f"[bold]{case.name}[/bold]  ({case.path})")
    if spec.description:
        console.print(spec.description)
    console.print(_feeder_table(case, problem))
    console.print(_horizon_table(case, built))
    console.print(_ensemble_table(built))
    if per_bus and problem.ensembles:
        console.print(_per_bus_table(built))
    console.print(_base_case_table(built, report))
    if report.failed_steps:
        console.print(f"[red]The base-case power flow did not converge at steps "
                      f"{list(report.failed_steps)}[/red] (the feeder collapses at that load).")
    if report.violated:
        console.print("[yellow]Limits are violated in the base case:[/yellow] the optimiser must "
                      "move load to meet them (or the case is infeasible; `hybrid solve` says "
                      "which, with a diagnosis).")
    else:
        console.print("[green]The base case meets every limit.[/green]")
    console.print("[green]Case is valid.[/green]")


def _key_value_table(title: str):

    table = Table(title=title, show_header=False, title_justify="left")
    table.add_column("key", style="bold")
    table.add_column("value")
    return table


def _feeder_table(case, problem):
    feeder = problem.feeder
    kinds = [kind for kind, _index in feeder.branch_elements]
    table = _key_value_table("Feeder")
    table.add_row("feeder", f"{feeder.name} (source {case.spec.feeder.source!r})")
    table.add_row("buses", f"{feeder.n_buses} (root bus {int(feeder.buses[0])})")
    table.add_row("branches", f"{feeder.n_branches}: {kinds.count('line')} lines, "
                              f"{kinds.count('trafo')} transformers; "
                              f"{int(np.isfinite(feeder.i_max_pu).sum())} with a current rating")
    levels = ", ".join(f"{kv:g}" for kv in sorted(set(np.round(feeder.vn_kv, 6)), reverse=True))
    table.add_row("voltage levels", f"{levels} kV")
    table.add_row("nominal load", f"{feeder.p_load_mw.sum():.4g} MW, "
                                  f"{feeder.q_load_mvar.sum():.4g} Mvar at "
                                  f"{int((feeder.p_load_mw > 0).sum())} buses")
    table.add_row("root voltage", f"{feeder.v_root_pu:g} pu")
    v_min, v_max = problem.v_min_pu[1:], problem.v_max_pu[1:]
    table.add_row("voltage limits", f"{v_min.min():g}" + (f"..{v_min.max():g}" if np.ptp(v_min)
                                                           else "")
                  + " to " + f"{v_max.min():g}" + (f"..{v_max.max():g}" if np.ptp(v_max) else "")
                  + " pu" + (f" ({len(case.spec.limits.per_bus)} per-bus entries)"
                             if case.spec.limits.per_bus else ""))
    rated = int(np.isfinite(feeder.i_max_pu).sum())
    table.add_row("current limits", ("not enforced" if not problem.current_limits else
                                     "enforced" if rated else "enforced (no branch is rated)"))
    return table


def _horizon_table(case, built):
    problem = built.problem
    first, last = built.window
    spec = case.spec
    table = _key_value_table("Horizon and mode")
    window = "" if (first, last) == (1, spec.horizon.steps) else \
        f" (steps {first}..{last} of {spec.horizon.steps})"
    table.add_row("steps", f"{problem.n_steps} x {problem.step_minutes:g} min{window}, "
                           f"{clock(built, 1)} to {clock(built, problem.n_steps)}")
    price = problem.price_per_mwh
    table.add_row("price", f"{price.min():.4g} .. {price.max():.4g} per MWh (mean "
                           f"{price.mean():.4g})")
    base = problem.base_p_mw.sum(axis=1)
    table.add_row("base load", f"{base.min():.4g} .. {base.max():.4g} MW")
    if problem.mode == "price":
        table.add_row("mode", "price response")
    else:
        request = problem.request_mw
        requested = np.flatnonzero(~np.isnan(request)) + 1
        penalty = problem.deviation_penalty_per_mwh
        table.add_row("mode", "demand response, " + (
            "request met exactly" if penalty is None else f"deviation {penalty:g} per MWh"))
        table.add_row("request", (
            f"{requested.size} steps ({clock(built, int(requested[0]))} .. "
            f"{clock(built, int(requested[-1]))}), {np.nanmin(request):.4g} .. "
            f"{np.nanmax(request):.4g} MW"))
    return table


def _ensemble_table(built):


    problem = built.problem
    mean_kw = natural_power_kw(problem).mean(axis=0) if problem.ensembles else np.zeros(0)
    table = Table(title="Ensembles (natural behaviour, no control)", title_justify="left",
                  box=box.SIMPLE_HEAD, pad_edge=False)
    for column in ("ensemble", "chain", "buses", "devices", "kW/dev", "MW", "w/nat"):
        left = column in ("ensemble", "chain", "buses")
        table.add_column(column, justify="left" if left else "right",
                         no_wrap=column not in ("buses", "chain"),
                         min_width=8 if column in ("buses", "chain") else None)
    total_mw, sizing = 0.0, []
    for group in built.groups:
        members = [problem.ensembles[i] for i in group.members]
        counts = np.array([m.n_devices for m in members])
        mw = float(counts @ mean_kw[list(group.members)] / KW_PER_MW)
        total_mw += mw
        share = group.spec.share_of_peak_load
        sizing.append(f"{group.spec.name}: " + (f"{share:.0%} of each bus's peak load"
                                                if share is not None else "n_devices given"))
        per_bus = f"{counts.min():.4g}" + (f"..{counts.max():.4g}" if np.ptp(counts) else "")
        table.add_row(
            group.spec.name, f"{group.chain_kind} S={group.chain.n_states}",
            _group_buses(group, members), f"{counts.sum():.6g}\n({per_bus}/bus)",
            f"{float(mean_kw[group.members[0]]):.4g}", f"{mw:.4g}",
            f"{group.spec.welfare_weight_per_nat:g}",
        )
    if not built.groups:
        table.add_row("(none)", *[""] * 6)
    table.caption = (f"Sized by {'; '.join(sizing) or '-'}. kW/dev: natural mean draw of one "
                     f"device; MW: of all devices, total {total_mw:.4g} MW; w/nat: welfare "
                     f"weight per nat and device.")
    return table


def _group_buses(group, members, width: int = 24) -> str:

    if group.spec.buses == ALL_LOADED:
        return f"all loaded ({len(members)})"
    text = bus_ranges(m.bus for m in members)
    return text if len(text) <= width else f"{text[:width - 3]}... ({len(members)})"


def _per_bus_table(built):


    problem = built.problem
    mean_kw = natural_power_kw(problem).mean(axis=0)
    table = Table(title="Ensembles per bus", title_justify="left")
    for column in ("ensemble", "bus", "devices", "natural MW", "power factor"):
        table.add_column(column, justify="left" if column == "ensemble" else "right")
    for index, item in enumerate(problem.ensembles):
        table.add_row(item.name, str(item.bus), f"{item.n_devices:.6g}",
                      f"{item.n_devices * mean_kw[index] / KW_PER_MW:.4g}",
                      f"{item.power_factor:.4g}")
    return table


def _base_case_table(built, report: BaseCaseReport):
    table = _key_value_table("Base-case power flow (base load + natural chains, no optimisation)")

    def where(extreme: Extreme, kind: str = "bus") -> str:
        return f"{kind} {extreme.bus}, step {extreme.step} ({clock(built, extreme.step)})"

    table.add_row("lowest voltage", f"{report.v_min.value:.4f} pu at {where(report.v_min)}")
    table.add_row("highest voltage", f"{report.v_max.value:.4f} pu at {where(report.v_max)}")
    table.add_row("import", f"{report.import_min_mw:.4g} .. {report.import_max_mw:.4g} MW")
    table.add_row("losses", f"{report.losses_mwh:.4g} MWh (peak {report.peak_losses_mw:.4g} MW)")
    if report.max_loading is not None:
        table.add_row("highest branch loading", f"{report.max_loading.value:.1%} of rating at "
                                                f"{where(report.max_loading, 'branch to bus')}")
    below = (f"{report.under_v_min} bus-steps below v_min (worst by "
             f"{report.worst_under_pu:.4f} pu)" if report.under_v_min else "none below v_min")
    above = f"{report.over_v_max} above v_max" if report.over_v_max else "none above v_max"
    rated = f", {report.over_rating} branch-steps over rating" if report.over_rating else ""
    table.add_row("limit violations", f"{below}, {above}{rated}")
    return table
