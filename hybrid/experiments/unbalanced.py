"""The study of docs/tutorial-unbalanced.md: one demand-response request scheduled on the
balanced equivalent of a three-phase feeder and on its phases.

``python -m hybrid.experiments.unbalanced --out results/unbalanced`` runs it on
``cases/european-lv-heat-pumps-winter.toml`` with :data:`TUTORIAL_OVERRIDES` and writes every
number and figure of the tutorial (``summary.json``, ``tables.md``, ``voltage_by_phase.png``,
``unbalance.png``). The steps:

a. the balanced problem (:func:`hybrid.problem.balanced.balanced_problem`: the positive-
   sequence feeder, each bus's devices of all phases, no unbalance limit) solved as any
   balanced problem;
b. that schedule's consumption put back on the devices' phases
   (:meth:`~hybrid.problem.balanced.BalancedEquivalent.phase_consumption`) and simulated on
   the three-phase feeder (:func:`hybrid.problem.three_phase.entry_power_flow`, the exact
   ``power_flow_3ph``): the bus-phase-steps below ``v_min_pu``, above ``v_max_pu`` and the
   bus-steps above ``vuf_max`` (:func:`limit_breaks`), and what the request costs at the
   three-phase import;
c. the three-phase problem solved with its per-phase limits (the decomposed solver under
   ``auto``) and its objective against (a)'s;
d. LinDist3Flow (:class:`networks.threephase.lindist3flow.LinDist3Flow`) at (c)'s and (b)'s
   injections against the exact voltages (:func:`lindist3flow_error`).

Units: MW, pu of each node's line-to-neutral base, the unbalance factor as a fraction, money
as the case's currency.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from hybrid.cases import load_case, parse_assignment
from hybrid.errors import InputError
from hybrid.problem.balanced import BalancedEquivalent, balanced_problem
from hybrid.problem.three_phase import ThreePhaseProblem, entry_power_flow
from hybrid.results import HybridResult
from hybrid.solve import solve_hybrid
from networks.sweep import power_flow as balanced_power_flow
from networks.threephase.lindist3flow import LinDist3Flow
from networks.threephase.sequence import voltage_unbalance

REPOSITORY = Path(__file__).resolve().parents[2]
TUTORIAL_CASE = REPOSITORY / "cases" / "european-lv-heat-pumps-winter.toml"
TUTORIAL_OVERRIDES = {
    "mode.kind": "demand_response",
    "mode.request": {"shed_share": 0.2, "from_hour": 17.0, "to_hour": 19.0},
    "mode.deviation_penalty_per_mwh": 500.0,
    "v_min_pu": 0.97,
}
"""The tutorial's request and limit on the case: 20 % less import 17:00-19:00, 500 per MWh of
deviation, and the lower voltage limit at 0.97 pu (a planning limit for the LV network's share
of the voltage band)."""
LIMIT_TOLERANCE = 1e-6
"""A voltage (pu) or unbalance factor beyond its limit by more than this breaks it."""
DPI = 110


@dataclass(frozen=True)
class Breaks:
    """Where a schedule breaks the three-phase problem's limits, at complex voltages ``v``.

    Counts are of bus-phase-steps (a node at a step) for the voltage limits and of bus-steps
    for the unbalance factor; ``worst_*`` the largest excess (pu; a fraction for the factor)
    and where it is (``bus``, ``phase`` 1-3, ``step`` 1-based).
    """

    v_min_count: int
    v_min_worst_pu: float
    v_min_where: tuple
    v_max_count: int
    vuf_count: int
    vuf_worst: float
    vuf_where: tuple
    lowest_v_pu: float
    largest_vuf: float
    lowest_v_by_phase: np.ndarray = field(repr=False)
    """``(T, 3)`` the lowest limited node voltage of each phase per step, pu."""
    largest_vuf_by_step: np.ndarray = field(repr=False)
    """``(T,)`` the largest unbalance factor over the limited buses per step."""
    counts: dict = field(default_factory=dict)
    """``v_min_by_step`` ``(T,)``, ``v_min_by_phase`` ``(3,)`` and ``vuf_by_step`` ``(T,)``:
    the counts above split by step and phase."""

    def as_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["lowest_v_by_phase"] = np.round(self.lowest_v_by_phase, 6).tolist()
        out["largest_vuf_by_step"] = np.round(self.largest_vuf_by_step, 7).tolist()
        return out


def limit_breaks(problem: ThreePhaseProblem, v: np.ndarray,
                 tolerance: float = LIMIT_TOLERANCE) -> Breaks:
    """The :class:`Breaks` of complex node voltages ``v`` ``(T, K)`` (V) against
    ``problem``'s per-node limits (the source's nodes are not limited) and its unbalance
    limit at ``vuf_buses`` (none: counts 0, factors over every three-phase bus; a feeder
    without three-phase buses: factors 0)."""
    feeder = problem.feeder
    v_pu = np.abs(v) / (feeder.v_base_kv * 1e3)
    limited = problem.limited_nodes
    short = np.where(limited, problem.v_min_pu - v_pu, -np.inf)
    over = np.where(limited, v_pu - problem.v_max_pu, -np.inf)
    t, k = np.unravel_index(int(np.argmax(short)), short.shape)
    phases = np.array([phase for _bus, phase in feeder.bus_phases])
    by_phase = np.column_stack([
        np.where(limited & (phases == p), v_pu, np.inf).min(axis=1) for p in (1, 2, 3)])
    unbalance = voltage_unbalance(feeder, v)
    names = list(unbalance["buses"])
    chosen = [names.index(bus) for bus in problem.vuf_buses] if problem.vuf_buses else (
        [i for i, bus in enumerate(names) if bus != feeder.source_bus])
    vuf = unbalance["vuf"][:, chosen] if chosen else np.zeros((v.shape[0], 1))
    excess = vuf - (problem.vuf_max if problem.vuf_max is not None else np.inf)
    tv, bv = np.unravel_index(int(np.argmax(vuf)), vuf.shape)
    vuf_bus = names[chosen[bv]] if chosen else None
    return Breaks(
        v_min_count=int((short > tolerance).sum()), v_min_worst_pu=float(max(short.max(), 0.0)),
        v_min_where=(feeder.bus_phases[k][0], int(feeder.bus_phases[k][1]), int(t) + 1),
        v_max_count=int((over > tolerance).sum()),
        vuf_count=int((excess > tolerance).sum()),
        vuf_worst=float(max(excess.max(), 0.0)) if problem.vuf_max is not None else 0.0,
        vuf_where=(vuf_bus, int(tv) + 1),
        lowest_v_pu=float(v_pu[:, limited].min()), largest_vuf=float(vuf.max()),
        lowest_v_by_phase=by_phase, largest_vuf_by_step=vuf.max(axis=1),
        counts={"v_min_by_step": (short > tolerance).sum(axis=1).tolist(),
                "v_min_by_phase": [int((short[:, phases == p] > tolerance).sum())
                                   for p in (1, 2, 3)],
                "vuf_by_step": (excess > tolerance).sum(axis=1).tolist()})


def three_phase_flow(problem: ThreePhaseProblem, y_mw: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The exact three-phase power flow at the phase ensembles' consumption ``y_mw`` ``(C, T)``
    MW: ``(v (T, K) complex V, p_head_mw (T,), entry_p_mw, entry_q_mvar (T, m + E))``."""
    p, q = problem.entry_powers(y_mw)
    flows = entry_power_flow(problem.feeder, problem.all_loads, p, q)
    failed = [t + 1 for t, flow in enumerate(flows) if flow is None]
    if failed:
        raise InputError(f"{problem.name}: the three-phase power flow does not converge at "
                         f"steps {failed} of the schedule")
    return (np.vstack([flow.v for flow in flows]),
            np.array([float(flow.p_head_mw[0]) for flow in flows]), p, q)


