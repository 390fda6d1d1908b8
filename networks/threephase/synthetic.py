"""Synthetic three-phase feeders of any size: ``synthetic_3ph(n_buses, seed=...)``.

A random radial 12.47 kV feeder (7.2 kV line to neutral), drawn from one
``numpy.random.default_rng(seed)``:

- **Topology**: a three-phase trunk of about ``3 sqrt(n)`` buses; every further bus hangs off a
  random earlier bus (trunk buses weighted 1, others 1/2). A branch leaving a three-phase bus
  stays three-phase with probability 0.6, else it starts a lateral of one phase (a, b or c at
  random) or two phases; a lateral's buses keep its phases (a single-phase bus never feeds a
  three-phase one).
- **Lines**: the IEEE 13-node feeder's phase impedance matrix ``mtx601`` (ohm per mile; its
  rows and columns of the lateral's phases for one- and two-phase laterals), lengths uniform
  0.05-0.3 mile times ``min(1, sqrt(100 / n))`` (a larger feeder has shorter segments, so
  that its trunk stays about 5 miles long), charging from a typical capacitance matrix.
- **Loads**: wye, constant power, on each phase of 70 % of the buses, 5-60 kW at power factor
  0.9-0.98; the total then rescaled to ``load_mw`` (default: 3 MW for 100 buses and more,
  as drawn below).

:func:`synthetic_3ph` builds the :class:`~networks.threephase.feeder.ThreePhaseFeeder`
directly; :func:`synthetic_dss` writes the same feeder as an OpenDSS file (for the tests that
compare the power flow with OpenDSS on random feeders).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from networks.errors import InputError
from networks.threephase.feeder import Element, PhaseLoads, ThreePhaseFeeder
from networks.threephase.primitives import line_yprim
from networks.threephase.validate import check_topology

KV_LL = 12.47
MTX601_R = np.array([[0.3465, 0.1560, 0.1580], [0.1560, 0.3375, 0.1535],
                     [0.1580, 0.1535, 0.3414]])
MTX601_X = np.array([[1.0179, 0.5017, 0.4236], [0.5017, 1.0478, 0.3849],
                     [0.4236, 0.3849, 1.0348]])
MTX601_C_NF = np.array([[15.0, -4.5, -2.0], [-4.5, 14.0, -3.0], [-2.0, -3.0, 14.5]])
"""Series impedance (ohm per mile) and capacitance (nF per mile) of the phase conductors."""


@dataclass(frozen=True)
class _Draw:
    parent: np.ndarray
    phases: list[tuple[int, ...]]
    length_mi: np.ndarray
    p_kw: np.ndarray
    q_kvar: np.ndarray


def _draw(n_buses: int, seed: int, load_mw: float | None) -> _Draw:
    if n_buses < 2:
        raise InputError(f"n_buses must be at least 2, got {n_buses}")
    rng = np.random.default_rng(seed)
    trunk = min(n_buses, max(2, round(3 * math.sqrt(n_buses))))
    parent = np.full(n_buses, -1)
    phases: list[tuple[int, ...]] = [(1, 2, 3)] * n_buses
    for j in range(1, trunk):
        parent[j] = j - 1
    for j in range(trunk, n_buses):
        others = j - trunk  # trunk buses weigh 1, the others 1/2
        if rng.random() < trunk / (trunk + 0.5 * others):
            i = int(rng.integers(0, trunk))
        else:
            i = int(rng.integers(trunk, j))
        parent[j] = i
        up = phases[i]
        if len(up) == 3 and rng.random() >= 0.6:
            phases[j] = (int(rng.integers(1, 4)),) if rng.random() < 0.7 else \
                tuple(sorted(rng.choice([1, 2, 3], size=2, replace=False).tolist()))
        else:
            phases[j] = up
    # segments shorten as the feeder grows, so that its electrical size stays that of a
    # 100-bus feeder: the trunk's length grows as sqrt(n), each segment shrinks as 1/sqrt(n)
    length = rng.uniform(0.05, 0.3, n_buses) * min(1.0, math.sqrt(100.0 / n_buses))
    p = np.zeros((n_buses, 3))
    q = np.zeros((n_buses, 3))
    for j in range(1, n_buses):
        if rng.random() < 0.7:
            for ph in phases[j]:
                p[j, ph - 1] = rng.uniform(5, 60)
                q[j, ph - 1] = p[j, ph - 1] * math.tan(math.acos(rng.uniform(0.9, 0.98)))
    if load_mw is None and n_buses >= 100:
        load_mw = 3.0
    if load_mw is not None and p.sum() > 0:
        q *= load_mw * 1e3 / p.sum()
        p *= load_mw * 1e3 / p.sum()
    return _Draw(parent, phases, length, p, q)


def synthetic_3ph(n_buses: int, seed: int = 0, load_mw: float | None = None,
                  check: bool = True) -> ThreePhaseFeeder:
    """A random radial three-phase feeder of ``n_buses`` buses (see the module docstring).

    ``load_mw`` rescales the total load (default 3 MW from 100 buses on, else as drawn);
    ``check=False`` skips the topology check (the generator makes trees by construction).
    """
    d = _draw(n_buses, seed, load_mw)
    bus_phases, lookup = [], {}
    for j in range(n_buses):
        for ph in d.phases[j]:
            lookup[(j, ph)] = len(bus_phases)
            bus_phases.append((f"b{j}", ph))
    v_ln_kv = KV_LL / math.sqrt(3.0)
    elements = []
    omega = 2 * math.pi * 60.0
    for j in range(1, n_buses):
        ph = np.asarray(d.phases[j])
        idx = np.ix_(ph - 1, ph - 1)
        z = (MTX601_R[idx] + 1j * MTX601_X[idx]) * d.length_mi[j]
        y = 1j * omega * MTX601_C_NF[idx] * 1e-9 * d.length_mi[j]
        i = int(d.parent[j])
        nodes = np.array([lookup[(i, int(k))] for k in ph] + [lookup[(j, int(k))] for k in ph])
        elements.append(Element(f"Line.l{j}", "line", (f"b{i}", f"b{j}"), nodes,
                                np.r_[ph, ph], line_yprim(z, y), z_ohm=z, y_shunt_s=y))
    names, node_a, p_mw, q_mvar = [], [], [], []
    for j in range(1, n_buses):
        for ph in d.phases[j]:
            if d.p_kw[j, ph - 1] > 0:
                names.append(f"Load.s{j}")
                node_a.append(lookup[(j, ph)])
                p_mw.append(d.p_kw[j, ph - 1] / 1e3)
                q_mvar.append(d.q_kvar[j, ph - 1] / 1e3)
    m = len(names)
    loads = PhaseLoads(
        names=tuple(names), node_a=np.asarray(node_a, dtype=int), node_b=np.full(m, -1),
        p_mw=np.asarray(p_mw), q_mvar=np.asarray(q_mvar), v_base_kv=np.full(m, v_ln_kv),
        coef_p=np.tile([0.0, 0.0, 1.0], (m, 1)), exp_p=np.tile([2.0, 1.0, 0.0], (m, 1)),
        coef_q=np.tile([0.0, 0.0, 1.0], (m, 1)), exp_q=np.tile([2.0, 1.0, 0.0], (m, 1)),
        v_min_pu=np.zeros(m), v_max_pu=np.full(m, np.inf), z_outside=np.zeros(m, dtype=bool),
        shape=(None,) * m)
    # a stiff source: 1000 MVA short-circuit power, X/R 4, equal sequence impedances
    z_s = KV_LL**2 / 1000.0 * complex(1, 4) / math.hypot(1, 4)
    e = v_ln_kv * 1e3 * np.exp(-2j * math.pi / 3 * np.arange(3))
    total = float(np.hypot(loads.p_mw.sum(), loads.q_mvar.sum()))
    feeder = ThreePhaseFeeder(
        name=f"synthetic-3ph-{n_buses}-{seed}", bus_phases=tuple(bus_phases),
        v_base_kv=np.full(len(bus_phases), v_ln_kv), source_bus="b0",
        source_nodes=np.array([lookup[(0, k)] for k in (1, 2, 3)]), e_source_v=e,
        y_source_s=np.eye(3) / z_s, elements=tuple(elements), loads=loads,
        base_mva=10.0 ** round(math.log10(total)) if total > 0 else 1.0,
        notes=("synthetic: IEEE mtx601 phase impedances, wye constant-power loads",))
    if check:
        check_topology(feeder, feeder.name)
    return feeder


def synthetic_dss(n_buses: int, seed: int = 0, load_mw: float | None = None) -> str:
    """The OpenDSS text of :func:`synthetic_3ph`'s feeder (same draw, same data)."""
    d = _draw(n_buses, seed, load_mw)
    z_s = KV_LL**2 / 1000.0 * complex(1, 4) / math.hypot(1, 4)
    lines = [
        "clear",
        f"new circuit.synthetic basekv={KV_LL} bus1=b0 pu=1.0 angle=0 "
        f"r1={z_s.real!r} x1={z_s.imag!r} r0={z_s.real!r} x0={z_s.imag!r}",
    ]
    for j in range(1, n_buses):
        ph = list(d.phases[j])
        idx = np.ix_(np.asarray(ph) - 1, np.asarray(ph) - 1)

        def tri(m):
            return " | ".join(" ".join(repr(float(m[r, c])) for c in range(r + 1))
                              for r in range(m.shape[0]))

        nodes = "." + ".".join(map(str, ph))
        lines.append(
            f"new line.l{j} phases={len(ph)} bus1=b{int(d.parent[j])}{nodes} bus2=b{j}{nodes} "
            f"length={float(d.length_mi[j])!r} units=mi rmatrix=({tri(MTX601_R[idx])}) "
            f"xmatrix=({tri(MTX601_X[idx])}) cmatrix=({tri(MTX601_C_NF[idx])})")
    for j in range(1, n_buses):
        for k in d.phases[j]:
            if d.p_kw[j, k - 1] > 0:
                lines.append(f"new load.s{j}_{k} bus1=b{j}.{k} phases=1 conn=wye model=1 "
                             f"kv={KV_LL / math.sqrt(3.0)!r} kw={float(d.p_kw[j, k - 1])!r} "
                             f"kvar={float(d.q_kvar[j, k - 1])!r} vminpu=0.0 vmaxpu=10")
    lines += [f"set voltagebases=[{KV_LL}]", "calcvoltagebases"]
    return "\n".join(lines) + "\n"
