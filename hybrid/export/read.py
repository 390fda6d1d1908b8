"""A results folder read back: its summary with the folder of every feeder, and the schedules
that ``hybrid simulate`` replays (the broadcast from ``signal.json``, everything else from
each feeder's ``problem.json``)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from hybrid.errors import InputError
from hybrid.export.problem_json import PROBLEM_FILE, read_problem
from hybrid.export.signal import read_signal_json
from hybrid.export.writer import SUMMARY_FILE
from hybrid.operation.fleet import FleetEnsemble
from hybrid.operation.schedule import Schedule
from hybrid.operation.three_phase import ThreePhaseSchedule, ensemble_entries


def read_schedules(out_dir: str | Path) -> list[Schedule]:
    """The schedule of every feeder of a results folder (one for a single-feeder folder):
    ``problem.json`` of each feeder's folder, the broadcast of ``signal.json`` at the top,
    the planned import of ``substation.csv``.

    Raises
    ------
    InputError
        The folder is not a results folder, has no ``signal.json`` (the solve was not
        verified: nothing was broadcast) or no ``problem.json``.
    """
    out_dir = Path(out_dir)
    if not (out_dir / "summary.json").is_file():
        raise InputError(f"{out_dir}: not a results folder (no summary.json)")
    signal_path = out_dir / "signal.json"
    if not signal_path.is_file():
        raise InputError(f"{out_dir}: no signal.json; only a verified solve has a broadcast to "
                         f"simulate (see summary.json's status and verification)")
    signal = read_signal_json(signal_path)
    folders = read_network_summary(out_dir)["feeder_folders"]
    schedules = []
    for folder in folders.values():
        problem = read_problem(Path(folder) / PROBLEM_FILE)
        feeder = problem["feeder"]
        entries = [e for e in signal["ensembles"]
                   if len(folders) == 1 or e.get("feeder") == feeder.name]
        if problem.get("three_phase"):
            schedules.append(_three_phase_schedule(problem, entries, Path(folder), signal_path))
            continue
        q_per_p = {e["name"]: float(e["q_per_p"]) for e in problem["ensembles"]}
        substation = pd.read_csv(Path(folder) / "substation.csv")
        ensembles = []
        for e in entries:
            if e["state_power_kw"] is None:
                raise InputError(f"{signal_path}: ensemble {e['name']!r} has no state_power_kw")
            ensembles.append(FleetEnsemble(
                name=e["name"], bus=int(e["bus"]), position=feeder.position(int(e["bus"])),
                n_devices=float(e["n_devices"]), transitions=np.asarray(e["matrices"], float),
                initial=np.asarray(e["initial_distribution"], float),
                state_power_kw=np.asarray(e["state_power_kw"], float),
                q_per_p=q_per_p.get(e["name"], 0.0)))
        schedules.append(Schedule(
            name=problem["case"], feeder=feeder, step_minutes=float(problem["step_minutes"]),
            start_hour=float(problem["start_hour"]), base_p_mw=problem["base_p_mw"],
            base_q_mvar=problem["base_q_mvar"], price_per_mwh=problem["price_per_mwh"],
            request_mw=problem["request_mw"],
            p_head_mw=substation["p_head_mw"].to_numpy(float),
            v_min_pu=problem["v_min_pu"], v_max_pu=problem["v_max_pu"],
            i_max_pu=problem["i_max_pu"], ensembles=tuple(ensembles),
            forecast=problem["forecast"],
            violation_probability=problem.get("violation_probability")))
    return schedules


def _three_phase_schedule(problem: dict, entries: list[dict], folder: Path,
                          signal_path: Path) -> ThreePhaseSchedule:
    """The :class:`ThreePhaseSchedule` of a three-phase ``problem.json`` and the broadcast of
    its ensembles ``entries`` (``signal.json``, bus names and phases)."""
    placed = {e["name"]: e for e in problem["ensembles"]}
    ensembles, phases = [], []
    for c, e in enumerate(entries):
        if e["state_power_kw"] is None:
            raise InputError(f"{signal_path}: ensemble {e['name']!r} has no state_power_kw")
        if e["name"] not in placed:
            raise InputError(f"{signal_path}: ensemble {e['name']!r} is not in "
                             f"{folder / PROBLEM_FILE}")
        ensembles.append(FleetEnsemble(
            name=e["name"], bus=str(e["bus"]), position=c, n_devices=float(e["n_devices"]),
            transitions=np.asarray(e["matrices"], float),
            initial=np.asarray(e["initial_distribution"], float),
            state_power_kw=np.asarray(e["state_power_kw"], float),
            q_per_p=float(placed[e["name"]]["q_per_p"])))
        phases.append(str(placed[e["name"]]["phase"]))
    if [e.name for e in ensembles] != list(placed):
        raise InputError(f"{signal_path}: its ensembles {[e.name for e in ensembles][:5]} are "
                         f"not those of {folder / PROBLEM_FILE} {list(placed)[:5]}")
    substation = pd.read_csv(folder / "substation.csv")
    return ThreePhaseSchedule(
        name=problem["case"], feeder=problem["feeder"],
        step_minutes=float(problem["step_minutes"]), start_hour=float(problem["start_hour"]),
        base_p_mw=problem["base_p_mw"], base_q_mvar=problem["base_q_mvar"],
        price_per_mwh=problem["price_per_mwh"], request_mw=problem["request_mw"],
        p_head_mw=substation["p_head_mw"].to_numpy(float), v_min_pu=problem["v_min_pu"],
        v_max_pu=problem["v_max_pu"], i_max_pu=problem["i_max_a"], ensembles=tuple(ensembles),
        entries=ensemble_entries(problem["ensemble_entries"], tuple(phases)),
        phases=tuple(phases), limited=problem["limited"], vuf_max=problem.get("vuf_max"),
        vuf_buses=problem["vuf_buses"])


def read_network_summary(out_dir: str | Path) -> dict:
    """The ``summary.json`` of a results folder, with ``feeder_folders``: feeder name -> the
    path of its folder (for a single-feeder folder: its one feeder -> ``out_dir``)."""
    out_dir = Path(out_dir)
    summary = json.loads((out_dir / SUMMARY_FILE).read_text(encoding="utf-8"))
    if "feeders" in summary:
        summary["feeder_folders"] = {f["feeder"]: out_dir / f["folder"]
                                     for f in summary["feeders"]}
    else:
        summary["feeder_folders"] = {summary.get("case"): out_dir}
    return summary
