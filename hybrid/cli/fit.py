"""``hybrid fit TELEMETRY --out CHAIN.json``: a chain learned from device telemetry."""

from __future__ import annotations

from pathlib import Path

import click

from hybrid.cli.errors import input_errors, solver_errors
from hybrid.fitting.chainfile import write_chain_file
from hybrid.fitting.fit import fit_chain
from hybrid.fitting.profiles import KINDS
from hybrid.fitting.report import fit_report, report_text, write_report
from hybrid.fitting.telemetry import read_telemetry, validate_telemetry


@click.command()
@click.argument("telemetry", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="The chain file to write (JSON, schema hybrid/fitted-chain).")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="The report JSON (default: CHAIN with .report.json).")
@click.option("--bins", type=click.IntRange(min=1, max=100), default=None,
              help="Dead-band bins per mode (default: chosen by held-out likelihood).")
@click.option("--profile", type=click.Choice(["auto", *KINDS]), default="auto",
              show_default=True, help="Whether pbar varies by hour of day, by outdoor "
              "temperature (needs outdoor_c), by solar irradiance (needs solar_w_m2), or a "
              "combination.")
@click.option("--holdout-share", type=click.FloatRange(0.0, 1.0, max_open=True), default=0.25,
              show_default=True, help="Share of the days (the last) held out for the scores.")
@click.option("--min-transitions", type=click.IntRange(min=1), default=20, show_default=True,
              help="Fewest training transitions out of every state.")
@click.option("--max-gap-minutes", type=click.FloatRange(min=0.0), default=30.0,
              show_default=True, help="Longest gap of missing samples in a device's series.")
@click.option("--on-power-kw", type=click.FloatRange(min=0.0, min_open=True), default=1.0,
              show_default=True, help="Power of the on states without a power_kw column.")
@click.option("--quiet", is_flag=True, help="Print nothing but errors.")
def fit(telemetry: Path, out: Path, report_path: Path | None, bins: int | None, profile: str,
        holdout_share: float, min_transitions: int, max_gap_minutes: float,
        on_power_kw: float, quiet: bool) -> None:
    """Fit a chain to TELEMETRY (CSV, CSV.GZ or Parquet: device, time, on or runtime_s,
    temperature_c[, power_kw, outdoor_c, solar_w_m2]; docs/fitting.md) and write it to --out, with a
    report beside it. Exit codes: 0 fitted; 2 bad telemetry (the message names the file,
    device and row) or too few transitions per state; 4 a failure while writing.
    """

    with input_errors():
        frame = read_telemetry(telemetry)
        data = validate_telemetry(frame, source=str(telemetry), max_gap_minutes=max_gap_minutes,
                                  row_offset=1 if telemetry.suffix == ".parquet" else 2)
        fitted = fit_chain(data, n_bins=bins, profile=profile, holdout_share=holdout_share,
                           min_transitions=min_transitions, on_power_kw=on_power_kw)
    with solver_errors():
        report = fit_report(fitted, data)
        write_chain_file(fitted, out)
        report_path = report_path or out.with_suffix(".report.json")
        write_report(report, report_path)
    if not quiet:
        click.echo(report_text(report), nl=False)
        click.echo(f"chain written to {out}, report to {report_path}")
