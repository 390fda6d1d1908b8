"""Solver backends and their plumbing: the seam (:mod:`hybrid.solver.backend`), the NLP
backend over Ipopt (:mod:`hybrid.solver.nlp`, :mod:`hybrid.solver.ipopt`), the decomposed
backend (:mod:`hybrid.solver.decomposed`). Importing this package imports no solver: import
the module you need."""
