"""A three-phase feeder as JSON, for ``problem.json`` (schema ``hybrid/problem``, docs/outputs.md).

:func:`three_phase_feeder_document` keeps everything :func:`networks.threephase.power_flow_3ph`
and :class:`networks.threephase.newton.ThreePhaseNewton` read of a
:class:`~networks.threephase.ThreePhaseFeeder`: its nodes and bases, the source, every
element's conductors and primitive admittance, the load entries with their models and bands,
the load shapes, the regulators' taps and the reader's notes; the pandapower net it may have
been read from (``net``, ``balanced``) is left out. :func:`read_three_phase_feeder` builds the
feeder back, bit for bit: a number array is ``{"dtype", "shape", "data"}`` with its values as
JSON numbers (Python's shortest repr, exact) and ``"inf"``, ``"-inf"``, ``"nan"`` as strings; a
complex array is ``{"real": ..., "imag": ...}`` of two such arrays.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from networks.threephase.feeder import Element, PhaseLoads, ThreePhaseFeeder

_NON_FINITE = {"inf": np.inf, "-inf": -np.inf, "nan": np.nan}
_FEEDER_ARRAYS = ("v_base_kv", "source_nodes", "e_source_v", "y_source_s")
_ELEMENT_ARRAYS = ("nodes", "phases", "y_prim_s", "z_ohm", "y_shunt_s")


def encode_array(value) -> dict | None:
    """A numpy array (or ``None``) as JSON (see the module docstring)."""
    if value is None:
        return None
    array = np.asarray(value)
    if np.iscomplexobj(array):
        return {"real": encode_array(array.real), "imag": encode_array(array.imag)}
    data = array.ravel().tolist()
    if array.dtype.kind == "f":
        data = [x if np.isfinite(x) else ("nan" if np.isnan(x) else ("inf" if x > 0 else "-inf"))
                for x in data]
    return {"dtype": array.dtype.str, "shape": list(array.shape), "data": data}


def decode_array(document: dict | None) -> np.ndarray | None:
    """The array of :func:`encode_array`."""
    if document is None:
        return None
    if "real" in document:  # parts set one by one: real + 1j * imag turns 1j * inf into nan
        real, imag = decode_array(document["real"]), decode_array(document["imag"])
        out = np.empty(real.shape, dtype=np.result_type(real.dtype, np.complex64))
        out.real, out.imag = real, imag
        return out
    data = [_NON_FINITE[x] if isinstance(x, str) else x for x in document["data"]]
    return np.array(data, dtype=np.dtype(document["dtype"])).reshape(document["shape"])


def phase_loads_document(loads: PhaseLoads) -> dict:
    """Load entries as JSON."""
    out = {"names": list(loads.names),
           "shape": [None if s is None else str(s) for s in loads.shape]}
    for item in dataclasses.fields(PhaseLoads):
        if item.name not in out:
            out[item.name] = encode_array(getattr(loads, item.name))
    return out


def read_phase_loads(document: dict) -> PhaseLoads:
    """The load entries of :func:`phase_loads_document`."""
    values = {item.name: decode_array(document[item.name]) for item in dataclasses.fields(
        PhaseLoads) if item.name not in ("names", "shape")}
    return PhaseLoads(names=tuple(document["names"]), shape=tuple(document["shape"]), **values)


def three_phase_feeder_document(feeder: ThreePhaseFeeder) -> dict:
    """``feeder`` as JSON (see the module docstring)."""
    return {
        "name": feeder.name, "bus_phases": [[str(b), int(p)] for b, p in feeder.bus_phases],
        "source_bus": feeder.source_bus, "base_mva": float(feeder.base_mva),
        "f_hz": float(feeder.f_hz), "source_file": feeder.source_file,
        **{key: encode_array(getattr(feeder, key)) for key in _FEEDER_ARRAYS},
        "elements": [{"name": e.name, "kind": e.kind, "buses": list(e.buses),
                      "i_max_a": encode_array(np.float64(e.i_max_a)),
                      **{key: encode_array(getattr(e, key)) for key in _ELEMENT_ARRAYS}}
                     for e in feeder.elements],
        "loads": phase_loads_document(feeder.loads),
        "load_shapes": {str(name): [encode_array(values), float(interval)]
                        for name, (values, interval) in feeder.load_shapes.items()},
        "taps": {str(name): encode_array(np.asarray(taps, float))
                 for name, taps in feeder.taps.items()},
        "notes": list(feeder.notes),
    }


def read_three_phase_feeder(document: dict) -> ThreePhaseFeeder:
    """The feeder of :func:`three_phase_feeder_document` (without a pandapower net)."""
    elements = tuple(Element(
        name=e["name"], kind=e["kind"], buses=tuple(e["buses"]),
        i_max_a=float(decode_array(e["i_max_a"])),
        **{key: decode_array(e[key]) for key in _ELEMENT_ARRAYS}) for e in document["elements"])
    return ThreePhaseFeeder(
        name=document["name"],
        bus_phases=tuple((str(b), int(p)) for b, p in document["bus_phases"]),
        source_bus=document["source_bus"], elements=elements,
        loads=read_phase_loads(document["loads"]), base_mva=float(document["base_mva"]),
        f_hz=float(document["f_hz"]), source_file=document.get("source_file"),
        load_shapes={name: (decode_array(values), float(interval))
                     for name, (values, interval) in document["load_shapes"].items()},
        taps={name: tuple(decode_array(taps).tolist())
              for name, taps in document["taps"].items()},
        notes=tuple(document["notes"]),
        **{key: decode_array(document[key]) for key in _FEEDER_ARRAYS})
