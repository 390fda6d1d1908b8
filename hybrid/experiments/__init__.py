"""Reproducible experiments: each module computes its results, then writes them atomically.

* :mod:`hybrid.experiments.paper`: the paper's section 5 (8-state TCL chain, cost ``1 + rand`` on
  the on states, without and with a per-transition welfare penalty); ``hybrid paper``.
"""
