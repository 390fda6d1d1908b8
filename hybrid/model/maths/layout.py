"""Named blocks of one long vector: the NLP's variables ``x`` and constraints ``g``.

Every block is a ``(rows, cols)`` matrix stored column-major (CasADi's order), so a block with
one column per time step keeps the steps together and a view is a single ``reshape``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np


@dataclass
class Layout:
    """Offsets and shapes of named blocks in a vector."""

    blocks: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    size: int = 0

    def add(self, name: str, rows: int, cols: int) -> slice:
        """Append a ``(rows, cols)`` block called ``name``; return its slice."""
        if name in self.blocks:
            raise KeyError(f"block {name!r} already in the layout")
        self.blocks[name] = (self.size, int(rows), int(cols))
        self.size += int(rows) * int(cols)
        return self.slice(name)

    def slice(self, name: str) -> slice:
        start, rows, cols = self.blocks[name]
        return slice(start, start + rows * cols)

    def shape(self, name: str) -> tuple[int, int]:
        _, rows, cols = self.blocks[name]
        return rows, cols

    def __contains__(self, name: str) -> bool:
        return name in self.blocks

    def view(self, vector, name: str):
        """Block ``name`` of ``vector`` (CasADi symbol or numpy array) as ``(rows, cols)``."""
        rows, cols = self.shape(name)
        part = vector[self.slice(name)]
        if isinstance(part, np.ndarray):
            return part.reshape((rows, cols), order="F")
        return ca.reshape(part, rows, cols)

    def fill(self, vector: np.ndarray, name: str, value) -> None:
        """Write ``value`` (broadcast to the block's shape) into ``vector`` in place."""
        rows, cols = self.shape(name)
        block = np.broadcast_to(np.asarray(value, dtype=float), (rows, cols))
        vector[self.slice(name)] = block.reshape(-1, order="F")
