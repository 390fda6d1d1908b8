"""networks: radial distribution feeders from pandapower, in per unit, with their power flows."""

from networks.feeder import Feeder

__all__ = ["Feeder"]
