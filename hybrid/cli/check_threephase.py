"""``hybrid check`` of a case whose ``[feeder] source`` is a three-phase feeder.

The three-phase feeder (an OpenDSS ``.dss`` file relative to the case file, or a three-phase
library name) is read and shown: its size, its three-phase power flow at the file's own loads
(lowest and highest per-phase voltage with their node, the largest voltage unbalance factor).
The case itself is then shown by :func:`print_three_phase_case`: its ensembles per phase,
limits and base case on the three-phase feeder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import networks
from hybrid.cases import CaseError, read_spec
from hybrid.cli.console import console as make_console
from hybrid.problem import KW_PER_MW
from hybrid.problem.three_phase import entry_power_flow
from networks.threephase.library import is_three_phase_source
from networks.threephase.sequence import voltage_unbalance


def preview_three_phase(case_path: Path, quiet: bool = False) -> None:
    """Show the three-phase feeder of ``case_path`` if its source is one; nothing otherwise."""

    source = read_spec(case_path).feeder.source
    if not is_three_phase_source(source):
        return

    target = source if not source.lower().endswith(".dss") else Path(case_path).parent / source
    try:
        feeder = networks.load(target)
    except networks.errors.InputError as exc:

        raise CaseError.at(Path(case_path), "feeder.source", str(exc)) from None
    if quiet:
        return
    flow = networks.power_flow(feeder)
    v = flow.v_pu[0]
    low, high = int(v.argmin()), int(v.argmax())
    vuf = voltage_unbalance(feeder, flow.v)
    console = make_console()
    console.print(f"[bold]{feeder.describe()}[/bold]")
    console.print(
        f"power flow at its own loads: lowest {v[low]:.4f} pu at {feeder.bus_phases[low][0]}."
        f"{feeder.bus_phases[low][1]}, highest {v[high]:.4f} pu at "
        f"{feeder.bus_phases[high][0]}.{feeder.bus_phases[high][1]}, largest voltage "
        f"unbalance {float(vuf['max_vuf'][0]) * 100:.3g} % at {vuf['worst_bus']}, import "
        f"{flow.p_head_mw[0]:.4g} MW, {flow.iterations[0]} iterations")
    console.print("`hybrid solve` optimises the case on the three-phase feeder (under `auto`, "
                  "the decomposed solver on the exact unbalanced power flow; `lindist3flow` "
                  "and `method = \"nlp\"` solve it as one NLP).")


def print_three_phase_case(case, built, quiet: bool = False) -> None:
    """The three-phase case's ensembles per phase, its limits and its base case: the power
    flow at the base loads and the ensembles' natural draw (lowest and highest node voltage,
    node-steps beyond the limits, the largest unbalance at the limited buses)."""
    problem = built.problem
    T = problem.n_steps
    y = np.array([item.ensemble.natural_power(T) * item.n_devices / KW_PER_MW
                  for item in problem.ensembles]).reshape(len(problem.ensembles), T)
    p, q = problem.entry_powers(y)
    flows = entry_power_flow(problem.feeder, problem.all_loads, p, q)
    failed = [t + 1 for t, flow in enumerate(flows) if flow is None]
    if quiet:
        return
    console = make_console()
    console.print(f"[bold]{case.name}[/bold]  ({case.path})")
    per_phase: dict[str, float] = {}
    for item, draw in zip(problem.ensembles, y, strict=True):
        per_phase[item.phase] = per_phase.get(item.phase, 0.0) + float(draw.mean())
    shown = ", ".join(f"{phase}: {mw:.4g} MW" for phase, mw in sorted(per_phase.items()))
    console.print(f"{len(problem.ensembles)} ensembles, natural mean draw by connection: "
                  f"{shown or 'none'}; {T} steps of {problem.step_minutes:g} min, mode "
                  f"{problem.mode}")
    limited = problem.limited_nodes
    console.print(f"limits: {problem.v_min_pu[limited].min():g} .. "
                  f"{problem.v_max_pu[limited].max():g} pu on {int(limited.sum())} nodes"
                  + (f", vuf_max {problem.vuf_max:g} at {len(problem.vuf_buses)} buses"
                     if problem.vuf_max is not None else ""))
    if failed:
        console.print(f"[red]The base-case power flow does not converge at steps {failed}[/red]")
        console.print("[green]Case is valid.[/green]")
        return
    v = np.vstack([flow.v_pu[0] for flow in flows])
    masked = np.where(limited[None, :], v, np.nan)
    low = np.unravel_index(np.nanargmin(masked), v.shape)
    below = int((masked < problem.v_min_pu[None, :] - 1e-9).sum())
    above = int((masked > problem.v_max_pu[None, :] + 1e-9).sum())
    bus, phase = problem.feeder.bus_phases[low[1]]
    console.print(f"base case: lowest {v[low]:.4f} pu at {bus}.{phase} step {low[0] + 1}, "
                  f"{below} node-steps below v_min, {above} above v_max, import "
                  f"{min(f.p_head_mw[0] for f in flows):.4g} .. "
                  f"{max(f.p_head_mw[0] for f in flows):.4g} MW")
    if problem.vuf_max is not None:
        vuf = voltage_unbalance(problem.feeder, np.vstack([flow.v[0] for flow in flows]))
        cols = [list(vuf["buses"]).index(b) for b in problem.vuf_buses]
        worst = float(vuf["vuf"][:, cols].max()) if cols else 0.0
        console.print(f"largest unbalance at the limited buses {worst * 100:.3g} % (limit "
                      f"{problem.vuf_max * 100:g} %)")
    console.print("[green]Case is valid.[/green]")
