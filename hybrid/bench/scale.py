"""``hybrid bench scale``: the decomposed solver against the NLP from 33 to thousands of buses.

Instances: :func:`hybrid.instances.standard_problem` (an 8-state AC ensemble at every load bus,
40 % of each bus's peak load controllable, 96 quarter hours) on the library feeders ``ieee33``
and ``ieee69``, on networks of many seeded 150-bus MV feeders under one substation
(``synthetic-N``: :func:`synthetic_feeder`), on realistic synthetic feeders of one trunk
(``realistic-N``: :func:`networks.synthetic` with seed :data:`REALISTIC_SEED` at a 5 % drop,
docs/feeders.md) and on the two
feeders of SimBench's ``1-MVLV-urban-all-0-sw`` (``simbench-urban/trafo 0`` and ``/trafo 1``:
4,100 and 6,354 buses), each with a lower voltage limit that binds: :func:`binding_v_min` puts
it :data:`V_MIN_MARGIN_PU` above the lowest voltage of the unconstrained optimum (4 % of its
voltage drop where that is less).

Every row runs in a fresh process (so that its peak memory is its own): build the problem,
solve (decomposed, or the NLP up to :data:`NLP_BUS_CAP` buses), and verify: the pandapower AC
power flow at the optimal injections (``networks.reference.reference_power_flow``) against the
solver's voltages. Build is the decomposed solver's set-up, or the NLP's CasADi build plus
Ipopt set-up; solve includes the NLP's warm start. ``vs_decomposed`` is a row's build plus
solve time over the decomposed solver's on the same instance in the same run;
``objective_gap`` the relative objective difference to the decomposed solver's;
``us_per_bus_step`` build plus solve over buses times steps (microseconds): constant for
linear growth. Two ratios for the decomposed rows, read within one run: ``vs_smallest``, a row's
build plus solve over that of the smallest feeder of its family in the run (``realistic-N``
against ``realistic-1000``), and ``vs_dp``, its build plus solve over one batched DP evaluation
of its own ensembles (``dp_seconds``: the median of :data:`DP_REPEATS` evaluations of every
ensemble at the substation price, in the row's process right after its solve), and
``vs_dp_cpu`` the same in CPU seconds (``time.process_time``: ``cpu_seconds`` of the build and
solve, ``dp_cpu_seconds``), which a shared machine's load distorts less than wall time.

Run: ``hybrid bench scale``, or ``python -m hybrid.bench.scale --feeders realistic-1000,
realistic-5000`` for chosen rows (``--json FILE`` writes them).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing
import os
import resource
import statistics
import time
from pathlib import Path

import numpy as np
import pandapower as pp
from rich.console import Console
from rich.table import Table

from hybrid.bench import scale_three_phase, write_rows
from hybrid.decomposed import solve_decomposed
from hybrid.decomposed.reduced import ReducedProblem
from hybrid.instances import standard_problem
from hybrid.options import HybridOptions
from hybrid.solve import solve_hybrid
from hybrid.verify import reference_start
from networks.convert import from_pandapower
from networks.load import load, load_feeders
from networks.reference import reference_power_flow
from networks.sweep import power_flow
from networks.synthetic import synthetic

SYNTHETIC_KV = 20.0
"""Nominal voltage of the synthetic feeders."""

BUSES_PER_FEEDER = 150
"""Buses per radial feeder leaving the synthetic substation (a 20 kV feeder carries a few MW)."""

TARGET_LOWEST_V_PU = 0.93
"""Each synthetic feeder's loads are scaled so that its lowest voltage at nominal load is this."""

V_MIN_MARGIN_PU = 0.004
"""The binding lower limit: this much above the lowest voltage of the unconstrained optimum
(at most :data:`V_MIN_MARGIN_SHARE` of that optimum's voltage drop)."""

V_MIN_MARGIN_SHARE = 0.04
"""On feeders of smaller voltage drop the margin is this share of the drop below the root
instead (0.004 pu is 4.4 % of the many-feeder rows' 9 % drop; on a realistic feeder's 5 % it
made the day infeasible), so that the limit binds without being out of reach."""

NLP_BUS_CAP = 1000
"""Largest feeder (buses) on which the NLP runs as the reference."""

DP_REPEATS = 5
"""Batched DP evaluations timed per decomposed row (``dp_seconds`` is their median)."""