def request_cost(problem: ThreePhaseProblem, p_head_mw: np.ndarray) -> float:
    """The deviation penalty of an import ``p_head_mw`` ``(T,)`` against ``problem``'s request
    (0 in price mode or for an exact request)."""
    steps = problem.requested_steps
    if not steps.size or problem.deviation_penalty_per_mwh is None:
        return 0.0
    deviation = np.abs(p_head_mw[steps] - problem.request_mw[steps]).sum()
    return float(problem.deviation_penalty_per_mwh * deviation * problem.step_hours)


def lindist3flow_error(problem: ThreePhaseProblem, entry_p_mw: np.ndarray,
                       entry_q_mvar: np.ndarray, v_exact_pu: np.ndarray,
                       model: LinDist3Flow | None = None) -> dict:
    """LinDist3Flow's voltages at the entry powers ``(T, m + E)`` of ``problem.all_loads``
    against the exact ``v_exact_pu`` ``(T, K)``: the largest error (pu) over the limited
    nodes, where, its mean, and the bus-phase-steps each model puts below ``v_min_pu``."""
    model = LinDist3Flow(problem.feeder) if model is None else model
    v_lin = model.v_pu(problem.all_loads, entry_p_mw, entry_q_mvar)
    limited = problem.limited_nodes
    error = np.abs(v_lin - v_exact_pu)[:, limited]
    t, k = np.unravel_index(int(np.argmax(error)), error.shape)
    node = np.flatnonzero(limited)[k]
    bus, phase = problem.feeder.bus_phases[node]
    below = (problem.v_min_pu - LIMIT_TOLERANCE)[limited]
    return {"max_error_pu": float(error.max()), "mean_error_pu": float(error.mean()),
            "where": (bus, int(phase), int(t) + 1),
            "exact_at_worst_pu": float(v_exact_pu[t, node]),
            "signed_error_at_worst_pu": float(v_lin[t, node] - v_exact_pu[t, node]),
            "below_v_min_linear": int((v_lin[:, limited] < below).sum()),
            "below_v_min_exact": int((v_exact_pu[:, limited] < below).sum())}


