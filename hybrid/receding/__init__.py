"""The receding horizon: the day operated step by step on simulated finite fleets.

``horizon`` (the remaining horizon of a problem, multipliers shifted onto it), ``plan`` (one
solve as broadcast matrices and planned draws), ``loop`` (``operate``: each step re-solved from
the measured state, closed against open loop on paired draws), ``outcome`` (what a loop
realised), ``tables`` and ``export`` (the operation folder). docs/operation.md describes the
method.
"""
