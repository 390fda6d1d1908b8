"""Entry point of the ``hybrid`` console script: the command group and its sub-commands."""

from __future__ import annotations

import click

from hybrid.cli.bench import bench
from hybrid.cli.check import check
from hybrid.cli.feeders import feeders
from hybrid.cli.fit import fit
from hybrid.cli.operate import operate
from hybrid.cli.paper import paper
from hybrid.cli.simulate import simulate
from hybrid.cli.solve import solve
from hybrid.cli.study import study


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="hybrid")
def main() -> None:
    """Grid-aware optimiser for ensembles of cycling loads."""


for command in (solve, study, check, feeders, paper, bench, simulate, operate, fit):
    main.add_command(command)