def synthetic_net(n_buses: int, seed: int):
    """A seeded radial 20 kV pandapower net of ``n_buses`` buses (the root included).

    A substation bus (the external grid at 1.02 pu) feeds ``ceil((n - 1) / BUSES_PER_FEEDER)``
    feeders. Each feeder is an overhead trunk of ``2 sqrt(size)`` sections (0.5-1.2 km, r 0.31
    ohm/km, x 0.38 ohm/km, 400 A: 95 mm^2 aluminium) with laterals of 2-8 buses hanging off random
    trunk or lateral buses, built of 0.3-0.8 km sections (r 0.45-0.65 ohm/km, x 0.38-0.42
    ohm/km, 200 A: 50-70 mm^2).
    Every non-root bus has a load of 15-90 kW at power factor 0.95; each feeder's loads are then
    scaled so that its lowest voltage at nominal load is :data:`TARGET_LOWEST_V_PU`.
    """

    if n_buses < 2:
        raise ValueError(f"n_buses: expected at least 2, got {n_buses}")
    rng = np.random.default_rng(seed)
    net = pp.create_empty_network(name=f"synthetic-{n_buses}-s{seed}", sn_mva=10.0)
    n_feeders = math.ceil((n_buses - 1) / BUSES_PER_FEEDER)
    sizes = np.full(n_feeders, (n_buses - 1) // n_feeders)
    sizes[: (n_buses - 1) - sizes.sum()] += 1
    parent, kind, feeder_of = [-1], [""], [-1]

    def chain(attach: int, length: int, label: str, feeder: int) -> list[int]:
        """Append ``length`` buses in a row below ``attach``; return them."""
        added = []
        for _ in range(length):
            parent.append(attach)
            kind.append(label)
            feeder_of.append(feeder)
            attach = len(parent) - 1
            added.append(attach)
        return added

    for f, size in enumerate(sizes):
        trunk = min(int(size), max(2, int(round(2 * math.sqrt(size)))))
        trunk_buses = chain(0, trunk, "trunk", f)
        lateral_buses: list[int] = []
        remaining = int(size) - trunk
        while remaining > 0:
            pool = trunk_buses if (not lateral_buses or rng.random() < 0.7) else lateral_buses
            attach = int(pool[int(rng.integers(len(pool)))])
            length = min(remaining, int(rng.integers(2, 9)))
            lateral_buses += chain(attach, length, "lateral", f)
            remaining -= length
    n = len(parent)
    buses = pp.create_buses(net, n, vn_kv=SYNTHETIC_KV, name=[f"b{j}" for j in range(n)])
    pp.create_ext_grid(net, bus=int(buses[0]), vm_pu=1.02)
    child = np.arange(1, n)
    trunk_line = np.array([kind[j] == "trunk" for j in child])
    length = np.where(trunk_line, rng.uniform(0.5, 1.2, n - 1), rng.uniform(0.3, 0.8, n - 1))
    r = np.where(trunk_line, 0.31, rng.uniform(0.45, 0.65, n - 1))
    x = np.where(trunk_line, 0.38, rng.uniform(0.38, 0.42, n - 1))
    pp.create_lines_from_parameters(
        net, from_buses=buses[np.asarray(parent[1:])], to_buses=buses[child], length_km=length,
        r_ohm_per_km=r, x_ohm_per_km=x, c_nf_per_km=10.0,
        max_i_ka=np.where(trunk_line, 0.4, 0.2))
    p_mw = rng.uniform(0.015, 0.09, n - 1)
    pp.create_loads(net, buses=buses[child], p_mw=p_mw, q_mvar=p_mw * math.tan(math.acos(0.95)))
    _scale_to_target(net, np.asarray(feeder_of[1:]))
    return net


def _scale_to_target(net, feeder_of: np.ndarray) -> None:
    """Scale each feeder's loads so that its lowest voltage at nominal load is the target."""

    for _ in range(3):  # the drop is nearly linear in the load: a few fixed-point rounds
        feeder = from_pandapower(net)
        flow = power_flow(feeder, feeder.p_load_mw, feeder.q_load_mvar)
        v = flow.v_pu[0]
        position_of_bus = feeder.merged
        order = np.array([position_of_bus[int(b)] for b in net.load.bus])
        drop = float(feeder.v_root_pu) - v
        for f in np.unique(feeder_of):
            positions = order[feeder_of == f]
            lowest_drop = drop[positions].max()
            factor = (float(feeder.v_root_pu) - TARGET_LOWEST_V_PU) / lowest_drop
            rows = net.load.index[feeder_of == f]
            net.load.loc[rows, "p_mw"] *= factor
            net.load.loc[rows, "q_mvar"] *= factor


def synthetic_feeder(n_buses: int, seed: int = 0):
    """The :class:`~networks.feeder.Feeder` of :func:`synthetic_net`."""

    return load(synthetic_net(n_buses, seed), name=f"synthetic-{n_buses}-s{seed}")


REALISTIC_SEED = 2
"""The realistic rows' feeder: a 70 mm^2 cable feeder at 75 % of its rating (4.8 MW at 20 kV),
the same feeder at every size (:func:`networks.synthetic`)."""

REALISTIC_V_MIN_PU = 0.95
"""Its lines lengthened to a 5 % drop at nominal load (SimBench's largest is 5.3 %; the trunk
becomes about 20 km, within SimBench's longest paths), so that a voltage limit has room."""

SIMBENCH_URBAN = "1-MVLV-urban-all-0-sw"
"""SimBench's urban MV/LV net, whose two transformer feeders are rows of the benchmark."""


def bench_feeder(feeder_name: str):
    """The feeder of a row: ``synthetic-N`` (many 150-bus feeders), ``realistic-N``
    (:func:`networks.synthetic`), ``simbench-urban/trafo K`` or a library feeder."""
    kind, _, size = feeder_name.partition("-")
    if kind == "synthetic":
        return synthetic_feeder(int(size), seed=0)
    if kind == "realistic":
        return load(synthetic(int(size), seed=REALISTIC_SEED, v_min_pu=REALISTIC_V_MIN_PU),
                    name=feeder_name)
    if feeder_name.startswith("simbench-urban/"):
        split = load_feeders(f"simbench:{SIMBENCH_URBAN}")
        wanted = feeder_name.split("/", 1)[1]
        return next(f for f in split if f.name.endswith(wanted))
    return load(feeder_name)


def _instance(feeder_name: str, n_steps: int):
    """The benchmark problem on ``feeder_name`` (:func:`bench_feeder`)."""

    feeder = bench_feeder(feeder_name)
    problem = standard_problem(feeder, n_steps=n_steps, v_min_pu=0.8)
    return standard_problem(feeder, n_steps=n_steps, v_min_pu=binding_v_min(problem))


def binding_v_min(problem) -> float:
    """:data:`V_MIN_MARGIN_PU` (at most :data:`V_MIN_MARGIN_SHARE` of the voltage drop) above
    the lowest voltage of the optimum without a lower limit."""

    solution = solve_decomposed(problem)
    if solution.status != "optimal":
        raise RuntimeError(f"{problem.name}: the optimum without a lower voltage limit is "
                           f"{solution.status}: {solution.message}")
    lowest = float(np.sqrt(solution.values["v"]).min())
    drop = float(problem.feeder.v_root_pu) - lowest
    return lowest + min(V_MIN_MARGIN_PU, V_MIN_MARGIN_SHARE * drop)


def _verify_seconds(problem, result) -> tuple[float, float]:
    """Seconds of the pandapower check at the optimal injections (started at the result, as
    :func:`hybrid.verify.verify` starts it), and its voltage mismatch."""

    started = time.perf_counter()
    reference = reference_power_flow(problem.feeder, result.p_mw, result.q_mvar,
                                     on_failure="flag", start=reference_start(result))
    seconds = time.perf_counter() - started
    mismatch = (float(np.abs(reference.v_pu - result.v_pu).max()) if reference.all_converged
                else float("inf"))
    return seconds, mismatch


def _run_one(config: dict) -> dict:
    """One row (in a child process): build, solve, verify."""
    if config["feeder"].endswith("-3ph"):
        return scale_three_phase.run_row(config)
    started = time.perf_counter()
    problem = _instance(config["feeder"], config["steps"])
    row = dict(config)
    row["instance_seconds"] = time.perf_counter() - started
    row["buses"] = problem.feeder.n_buses
    row["ensembles"] = len(problem.ensembles)
    row["variables"] = problem.n_steps * (1 + 4 * problem.feeder.n_branches + sum(
        int(item.ensemble.support.sum()) for item in problem.ensembles))

    started, cpu_started = time.perf_counter(), time.process_time()
    result = solve_hybrid(problem, HybridOptions(method=config["method"], verify=False))
    wall = time.perf_counter() - started
    row["cpu_seconds"] = time.process_time() - cpu_started
    timings = result.timings
    if config["method"] == "decomposed":
        counts = result.solver_stats.get("iterations", {})
        build = timings.get("certificate", 0.0) + timings.get("build", 0.0)
        row.update(status=result.status.value, outer=counts.get("outer"),
                   inner=counts.get("inner"), dp=counts.get("dp"), build_seconds=build,
                   solve_seconds=wall - build, objective=result.objective)
    else:
        row.update(status=result.status.value, outer=None, inner=result.iterations, dp=None,
                   build_seconds=timings["build"] + timings["setup"],
                   solve_seconds=timings["warm_start"] + timings["solve"],
                   objective=result.objective)
    row["verify_seconds"], row["pandapower_mismatch_pu"] = _verify_seconds(problem, result)
    row["peak_memory_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    if config["method"] == "decomposed":
        row["dp_seconds"], row["dp_cpu_seconds"] = dp_seconds(problem)
    return row


def dp_seconds(problem, repeats: int = DP_REPEATS) -> tuple[float, float]:
    """Median wall and CPU seconds (``time.process_time``) of one batched DP evaluation of
    ``problem``'s ensembles (every chain batch's
    :meth:`~hybrid.decomposed.chains.ChainBatch.respond`, as the decomposed solver calls it once
    per dual evaluation) at the substation price."""
    reduced = ReducedProblem(problem, penalty=math.inf)
    xi = reduced.head_sensitivities() / reduced.n_devices[:, None]
    wall, cpu = [], []
    for _ in range(repeats):
        started, cpu_started = time.perf_counter(), time.process_time()
        reduced.answer(xi)
        wall.append(time.perf_counter() - started)
        cpu.append(time.process_time() - cpu_started)
    return statistics.median(wall), statistics.median(cpu)


def growth_ratios(rows: list[dict]) -> None:
    """Each row's ``us_per_bus_step``, and each decomposed row's ``vs_dp`` (build plus solve
    over one batched DP evaluation) and ``vs_smallest`` (over the smallest row of its family,
    the feeder name before the size: ``realistic``, ``synthetic``), in place."""
    smallest: dict[str, dict] = {}
    for r in rows:
        if "total_seconds" not in r:
            continue
        r["us_per_bus_step"] = 1e6 * r["total_seconds"] / (r["buses"] * r["steps"])
        if r["method"] != "decomposed":
            continue
        if r.get("dp_seconds"):
            r["vs_dp"] = r["total_seconds"] / r["dp_seconds"]
        if r.get("dp_cpu_seconds"):
            r["vs_dp_cpu"] = r["cpu_seconds"] / r["dp_cpu_seconds"]
        family = r["feeder"].rpartition("-")[0] or r["feeder"]
        if family not in smallest or r["buses"] < smallest[family]["buses"]:
            smallest[family] = r
    for r in rows:
        if r.get("method") == "decomposed" and "total_seconds" in r:
            first = smallest[r["feeder"].rpartition("-")[0] or r["feeder"]]
            r["vs_smallest"] = r["total_seconds"] / first["total_seconds"]


def _configurations(quick: bool, feeders: list[str] | None = None) -> list[dict]:
    if feeders is not None:
        steps = 24 if quick else 96
        return [{"feeder": name, "steps": steps, "method": "decomposed"} for name in feeders]
    sizes = ([("ieee33", 33), ("synthetic-300", 300), ("realistic-300", 300)] if quick else
             [("ieee33", 33), ("ieee69", 69), ("synthetic-300", 300), ("synthetic-1000", 1000),
              ("synthetic-2000", 2000), ("synthetic-5000", 5000), ("realistic-1000", 1000),
              ("realistic-5000", 5000), ("realistic-20000", 20000),
              ("simbench-urban/trafo 0", 4100), ("simbench-urban/trafo 1", 6354)])
    steps = 24 if quick else 96
    rows = []
    for name, buses in sizes:
        rows.append({"feeder": name, "steps": steps, "method": "decomposed"})
        if buses <= NLP_BUS_CAP:
            rows.append({"feeder": name, "steps": steps, "method": "nlp"})
    return rows + scale_three_phase.configurations(quick)


def run(quick: bool = False, json_path: Path | None = None,
        feeders: list[str] | None = None) -> list[dict]:
    """Run every configuration (or those on ``feeders``, at 96 steps or 24 with ``quick``)
    once in a fresh process; print and return the rows."""
    console = Console(width=240)
    context = multiprocessing.get_context("spawn")
    rows = []
    for config in _configurations(quick, feeders):
        with context.Pool(1) as pool:
            rows.append(pool.apply(_run_one, (config,)))
        console.log(f"{config} done: solve {rows[-1].get('solve_seconds', math.nan):.2f} s")
    scale_three_phase.add_ratios(rows)
    growth_ratios(rows)
    console.print(_table(rows))
    if json_path is not None:
        write_rows(rows, json_path)
    return rows


COLUMNS = (("feeder", "feeder"), ("buses", "buses"), ("steps", "steps"),
           ("ensembles", "ensembles"), ("variables", "variables"), ("method", "method"),
           ("status", "status"), ("outer", "outer"), ("inner", "inner"), ("dp", "dp"),
           ("build_seconds", "build s"), ("solve_seconds", "solve s"),
           ("total_seconds", "total s"), ("us_per_bus_step", "µs/bus-step"),
           ("vs_smallest", "x smallest"), ("dp_seconds", "DP eval s"), ("vs_dp", "x DP eval"),
           ("cpu_seconds", "CPU s"), ("vs_dp_cpu", "x DP eval CPU"),
           ("verify_seconds", "verify s"),
           ("peak_memory_mb", "peak MB"), ("objective", "objective"),
           ("objective_gap", "obj gap"), ("vs_decomposed", "x dec"),
           ("pandapower_mismatch_pu", "pp |dv|"), ("max_dv_opendss_pu", "dss |dv|"),
           ("lindist3flow_dv_opendss_pu", "ours lin |dv|"))
"""The table's columns: row key and header."""


def _table(rows: list[dict]):

    load_average = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    table = Table(title=f"decomposed solver vs NLP, one run each, {os.cpu_count()} cores, "
                        f"load average {load_average}")
    for _, header in COLUMNS:
        table.add_column(header, justify="right")
    for r in rows:
        table.add_row(*(_format(r.get(key)) for key, _ in COLUMNS))
    return table


def _format(value) -> str:
    """A table cell: objectives to 10 digits, other numbers to 3, ``-`` where missing."""
    if isinstance(value, float):
        return f"{value:.10g}" if abs(value) >= 1000 else f"{value:.3g}"
    return "-" if value is None else str(value)


def figure(json_path: Path | str, png_path: Path | str) -> None:
    """Log-log plot of build plus solve time against buses for both methods, from the rows
    that :func:`run` wrote to ``json_path`` (written to a temporary file, then renamed)."""

    import matplotlib  # lazy: matplotlib is loaded only to draw figures

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib is loaded only to draw figures

    rows = json.loads(Path(json_path).read_text())
    fig, ax = plt.subplots(figsize=(6.0, 4.2))
    for method, marker in (("decomposed", "o"), ("nlp", "s")):
        chosen = sorted((r for r in rows if r["method"] == method
                         and not r["feeder"].endswith("-3ph")), key=lambda r: r["buses"])
        ax.loglog([r["buses"] for r in chosen], [r["total_seconds"] for r in chosen],
                  marker=marker, label=method)
    buses = np.array(sorted({r["buses"] for r in rows}), dtype=float)
    first = min((r for r in rows if r["method"] == "decomposed"), key=lambda r: r["buses"])
    ax.loglog(buses, first["total_seconds"] * buses / first["buses"], ":", color="grey",
              label="linear in buses")
    steps = rows[0]["steps"]
    ax.set_xlabel("buses")
    ax.set_ylabel(f"build + solve seconds ({steps} steps)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    png_path = Path(png_path)
    temporary = png_path.with_name(f".{png_path.stem}.part.png")
    fig.savefig(temporary, dpi=120)
    plt.close(fig)
    temporary.replace(png_path)


def main() -> None:
    """``python -m hybrid.bench.scale [--quick] [--feeders A,B] [--json FILE]``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--feeders", default=None,
                        help="comma-separated rows, e.g. realistic-1000,realistic-5000")
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    run(quick=args.quick, json_path=args.json,
        feeders=None if args.feeders is None else args.feeders.split(","))


if __name__ == "__main__":
    main()