def consumption_by_phase_kw(problem: ThreePhaseProblem, y_mw: np.ndarray) -> np.ndarray:
    """``(3, T)`` the ensembles' consumption ``y_mw`` ``(C, T)`` on each phase, kW (a delta
    entry half on each of its two phases)."""
    entries = problem.ensemble_entries
    p = np.atleast_2d(y_mw)[entries.entry_ensemble] * entries.entry_share[:, None] * 1e3
    phase = np.array([phase for _bus, phase in problem.feeder.bus_phases])
    out = np.zeros((3, p.shape[1]))
    delta = entries.loads.node_b >= 0
    np.add.at(out, phase[entries.loads.node_a] - 1, np.where(delta[:, None], p / 2, p))
    np.add.at(out, phase[entries.loads.node_b[delta]] - 1, p[delta] / 2)
    return out


def welfare(result: HybridResult) -> float:
    """The welfare part of a result's objective (its ``welfare:*`` terms), money."""
    return float(sum(value for key, value in result.objective_terms.items()
                     if key.startswith("welfare:")))


@dataclass
class UnbalancedStudy:
    """Every number of the tutorial (see the module docstring); :meth:`summary` as JSON.

    ``balanced`` the balanced solve (a); ``simulated_v`` ``(T, K)`` complex V and
    ``simulated_p_head_mw`` ``(T,)`` its schedule on the phases (b); ``simulated``,
    ``natural``, ``solved`` the :class:`Breaks` of (b), of the natural cycles and of (c);
    ``three_phase`` the three-phase solve (c); ``lindist``, ``lindist_balanced``
    :func:`lindist3flow_error` at (c) and at (b); ``balanced_sweep_error_pu`` the balanced
    solve's voltages against the sweep at its injections; ``seconds`` each part's wall time.
    """

    equivalent: BalancedEquivalent
    balanced: HybridResult
    simulated_v: np.ndarray
    simulated_p_head_mw: np.ndarray
    simulated: Breaks
    natural: Breaks
    three_phase: HybridResult
    solved: Breaks
    lindist: dict
    lindist_balanced: dict
    balanced_sweep_error_pu: float
    natural_balanced_lowest_v_pu: float
    consumption_kw: dict
    """``"balanced_on_phases"``, ``"three_phase"``: :func:`consumption_by_phase_kw` of each
    schedule."""
    seconds: dict

    def summary(self) -> dict:
        """The study's numbers (JSON-ready)."""
        three, bal = self.equivalent.three_phase, self.balanced
        res = self.three_phase
        bal_request = float(bal.objective_terms.get("request_cost", 0.0))
        on_phases = request_cost(three, self.simulated_p_head_mw)
        return {
            "case": three.name, "steps": three.n_steps, "step_minutes": three.step_minutes,
            "start_hour": three.start_hour, "nodes": three.feeder.n_nodes,
            "ensembles_three_phase": len(three.ensembles),
            "ensembles_balanced": len(self.equivalent.problem.ensembles),
            "v_min_pu": float(three.v_min_pu[three.limited_nodes].max()),
            "vuf_max": three.vuf_max, "vuf_buses": len(three.vuf_buses),
            "request_mw": [None if np.isnan(r) else float(r) for r in three.request_mw],
            "balanced": {"status": str(bal.status.value), "method": bal.method,
                         "objective": float(bal.objective), "welfare": welfare(bal),
                         "request_cost": bal_request,
                         "p_head_mw": np.asarray(bal.network.p_head_mw).tolist(),
                         "lowest_v_pu": float(np.asarray(bal.network.v_pu)[:, 1:].min()),
                         "sweep_error_pu": self.balanced_sweep_error_pu},
            "balanced_on_phases": {"breaks": self.simulated.as_dict(),
                                   "p_head_mw": self.simulated_p_head_mw.tolist(),
                                   "request_cost": on_phases,
                                   "objective": welfare(bal) + on_phases},
            "natural_on_phases": {"breaks": self.natural.as_dict(),
                                  "balanced_model_lowest_v_pu":
                                      self.natural_balanced_lowest_v_pu},
            "consumption_by_phase_kw": {key: np.round(value, 4).tolist()
                                        for key, value in self.consumption_kw.items()},
            "three_phase": {"status": str(res.status.value), "method": res.method,
                            "objective": float(res.objective), "welfare": welfare(res),
                            "request_cost": float(res.objective_terms.get("request_cost", 0.0)),
                            "verified": bool(res.ok), "breaks": self.solved.as_dict(),
                            "p_head_mw": np.asarray(res.network.p_head_mw).tolist()},
            "lindist3flow": {"at_three_phase_schedule": self.lindist,
                             "at_balanced_schedule": self.lindist_balanced},
            "seconds": self.seconds,
        }


