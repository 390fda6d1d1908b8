"""The fitted-chain file (JSON, schema ``hybrid/fitted-chain``, docs/fitting.md).

::

    {
      "schema": "hybrid/fitted-chain", "schema_version": 1,
      "source": "<telemetry file>", "step_minutes": 5.0,
      "matrix_convention": "transition[h][a][b] = P(b -> a) ...",
      "profile": "hour" | "static" | "outdoor 5" | "hour+outdoor 3" | "outdoor 3+solar 2" | ...,
      "kappa": 50.0 | null,
      "blocks": "hour" | "outdoor" | "hour+outdoor" | "solar" | "outdoor+solar" | ...,
      "outdoor_edges_c": [K - 1 numbers], "outdoor_by_hour_c": [24 numbers] | null,
      "outdoor_lag_hours": 0 | 6 | ...,     # the outdoor factor's trailing window (0: none)
      "solar_edges_w_m2": [J - 1 numbers], "solar_by_hour_w_m2": [24 numbers] | null,
      "states": [{"bin": 0, "on": true, "label": "on:below"}, ...,
                 {"bin": 0, "on": true, "high": true, "label": "on-high:below"}, ...],
      "on_level_kw": 6.13 | null,           # the draw of the high on level (absent: none)
      "n_bins": 8, "bin_edges": [0.0, 0.125, ..., 1.0], "heating": true,
      "device_edges_c": {"wh000": [47.1, 52.9], ...},
      "power_kw": [S numbers],
      "initial": [S numbers],
      "transition": [[[S x S]] x H],        # H = 24 by hour, K by outdoor bin, 24 K, K J, or 1
      "transition_std": [[[S x S]] x H],
      "counts": [[[S x S]] x H],
      "holdout_days": [...], "training_days": [...], "scores": {...}, "selection": [...]
    }

:func:`read_chain_file` gives back a :class:`~hybrid.fitting.fit.FittedChain`, whose
``for_horizon(n_steps, start_hour)`` is the chain a case file uses. A file whose name ends in
``.gz`` is read and written gzip-compressed.
"""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np

from hybrid.ensemble import Ensemble
from hybrid.errors import InputError
from hybrid.export.atomic import write_bytes_atomic, write_text_atomic
from hybrid.fitting.counting import Posterior
from hybrid.fitting.fit import FittedChain, chain_ensemble
from hybrid.fitting.profiles import Profile
from hybrid.fitting.states import StateSpace

SCHEMA = "hybrid/fitted-chain"
SCHEMA_VERSION = 1
MATRIX_CONVENTION = ("transition[h][a][b] is the probability that a device in state b at a "
                     "sample of hour h is in state a at the next sample (columns sum to 1)")


def chain_document(fitted: FittedChain) -> dict:
    """The JSON-ready document of ``fitted`` (schema in the module docstring)."""
    states = fitted.states
    labels = states.labels()
    return {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "source": fitted.source,
        "step_minutes": fitted.step_minutes, "matrix_convention": MATRIX_CONVENTION,
        "profile": fitted.profile, "kappa": fitted.kappa,
        "blocks": fitted.blocks.kind, "outdoor_edges_c": list(fitted.blocks.outdoor_edges_c),
        "outdoor_lag_hours": fitted.blocks.outdoor_lag_hours,
        "outdoor_by_hour_c": None if fitted.outdoor_by_hour_c is None
        else np.round(fitted.outdoor_by_hour_c, 3).tolist(),
        "solar_edges_w_m2": list(fitted.blocks.solar_edges_w_m2),
        "solar_by_hour_w_m2": None if fitted.solar_by_hour_w_m2 is None
        else np.round(fitted.solar_by_hour_w_m2, 2).tolist(),
        "states": [{"bin": int(b), "on": bool(mode >= 1), "label": labels[i],
                    **({"high": True} if mode == 2 else {})}
                   for i, (b, mode) in enumerate(states.layout)],
        "on_level_kw": states.level_kw,
        "n_bins": states.n_bins, "bin_edges": states.edges.tolist(),
        "heating": states.heating,
        "device_edges_c": {k: [float(v[0]), float(v[1])]
                           for k, v in states.device_edges_c.items()},
        "power_kw": fitted.ensemble.power.tolist(),
        "initial": fitted.ensemble.initial.tolist(),
        "transition": fitted.hourly.tolist(),
        "transition_std": fitted.hourly_std.tolist(),
        "counts": fitted.counts.astype(int).tolist(),
        "holdout_days": list(fitted.holdout_days), "training_days": list(fitted.training_days),
        "scores": fitted.scores, "selection": _clean(fitted.selection),
    }


