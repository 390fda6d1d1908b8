"""Operation of a schedule: finite fleets, forecast errors, simulation and risk limits.

``fleet`` (integer devices following the broadcast, ``step_fleet``; forecast errors are
:mod:`hybrid.forecast`), ``schedule`` (what a simulation needs, from a result or a results folder),
``simulate`` (``simulate_schedule``: Monte Carlo of a schedule), ``risk`` (risk-limited voltage
margins, iterated with the solve). docs/operation.md describes the methods.

The receding horizon that re-solves the day step by step is :mod:`hybrid.receding`.
"""