def run_study(case_path: str | Path = TUTORIAL_CASE, overrides: dict | None = None,
              solver_overrides: dict | None = None) -> UnbalancedStudy:
    """Steps (a)-(d) of the module docstring on the three-phase case ``case_path`` with
    ``overrides`` (default :data:`TUTORIAL_OVERRIDES`; case keys as ``hybrid solve --set``
    takes them), ``solver_overrides`` for both solves' options (e.g. ``{"method": "nlp"}``)."""
    case = load_case(case_path)
    overrides = dict(TUTORIAL_OVERRIDES if overrides is None else overrides)
    three = case.problem(overrides)
    if not isinstance(three, ThreePhaseProblem):
        raise InputError(f"{case_path}: the study needs a three-phase case "
                         "([feeder] source a three-phase feeder)")
    options = dataclasses.replace(case.options(overrides), **(solver_overrides or {}))
    seconds = {}
    started = time.perf_counter()
    equivalent = balanced_problem(three)
    balanced = solve_hybrid(equivalent.problem, dataclasses.replace(options, verify=False))
    seconds["balanced"] = time.perf_counter() - started
    bal_y = np.array([item.p_mw for item in balanced.device_results])
    sweep = balanced_power_flow(equivalent.problem.feeder,
                                *equivalent.problem.nodal_loads(bal_y.T))
    started = time.perf_counter()
    sim_y = equivalent.phase_consumption(bal_y)
    v_sim, p_head, _p, _q = three_phase_flow(three, sim_y)
    v_nat, natural_low = _natural(equivalent)
    seconds["simulate"] = time.perf_counter() - started
    started = time.perf_counter()
    solved = solve_hybrid(three, options)
    seconds["three_phase"] = time.perf_counter() - started
    started = time.perf_counter()
    model = LinDist3Flow(three.feeder)
    lindist = lindist3flow_error(three, solved.network.entry_p_mw, solved.network.entry_q_mvar,
                                 solved.network.v_pu, model)
    lindist_balanced = lindist3flow_error(three, _p, _q,
                                          np.abs(v_sim) / (three.feeder.v_base_kv * 1e3), model)
    seconds["lindist3flow"] = time.perf_counter() - started
    solved_y = np.array([item.p_mw for item in solved.device_results])
    return UnbalancedStudy(
        equivalent=equivalent, balanced=balanced, simulated_v=v_sim, simulated_p_head_mw=p_head,
        simulated=limit_breaks(three, v_sim), natural=limit_breaks(three, v_nat),
        three_phase=solved, solved=limit_breaks(three, solved.network.v),
        lindist=lindist, lindist_balanced=lindist_balanced,
        balanced_sweep_error_pu=float(np.abs(sweep.v_pu - balanced.network.v_pu).max()),
        natural_balanced_lowest_v_pu=natural_low,
        consumption_kw={"balanced_on_phases": consumption_by_phase_kw(three, sim_y),
                        "three_phase": consumption_by_phase_kw(three, solved_y)},
        seconds=seconds)


