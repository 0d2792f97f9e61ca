"""Top-down grid geometry shared by navigability, geodesics, navmesh rasterisation and maps.

World frame is habitat's: metres, Y up, the floor spans X and Z. Grid row i runs along +Z and
column j along +X; cell (i, j) has its centre at (x0 + (j + 0.5) * cell, z0 + (i + 0.5) * cell).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class GridSpec:
    x0: float
    z0: float
    cell: float
    shape: tuple[int, int]  # (rows along Z, cols along X)

    @staticmethod
    def covering(xmin: float, zmin: float, xmax: float, zmax: float, cell: float, pad: int = 2) -> "GridSpec":
        """The smallest grid of `cell`-sized cells covering the box, with `pad` cells of margin."""
        x0 = np.floor(xmin / cell) * cell - pad * cell
        z0 = np.floor(zmin / cell) * cell - pad * cell
        cols = int(np.ceil((xmax - x0) / cell)) + pad
        rows = int(np.ceil((zmax - z0) / cell)) + pad
        return GridSpec(float(x0), float(z0), float(cell), (rows, cols))

    def centers(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Z) arrays of shape `shape` with every cell centre."""
        rows, cols = self.shape
        xs = self.x0 + (np.arange(cols) + 0.5) * self.cell
        zs = self.z0 + (np.arange(rows) + 0.5) * self.cell
        return np.meshgrid(xs, zs)

    def to_cell(self, x, z):
        """Continuous (x, z) -> integer (row, col); may fall outside the grid."""
        j = np.floor((np.asarray(x) - self.x0) / self.cell).astype(np.int64)
        i = np.floor((np.asarray(z) - self.z0) / self.cell).astype(np.int64)
        return i, j

    def to_frac(self, x, z):
        """Continuous (x, z) -> fractional (row, col) in cell-centre coordinates (for interpolation)."""
        return (np.asarray(z) - self.z0) / self.cell - 0.5, (np.asarray(x) - self.x0) / self.cell - 0.5

    def inside(self, i, j):
        rows, cols = self.shape
        i, j = np.asarray(i), np.asarray(j)
        return (i >= 0) & (i < rows) & (j >= 0) & (j < cols)