def write_chain_file(fitted: FittedChain, path: str | Path) -> Path:
    """Write ``fitted`` to ``path`` (all or nothing) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(chain_document(fitted), indent=None if path.suffix == ".gz" else 1)
    if path.suffix == ".gz":
        write_bytes_atomic(path, gzip.compress(text.encode(), mtime=0))
    else:
        write_text_atomic(path, text + "\n")
    return path


def read_chain_file(path: str | Path) -> FittedChain:
    """The :class:`FittedChain` of a chain file; a wrong schema or shape is an
    :class:`hybrid.InputError` naming the file and key."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        document = json.loads(gzip.decompress(raw) if path.suffix == ".gz" else raw)
    except FileNotFoundError:
        raise InputError(f"{path}: no such chain file") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a JSON chain file ({exc})") from None
    if not isinstance(document, dict) or document.get("schema") != SCHEMA:
        raise InputError(f"{path}: expected schema {SCHEMA!r} (a file written by hybrid fit)")
    if document.get("schema_version") != SCHEMA_VERSION:
        raise InputError(f"{path}: schema_version {document.get('schema_version')!r}, "
                         f"expected {SCHEMA_VERSION}")
    try:
        hourly = np.asarray(document["transition"], float)
        std = np.asarray(document["transition_std"], float)
        counts = np.asarray(document["counts"], float)
        power = np.asarray(document["power_kw"], float)
        initial = np.asarray(document["initial"], float)
        kappa = document["kappa"]
        step = float(document["step_minutes"])
        blocks = Profile(str(document.get("blocks", "hour")),
                         tuple(float(v) for v in document.get("outdoor_edges_c", [])),
                         tuple(float(v) for v in document.get("solar_edges_w_m2", [])),
                         float(document.get("outdoor_lag_hours", 0.0)))
        by_hour = document.get("outdoor_by_hour_c")
        by_hour = None if by_hour is None else np.asarray(by_hour, float)
        solar_by_hour = document.get("solar_by_hour_w_m2")
        solar_by_hour = None if solar_by_hour is None else np.asarray(solar_by_hour, float)
        states = _state_space(document)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: malformed chain file ({type(exc).__name__}: {exc})") \
            from None
    n = states.n_states
    n_blocks = 1 if kappa is None else blocks.n_blocks
    for name, value in (("transition", hourly), ("transition_std", std), ("counts", counts)):
        if value.shape != (n_blocks, n, n):
            raise InputError(f"{path}: {name} has shape {value.shape}, expected "
                             f"({n_blocks}, {n}, {n})")
    if kappa is not None and blocks.uses_outdoor and (by_hour is None or by_hour.shape != (24,)):
        raise InputError(f"{path}: outdoor_by_hour_c must be 24 temperatures (degC) for the "
                         f"profile {blocks.label()!r}")
    if kappa is not None and blocks.uses_solar and (solar_by_hour is None
                                                    or solar_by_hour.shape != (24,)):
        raise InputError(f"{path}: solar_by_hour_w_m2 must be 24 irradiances (W/m2) for the "
                         f"profile {blocks.label()!r}")
    if not (step > 0 and math.isfinite(step)):
        raise InputError(f"{path}: step_minutes {step!r} must be a positive number")
    try:
        blocks.lag_steps(step)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    try:
        ensemble, ensemble_std = chain_ensemble(Posterior(hourly, std, counts, counts.sum(0) > 0),
                                                kappa, step, power, initial, blocks, by_hour,
                                                solar_by_hour)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None
    return FittedChain(ensemble=ensemble, transition_std=ensemble_std, hourly=hourly,
                       hourly_std=std, counts=counts, states=states, step_minutes=step,
                       kappa=kappa, selection=list(document.get("selection", [])),
                       holdout_days=tuple(document.get("holdout_days", [])),
                       training_days=tuple(document.get("training_days", [])),
                       scores=dict(document.get("scores", {})),
                       source=str(document.get("source", path.name)), blocks=blocks,
                       outdoor_by_hour_c=by_hour, solar_by_hour_w_m2=solar_by_hour)


