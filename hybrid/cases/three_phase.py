"""A case's ``[feeder] source`` naming a three-phase feeder (an OpenDSS ``.dss`` file or a
three-phase library name): the optimiser takes balanced feeders only for now."""

from __future__ import annotations

from networks.threephase.library import balanced_equivalent, is_three_phase_source


def balanced_source(case, source: str) -> str:
    """``source``, or the balanced library equivalent of a three-phase one.

    Raises
    ------
    CaseError
        (through ``case.error``) A three-phase source without a balanced equivalent:
        ``hybrid check`` shows its three-phase power flow, ``hybrid solve`` cannot run it.
    """

    if not is_three_phase_source(source):
        return source
    balanced = balanced_equivalent(source)
    if balanced is None:
        raise case.error("feeder.source", (
            f"{source!r} is a three-phase feeder (networks.from_opendss); the optimiser takes "
            "balanced feeders only for now, and this one has no balanced equivalent: "
            "`hybrid check` shows its three-phase power flow, `hybrid solve` cannot run it"))
    return balanced
