"""``networks.synthetic(n_buses, seed=...)``: a radial feeder of any size for scale studies.

The generated feeder is a pandapower net (save it with ``pandapower.to_json`` and name the file
in a case), built in three steps, all drawn from one ``numpy.random.default_rng(seed)`` in a
fixed order, so that a seed gives the same net on every machine:

1. **Topology: a trunk with laterals and sub-laterals**, as MV feeders are drawn. The trunk is
   a path of ``round(3 sqrt(n))`` branches from the substation (ieee33's trunk has 17 of 32
   branches, ieee69's 26 of 68: about ``3 sqrt(n)``). Then, until ``n`` buses exist, a new
   branch line starts at an existing bus: on the trunk with weight 1, on a lateral with weight
   1/2, on a sub-lateral with weight 1/4 (per bus; nothing branches off level 3), and its
   length is a uniform 10-60 % of the line it leaves (the published laterals are 0.2-0.5 of
   their trunk). Levels are recorded in ``net.bus["zone"]``: ``"trunk"``, ``"lateral"``,
   ``"sub-lateral"``, ``"sub-sub-lateral"``. Depth grows as ``sqrt(n)``: about 600 buses deep at
   20,000 buses.
2. **Impedances and loads drawn from published feeders**: every branch takes the series
   impedance of a branch drawn at random from MATPOWER's radial cases ``case33bw``, ``case69``
   (Baran & Wu 1989), ``case85`` (Das et al. 1995), ``case118zh`` (Zhang et al. 2007),
   ``case136ma`` (Mantovani et al. 2000) and ``case141`` (Khodr et al. 2008), in ohm per kV**2
   of its own voltage, so the same per-unit impedance at ``vn_kv`` (leaving out the few
   near-zero connections shorter than a hundredth of the median); every bus but the root takes
   the load (MW, Mvar) of a bus drawn from the same cases, zeros included (a quarter of their
   buses carry no load). ``load_mw`` rescales all loads to a total.
3. **Scaled to a stated lowest voltage**: one factor on every impedance (as if all segments
   were shorter or longer) is chosen by Brent's method on the branch-flow sweep so that the
   lowest voltage at nominal load is ``v_min_pu`` to within :data:`V_MIN_TOLERANCE_PU`.

Each branch is a 1 km line whose ``r_ohm_per_km``, ``x_ohm_per_km`` are the segment's ohms
(the MATPOWER convention), with no shunt capacitance and no rating; each loaded bus has one
constant-power load. The external grid sits at bus 0 with ``v_root_pu``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pandapower as pp
from scipy.optimize import brentq

from networks.convert import per_unit_base_mva
from networks.errors import InputError
from networks.feeder import Feeder
from networks.matpower import case_ppc
from networks.sweep import power_flow
from networks.tree import Tree

SOURCES = ("case33bw", "case69", "case85", "case118zh", "case136ma", "case141")
"""MATPOWER radial cases the impedances and loads are drawn from."""
V_MIN_TOLERANCE_PU = 1e-7
"""Largest difference between the generated feeder's lowest voltage at nominal load and
``v_min_pu`` (the sweep's and pandapower's power flows agree to 1e-10 on these feeders)."""
LEVELS = ("trunk", "lateral", "sub-lateral", "sub-sub-lateral")
_BRANCH_WEIGHT = (1.0, 0.5, 0.25, 0.0)


@functools.cache
def published_samples() -> tuple[np.ndarray, np.ndarray]:
    """The pooled published data: ``(m, 2)`` in-service branch ``r, x`` in ohm per kV**2 and
    ``(k, 2)`` non-root bus loads ``p, q`` in MW, Mvar, from :data:`SOURCES`."""

    segments, loads = [], []
    for case in SOURCES:
        ppc = case_ppc(case)
        branch, bus = ppc["branch"], ppc["bus"]
        segments.append(branch[branch[:, 10] > 0, 2:4] / ppc["baseMVA"])
        loads.append(bus[bus[:, 1] != 3, 2:4])
    segments = np.concatenate(segments)
    size = np.hypot(segments[:, 0], segments[:, 1])
    return segments[size >= 0.01 * np.median(size)], np.concatenate(loads)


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


def synthetic(
    n_buses: int,
    seed: int = 0,
    *,
    v_min_pu: float = 0.95,
    v_root_pu: float = 1.0,
    vn_kv: float = 12.66,
    load_mw: float | None = None,
    name: str | None = None,
):
    """A seeded radial feeder of ``n_buses`` buses as a pandapower net (module docstring).

    Parameters
    ----------
    n_buses:
        Number of buses, the substation included (at least 2; 20,000 takes about a second).
    seed:
        Seed of the random generator: the same seed gives the same net.
    v_min_pu:
        Lowest bus voltage at nominal load, pu (below ``v_root_pu``).
    v_root_pu:
        Voltage set-point of the external grid, pu.
    vn_kv:
        Nominal voltage of every bus, kV.
    load_mw:
        Total nominal active load, MW; default the sum of the drawn loads (about 0.1 MW per
        bus, as in the published feeders). Reactive loads scale with it.
    name:
        ``net.name``; default ``"synthetic-<n_buses>-<seed>"``.

    Raises
    ------
    InputError
        Fewer than 2 buses, ``v_min_pu`` not in ``(0.5 v_root_pu, v_root_pu)``, a non-positive
        ``vn_kv`` or ``load_mw``.
    """
    n_buses = int(n_buses)
    if n_buses < 2:
        raise InputError(f"synthetic: n_buses must be at least 2, got {n_buses}")
    if not (0.5 * v_root_pu < v_min_pu < v_root_pu):
        raise InputError(f"synthetic: v_min_pu must lie between 0.5 v_root_pu and v_root_pu "
                         f"({v_root_pu}), got {v_min_pu}")
    if not vn_kv > 0 or (load_mw is not None and not load_mw > 0):
        raise InputError(f"synthetic: vn_kv and load_mw must be positive, got {vn_kv}, "
                         f"{load_mw}")
    rng = np.random.default_rng(seed)
    parent, level = _topology(n_buses, rng)
    segments, loads = published_samples()
    z_ohm = segments[rng.integers(len(segments), size=n_buses - 1)] * vn_kv**2
    load = np.zeros((n_buses, 2))
    load[1:] = loads[rng.integers(len(loads), size=n_buses - 1)]
    if not load[:, 0].any():  # a tiny feeder may draw only unloaded buses
        load[-1] = loads[np.argmax(loads[:, 0])]
    if load_mw is not None:
        load *= load_mw / load[:, 0].sum()
    scale = _impedance_scale(parent, z_ohm, load, vn_kv, v_root_pu, v_min_pu)
    return _net(parent, level, scale * z_ohm, load, vn_kv, v_root_pu,
                name or f"synthetic-{n_buses}-{seed}")


def _impedance_scale(parent, z_ohm, load, vn_kv, v_root_pu, v_min_pu) -> float:
    """The factor on every impedance that puts the lowest voltage at nominal load at
    ``v_min_pu`` (Brent's method on the sweep; a collapsed step counts as 0 pu)."""


    n = parent.shape[0]
    base = per_unit_base_mva(load[:, 0], load[:, 1])
    z_pu = z_ohm / (vn_kv**2 / base)
    p_mw, q_mvar = load[:, 0], load[:, 1]

    def lowest(factor: float) -> float:
        feeder = Feeder(
            name="synthetic", base_mva=base, buses=np.arange(n),
            bus_names=tuple(str(k) for k in range(n)), vn_kv=np.full(n, vn_kv),
            v_root_pu=v_root_pu, parent=parent, r_pu=factor * z_pu[:, 0],
            x_pu=factor * z_pu[:, 1], tap=np.ones(n - 1), i_max_pu=np.full(n - 1, np.inf),
            g_pu=np.zeros(n), b_pu=np.zeros(n), p_load_mw=p_mw, q_load_mvar=q_mvar,
            branch_elements=tuple(("line", e) for e in range(n - 1)))
        flow = power_flow(feeder, p_mw, q_mvar, on_failure="flag")
        return float(flow.v_pu.min()) if flow.all_converged else 0.0

    # LinDistFlow guess: v_j = v_0 - 2 sum over the path of (r P + x Q), P, Q subtree loads
    tree = Tree.from_parent(parent)
    flows = tree.subtree_sum(load)[1:]
    drop = np.zeros(n)
    drop[1:] = 2 * (z_pu * flows).sum(axis=1) / base
    high = (v_root_pu**2 - v_min_pu**2) / tree.path_sum(drop).max()
    while lowest(high) > v_min_pu:
        high *= 2
    return brentq(lambda k: lowest(k) - v_min_pu, 0.0, high, xtol=high * 1e-12,
                  rtol=4 * np.finfo(float).eps)


def _net(parent, level, z_ohm, load, vn_kv, v_root_pu, name):

    n = parent.shape[0]
    net = pp.create_empty_network(name=name, f_hz=50.0, sn_mva=1.0)
    pp.create_buses(net, n, vn_kv=vn_kv, name=[f"b{k}" for k in range(n)],
                    zone=[LEVELS[k] for k in level])
    pp.create_ext_grid(net, 0, vm_pu=v_root_pu)
    pp.create_lines_from_parameters(
        net, parent[1:], np.arange(1, n), length_km=1.0, r_ohm_per_km=z_ohm[:, 0],
        x_ohm_per_km=z_ohm[:, 1], c_nf_per_km=0.0, max_i_ka=np.nan)
    loaded = np.flatnonzero((load != 0).any(axis=1))
    pp.create_loads(net, loaded, p_mw=load[loaded, 0], q_mvar=load[loaded, 1])
    return net
