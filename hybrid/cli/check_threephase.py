"""``hybrid check`` of a case whose ``[feeder] source`` is a three-phase feeder.

The three-phase feeder (an OpenDSS ``.dss`` file relative to the case file, or a three-phase
library name) is read and shown: its size, its three-phase power flow at the file's own loads
(lowest and highest per-phase voltage with their node, the largest voltage unbalance factor).
The optimiser takes balanced feeders only for now: the case then goes on with the balanced
library equivalent where there is one (``ieee-european-lv-3ph`` -> ``ieee-european-lv``), and
is refused otherwise (exit 2, by the case loader).
"""

from __future__ import annotations

from pathlib import Path

import networks
from hybrid.cases import CaseError, read_spec
from hybrid.cli.console import console as make_console
from networks.threephase.library import balanced_equivalent, is_three_phase_source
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
    balanced = balanced_equivalent(source)
    if balanced is None:
        console.print("[yellow]The optimiser takes balanced feeders only for now and this one "
                      "has no balanced equivalent: `hybrid solve` refuses the case.[/yellow]")
    else:
        console.print(f"The case is optimised on its balanced equivalent {balanced!r}.")
