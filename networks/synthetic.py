"""``networks.synthetic(n_buses, seed=...)``: a realistic radial MV feeder of any size.

The feeder is a pandapower net (save it with ``pandapower.to_json`` and name the file in a
case) whose voltage level, conductors, lengths, load and head current follow the statistics of
real German medium-voltage feeders, measured on SimBench's 20 kV nets (``simbench`` package,
``1-MV-rural--0-sw``, ``1-MV-semiurb--0-sw``, ``1-MV-comm--0-sw``: the 24 feeders leaving their
substations' busbars, the one 75-bus reserve feeder of ``1-MV-comm`` at 1 % loading left out;
:data:`SIMBENCH_MEASURED` holds the figures, docs/feeders.md the table):

======================================  =============================  ==========================
quantity                                SimBench, measured             drawn here
======================================  =============================  ==========================
voltage level                           20 kV (10 kV in ``MV-urban``)  ``vn_kv`` (default 20 kV)
conductors                              82 % NA2XS2Y cable, 18 %       cable with probability
                                        AL1/ST1A overhead              :data:`CABLE_SHARE`
head conductor                          cable 70-150 mm^2, overhead    uniform over those types
                                        34-48 mm^2
head current / its rating               0.11-0.94                      uniform 0.10-0.90
longest path from the busbar            2.6-22.3 km                    uniform 2.6-22.3 km
circuit length / longest path           1.0-2.4                        uniform 1.1-2.4
line section lengths                    log-std 0.80, 5-95 % at        lognormal weights,
                                        0.36 x (0.36, 5.0) of median   log-std 0.80
load power factor                       0.93 (Q/P 0.39-0.41)           the MATPOWER buses'
voltage drop at nominal load            0.3-5.3 %                      follows, at most 6 %
======================================  =============================  ==========================

The generation, from two generators of ``numpy.random.default_rng``: ``[seed, 0]`` draws the
feeder (conductor kind, head type, head loading, lengths) and ``[seed, 1]`` its buses, so a seed
gives the same feeder on every machine and **the same feeder at every size**: ``n_buses`` only
refines it, and the load per bus falls as ``1 / (n_buses - 1)``.

1. **Topology: a trunk with laterals and sub-laterals.** The trunk is a path of
   ``round(3 sqrt(n))`` branches from the substation (ieee33's trunk has 17 of 32 branches,
   ieee69's 26 of 68). Until ``n`` buses exist, a new branch line starts at an existing bus: on
   the trunk with weight 1, on a lateral 1/2, on a sub-lateral 1/4 (per bus; nothing branches
   off level 3), its length in sections a uniform 10-60 % of the line it leaves. Levels are in
   ``net.bus["zone"]`` (:data:`LEVELS`).
2. **Load: the head current at a drawn share of its rating.** The total apparent load is
   ``loading sqrt(3) vn_kv I_max`` of the head conductor (``load_mw`` instead sets the total
   active load and picks the smallest conductor of the kind that carries it at
   :data:`MAX_HEAD_LOADING`); it is shared among the buses as the loads (MW, Mvar) of buses drawn
   from MATPOWER's radial cases (:data:`SOURCES`: ``case33bw``, ``case69``, ``case85``,
   ``case118zh``, ``case136ma``, ``case141``), zeros included (a quarter of their buses carry no
   load).
3. **Conductors: pandapower standard types.** The trunk is the head type throughout; every
   other branch takes the smallest type of the kind (:data:`CABLES`, :data:`OVERHEAD`, at the
   feeder's voltage class) whose rating carries its subtree's load at 0.9 pu voltage with
   :data:`LATERAL_MARGIN`, so that no branch is over its rating at nominal load.
4. **Lengths.** Trunk sections share the drawn longest path, the other sections the rest of the
   circuit length, each in proportion to a lognormal weight (log-std :data:`LENGTH_LOG_STD`,
   clipped to a tenth and ten times), none shorter than :data:`MIN_SECTION_KM` (on the largest
   feeders this lengthens the circuit beyond the measured range). The voltage then follows: the
   lowest voltage at nominal load is 0.1-6 % below the root on the draws tested (SimBench:
   0.3-5.3 %); a draw whose drop exceeds :data:`MAX_DROP_PU` (the planning bound) has all its
   lengths shortened by one factor to meet it. ``v_min_pu`` instead scales all lengths by the
   one factor (Brent's method on the branch-flow sweep) that puts the lowest voltage at nominal
   load at ``v_min_pu`` to within :data:`V_MIN_TOLERANCE_PU` (then the lengths may leave the
   measured range).

Each loaded bus has one constant-power load; the external grid sits at bus 0 with
``v_root_pu``; lines carry their standard type's capacitance and rating (``max_i_ka``).
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pandapower as pp
from scipy.optimize import brentq

from networks.convert import from_pandapower
from networks.errors import InputError
from networks.matpower import case_ppc
from networks.sweep import power_flow

SOURCES = ("case33bw", "case69", "case85", "case118zh", "case136ma", "case141")
"""MATPOWER radial cases the bus loads (shares of the total, power factors) are drawn from."""
V_MIN_TOLERANCE_PU = 1e-7
"""Largest difference between the lowest voltage at nominal load and ``v_min_pu``."""
LEVELS = ("trunk", "lateral", "sub-lateral", "sub-sub-lateral")
_BRANCH_WEIGHT = (1.0, 0.5, 0.25, 0.0)

SIMBENCH_MEASURED = {
    "feeders": 24, "buses_per_feeder": (3, 23), "load_mw": (0.76, 7.43),
    "head_loading": (0.109, 0.938), "longest_path_km": (2.60, 22.30),
    "circuit_km": (3.20, 25.00), "circuit_over_longest": (1.0, 2.4),
    "cable_share": 0.82, "section_km_median": 0.36, "section_log_std": 0.80,
    "lowest_drop_pu": (0.003, 0.053),
}
"""The SimBench figures the draws follow (module docstring; ``networks/synthetic.py``)."""

CABLE_SHARE = 0.82
"""Probability that a feeder is cable (NA2XS2Y), else overhead (AL1/ST1A)."""
CABLES = (70, 95, 120, 150, 185, 240)
"""NA2XS2Y cross-sections, mm^2 (``"NA2XS2Y 1x<s> RM/25 12/20 kV"`` or ``... 6/10 kV``)."""
OVERHEAD = (34, 48, 70, 94, 122, 149)
"""AL1/ST1A aluminium cross-sections, mm^2 (``"<s>-AL1/<st>-ST1A 20.0"`` or ``10.0``)."""
HEAD_CABLES = (70, 95, 120, 150)
HEAD_OVERHEAD = (34, 48)
"""The head conductors SimBench's feeders use, drawn uniformly."""
HEAD_LOADING = (0.10, 0.90)
"""Range of the head current over its conductor's rating (uniform)."""
MAX_HEAD_LOADING = 0.90
"""The head loading a conductor is chosen for when ``load_mw`` is given."""
LATERAL_MARGIN = 1.15
"""A lateral's rating is at least this times its subtree's current at nominal voltage / 0.9."""
LONGEST_PATH_KM = (2.6, 22.3)
CIRCUIT_OVER_LONGEST = (1.1, 2.4)
LENGTH_LOG_STD = 0.80
MIN_SECTION_KM = 0.001
"""Shortest line section, km (1 m: shorter ones push pandapower's mismatch to its rounding)."""
MAX_DROP_PU = 0.06
"""Largest voltage drop at nominal load a default draw keeps (planning bound; SimBench 5.3 %)."""
VN_KV_RANGE = (6.0, 24.0)
"""Nominal voltages the standard types serve: up to 10 kV the 6/10 kV cables and 10 kV overhead
types, above it the 12/20 kV cables and 20 kV overhead types (rated up to 24 kV)."""


