"""``hybrid feeders``: the library feeders with their descriptions and sizes."""

from __future__ import annotations

import click
import numpy as np

from hybrid.cli.errors import handle_input_errors


def feeder_rows(sizes: bool = True) -> list[dict]:
    """One dict per library feeder: ``name``, ``description`` and, with ``sizes``, ``buses``,
    ``lines``, ``trafos``, ``rated_branches``, ``load_mw``, ``load_mvar``, ``kv`` (levels)."""
    from networks import list_feeders, load

    rows = []
    for name, description in list_feeders().items():
        row: dict = {"name": name, "description": description}
        if sizes:
            feeder = load(name)
            kinds = [kind for kind, _index in feeder.branch_elements]
            row.update(
                buses=feeder.n_buses, lines=kinds.count("line"), trafos=kinds.count("trafo"),
                rated_branches=int(np.isfinite(feeder.i_max_pu).sum()),
                load_mw=float(feeder.p_load_mw.sum()), load_mvar=float(feeder.q_load_mvar.sum()),
                kv=sorted({float(kv) for kv in np.round(feeder.vn_kv, 6)}, reverse=True),
            )
        rows.append(row)
    return rows


@click.command()
@click.option("--no-sizes", is_flag=True,
              help="Names and descriptions only (does not build the feeders: faster).")
@handle_input_errors
def feeders(no_sizes: bool) -> None:
    """List the library feeders a case can name in [feeder] source.

    A case can also name a pandapower JSON file instead (docs/case-files.md).
    """
    from rich.console import Console
    from rich.table import Table

    rows = feeder_rows(sizes=not no_sizes)
    console = Console()
    if not no_sizes:
        table = Table(title="Library feeders (networks.list_feeders)", title_justify="left")
        for column in ("name", "buses", "lines", "trafos", "rated", "MW", "Mvar", "kV"):
            table.add_column(column, justify="left" if column == "name" else "right",
                             no_wrap=True, style="bold" if column == "name" else None)
        for row in rows:
            table.add_row(
                row["name"], str(row["buses"]), str(row["lines"]), str(row["trafos"]),
                str(row["rated_branches"]), f"{row['load_mw']:.4g}", f"{row['load_mvar']:.4g}",
                "/".join(f"{kv:g}" for kv in row["kv"]),
            )
        table.caption = ("rated: branches with a current rating; MW, Mvar: nominal net load "
                         "(loads minus static generation)")
        console.print(table)
    descriptions = Table(show_header=False, box=None, title=None if not no_sizes else
                         "Library feeders (networks.list_feeders)", title_justify="left")
    descriptions.add_column("name", style="bold", no_wrap=True)
    descriptions.add_column("description")
    for row in rows:
        descriptions.add_row(row["name"], row["description"])
    console.print(descriptions)