def _natural(equivalent: BalancedEquivalent) -> tuple[np.ndarray, float]:
    """At every device's natural cycle: the three-phase complex voltages ``(T, K)`` and the
    balanced model's lowest voltage (pu, the root excluded)."""
    three, balanced = equivalent.three_phase, equivalent.problem
    natural_y = np.array([item.ensemble.natural_power(three.n_steps) * item.n_devices / 1e3
                          for item in balanced.ensembles])
    flow = balanced_power_flow(balanced.feeder, *balanced.nodal_loads(natural_y.T))
    return (three_phase_flow(three, equivalent.phase_consumption(natural_y))[0],
            float(flow.v_pu[:, 1:].min()))


# ------------------------------------------------------------------------------ figures
def _figure(width: float, height: float) -> Figure:
    figure = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(figure)
    return figure


def _step_hours(problem) -> np.ndarray:
    """``(T + 1,)`` the step edges in clock hours."""
    return problem.start_hour + np.arange(problem.n_steps + 1) * problem.step_hours


def _stairs(ax, values: np.ndarray, edges: np.ndarray, **style) -> None:
    """One value per step, drawn over the steps' edges (no baseline)."""
    ax.stairs(values, edges, baseline=None, **style)


def voltage_by_phase_figure(study: UnbalancedStudy) -> Figure:
    """The lowest voltage of each phase over the day: the balanced schedule on the phases,
    the three-phase schedule, the balanced model's own lowest voltage and ``v_min``."""
    three = study.equivalent.three_phase
    hours = _step_hours(three)
    figure = _figure(9.5, 3.4)
    axes = figure.subplots(1, 3, sharey=True)
    balanced_low = np.asarray(study.balanced.network.v_pu)[:, 1:].min(axis=1)
    v_min = float(three.v_min_pu[three.limited_nodes].max())
    for p, ax in enumerate(axes):
        _stairs(ax, study.simulated.lowest_v_by_phase[:, p], hours, color="tab:red",
                label="balanced schedule, on the phases")
        _stairs(ax, study.solved.lowest_v_by_phase[:, p], hours, color="tab:blue",
                linestyle="--", label="three-phase schedule")
        _stairs(ax, balanced_low, hours, color="0.5", linestyle=":",
                label="balanced model's own voltage")
        ax.axhline(v_min, color="black", linewidth=0.8)
        ax.set_title(f"phase {'abc'[p]}: lowest voltage")
        ax.set_xlabel("hour")
    axes[0].set_ylabel("pu (line to neutral)")
    axes[0].legend(fontsize=7, loc="lower left")
    return figure


def unbalance_figure(study: UnbalancedStudy) -> Figure:
    """The largest voltage unbalance factor per step and the import against the request."""
    three = study.equivalent.three_phase
    hours = _step_hours(three)
    figure = _figure(9.5, 3.4)
    left, right = figure.subplots(1, 2)
    _stairs(left, 100 * study.simulated.largest_vuf_by_step, hours, color="tab:red",
            label="balanced schedule, on the phases")
    _stairs(left, 100 * study.solved.largest_vuf_by_step, hours, color="tab:blue",
            linestyle="--", label="three-phase schedule")
    _stairs(left, 100 * study.natural.largest_vuf_by_step, hours, color="0.5",
            linestyle=":", label="natural cycles")
    if three.vuf_max is not None:
        left.axhline(100 * three.vuf_max, color="black", linewidth=0.8)
    left.set_title("largest voltage unbalance factor")
    left.set_ylabel("%")
    left.legend(fontsize=7)
    _stairs(right, 1e3 * study.simulated_p_head_mw, hours, color="tab:red",
            label="balanced schedule, three-phase import")
    _stairs(right, 1e3 * np.asarray(study.balanced.network.p_head_mw), hours,
            color="0.5", linestyle=":", label="balanced schedule, balanced model")
    _stairs(right, 1e3 * np.asarray(study.three_phase.network.p_head_mw), hours,
            color="tab:blue", linestyle="--", label="three-phase schedule")
    _stairs(right, 1e3 * three.request_mw, hours, color="black", linewidth=2.5, label="request")
    right.set_title("import at the substation")
    right.set_ylabel("kW")
    right.legend(fontsize=7)
    for ax in (left, right):
        ax.set_xlabel("hour")
    return figure