@functools.cache
def published_loads() -> np.ndarray:
    """``(k, 2)`` non-root bus loads ``p, q`` in MW, Mvar pooled from :data:`SOURCES`."""
    loads = []
    for case in SOURCES:
        bus = case_ppc(case)["bus"]
        loads.append(bus[bus[:, 1] != 3, 2:4])
    return np.concatenate(loads)


def type_name(kind: str, size_mm2: int, vn_kv: float) -> str:
    """The pandapower standard type of a ``kind`` (``"cs"`` cable, ``"ol"`` overhead) conductor
    of ``size_mm2`` at a ``vn_kv`` feeder."""
    low = vn_kv <= 10.0
    if kind == "cs":
        return f"NA2XS2Y 1x{size_mm2} RM/25 {'6/10' if low else '12/20'} kV"
    steel = {34: 6, 48: 8, 70: 11, 94: 15, 122: 20, 149: 24}[size_mm2]
    return f"{size_mm2}-AL1/{steel}-ST1A {'10.0' if low else '20.0'}"


@functools.cache
def _ratings_ka(kind: str, vn_kv: float) -> np.ndarray:
    types = pp.create_empty_network().std_types["line"]
    return np.array([types[type_name(kind, s, vn_kv)]["max_i_ka"]
                     for s in (CABLES if kind == "cs" else OVERHEAD)])


