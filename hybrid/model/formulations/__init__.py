"""Network formulations: the feeder as a component of the model, one module per formulation.

Each module of :data:`MODULES` defines a :class:`~hybrid.model.formulations.base.NetworkFormulation`
subclass registered by name (:func:`~hybrid.model.formulations.base.register`); importing this
package imports them all. Adding a formulation is one module here and its name in
:data:`MODULES`; the options, case files and solvers read the registry
(:func:`formulation_names`, :func:`formulation_class`).
"""

from importlib import import_module

from hybrid.model.formulations.base import (
    NetworkFormulation,
    formulation_class,
    formulation_names,
    network,
    register,
    relaxation_of,
    three_phase_form,
)

MODULES = ("exact", "soc", "lindistflow", "ivr", "lindist3flow")
"""The modules of this package that register a formulation, in registration order."""

for _module in MODULES:
    import_module(f"{__name__}.{_module}")

__all__ = ["MODULES", "NetworkFormulation", "formulation_class", "formulation_names", "network",
           "register", "relaxation_of", "three_phase_form"]