def write_study(study: UnbalancedStudy, folder: str | Path) -> Path:
    """``summary.json``, ``tables.md`` and the two figures into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    summary = study.summary()
    (folder / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    (folder / "tables.md").write_text(tables(summary))
    voltage_by_phase_figure(study).savefig(folder / "voltage_by_phase.png", dpi=DPI)
    unbalance_figure(study).savefig(folder / "unbalance.png", dpi=DPI)
    return folder


def tables(summary: dict) -> str:
    """The tutorial's tables (Markdown) from :meth:`UnbalancedStudy.summary`."""
    bal, sim, three = summary["balanced"], summary["balanced_on_phases"], summary["three_phase"]
    lines = ["| schedule | objective | welfare | request cost | bus-phase-steps below v_min "
             "(worst shortfall, pu) | bus-steps above vuf_max (worst excess) | lowest v (pu) "
             "| largest VUF |", "|---|---|---|---|---|---|---|---|"]
    rows = [("balanced, on the balanced model", bal["objective"], bal["welfare"],
             bal["request_cost"], None, bal["lowest_v_pu"]),
            ("balanced, on the phases", sim["objective"], bal["welfare"], sim["request_cost"],
             sim["breaks"], None),
            ("three-phase", three["objective"], three["welfare"], three["request_cost"],
             three["breaks"], None)]
    for name, objective, welfare_, cost, breaks, low in rows:
        if breaks is None:
            lines.append(f"| {name} | {objective:.4f} | {welfare_:.4f} | {cost:.4f} | - | - | "
                         f"{low:.4f} | - |")
            continue
        lines.append(
            f"| {name} | {objective:.4f} | {welfare_:.4f} | {cost:.4f} | "
            f"{breaks['v_min_count']} ({breaks['v_min_worst_pu']:.4f}) | {breaks['vuf_count']} "
            f"({100 * breaks['vuf_worst']:.3f} %) | {breaks['lowest_v_pu']:.4f} | "
            f"{100 * breaks['largest_vuf']:.3f} % |")
    lin = summary["lindist3flow"]
    lines += ["", "| LinDist3Flow against the exact model | largest error (pu) | where | mean "
              "error (pu) | below v_min: linear / exact |", "|---|---|---|---|---|"]
    for name, item in (("three-phase schedule", lin["at_three_phase_schedule"]),
                       ("balanced schedule", lin["at_balanced_schedule"])):
        bus, phase, step = item["where"]
        lines.append(f"| {name} | {item['max_error_pu']:.2e} | bus {bus} phase "
                     f"{'abc'[phase - 1]} step {step} | {item['mean_error_pu']:.2e} | "
                     f"{item['below_v_min_linear']} / {item['below_v_min_exact']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """``python -m hybrid.experiments.unbalanced [--case PATH] [--set KEY=VALUE ...]
    [--solver KEY=VALUE ...] --out FOLDER``."""
    parser = argparse.ArgumentParser(prog="python -m hybrid.experiments.unbalanced",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--case", default=None,
                        help="a three-phase case (default: the tutorial's, with its overrides)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a case override (added to the tutorial's on its case)")
    parser.add_argument("--solver", action="append", default=[], metavar="KEY=VALUE",
                        help="a HybridOptions field for both solves, e.g. method=nlp")
    parser.add_argument("--out", required=True)
    args = parser.parse_args(argv)
    overrides = dict(TUTORIAL_OVERRIDES) if args.case is None else {}
    overrides.update(parse_assignment(text) for text in args.set)
    solver = dict(parse_assignment(text) for text in args.solver)
    study = run_study(args.case or TUTORIAL_CASE, overrides, solver)
    folder = write_study(study, args.out)
    print(tables(study.summary()), end="")
    print(f"written to {folder}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
