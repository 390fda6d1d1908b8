"""Operation of a schedule: finite fleets, forecast errors, simulation and risk limits.

``forecast`` (the forecast-error model), ``fleet`` (integer devices following the broadcast,
``step_fleet``), ``schedule`` (what a simulation needs, from a result or a results folder),
``simulate`` (``simulate_schedule``: Monte Carlo of a schedule), ``risk`` (risk-limited voltage
margins, iterated with the solve). docs/operation.md describes the methods.

The receding horizon: ``horizon`` (the remaining horizon of a problem, multipliers shifted onto
it), ``plan`` (one solve as broadcast matrices and planned draws), ``receding`` (``operate``:
the day step by step, closed against open loop), ``outcome``, ``tables`` and ``export`` (what
happened, the operation folder).
"""
