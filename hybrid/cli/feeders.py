"""``hybrid feeders``: the library feeders with their descriptions and sizes."""

from __future__ import annotations

import click
import numpy as np
from rich.table import Table

from hybrid.cli.console import console as make_console
from hybrid.cli.errors import handle_input_errors
from hybrid.cli.feeders_threephase import three_phase_table
from networks import list_feeders, load_feeders


def feeder_rows(sizes: bool = True) -> list[dict]:
    """One dict per library net: ``name``, ``description`` and, with ``sizes``, ``feeders``
    (how many :func:`networks.load_feeders` gives), ``buses`` (summed over its feeders, a
    shared root counted once), ``lines``, ``trafos``, ``rated_branches``, ``load_mw``,
    ``load_mvar``, ``kv`` (levels)."""

    rows = []
    for name, description in list_feeders().items():
        row: dict = {"name": name, "description": description}
        if sizes:
            parts = load_feeders(name)
            kinds = [kind for feeder in parts for kind, _index in feeder.branch_elements]
            roots = {int(feeder.buses[0]) for feeder in parts}
            row.update(
                feeders=len(parts),
                buses=sum(feeder.n_buses for feeder in parts) - len(parts) + len(roots),
                lines=kinds.count("line"), trafos=kinds.count("trafo"),
                rated_branches=sum(int(np.isfinite(f.i_max_pu).sum()) for f in parts),
                load_mw=sum(float(f.p_load_mw.sum()) for f in parts),
                load_mvar=sum(float(f.q_load_mvar.sum()) for f in parts),
                kv=sorted({float(kv) for f in parts for kv in np.round(f.vn_kv, 6)},
                          reverse=True),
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

    rows = feeder_rows(sizes=not no_sizes)
    console = make_console()
    console.width = max(console.width, 132)  # the Kerber names and nine columns
    if not no_sizes:
        table = Table(title="Library feeders (networks.list_feeders)", title_justify="left")
        for column in ("name", "feeders", "buses", "lines", "trafos", "rated", "MW", "Mvar",
                       "kV"):
            table.add_column(column, justify="left" if column == "name" else "right",
                             no_wrap=True, style="bold" if column == "name" else None)
        for row in rows:
            table.add_row(
                row["name"], str(row["feeders"]), str(row["buses"]), str(row["lines"]),
                str(row["trafos"]),
                str(row["rated_branches"]), f"{row['load_mw']:.4g}", f"{row['load_mvar']:.4g}",
                "/".join(f"{kv:g}" for kv in row["kv"]),
            )
        table.caption = ("feeders: the radial feeders networks.load_feeders splits the net into "
                         "(a net with several external grids loads only that way); rated: "
                         "branches with a current rating; MW, Mvar: nominal net load (loads "
                         "minus static generation)")
        console.print(table)
    descriptions = Table(show_header=False, box=None, title=None if not no_sizes else
                         "Library feeders (networks.list_feeders)", title_justify="left")
    descriptions.add_column("name", style="bold", no_wrap=True)
    descriptions.add_column("description")
    for row in rows:
        descriptions.add_row(row["name"], row["description"])
    console.print(descriptions)

    console.print(three_phase_table())
