"""The broadcast signal: per ensemble and step, the transition matrix every device follows.

This is what an aggregator sends to a fleet: each device, in state ``b`` at transition ``t``,
draws its next state ``a`` with probability ``matrices[t][a][b]``. The file is self-describing
(schema ``hybrid/broadcast-signal``, version :data:`SCHEMA_VERSION`, documented in
``docs/outputs.md``)::

    {
      "schema": "hybrid/broadcast-signal",
      "schema_version": 1,
      "case": "<case name>",
      "step_minutes": 15.0,
      "start_step": 0,
      "n_transitions": T,
      "matrix_convention": "...",      # matrices[t][a][b]: b -> a, columns sum to 1
      "time_convention": "...",
      "ensembles": [
        {"name": "ac1", "feeder": "<feeder name>", "bus": 1, "n_devices": 24.3,
         "n_states": S,
         "state_power_kw": [S numbers] or null,
         "support": [[S x S booleans]],  # support[a][b]: b -> a may carry probability
         "support_source": "chain" | "observed",
         "initial_distribution": [S numbers],
         "matrices": [[[S x S numbers]] x T]}
      ]
    }

**Column convention**: ``matrices[t][a][b]`` is the probability of ``b -> a`` (row = the state
after the transition, column = the state before it), the convention of ``Ensemble.transition``;
every column ``b`` sums to 1 and entries outside ``support`` are exactly 0. Matrix ``i`` of the
list is transition ``t = start_step + i``: applied at ``t * step_minutes`` minutes after the start
of the horizon, it moves the devices from their state during step ``t`` (``t = 0``: the initial
distribution) to their state during step ``t + 1``.

The Parquet form (``signal.parquet``) is the same content in long form, one row per ensemble,
transition and pair of states: ``ensemble, step, from_state, to_state, probability`` (``step`` is
``t`` above, ``from_state = b``, ``to_state = a``); the header fields (everything but the
matrices) are stored as JSON in the file's key-value metadata under ``hybrid_signal``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import orjson
import pandas as pd

from hybrid.errors import InputError
from hybrid.results import HybridResult

SCHEMA = "hybrid/broadcast-signal"
SCHEMA_VERSION = 1
PARQUET_METADATA_KEY = b"hybrid_signal"
MATRIX_CONVENTION = (
    "matrices[t][a][b] is the probability that a device in state b before transition t is in "
    "state a after it (row a = destination, column b = source); every column sums to 1 and "
    "entries outside support are 0"
)
TIME_CONVENTION = (
    "matrix i is transition t = start_step + i, applied t * step_minutes minutes after the "
    "start of the horizon; it moves devices from their state during step t (t = 0: the initial "
    "distribution) to their state during step t + 1"
)
PARQUET_COLUMNS = ("ensemble", "step", "from_state", "to_state", "probability")


def signal_document(result: HybridResult, start_step: int = 0, *,
                    arrays: bool = False) -> dict:
    """The broadcast signal as a JSON-ready ``dict`` (schema in the module docstring).

    ``arrays=True`` keeps each ensemble's ``matrices`` as its ``(T, S, S)`` numpy array (what
    :func:`write_signal_json` and :func:`write_signal_parquet` write without turning 6 million
    numbers into Python floats first; the same file).
    Raises ``ValueError`` naming the ensemble if a number of the signal is not finite (strict
    JSON has no NaN; a fleet must never receive one)."""
    ensembles = []
    for e in result.ensembles:
        transitions = np.asarray(e.transitions, float)
        support = np.asarray(e.support, bool)
        matrices = np.where(support[None], transitions, 0.0)
        power = np.asarray(e.state_power_kw, float)
        initial = np.asarray(e.rho[0], float)
        for key, values in (("matrices", matrices), ("state_power_kw", power),
                            ("initial_distribution", initial),
                            ("n_devices", np.asarray(e.n_devices, float))):
            if not np.isfinite(values).all():
                raise ValueError(f"signal: ensemble {e.name!r}: {key} holds a number that is "
                                 f"not finite")
        ensembles.append({
            "name": e.name,
            "feeder": result.feeder.name,
            "bus": e.bus if isinstance(e.bus, str) else int(e.bus),
            **({"phase": e.phase} if getattr(e, "phase", "") else {}),
            "n_devices": float(e.n_devices),
            "n_states": int(transitions.shape[1]),
            "state_power_kw": power.tolist(),
            "support": support.tolist(),
            "support_source": "chain",
            "initial_distribution": initial.tolist(),
            "matrices": matrices if arrays else matrices.tolist(),
        })
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "case": result.name,
        "step_minutes": float(result.step_minutes),
        "start_step": int(start_step),
        "n_transitions": int(result.n_steps),
        "matrix_convention": MATRIX_CONVENTION,
        "time_convention": TIME_CONVENTION,
        "ensembles": ensembles,
    }


def write_signal_json(document: dict, path: str | Path) -> Path:
    """Write ``document`` compactly (no indentation: the matrices dominate) with ``orjson``
    (a 1,000-bus day's 6 million numbers in 0.14 s where the standard library takes 1.8 s;
    shortest round-trip numbers, the same values). Numpy arrays in it (``signal_document(...,
    arrays=True)``) are written by orjson directly, the same bytes as their ``tolist()``.
    :func:`signal_document` has checked that every number is finite: ``orjson`` would write a
    NaN as ``null``."""
    path = Path(path)
    path.write_bytes(orjson.dumps(document, option=orjson.OPT_SERIALIZE_NUMPY) + b"\n")
    return path


def read_signal_json(path: str | Path) -> dict:
    """Read a signal file; ``matrices`` ``(T, S, S)``, ``support`` ``(S, S)``, the state powers
    and the initial distribution come back as numpy arrays. Checks the schema and version."""
    with open(path, encoding="utf-8") as handle:
        document = json.load(handle)
    if document.get("schema") != SCHEMA:
        raise InputError(f"{path}: schema {document.get('schema')!r}, expected {SCHEMA!r}")
    if document.get("schema_version") != SCHEMA_VERSION:
        raise InputError(f"{path}: schema_version {document.get('schema_version')!r}, "
                         f"expected {SCHEMA_VERSION}")
    for item in document["ensembles"]:
        item["matrices"] = np.asarray(item["matrices"], float).reshape(
            -1, item["n_states"], item["n_states"])
        item["support"] = np.asarray(item["support"], bool)
        item["initial_distribution"] = np.asarray(item["initial_distribution"], float)
        if item["state_power_kw"] is not None:
            item["state_power_kw"] = np.asarray(item["state_power_kw"], float)
    return document


def signal_long_table(document: dict) -> pd.DataFrame:
    """The long form: one row per ensemble, transition ``step``, ``from_state`` and
    ``to_state`` (every pair of states, zeros outside the support included)."""
    frames = []
    start = int(document["start_step"])
    for item in document["ensembles"]:
        matrices = np.asarray(item["matrices"], float)
        steps, to_state, from_state = np.indices(matrices.shape)
        frames.append(pd.DataFrame({
            "ensemble": item["name"],
            "step": (steps.ravel() + start).astype(np.int32),
            "from_state": from_state.ravel().astype(np.int16),
            "to_state": to_state.ravel().astype(np.int16),
            "probability": matrices.ravel(),
        }))
    if not frames:
        return pd.DataFrame({name: pd.Series(dtype=dtype) for name, dtype in zip(
            PARQUET_COLUMNS, ("object", "int32", "int16", "int16", "float64"), strict=True)})
    table = pd.concat(frames, ignore_index=True)
    return table.sort_values(["ensemble", "step", "from_state", "to_state"], kind="stable",
                             ignore_index=True)


def parquet_available() -> bool:
    """Whether the optional Parquet writer (``pyarrow``) is installed."""
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet  # noqa: F401
    except ImportError:
        return False
    return True


def write_signal_parquet(document: dict, path: str | Path) -> Path:
    """Write the long form to ``path`` with the header in the key-value metadata."""
    if not parquet_available():
        raise InputError("format 'parquet' needs pyarrow: pip install 'hybrid[parquet]'")
    import pyarrow as pa  # lazy: pyarrow is the optional 'parquet' extra
    import pyarrow.parquet as pq  # lazy: pyarrow is the optional 'parquet' extra

    path = Path(path)
    header = {key: value for key, value in document.items() if key != "ensembles"}
    header["ensembles"] = [{key: value for key, value in item.items() if key != "matrices"}
                           for item in document["ensembles"]]
    table = pa.Table.from_pandas(signal_long_table(document), preserve_index=False)
    metadata = dict(table.schema.metadata or {})
    metadata[PARQUET_METADATA_KEY] = json.dumps(header, default=_to_list).encode()
    pq.write_table(table.replace_schema_metadata(metadata), path)
    return path


def read_signal_parquet(path: str | Path) -> tuple[pd.DataFrame, dict]:
    """The long table and the header of a ``signal.parquet``."""
    if not parquet_available():
        raise InputError("reading signal.parquet needs pyarrow: pip install 'hybrid[parquet]'")
    import pyarrow.parquet as pq  # lazy: pyarrow is the optional 'parquet' extra

    table = pq.read_table(path)
    header = json.loads((table.schema.metadata or {}).get(PARQUET_METADATA_KEY, b"{}"))
    return table.to_pandas(), header


def _to_list(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
