"""Studies: a grid of variants of one case, solved in parallel with Dask.

``variants_from_sweeps(["v_min_pu=0.90,0.92", "welfare_weight_per_nat=0.02,0.05"])`` gives the
cartesian product of the sweeps as :class:`Variant` objects. :func:`run_study` builds every
variant's problem on the client (so that a bad value fails before any solve), solves them on a
Dask cluster (local processes by default, or an existing scheduler), and returns the results with
a summary row per variant. Workers need no access to the case files: they receive the built
problem and return the result.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from hybrid.cases import Case, apply_overrides
from hybrid.cases.overrides import parse_value
from hybrid.errors import InputError
from hybrid.options import HybridOptions
from hybrid.problem import HybridProblem
from hybrid.results import HybridResult
from hybrid.solve import solve_all, solve_hybrid


@dataclass(frozen=True)
class Variant:
    """One point of a study's grid: a name and the case overrides that make it."""

    name: str
    overrides: dict


def parse_sweep(text: str) -> tuple[str, list]:
    """``"key=v1,v2,..."`` -> ``(key, [v1, v2, ...])`` with values parsed as TOML scalars."""

    key, separator, values = text.partition("=")
    key = key.strip()
    if not separator or not key or not values.strip():
        raise InputError(f"--sweep {text!r}: expected KEY=VALUE[,VALUE...], e.g. v_min_pu=0.9,0.95")
    parsed = [parse_value(value.strip()) for value in values.split(",") if value.strip()]
    if not parsed:
        raise InputError(f"--sweep {text!r}: no values after '='")
    return key, parsed


def variants_from_sweeps(sweeps: Sequence[str]) -> list[Variant]:
    """The cartesian product of the sweeps, in the order given (the last sweep varies fastest)."""
    if not sweeps:
        raise InputError("a study needs at least one --sweep KEY=VALUES")
    axes = [parse_sweep(text) for text in sweeps]
    keys = [key for key, _ in axes]
    repeated = sorted({key for key in keys if keys.count(key) > 1})
    if repeated:
        raise InputError(f"--sweep: key(s) {repeated} given more than once")
    variants = []
    for values in itertools.product(*(values for _, values in axes)):
        overrides = dict(zip(keys, values))
        name = ",".join(f"{key}={value}" for key, value in overrides.items())
        variants.append(Variant(_folder_name(name), overrides))
    names = [variant.name for variant in variants]
    repeated = sorted({name for name in names if names.count(name) > 1})
    if repeated:
        raise InputError(f"--sweep: variants {repeated} repeat (the same value given twice, or "
                         f"values that only differ in characters a folder name cannot hold)")
    return variants


def _folder_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=,+-]", "_", name)


def variant_fingerprint(case: Case, overrides: dict) -> str:
    """SHA-256 of what a variant is built from: the case with ``overrides`` applied, and the
    bytes of every file it names (profiles, a feeder file), so that ``hybrid study --resume``
    can tell whether a finished variant still belongs to the case."""

    spec = apply_overrides(case.spec, overrides, case.path).model_dump(mode="json")
    digest = hashlib.sha256(json.dumps(spec, sort_keys=True).encode())
    for value in sorted(set(_strings(spec))):
        path = case.path.parent / value
        if path.is_file():
            digest.update(value.encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()


def _strings(node) -> Iterator[str]:
    if isinstance(node, str):
        yield node
    elif isinstance(node, dict):
        for value in node.values():
            yield from _strings(value)
    elif isinstance(node, list):
        for value in node:
            yield from _strings(value)


def solve_variant(problem: HybridProblem, options: HybridOptions) -> HybridResult:
    """What a worker runs: solve one variant (:func:`hybrid.solve.solve_hybrid`)."""
    return solve_hybrid(problem, options)


def run_study(
    problems: Sequence[tuple[Variant, HybridProblem, HybridOptions]],
    scheduler: str | None = None,
    n_workers: int | None = None,
    on_done: Callable[[Variant, HybridResult], None] | None = None,
) -> list[tuple[Variant, HybridResult]]:
    """Solve every variant on a Dask cluster (:func:`hybrid.solve.solve_all`); return
    ``(variant, result)`` in input order.

    ``scheduler``: address of an existing Dask scheduler (``tcp://host:8786``); ``None`` starts a
    local cluster of ``n_workers`` processes (default: the number of cores, at most the number of
    variants), one thread each (Ipopt and MUMPS are single-threaded here).
    ``on_done(variant, result)`` is called as each variant finishes (in completion order).
    When the loop is left early (an exception from a variant or ``on_done``, or
    ``KeyboardInterrupt``), the pending variants are cancelled and a local cluster is shut
    down before the exception propagates.
    """
    done = None if on_done is None else (lambda index, result: on_done(problems[index][0],
                                                                        result))
    results = solve_all([(problem, options) for _, problem, options in problems], scheduler,
                        n_workers, done, key="variant")
    return [(variant, result) for (variant, _, _), result in zip(problems, results)]


def summary_row(variant: Variant, result: HybridResult) -> dict:
    """The study table's row of one variant: its overrides and the headline figures."""
    hours = result.step_minutes / 60.0
    row = {"variant": variant.name, **variant.overrides}
    summary = result.summary()
    for key in ("status", "objective", "energy_cost", "welfare", "request_cost", "iterations",
                "solve_seconds", "losses_mwh", "verified"):
        row[key] = summary[key]
    # the achieved extremes, named apart from the v_min_pu / v_max_pu limits a study sweeps
    row["lowest_v_pu"] = summary["lowest_v_pu"]
    row["highest_v_pu"] = summary["highest_v_pu"]
    non_root = result.dlmp_per_mwh[:, 1:]
    usable = result.status.value in ("optimal", "acceptable")
    row["dlmp_max_per_mwh"] = float(non_root.max()) if usable else math.nan
    row["dlmp_spread_per_mwh"] = (float((non_root - result.dlmp_per_mwh[:, :1]).max())
                                  if usable else math.nan)
    row["import_mwh"] = float(result.p_head_mw.sum() * hours) if usable else math.nan
    if result.request_mw is not None and usable:
        requested = ~np.isnan(result.request_mw)
        gap = result.p_head_mw[requested] - result.request_mw[requested]
        row["request_mwh"] = float(result.request_mw[requested].sum() * hours)
        shortfall = float(np.abs(gap).sum() * hours)
        row["request_shortfall_mwh"] = shortfall if shortfall > 1e-9 else 0.0
    diagnosis = result.diagnosis
    violations = diagnosis.violations if diagnosis is not None else None
    missed = diagnosis.request_violations if diagnosis is not None else None
    row["infeasible_bus_steps"] = 0 if violations is None else int(len(violations))
    row["worst_shortfall_pu"] = (float(violations["shortfall_pu"].max())
                                 if violations is not None and len(violations) else 0.0)
    row["unmet_request_steps"] = 0 if missed is None else int(len(missed))
    row["unmet_request_mwh"] = (float(missed["shortfall_mw"].sum() * hours)
                                if missed is not None and len(missed) else 0.0)
    return row


def summary_table(outcomes: Sequence[tuple[Variant, HybridResult]]) -> pd.DataFrame:
    """One row per variant (see :func:`summary_row`)."""
    return pd.DataFrame([summary_row(variant, result) for variant, result in outcomes])
