"""Independent reference solvers: the ensemble problem as a convex program (CasADi + Ipopt)."""

from hybrid.reference.convex import REFERENCE_SETTINGS, build_convex_program, solve_convex

__all__ = ["REFERENCE_SETTINGS", "build_convex_program", "solve_convex"]
