"""``hybrid paper``: the paper's section 5 experiment (figures 2 and 3 and a summary)."""

from __future__ import annotations

from pathlib import Path

import click
from rich.table import Table

from hybrid.cli.console import console as make_console
from hybrid.cli.errors import input_errors, solver_errors
from hybrid.experiments.paper import run_paper_experiment, summary, write_outputs


@click.command()
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              default=Path("results/paper"), show_default=True,
              help="Output folder; replaced as a whole once every file is written.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of the random cost 1 + rand(t) and of the device simulation.")
@click.option("--steps", type=click.IntRange(min=1), default=50, show_default=True,
              help="Horizon T in steps of the chain (5 minutes with the default TCL).")
@click.option("--devices", type=click.IntRange(min=0), default=10_000, show_default=True,
              help="Devices simulated under each solution as a check (0 to skip).")
@click.option("--quiet", is_flag=True, help="Print nothing but errors.")
def paper(out_dir: Path, seed: int, steps: int, devices: int, quiet: bool) -> None:
    """Cost vs welfare on the 8-state TCL chain, with gamma = 1 and with a transition penalty.

    Writes rho_no_penalty.png, rho_penalty.png (the paper's figures 2 and 3) and summary.json
    (objective, cost, welfare and homogeneity of both runs, and whether the paper's claim holds).
    """

    with input_errors(), solver_errors():
        experiment = run_paper_experiment(n_steps=steps, seed=seed, n_devices=devices)
        written = write_outputs(experiment, out_dir)
    if quiet:
        return
    _print_summary(summary(experiment), written)


def _print_summary(data: dict, written: Path) -> None:


    runs, natural = data["runs"], data["natural"]
    table = Table(title=f"Paper section 5, T = {data['n_steps']}, seed = {data['seed']}")
    table.add_column("per device")
    for column in ("natural (p = pbar)", *runs):
        table.add_column(column, justify="right")

    def row(label: str, key: str, fmt: str = ".6f", natural_value=None) -> None:
        values = [format(run[key], fmt) if key in run else "-" for run in runs.values()]
        shown = "-" if natural_value is None else format(natural_value, fmt)
        table.add_row(label, shown, *values)

    table.add_row("regime", "-", *(run["regime"] for run in runs.values()))
    row("objective J", "objective", natural_value=natural["cost"])
    row("cost", "cost", natural_value=natural["cost"])
    row("welfare", "welfare", natural_value=0.0)
    row("entropy (mean, / log S)", "entropy", natural_value=natural["entropy"])
    row("spread (mean max - min)", "spread", natural_value=natural["spread"])
    row("on share (mean)", "on_share_mean", natural_value=natural["on_share_mean"])
    table.add_row("devices: max |error| / se", "-", *(
        f"{run['devices']['max_standard_errors']:.2f}" if run["devices"] else "-"
        for run in runs.values()))
    console = make_console()
    console.print(table)
    claim = data["claim"]
    verdict = "holds" if claim["holds"] else "does NOT hold"
    console.print(
        f"Claim (penalty -> more homogeneous, by mean normalised entropy): {verdict}: "
        f"{claim['entropy_penalty']:.6f} with penalty vs {claim['entropy_no_penalty']:.6f} "
        f"without (spread {claim['spread_penalty']:.6f} vs {claim['spread_no_penalty']:.6f})."
    )
    negative = [name for name, run in runs.items() if run["welfare"] < 0]
    if negative:
        console.print(
            f"Note: the welfare of {', '.join(negative)} is negative: with gamma varying within "
            f"a column the weighted sum of p log(p / pbar) is not a divergence (docs/model.md)."
        )
    console.print(f"Wrote {written}/")
