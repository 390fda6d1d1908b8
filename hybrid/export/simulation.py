"""The simulation's files in a results folder, added beside the solve's (docs/outputs.md).

:func:`write_simulation` writes ``simulation.csv`` (per step and bus), ``simulation_import.csv``
(per step), ``simulation.json`` (headline figures), ``simulation_heatmap.png`` and
``import_fan.png``, each file atomically (a temporary sibling renamed into place), and adds (or
replaces) a *Simulation* section in ``report.html``. No other file of the folder is touched.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from hybrid.errors import InputError
from hybrid.export.atomic import write_bytes_atomic, write_text_atomic
from hybrid.export.csv_text import csv_text
from hybrid.export.simulation_figures import import_fan_figure, violation_figure
from hybrid.export.tables import json_ready
from hybrid.export.writer import REPORT_FILE
from hybrid.operation.simulate import Simulation

SIMULATION_CSV = "simulation.csv"
IMPORT_CSV = "simulation_import.csv"
SIMULATION_JSON = "simulation.json"
HEATMAP_PNG = "simulation_heatmap.png"
FAN_PNG = "import_fan.png"
SECTION_START = "<!-- hybrid:simulation -->"
SECTION_END = "<!-- /hybrid:simulation -->"


def simulation_table(simulations: Sequence[Simulation]) -> pd.DataFrame:
    """Every feeder's :meth:`Simulation.table` stacked, with a ``feeder`` column first when
    there are several."""
    return _stacked(simulations, lambda simulation: simulation.table())


def import_table(simulations: Sequence[Simulation]) -> pd.DataFrame:
    """Every feeder's :meth:`Simulation.import_table`, with ``feeder`` first when several."""
    return _stacked(simulations, lambda simulation: simulation.import_table())


def _stacked(simulations: Sequence[Simulation], table_of) -> pd.DataFrame:
    if len(simulations) == 1:
        return table_of(simulations[0])
    frames = []
    for simulation in simulations:
        table = table_of(simulation)
        table.insert(0, "feeder", simulation.schedule.feeder.name)
        frames.append(table)
    return pd.concat(frames, ignore_index=True)


def simulation_summary(simulations: Sequence[Simulation]) -> dict:
    """``simulation.json``: one feeder's :meth:`Simulation.summary`, or ``feeders`` (each one's)
    and the largest violation probability over them."""
    if len(simulations) == 1:
        return json_ready(simulations[0].summary())
    feeders = [s.summary() for s in simulations]
    worst = max(feeders, key=lambda f: f["max_violation_probability"])
    return json_ready({"case": feeders[0]["case"], "runs": simulations[0].runs,
                       "seed": simulations[0].seed,
                       "max_violation_probability": worst["max_violation_probability"],
                       "max_violation_feeder": worst["feeder"], "feeders": feeders})


def write_simulation(simulations: Sequence[Simulation], out_dir: str | Path,
                     figures: bool = True) -> list[Path]:
    """Add the simulation's files to the results folder ``out_dir``; return their paths."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise InputError(f"{out_dir}: not a results folder")
    if not simulations:
        raise InputError("simulations: nothing to write")
    written = []
    for name, table in ((SIMULATION_CSV, simulation_table(simulations)),
                        (IMPORT_CSV, import_table(simulations))):
        write_text_atomic(out_dir / name, csv_text(table))
        written.append(out_dir / name)
    summary = simulation_summary(simulations)
    write_text_atomic(out_dir / SIMULATION_JSON,
                      json.dumps(summary, indent=2, allow_nan=False) + "\n")
    written.append(out_dir / SIMULATION_JSON)
    images = {}
    if figures:

        for name, make in ((HEATMAP_PNG, violation_figure), (FAN_PNG, import_fan_figure)):
            buffer = io.BytesIO()
            make(simulations).savefig(buffer, format="png", dpi=110)
            images[name] = buffer.getvalue()
            write_bytes_atomic(out_dir / name, images[name])
            written.append(out_dir / name)
    report = out_dir / REPORT_FILE
    if report.is_file():
        page = report.read_text(encoding="utf-8")
        write_text_atomic(report, with_section(page, report_section(summary, images)))
    return written


def report_section(summary: dict, images: dict[str, bytes]) -> str:
    """The *Simulation* section of ``report.html`` (between :data:`SECTION_START` and
    :data:`SECTION_END`)."""

    feeders = summary.get("feeders", [summary])
    rows = "".join(
        f"<tr><td>{html.escape(str(f['feeder']))}</td>"
        f"<td>{f['max_violation_probability']:.4f} ± {f['max_violation_probability_se']:.4f}</td>"
        f"<td>bus {f['max_violation_bus']}, step {f['max_violation_step']}</td>"
        f"<td>{f['bus_steps_above_5_percent']}</td>"
        f"<td>{f['any_violation_share']:.3f} ± {f['any_violation_share_se']:.3f}</td>"
        f"<td>{f['energy_cost_mean']:.6g} ± {f['energy_cost_se']:.3g} "
        f"(planned {f['planned_energy_cost']:.6g})</td></tr>" for f in feeders)
    forecast = feeders[0].get("forecast")
    errors = ("forecast errors " + html.escape(json.dumps(forecast)) if forecast
              else "exact forecasts")
    parts = [SECTION_START, "<h2>Simulation</h2>",
             f"<p>{summary['runs']} simulated days (seed {summary['seed']}): integer fleets "
             f"following the broadcast, {errors}, exact branch flow. Per bus and step in "
             f"<code>{SIMULATION_CSV}</code>; ± is one Monte Carlo standard error.</p>",
             "<table><tr><th>feeder</th><th>largest violation probability</th><th>where</th>"
             "<th>bus-steps above 5 %</th><th>runs with any violation</th>"
             "<th>energy cost</th></tr>", rows, "</table>"]
    for name, data in images.items():
        encoded = base64.b64encode(data).decode("ascii")
        parts.append(f'<figure><img alt="{name}" src="data:image/png;base64,{encoded}">'
                     f"<figcaption><code>{name}</code></figcaption></figure>")
    parts.append(SECTION_END)
    return "\n".join(parts)


def with_section(page: str, section: str) -> str:
    """``page`` with its simulation section replaced by ``section`` (or inserted before the
    list of files, else before ``</body>``)."""
    start, end = page.find(SECTION_START), page.find(SECTION_END)
    if start >= 0 and end > start:
        return page[:start] + section + page[end + len(SECTION_END):]
    for anchor in ("<h2>Files in this folder</h2>", "</body>"):
        at = page.find(anchor)
        if at >= 0:
            return page[:at] + section + "\n" + page[at:]
    return page + section
