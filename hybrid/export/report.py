"""``report.html``: one self-contained page with the summary, the verification, the diagnosis
and the figures (embedded as base64 PNG; inline CSS; no external assets, no scripts)."""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

from hybrid.results import HybridResult

MAX_TABLE_ROWS = 40
"""Rows shown of the ensembles table (``ensembles.csv`` has every step of them all)."""
MAX_DIAGNOSIS_ROWS = 15
"""Worst bus-steps shown of the diagnosis (``diagnosis.csv`` has them all)."""

FIGURE_CAPTIONS = {
    "voltage_heatmap.png": "Voltage magnitude per bus and step; hatched cells sit at a limit.",
    "substation.png": "Import at the substation: base load, ensembles and losses, against the "
                      "price or the operator's request.",
    "states.png": "Share of devices in each state over time at the chosen buses "
                  "(warm solid: drawing power, cool dashed: idle).",
    "dlmp_heatmap.png": "Distribution locational marginal prices and their premium over the "
                        "substation.",
    "feeder_voltage.png": "The feeder, each bus coloured by its lowest voltage over the horizon.",
}

CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 2rem auto;
       max-width: 1100px; padding: 0 1rem; color: #1f2933; line-height: 1.45; }
h1 { font-size: 1.6rem; margin-bottom: 0.2rem; }
h2 { font-size: 1.2rem; margin-top: 2rem; border-bottom: 1px solid #d9dee4; padding-bottom: 4px; }
.meta { color: #52606d; margin-top: 0; }
.badge { display: inline-block; padding: 2px 10px; border-radius: 10px; font-weight: 600;
         font-size: 0.9rem; vertical-align: middle; }
.ok { background: #d9f2e3; color: #17603a; } .bad { background: #fbe0e0; color: #8a1c1c; }
table { border-collapse: collapse; margin: 0.5rem 0; font-size: 0.9rem; }
th, td { padding: 4px 10px; border-bottom: 1px solid #e4e7eb; text-align: left; }
th { background: #f5f7fa; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; font-family: ui-monospace,
         'SFMono-Regular', Menlo, monospace; }
tr.failed td { background: #fdf0f0; }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(320px, 1fr)); gap: 0 2rem; }
figure { margin: 1.2rem 0; } figure img { max-width: 100%; border: 1px solid #e4e7eb; }
figcaption { color: #52606d; font-size: 0.9rem; }
.diagnosis { background: #fff7e6; border-left: 4px solid #f0a020; padding: 0.6rem 1rem; }
code { background: #f5f7fa; padding: 0 3px; }
"""

SUMMARY_ROWS = (
    ("status", "status", ""),
    ("mode", "mode", ""),
    ("objective", "objective", "money"),
    ("energy_cost", "energy cost", "money"),
    ("welfare", "welfare cost of the ensembles", "money"),
    ("request_cost", "request deviation cost", "money"),
    ("import_mwh", "energy imported", "MWh"),
    ("peak_import_mw", "peak import", "MW"),
    ("ensemble_mwh", "energy drawn by the ensembles", "MWh"),
    ("losses_mwh", "losses", "MWh"),
    ("request_deviation_mwh", "deviation from the request", "MWh"),
    ("lowest_v_pu", "lowest voltage", "pu"),
    ("lowest_v_bus", "... at bus", ""),
    ("lowest_v_step", "... at step", ""),
    ("highest_v_pu", "highest voltage", "pu"),
    ("bus_steps_at_v_min", "bus-steps at the lower limit", ""),
    ("n_steps", "steps", ""),
    ("step_minutes", "step length", "min"),
    ("n_buses", "buses", ""),
    ("n_ensembles", "ensembles", ""),
    ("iterations", "Ipopt iterations", ""),
    ("build_seconds", "build", "s"),
    ("setup_seconds", "solver set-up", "s"),
    ("warm_start_seconds", "warm start", "s"),
    ("solve_seconds", "solve", "s"),
)


def _number(value) -> str:
    if value is None:
        return "&ndash;"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "&ndash;"
        if value != 0.0 and (abs(value) < 1e-3 or abs(value) >= 1e7):
            return f"{value:.3e}"
        return f"{value:,.4f}".rstrip("0").rstrip(".")
    return html.escape(str(value))


def _cell(value) -> str:
    numeric = isinstance(value, int | float) and not isinstance(value, bool)
    return f'<td class="num">{_number(value)}</td>' if numeric else f"<td>{_number(value)}</td>"


def _summary_table(summary: Mapping) -> str:
    rows = []
    for key, label, unit in SUMMARY_ROWS:
        if key not in summary:
            continue
        rows.append(f"<tr><th>{html.escape(label)}</th>{_cell(summary[key])}"
                    f"<td>{html.escape(unit)}</td></tr>")
    return "<table>" + "".join(rows) + "</table>"


def _verification_table(verification: Mapping) -> str:
    if not verification:
        return "<p>No checks were run (the solve did not end at a usable point).</p>"
    head = ("<tr><th>check</th><th>value</th><th>tolerance</th><th>passed</th>"
            "<th>detail</th></tr>")
    rows = []
    for name, check in verification.items():
        passed = check.get("passed")
        mark = "&#10003;" if passed else ("&ndash;" if passed is None else "&#10007;")
        css = ' class="failed"' if passed is False else ""
        rows.append(f"<tr{css}><td><code>{html.escape(name)}</code></td>"
                    f"{_cell(check.get('value'))}{_cell(check.get('tolerance'))}"
                    f"<td>{mark}</td><td>{html.escape(str(check.get('detail', '')))}</td></tr>")
    return "<table>" + head + "".join(rows) + "</table>"


def _frame_table(frame: pd.DataFrame, limit: int = MAX_TABLE_ROWS) -> str:
    shown = frame.head(limit)
    head = "".join(f"<th>{html.escape(str(c))}</th>" for c in shown.columns)
    body = "".join(
        "<tr>" + "".join(_cell(v.item() if hasattr(v, "item") else v) for v in row) + "</tr>"
        for row in shown.itertuples(index=False))
    more = (f"<p>{len(frame) - limit} more rows in the CSV file.</p>"
            if len(frame) > limit else "")
    return f"<table><tr>{head}</tr>{body}</table>{more}"


def _ensembles_frame(result: HybridResult) -> pd.DataFrame:
    hours = result.step_minutes / 60.0
    return pd.DataFrame({
        "ensemble": [e.name for e in result.ensembles],
        "bus": [int(e.bus) for e in result.ensembles],
        "devices": [float(e.n_devices) for e in result.ensembles],
        "energy_mwh": [float(e.p_mw.sum() * hours) for e in result.ensembles],
        "peak_mw": [float(e.p_mw.max()) for e in result.ensembles],
        "welfare_nats_per_device": [float(e.welfare_nats) for e in result.ensembles],
        "welfare_cost": [float(e.welfare_cost) for e in result.ensembles],
    })


def _figure_block(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    caption = FIGURE_CAPTIONS.get(path.name, path.stem.replace("_", " "))
    return (f'<figure><img alt="{html.escape(path.stem)}" src="data:image/png;base64,{data}">'
            f"<figcaption><code>{html.escape(path.name)}</code>: {html.escape(caption)}"
            "</figcaption></figure>")


def report_html(result: HybridResult, summary: Mapping, figure_paths: Sequence[Path] = (),
                files: Sequence[str] = ()) -> str:
    """The report page as a string: ``summary`` is the content of ``summary.json``;
    ``figure_paths`` the PNGs to embed; ``files`` the names of the folder's other outputs."""
    ok = bool(result.ok)
    badge = (f'<span class="badge {"ok" if ok else "bad"}">'
             f'{html.escape(str(summary.get("status")))}'
             f'{"" if ok else " &middot; not verified"}</span>')
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(result.name)}: hybrid results</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>{html.escape(result.name)} {badge}</h1>",
        f'<p class="meta">{html.escape(str(summary.get("mode", "")))} mode &middot; '
        f'{_number(summary.get("n_steps"))} steps of {_number(summary.get("step_minutes"))} min '
        f'&middot; formulation {html.escape(str(summary.get("formulation", "")))} &middot; '
        f'written {html.escape(str(summary.get("written_at", "")))}</p>',
        '<h2>Summary</h2><div class="grid">', _summary_table(summary), "</div>",
        "<h2>Verification</h2>", _verification_table(summary.get("verification", {})),
    ]
    if result.diagnosis is not None:
        parts += ["<h2>Diagnosis</h2>",
                  f'<p class="diagnosis">{html.escape(result.diagnosis.summary())}</p>']
        if not result.diagnosis.table.empty:
            worst = result.diagnosis.table.sort_values("shortfall", ascending=False)
            parts += ["<p>Worst element-steps (all in <code>diagnosis.csv</code>):</p>",
                      _frame_table(worst, MAX_DIAGNOSIS_ROWS)]
    if result.ensembles:
        parts += ["<h2>Ensembles</h2>", _frame_table(_ensembles_frame(result))]
    if figure_paths:
        parts += ["<h2>Figures</h2>", *(_figure_block(Path(p)) for p in figure_paths)]
    if files:
        links = "".join(f'<li><a href="{html.escape(name)}">{html.escape(name)}</a></li>'
                        for name in files)
        parts += ["<h2>Files in this folder</h2>",
                  "<p>Columns and units: <code>docs/outputs.md</code>.</p>", f"<ul>{links}</ul>"]
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"
