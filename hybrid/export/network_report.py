"""The network's ``report.html``: totals, one row per feeder (linked to its own report), the
network's checks, where limits cannot be met, and the overview figure."""

from __future__ import annotations

import html
from collections.abc import Mapping, Sequence
from pathlib import Path

import pandas as pd

from hybrid.export.report import (
    CSS,
    _figure_block,
    _frame_table,
    _summary_table,
    _verification_table,
)
from hybrid.results.network import NetworkResult

FEEDER_COLUMNS = ("feeder", "status", "objective", "import_mwh", "lowest_v_pu", "losses_mwh",
                  "n_buses", "n_ensembles", "verified")


def network_report_html(result: NetworkResult, summary: Mapping,
                        figure_paths: Sequence[Path] = ()) -> str:
    """The page as a string (``summary``: the content of the network's ``summary.json``)."""
    ok = bool(result.ok)
    badge = (f'<span class="badge {"ok" if ok else "bad"}">{html.escape(result.status.value)}'
             f'{"" if ok else " &middot; not verified"}</span>')
    coupling = ("one request on the sum of the imports (solved as one problem)"
                if result.coupled else "independent feeders (solved apart)")
    feeders = pd.DataFrame([{k: f.get(k) for k in FEEDER_COLUMNS}
                            for f in summary.get("feeders", [])])
    links = "".join(f'<li><a href="{html.escape(f["folder"])}/report.html">'
                    f'{html.escape(str(f["feeder"]))}</a></li>' for f in summary["feeders"])
    parts = [
        "<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(result.name)}: hybrid results</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>{html.escape(result.name)} {badge}</h1>",
        f'<p class="meta">{len(result.feeders)} feeders &middot; {html.escape(coupling)} '
        f'&middot; {result.mode} mode &middot; {summary.get("n_steps")} steps of '
        f'{summary.get("step_minutes")} min</p>',
        '<h2>Totals</h2><div class="grid">', _summary_table(summary.get("totals", {})),
        "</div>", "<h2>Feeders</h2>", _frame_table(feeders, len(feeders)),
        "<h2>Checks of the network</h2>",
        (_verification_table(summary["verification"]) if summary.get("verification") else
         "<p>Nothing couples the feeders: each is verified on its own (its report).</p>"),
    ]
    if result.infeasible_where:
        parts += ["<h2>Diagnosis</h2>",
                  f'<p class="diagnosis">{html.escape(result.infeasible_where)}</p>']
    if figure_paths:
        parts += ["<h2>Overview</h2>", *(_figure_block(Path(p)) for p in figure_paths)]
    parts += ["<h2>Each feeder's report</h2>", f"<ul>{links}</ul>", "</body></html>"]
    return "\n".join(parts) + "\n"
