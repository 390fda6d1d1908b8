"""Primitive admittance matrices of three-phase elements, in siemens, built from element data.

Each function returns the element's ``YPrim``: the complex matrix that maps the voltages of its
conductors (volts, terminal 1's conductors first, then terminal 2's) to the currents flowing
into the element at those conductors (amperes), in the conductor order OpenDSS uses. These are
the formulas the three-phase power flow is assembled from; the tests check each against
OpenDSS's own ``YPrim`` of the same element (to rounding).

- **Line** (``n`` phases, Kron-reduced series impedance ``z_ohm`` ``(n, n)`` and shunt
  admittance ``y_shunt_s`` ``(n, n)`` of the whole length): the pi model,
  ``[[Z^-1 + Y/2, -Z^-1], [-Z^-1, Z^-1 + Y/2]]``.
- **Two-winding transformer** (``n`` = 1 or 3 phases, each winding wye or delta): one
  single-phase two-winding unit per phase with leakage impedance
  ``(%r1 + %r2)/100 + j %X12/100`` on the per-phase rating ``kVA / n`` and turns
  ``V_w tap_w`` (``V_w``: the winding's rated coil voltage, ``kV/sqrt(3)`` for a wye winding of a
  three-phase unit, ``kV`` otherwise), the magnetising branch (``%noloadloss``, ``%imag``) on
  winding 1; the coils are connected by an incidence matrix: a wye coil ``k`` between phase
  conductor ``k`` and the winding's neutral conductor, a delta coil ``k`` between conductors
  ``k`` and ``k - 1`` (OpenDSS's delta, the lv side lagging by 30 degrees in delta-wye). The
  small "anti-float" shunt OpenDSS adds to every conductor (``ppm_antifloat`` parts per million
  of the per-phase rating) is added the same way, so that the matrices agree to rounding.
- **Shunt capacitor** (``n`` phases, total ``kvar`` at rated ``kV``): one susceptance per phase
  between the phase conductor and the second terminal's conductor (ground unless given).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def line_yprim(z_ohm: np.ndarray, y_shunt_s: np.ndarray) -> np.ndarray:
    """``(2n, 2n)`` pi-model primitive of a line with series ``z_ohm`` and shunt ``y_shunt_s``
    (both ``(n, n)``, ohm and siemens for the whole length)."""
    z = np.atleast_2d(np.asarray(z_ohm, dtype=complex))
    y = np.atleast_2d(np.asarray(y_shunt_s, dtype=complex))
    ys = np.linalg.inv(z)
    return np.block([[ys + y / 2, -ys], [-ys, ys + y / 2]])


def coil_voltage_v(conn: str, kv: float, n_phases: int) -> float:
    """Rated coil voltage of a transformer winding, V: ``kV/sqrt(3)`` for a wye winding of a
    multi-phase unit, the winding's ``kV`` otherwise (delta, or single-phase)."""
    if conn == "wye" and n_phases > 1:
        return kv * 1e3 / math.sqrt(3.0)
    return kv * 1e3


@dataclass(frozen=True)
class Winding:
    """One winding of a two-winding transformer: connection (``"wye"`` or ``"delta"``), rated
    voltage (line-to-line for a multi-phase unit), per-unit tap and ``%r``."""

    conn: str
    kv: float
    tap: float = 1.0
    r_pct: float = 0.0


@dataclass(frozen=True)
class CoreLosses:
    """A transformer's magnetising branch (``%imag``, ``%noloadloss`` on winding 1) and
    OpenDSS's anti-float shunt (``ppm_antifloat``)."""

    imag_pct: float = 0.0
    noloadloss_pct: float = 0.0
    ppm_antifloat: float = 0.0


def transformer_yprim(n_phases: int, windings: tuple[Winding, Winding], kva: float,
                      x12_pct: float, core: CoreLosses = CoreLosses()) -> np.ndarray:
    """``(2(n+1), 2(n+1))`` primitive of a two-winding transformer (see the module docstring).

    Conductors per winding: its ``n`` phase conductors, then its neutral conductor (unused by a
    delta winding). ``kva`` is the winding-1 rating (the impedance base), ``x12_pct`` the
    leakage reactance between the windings.
    """
    n = int(n_phases)
    m = n + 1
    incidence = np.zeros((2 * n, 2 * m))
    turns = np.empty(2)
    for w, winding in enumerate(windings):
        turns[w] = coil_voltage_v(winding.conn, winding.kv, n) * winding.tap
        for k in range(n):
            row = 2 * k + w
            incidence[row, w * m + k] = 1.0
            if winding.conn == "wye":
                incidence[row, w * m + n] = -1.0
            else:
                incidence[row, w * m + (k - 1) % n] = -1.0
    s_phase_va = kva * 1e3 / n
    z_pu = (windings[0].r_pct + windings[1].r_pct) / 100 + 1j * x12_pct / 100
    n1, n2 = turns
    coil = (s_phase_va / z_pu) * np.array([[1 / n1**2, -1 / (n1 * n2)],
                                           [-1 / (n1 * n2), 1 / n2**2]])
    coil[0, 0] += (core.noloadloss_pct - 1j * core.imag_pct) / 100 * s_phase_va / n1**2
    y = incidence.T @ np.kron(np.eye(n), coil) @ incidence
    if core.ppm_antifloat:
        for w, winding in enumerate(windings):
            v_coil = coil_voltage_v(winding.conn, winding.kv, n)
            half = 0.5 * core.ppm_antifloat * 1e-6 * s_phase_va / v_coil ** 2
            for k in range(n):
                y[w * m + k, w * m + k] -= 1j * half * (2 if winding.conn == "delta" else 1)
            if winding.conn == "wye":
                y[w * m + n, w * m + n] -= 1j * half * (n + 1)
    return y


def capacitor_yprim(n_phases: int, kvar: float, kv: float, conn: str = "wye",
                    f_hz: float = 60.0) -> np.ndarray:
    """``(2n, 2n)`` primitive of a shunt capacitor bank (total ``kvar`` at rated ``kv``, which
    is line-to-line for a multi-phase bank), between its two terminals' conductors.

    A wye bank has one susceptance per phase; a delta bank of three phases one per phase pair
    (returned as an ``(n, n)`` matrix on terminal 1 padded with zero coupling to terminal 2).
    ``f_hz`` is unused (the susceptance is defined at the rated frequency) and kept for symmetry.
    """
    n = int(n_phases)
    if conn == "delta":
        b = kvar * 1e3 / n / (kv * 1e3) ** 2
        y = np.zeros((2 * n, 2 * n), dtype=complex)
        for k in range(n):
            a, c = k, (k + 1) % n
            y[a, a] += 1j * b
            y[c, c] += 1j * b
            y[a, c] -= 1j * b
            y[c, a] -= 1j * b
        return y
    v_coil = coil_voltage_v("wye", kv, n)
    b = kvar * 1e3 / n / v_coil**2
    block = 1j * b * np.eye(n)
    return np.block([[block, -block], [-block, block]])
