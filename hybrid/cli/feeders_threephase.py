"""The three-phase library feeders in ``hybrid feeders`` (names and descriptions)."""

from __future__ import annotations

from rich.table import Table

from networks.threephase.library import balanced_equivalent, list_three_phase


def three_phase_table():
    """A rich table of :func:`networks.threephase.library.list_three_phase`."""


    table = Table(show_header=False, box=None, title="Three-phase library feeders "
                  "(networks.load(name) gives a ThreePhaseFeeder; hybrid check shows them, "
                  "hybrid solve needs a balanced equivalent)", title_justify="left")
    table.add_column("name", style="bold", no_wrap=True)
    table.add_column("description")
    for name, text in list_three_phase().items():
        balanced = balanced_equivalent(name)
        table.add_row(name, text + (f"; balanced equivalent {balanced!r}" if balanced else ""))
    return table