def _topology(n_buses: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``(parent, level)`` of a trunk-and-laterals tree in topological order."""
    parent = [-1]
    level = [0]
    line_length = [0]  # length of the branch line each bus belongs to
    candidates: list[list[int]] = [[] for _ in LEVELS]
    trunk = min(n_buses - 1, max(1, round(3 * math.sqrt(n_buses))))

    def extend(start: int, length: int, depth: int) -> None:
        previous = start
        for _ in range(min(length, n_buses - len(parent))):
            parent.append(previous)
            level.append(depth)
            line_length.append(length)
            previous = len(parent) - 1
            candidates[depth].append(previous)

    extend(0, trunk, 0)
    weights = np.asarray(_BRANCH_WEIGHT)
    while len(parent) < n_buses:
        mass = weights * np.array([len(c) for c in candidates])
        depth = int(rng.choice(len(LEVELS), p=mass / mass.sum()))
        start = candidates[depth][int(rng.integers(len(candidates[depth])))]
        length = max(1, round(rng.uniform(0.1, 0.6) * line_length[start]))
        extend(start, length, depth + 1)
    return np.asarray(parent, dtype=np.intp), np.asarray(level, dtype=np.intp)


@dataclasses.dataclass(frozen=True)
class FeederDraw:
    """What ``[seed, 0]`` draws for a feeder, whatever its size (module docstring)."""

    kind: str
    head_mm2: int
    head_loading: float
    longest_path_km: float
    circuit_km: float
    length_weights_seed: int


def feeder_draw(seed: int) -> FeederDraw:
    """The size-independent draws of the feeder of ``seed``."""
    rng = np.random.default_rng([int(seed), 0])
    kind = "cs" if rng.random() < CABLE_SHARE else "ol"
    heads = HEAD_CABLES if kind == "cs" else HEAD_OVERHEAD
    head = int(heads[int(rng.integers(len(heads)))])
    loading = float(rng.uniform(*HEAD_LOADING))
    longest = float(rng.uniform(*LONGEST_PATH_KM))
    circuit = longest * float(rng.uniform(*CIRCUIT_OVER_LONGEST))
    return FeederDraw(kind, head, loading, longest, circuit, int(rng.integers(2**31)))


def synthetic(
    n_buses: int,
    seed: int = 0,
    *,
    v_min_pu: float | None = None,
    v_root_pu: float = 1.0,
    vn_kv: float = 20.0,
    load_mw: float | None = None,
    name: str | None = None,
):
    """A seeded radial MV feeder of ``n_buses`` buses as a pandapower net (module docstring).

    Parameters
    ----------
    n_buses:
        Number of buses, the substation included (at least 2; 20,000 take about 3 s).
    seed:
        Seed of the random generators: the same seed gives the same net, and the same feeder
        (conductors, load, lengths) refined at another ``n_buses``.
    v_min_pu:
        Lowest bus voltage at nominal load, pu (between ``0.5 v_root_pu`` and ``v_root_pu``):
        all lengths scaled to meet it (an ``InputError`` if the feeder's voltage collapses
        first: lengthening cables adds their charging; 0.95 pu and above with 0.5 MW or
        more were met on 120 random draws of 2-400 buses). Default ``None``: the drawn
        lengths (drop at most :data:`MAX_DROP_PU`).
    v_root_pu:
        Voltage set-point of the external grid, pu.
    vn_kv:
        Nominal voltage of every bus, kV, in :data:`VN_KV_RANGE` (default 20 kV, SimBench's).
    load_mw:
        Total nominal active load, MW; default drawn from the head current (0.1-0.9 of the head
        conductor's rating, about 0.8-10 MW at 20 kV). Reactive loads scale with it.
    name:
        ``net.name``; default ``"synthetic-<n_buses>-<seed>"``.

    Raises
    ------
    InputError
        Fewer than 2 buses, ``v_min_pu`` not in ``(0.5 v_root_pu, v_root_pu)``, ``vn_kv`` outside
        :data:`VN_KV_RANGE`, a non-positive ``load_mw`` or one no conductor carries.
    """
    n_buses = int(n_buses)
    if n_buses < 2:
        raise InputError(f"synthetic: n_buses must be at least 2, got {n_buses}")
    if v_min_pu is not None and not (0.5 * v_root_pu < v_min_pu < v_root_pu):
        raise InputError(f"synthetic: v_min_pu must lie between 0.5 v_root_pu and v_root_pu "
                         f"({v_root_pu}), got {v_min_pu}")
    if not (VN_KV_RANGE[0] <= vn_kv <= VN_KV_RANGE[1]):
        raise InputError(f"synthetic: vn_kv must lie in {VN_KV_RANGE} kV (the MV standard "
                         f"types), got {vn_kv}")
    if load_mw is not None and not load_mw > 0:
        raise InputError(f"synthetic: load_mw must be positive, got {load_mw}")
    draw = feeder_draw(seed)
    rng = np.random.default_rng([int(seed), 1])
    parent, level = _topology(n_buses, rng)
    load = _loads(n_buses, rng, draw, vn_kv, load_mw)
    head_mm2 = draw.head_mm2 if load_mw is None else _carrying(draw.kind, vn_kv, load, load_mw)
    sizes = _conductors(parent, level, load, draw.kind, head_mm2, vn_kv)
    length_km = _lengths(level, draw)
    net = _net(parent, level, sizes, length_km, load, (draw.kind, vn_kv, v_root_pu),
               name or f"synthetic-{n_buses}-{seed}")
    _scale_lengths(net, v_min_pu, v_root_pu)
    return net


def _loads(n_buses, rng, draw: FeederDraw, vn_kv: float, load_mw) -> np.ndarray:
    """``(n, 2)`` nodal loads, MW and Mvar: published buses rescaled to the feeder's total."""
    pool = published_loads()
    load = np.zeros((n_buses, 2))
    load[1:] = pool[rng.integers(len(pool), size=n_buses - 1)]
    if not load[:, 0].any():  # a tiny feeder may draw only unloaded buses
        load[-1] = pool[np.argmax(pool[:, 0])]
    if load_mw is not None:
        return load * (load_mw / load[:, 0].sum())
    rating_ka = _ratings_ka(draw.kind, vn_kv)[_sizes(draw.kind).index(draw.head_mm2)]
    total_mva = draw.head_loading * math.sqrt(3) * vn_kv * rating_ka
    return load * (total_mva / abs(complex(*load.sum(axis=0))))


def _sizes(kind: str) -> tuple[int, ...]:
    return CABLES if kind == "cs" else OVERHEAD


def _carrying(kind: str, vn_kv: float, load: np.ndarray, load_mw: float) -> int:
    """The smallest conductor of ``kind`` carrying ``load`` at :data:`MAX_HEAD_LOADING`."""
    needed_ka = abs(complex(*load.sum(axis=0))) / (math.sqrt(3) * vn_kv) / MAX_HEAD_LOADING
    ratings = _ratings_ka(kind, vn_kv)
    if needed_ka > ratings[-1]:
        raise InputError(
            f"synthetic: load_mw {load_mw} needs {needed_ka:.3f} kA at the head, more than the "
            f"largest {'cable' if kind == 'cs' else 'overhead line'} carries "
            f"({ratings[-1]:.3f} kA at {vn_kv} kV, at {MAX_HEAD_LOADING:.0%} loading)")
    return _sizes(kind)[int(np.searchsorted(ratings, needed_ka))]


def _conductors(parent, level, load, kind: str, head_mm2: int, vn_kv: float) -> np.ndarray:
    """``(n - 1,)`` cross-section of each branch, mm^2 (module docstring, step 3)."""
    subtree = load.copy()
    for j in range(len(parent) - 1, 0, -1):  # children come after parents
        subtree[parent[j]] += subtree[j]
    current_ka = (LATERAL_MARGIN * np.hypot(subtree[1:, 0], subtree[1:, 1])
                  / (math.sqrt(3) * 0.9 * vn_kv))
    ratings = _ratings_ka(kind, vn_kv)
    sizes = np.asarray(_sizes(kind))
    index = np.minimum(np.searchsorted(ratings, current_ka), len(sizes) - 1)
    index = np.minimum(index, list(sizes).index(head_mm2))
    return np.where(level[1:] == 0, head_mm2, sizes[index])


def _lengths(level: np.ndarray, draw: FeederDraw) -> np.ndarray:
    """``(n - 1,)`` section lengths, km (module docstring, step 4)."""
    rng = np.random.default_rng([draw.length_weights_seed, level.shape[0]])
    weight = np.clip(rng.lognormal(0.0, LENGTH_LOG_STD, level.shape[0] - 1), 0.1, 10.0)
    trunk = level[1:] == 0
    length = np.empty_like(weight)
    length[trunk] = draw.longest_path_km * weight[trunk] / weight[trunk].sum()
    if (~trunk).any():
        rest = draw.circuit_km - draw.longest_path_km
        length[~trunk] = rest * weight[~trunk] / weight[~trunk].sum()
    return np.maximum(length, MIN_SECTION_KM)


def _scale_lengths(net, v_min_pu: float | None, v_root_pu: float) -> None:
    """Scale every line's length by one factor so that the lowest voltage at nominal load is
    ``v_min_pu`` (or, when ``None``, at least ``v_root_pu - MAX_DROP_PU``)."""
    feeder = from_pandapower(net)

    def lowest(factor: float) -> float:
        scaled = dataclasses.replace(feeder, r_pu=factor * feeder.r_pu,
                                     x_pu=factor * feeder.x_pu, b_pu=factor * feeder.b_pu,
                                     g_pu=factor * feeder.g_pu)
        flow = power_flow(scaled, feeder.p_load_mw, feeder.q_load_mvar, max_iter=5000,
                          on_failure="flag")
        return float(flow.v_pu.min()) if flow.all_converged else 0.0

    target = v_min_pu
    if target is None:
        if lowest(1.0) >= v_root_pu - MAX_DROP_PU:
            return
        target = v_root_pu - MAX_DROP_PU
    high = 1.0
    while lowest(high) > target:
        high *= 2
    factor = brentq(lambda k: lowest(k) - target, 0.0, high, xtol=high * 1e-12,
                    rtol=4 * np.finfo(float).eps)
    if abs(lowest(factor) - target) > V_MIN_TOLERANCE_PU:  # the bracket ended at a collapse
        raise InputError(f"synthetic: {net.name}: no length puts the lowest voltage at "
                         f"{target} pu; the feeder's voltage collapses first (at "
                         f"{lowest(factor * (1 - 1e-9)):.4f} pu)")
    net.line["length_km"] *= factor


def _net(parent, level, sizes, length_km, load, electrical, name):
    """The pandapower net: buses with their level, the grid, lines of standard types, loads."""
    kind, vn_kv, v_root_pu = electrical
    n = parent.shape[0]
    net = pp.create_empty_network(name=name, f_hz=50.0, sn_mva=1.0)
    pp.create_buses(net, n, vn_kv=vn_kv, name=[f"b{k}" for k in range(n)],
                    zone=[LEVELS[k] for k in level])
    pp.create_ext_grid(net, 0, vm_pu=v_root_pu)
    types = net.std_types["line"]
    columns = ("r_ohm_per_km", "x_ohm_per_km", "c_nf_per_km", "max_i_ka")
    table = {s: types[type_name(kind, int(s), vn_kv)] for s in np.unique(sizes)}
    values = {c: np.array([table[s][c] for s in sizes]) for c in columns}
    pp.create_lines_from_parameters(
        net, parent[1:], np.arange(1, n), length_km=length_km, **values,
        std_type=[type_name(kind, int(s), vn_kv) for s in sizes])
    loaded = np.flatnonzero((load != 0).any(axis=1))
    pp.create_loads(net, loaded, p_mw=load[loaded, 0], q_mvar=load[loaded, 1])
    return net
