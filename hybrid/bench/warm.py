"""``hybrid bench warm``: what the decomposed solver's warm start saves a receding-horizon caller.

On ``cases/ieee33-price-response.toml``: a first problem over steps ``1..W`` of the day, then
(a) the same problem again and (b) the window one hour later, ``5..W+4``, each solved from
nothing, from the first solve's multipliers, and from its multipliers and consumptions
(``HybridOptions.decomposed_start``; for (b) shifted by the four steps, the last step's value
repeated at the end). Each row is ``repeats`` in-process solves (default 5), its median solve
seconds and the last one's iterations; ``vs cold`` is a row's median over the cold start's of
the same problem in the same command. The devices start the later window from the case's
initial distribution (a caller would take it from the first path).
"""

from __future__ import annotations

import statistics
from pathlib import Path

import numpy as np

from hybrid.bench import print_table, write_rows
from hybrid.cases import load_case
from hybrid.options import HybridOptions
from hybrid.solve import solve_hybrid

CASE = Path(__file__).resolve().parents[2] / "cases" / "ieee33-price-response.toml"
SHIFT_STEPS = 4
"""One hour of quarter-hour steps."""


def shifted(start: dict[str, np.ndarray], steps: int) -> dict[str, np.ndarray]:
    """``start`` moved ``steps`` steps earlier (the last step repeated at the end): the step
    axis is the first of ``(T, n-1)`` multipliers and the last of ``(C, T)`` consumptions; a
    request's multipliers (none in price mode) are dropped."""
    out = {}
    for name, value in start.items():
        if name == "request":
            continue
        axis = 1 if name == "consumption_kw" else 0
        tail = np.repeat(np.take(value, [-1], axis=axis), steps, axis=axis)
        out[name] = np.concatenate([np.take(value, np.arange(steps, value.shape[axis]),
                                            axis=axis), tail], axis=axis)
    return out


def run(quick: bool = False, json_path: Path | None = None, repeats: int | None = None
        ) -> list[dict]:
    """Solve the windows (see the module docstring); print and return the rows."""

    repeats = repeats or 5
    width = 24 if quick else 92
    case = load_case(CASE)
    first = case.problem({"window": [1, width]})
    later = case.problem({"window": [1 + SHIFT_STEPS, width + SHIFT_STEPS]})
    options = HybridOptions(method="decomposed", verify=False)
    previous = solve_hybrid(first, options).warm_start
    prices = {k: v for k, v in previous.items() if k != "consumption_kw"}
    rows = []
    for label, problem, starts in (
            ("same window", first, (None, prices, previous)),
            (f"{SHIFT_STEPS} steps later", later,
             (None, shifted(prices, SHIFT_STEPS), shifted(previous, SHIFT_STEPS)))):
        cold = None
        for name, start in zip(("none", "multipliers", "multipliers + consumptions"), starts,
                               strict=True):
            runs = [solve_hybrid(problem, HybridOptions(method="decomposed", verify=False,
                                                        decomposed_start=start))
                    for _ in range(repeats)]
            seconds = statistics.median(r.timings["solve"] for r in runs)
            cold = seconds if cold is None else cold
            counts = runs[-1].solver_stats["iterations"]
            rows.append({"problem": label, "start": name, "status": runs[-1].status.value,
                         "outer": counts["outer"], "inner": counts["inner"],
                         "solve_seconds": seconds, "vs_cold": seconds / cold,
                         "objective": runs[-1].objective, "repeats": repeats})
    print_table(f"decomposed warm start on ieee33-price-response, {width} steps, medians of "
                f"{repeats}", rows,
                ["problem", "start", "status", "outer", "inner", "solve_seconds", "vs_cold",
                 "objective"], {"solve_seconds": "solve s", "vs_cold": "vs cold"})
    if json_path is not None:
        write_rows(rows, json_path)
    return rows
