"""``hybrid bench ...``: benchmarks that print tables (never timed assertions).

Each benchmark is a module of :mod:`hybrid.bench` with a ``run(quick, json_path)`` function that
prints its tables and returns its rows.
"""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path

import click

_JSON = click.option(
    "--json", "json_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
    help="Also write the rows as a JSON list to this file.",
)
_QUICK = click.option("--quick", is_flag=True, help="Smaller sizes, for a smoke run.")
_REPEATS = click.option("--repeats", type=click.IntRange(min=1), default=None,
                        help="Runs per row, each in a fresh process (the table quotes medians; "
                             "benchmarks that repeat in-process ignore it).")


@click.group()
def bench() -> None:
    """Benchmarks; each prints a table, timings as medians and ratios within one run."""


def _runner(module: str, help_text: str) -> click.Command:
    @_JSON
    @_QUICK
    @_REPEATS
    def command(json_path: Path | None, quick: bool, repeats: int | None) -> None:
        if json_path is not None:
            json_path.parent.mkdir(parents=True, exist_ok=True)
        run = importlib.import_module(f"hybrid.bench.{module}").run
        extra = {"repeats": repeats} if "repeats" in inspect.signature(run).parameters else {}
        run(quick=quick, json_path=json_path, **extra)

    command.__doc__ = help_text
    return click.command(name=module.replace("_", "-"))(command)


for _module, _help in {
    "command": "hybrid solve end to end on a 1,000-bus day against its solve and verification.",
    "dp_batch": "One batched DP evaluation from 500 to 20,000 ensembles: whole, chunked, threads.",
    "engine": "DP regimes, lambda root-finding (Newton vs gradient descent) and tracking.",
    "networks": "Branch-flow sweep against a loop of pandapower power flows.",
    "nlp": "The hybrid NLP on ieee33/ieee69: warm vs cold, against a conic baseline.",
    "infeasible": "Time to an infeasibility verdict against the feasible twin of each case.",
    "conditioning": "The NLP on LV feeders per unit of their own base against net.sn_mva.",
    "scale": "The decomposed solver against the NLP from 33 to 5,000 buses at 96 steps.",
    "scale_three_phase": "IEEE 123 in three phases: decomposed, NLP and distopf's LinDist3Flow.",
    "operation": "Receding horizon: seconds per re-solve of the day, decomposed and NLP.",
    "simulate": "Monte Carlo of a schedule on ieee33: vectorised over runs vs one at a time.",
    "warm": "The decomposed solver's warm start: the same window and one an hour later.",
}.items():
    bench.add_command(_runner(_module, _help))
