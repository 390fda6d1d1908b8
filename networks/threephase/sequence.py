"""Symmetrical components: the voltage unbalance factor of three-phase buses.

``A`` maps sequence to phase quantities, ``V_abc = A V_012`` with ``a = exp(j 2 pi / 3)``; the
voltage unbalance factor of a bus is ``VUF = |V_2| / |V_1|`` (negative over positive sequence,
IEC 61000-2-12's definition), from the complex line-to-neutral phase voltages.
"""

from __future__ import annotations

import numpy as np

_A = np.exp(2j * np.pi / 3)
A_MATRIX = np.array([[1, 1, 1], [1, _A**2, _A], [1, _A, _A**2]])
"""``V_abc = A_MATRIX @ V_012``."""
A_INVERSE = np.linalg.inv(A_MATRIX)


def phase_to_sequence(z_abc: np.ndarray) -> np.ndarray:
    """``(3, 3)`` phase-frame matrix -> sequence frame ``A^-1 Z A`` (diagonal when the
    element is symmetrical: ``(Z0, Z1, Z2)``)."""
    return A_INVERSE @ z_abc @ A_MATRIX


def sequence_to_phase(z0: complex, z1: complex, z2: complex | None = None) -> np.ndarray:
    """``(3, 3)`` phase-frame matrix of a symmetrical element with sequence values
    ``z0, z1, z2`` (``z2 = z1`` by default): self ``(z0 + 2 z1)/3``, mutual ``(z0 - z1)/3``."""
    z2 = z1 if z2 is None else z2
    return A_MATRIX @ np.diag([z0, z1, z2]) @ A_INVERSE


def voltage_unbalance(feeder, v: np.ndarray) -> dict:
    """Voltage unbalance factor of every bus with all three phases.

    Parameters
    ----------
    feeder:
        A :class:`~networks.threephase.feeder.ThreePhaseFeeder`.
    v:
        ``(T, K)`` complex node voltages (a power-flow result's ``v``).

    Returns
    -------
    dict
        ``buses`` (names), ``vuf`` ``(T, B)`` negative over positive sequence magnitude,
        ``max_vuf`` ``(T,)`` and ``worst_bus`` (the bus of the largest factor over all steps).
    """
    v = np.atleast_2d(v)
    names, columns = [], []
    for bus in feeder.buses:
        try:
            columns.append([feeder.node(bus, p) for p in (1, 2, 3)])
        except KeyError:
            continue
        names.append(bus)
    if not names:
        return {"buses": (), "vuf": np.zeros((v.shape[0], 0)), "max_vuf": np.zeros(v.shape[0]),
                "worst_bus": None}
    idx = np.asarray(columns)
    v_abc = v[:, idx]  # (T, B, 3)
    v012 = np.einsum("ij,tbj->tbi", A_INVERSE, v_abc)
    vuf = np.abs(v012[..., 2]) / np.abs(v012[..., 1])
    worst = names[int(np.unravel_index(np.argmax(vuf), vuf.shape)[1])]
    return {"buses": tuple(names), "vuf": vuf, "max_vuf": vuf.max(axis=1), "worst_bus": worst}
