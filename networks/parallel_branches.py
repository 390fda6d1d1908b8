"""Merging of parallel branches: lines or transformers between the same two buses.

A radial model has one branch per non-root bus; real nets often carry two transformers in
parallel between the same buses (SimBench's ``1-MVLV-rural-all-0-sw``: trafos 90 and 91, whose
buses are joined by closed bus-bus switches) or doubled lines. Such a group is one two-port, and
the merge is exact: with each member in the conversion's form (ideal ratio ``t`` on the from
side, series ``z`` referred to the to side, bus shunts ``y_from``, ``y_to``, all per unit), its
nodal admittance is

    Y11 = 1 / (t**2 z) + y_from,   Y12 = Y21 = -1 / (t z),   Y22 = 1 / z + y_to

and the group's is the sum over its members (each referred to the group's orientation first).
The merged branch has ratio ``t*`` (the members' common ratio, or their admittance-weighted
mean when they differ), ``z = -1 / (t* Y12)``, ``y_from = Y11 + Y12 / t*`` and
``y_to = Y22 + t* Y12``: the same two-port, so the same power flow. Ratings add. The merged
branch keeps the first member's element (``kind``, ``index``) and lists all members in its
label. pandapower's own ``parallel`` column is already folded into each member by the
conversion (``z / parallel``, shunts and ratings times ``parallel``).
"""

from __future__ import annotations

import numpy as np
import pandas as pd


def merge_parallel(branches: pd.DataFrame, kept: dict) -> pd.DataFrame:
    """Merge the rows of ``branches`` that join the same two (fused) buses into one each.

    Parameters
    ----------
    branches:
        The conversion's branch table (:func:`networks.convert._line_branches` and
        ``_trafo_branches`` rows): ``from_bus``, ``to_bus``, ``tap``, ``r_pu``, ``x_pu``,
        ``y_from``, ``y_to``, ``i_max_from_ka``, ``i_max_to_ka``, ``kind``, ``index``,
        ``label``; only rows whose both ends are live.
    kept:
        pandapower bus -> the bus it is fused into (closed bus-bus switches).

    Returns
    -------
    DataFrame
        The same columns, one row per pair of buses, in the order of each group's first row.
    """
    if len(branches) < 2:
        return branches
    a = branches["from_bus"].map(kept).to_numpy(dtype=np.int64)
    b = branches["to_bus"].map(kept).to_numpy(dtype=np.int64)
    key = list(zip(np.minimum(a, b), np.maximum(a, b), strict=True))
    groups: dict[tuple[int, int], list[int]] = {}
    for row, k in enumerate(key):
        if k[0] != k[1]:
            groups.setdefault(k, []).append(row)
    if all(len(rows) == 1 for rows in groups.values()):
        return branches
    out = branches.reset_index(drop=True).copy()
    drop: list[int] = []
    for rows in groups.values():
        if len(rows) == 1:
            continue
        first = rows[0]
        y11 = y12 = y22 = 0j
        taps, weights = [], []
        i_from = i_to = 0.0
        for row in rows:
            t = float(out.at[row, "tap"])
            z = complex(out.at[row, "r_pu"], out.at[row, "x_pu"])
            yf, yt = complex(out.at[row, "y_from"]), complex(out.at[row, "y_to"])
            m11, m12, m22 = 1 / (t**2 * z) + yf, -1 / (t * z), 1 / z + yt
            if a[row] == a[first]:
                y11, y12, y22 = y11 + m11, y12 + m12, y22 + m22
                taps.append(t)
                i_from += float(out.at[row, "i_max_from_ka"])
                i_to += float(out.at[row, "i_max_to_ka"])
            else:  # the member runs the other way: swap its ports
                y11, y12, y22 = y11 + m22, y12 + m12, y22 + m11
                taps.append(1 / t)
                i_from += float(out.at[row, "i_max_to_ka"])
                i_to += float(out.at[row, "i_max_from_ka"])
            weights.append(abs(1 / z))
        taps_arr = np.asarray(taps)
        t_star = (float(taps_arr[0]) if np.allclose(taps_arr, taps_arr[0], rtol=0, atol=1e-15)
                  else float(np.average(taps_arr, weights=weights)))
        z_star = -1 / (t_star * y12)
        out.at[first, "tap"] = t_star
        out.at[first, "r_pu"] = z_star.real
        out.at[first, "x_pu"] = z_star.imag
        out.at[first, "y_from"] = y11 + y12 / t_star
        out.at[first, "y_to"] = y22 + t_star * y12
        out.at[first, "i_max_from_ka"] = i_from
        out.at[first, "i_max_to_ka"] = i_to
        out.at[first, "label"] = (" + ".join(str(out.at[row, "label"]) for row in rows)
                                  + " (parallel, merged)")
        drop.extend(rows[1:])
    return out.drop(index=drop).reset_index(drop=True)