def _state_space(document: dict) -> StateSpace:
    """The :class:`StateSpace` of a chain file's ``states``, ``n_bins``, ``bin_edges``,
    ``device_edges_c``, ``heating`` and ``on_level_kw`` (absent: one on level); states at the
    high level (``"high": true``) without a draw ``on_level_kw`` > 0 are an error."""
    layout = np.asarray([[int(s["bin"]), 2 if s.get("high") else int(bool(s["on"]))]
                         for s in document["states"]], int).reshape(-1, 2)
    level = document.get("on_level_kw")
    level = None if level is None else float(level)
    if (layout[:, 1] == 2).any() and not (level is not None and level > 0
                                          and math.isfinite(level)):
        raise InputError(f"states at the high level need on_level_kw, a draw in kW > 0 (got "
                         f"{document.get('on_level_kw')!r})")
    return StateSpace(int(document["n_bins"]), np.asarray(document["bin_edges"], float),
                      layout, {k: (float(v[0]), float(v[1]))
                               for k, v in document["device_edges_c"].items()},
                      bool(document["heating"]), level)


def chain_for_case(path: str | Path, step_minutes: float, n_steps: int, start_hour: float,
                   outdoor_c: np.ndarray | None = None,
                   solar_w_m2: np.ndarray | None = None) -> Ensemble:
    """The chain of a case file's ``chain = "fitted.json"``: ``n_steps`` transitions from
    ``start_hour``, at the horizon's ``step_minutes`` (which must be the chain's), under the
    case's outdoor temperature ``outdoor_c`` ``(n_steps,)`` degC and irradiance
    ``solar_w_m2`` ``(n_steps,)`` W/m2 (each optional: without it, the chain file's typical
    day; one the chain's profile does not use is ignored, but a weather given to a chain that
    uses none is an error). A chain of a lagged outdoor profile takes the trailing mean of
    ``outdoor_c`` over its window, ``outdoor_c[0]`` held before the first step
    (:meth:`~hybrid.fitting.fit.FittedChain.blocks_for`)."""
    fitted = read_chain_file(path)
    if not math.isclose(fitted.step_minutes, step_minutes):
        raise InputError(f"{path}: the chain steps {fitted.step_minutes:g} min, the horizon "
                         f"{step_minutes:g} min; fit telemetry sampled at the horizon's step")
    uses = {"outdoor_c": fitted.kappa is not None and fitted.blocks.uses_outdoor,
            "solar_w_m2": fitted.kappa is not None and fitted.blocks.uses_solar}
    given = [name for name, v in (("outdoor_c", outdoor_c), ("solar_w_m2", solar_w_m2))
             if v is not None]
    if given and not any(uses.values()):
        raise InputError(f"{path}: the chain's profile {fitted.profile!r} does not vary with "
                         f"the weather ({', '.join(given)}); leave the weather profile out "
                         f"of the case")
    for name, given in (("outdoor_c", outdoor_c), ("solar_w_m2", solar_w_m2)):
        if given is not None and np.shape(given) != (n_steps,):
            raise InputError(f"{path}: {name} has {np.size(given)} values, expected one per "
                             f"step ({n_steps})")
    return fitted.for_horizon(n_steps, start_hour, outdoor_c=outdoor_c, solar_w_m2=solar_w_m2)


def _clean(rows: list[dict]) -> list[dict]:
    out = []
    for row in rows:
        out.append({k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in row.items()})
    return out
