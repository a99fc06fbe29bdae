"""Grids as their occupied cells: what the nets' first layers need of a mostly empty grid.

A workspace grid is 100 x 50 x 40 cells of 4 channels (3.2 MB) for the few thousand points of
one object; a stage-2 crop 60 x 60 x 40 (2.3 MB). :func:`voxelise_sparse` gives the same cells
as :func:`~posevox.voxels.voxelise` (the same features, bit for bit), as a list of the occupied
ones ordered column by column (x, y), then by height: the order in which the nets' patchifying
first layers and the 3D-2D collapse read a column (:mod:`posevox.nets.fronts`), so that the
dense grid is never written nor read (issue 18).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from posevox.errors import ConfigError
from posevox.voxels.grid import (
    _LOG_COUNT_NORM,
    _MODE_CODE,
    _REL_COUNT_NORM,
    COUNT_MODES,
    GridSpec,
    _check_points,
    cell_of_nb,
)

__all__ = ["TABLE_CELLS_PER_POINT", "SparseGrid", "voxelise_sparse"]


@dataclass(frozen=True)
class SparseGrid:
    """The occupied cells of a grid (:func:`voxelise_sparse`).

    Attributes:
        spec: the grid.
        cells: (K,) int64 cell keys ``(iy * nx + ix) * nz + iz``, increasing: column by column,
            each column from the bottom up.
        feats: (K, 4) float32: the cells' channels as :func:`~posevox.voxels.voxelise` writes
            them (the count feature, then the mean colour).
        n_in: the points that fell in the grid.
    """

    spec: GridSpec
    cells: NDArray[np.int64]
    feats: NDArray[np.float32]
    n_in: int

    def dense(self, out: NDArray[np.float32] | None = None) -> NDArray[np.float32]:
        """The (4, nz, ny, nx) float32 grid (into a zeroed ``out`` where given)."""
        nx, _, nz = self.spec.shape_xyz
        if out is None:
            out = np.zeros(self.spec.tensor_shape, np.float32)
        iz = self.cells % nz
        col = self.cells // nz
        out[:, iz, col // nx, col % nx] = self.feats.T
        return out


@numba.njit(cache=True, nogil=True)
def _cells_sorted_nb(
    P: NDArray[np.float32], lo: NDArray[np.float64], inv_cell: NDArray[np.float64],
    nx: int, ny: int, nz: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32], int]:
    """The occupied cells' keys (increasing), point counts and colour sums, and the points in
    the grid, by sorting the points' keys: for few points (no table over the grid)."""
    n = P.shape[0]
    key = np.empty(n, np.int64)
    idx = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        ix, iy, iz = cell_of_nb(P, i, lo, inv_cell, nx, ny, nz)  # as _voxelise_nb
        if ix < 0:
            continue
        key[k] = (iy * nx + ix) * nz + iz
        idx[k] = i
        k += 1
    key = key[:k]
    idx = idx[:k]
    # a stable sort keeps the points of a cell in cloud order: their colours add up in the
    # order _voxelise_nb adds them, so the features are the same to the bit
    order = np.argsort(key, kind="mergesort")
    cells = np.empty(k, np.int64)
    counts = np.zeros(k, np.int64)
    sums = np.zeros((k, 3), np.float32)
    m = -1
    last = -1
    for j in range(k):
        c = key[order[j]]
        if c != last:
            m += 1
            cells[m] = c
            last = c
        i = idx[order[j]]
        counts[m] += 1
        sums[m, 0] += P[i, 3]
        sums[m, 1] += P[i, 4]
        sums[m, 2] += P[i, 5]
    m += 1
    return cells[:m], counts[:m], sums[:m], k


@numba.njit(cache=True, nogil=True)
def _cells_table_nb(
    P: NDArray[np.float32], lo: NDArray[np.float64], inv_cell: NDArray[np.float64],
    nx: int, ny: int, nz: int,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.float32], int]:
    """:func:`_cells_sorted_nb` through a table over the grid's cells (one slot each, 4 bytes):
    each point adds to its cell's slot in cloud order, as :func:`_voxelise_nb` adds to its
    cell, so the features are the same to the bit; only the occupied cells are sorted. One
    pass, for many points (a real frame puts tens of thousands in the workspace and a crop,
    whose key sort took milliseconds)."""
    n = P.shape[0]
    slot = np.full(nx * ny * nz, -1, np.int32)
    keys = np.empty(n, np.int64)
    counts = np.empty(n, np.int64)
    sums = np.empty((n, 3), np.float32)
    m = 0
    k = 0
    for i in range(n):
        ix, iy, iz = cell_of_nb(P, i, lo, inv_cell, nx, ny, nz)
        if ix < 0:
            continue
        key = (iy * nx + ix) * nz + iz
        s = slot[key]
        if s < 0:
            s = m
            slot[key] = m
            keys[m] = key
            counts[m] = 0
            sums[m, 0] = 0.0
            sums[m, 1] = 0.0
            sums[m, 2] = 0.0
            m += 1
        counts[s] += 1
        sums[s, 0] += P[i, 3]
        sums[s, 1] += P[i, 4]
        sums[s, 2] += P[i, 5]
        k += 1
    order = np.argsort(keys[:m])  # the keys are distinct: any sort gives one order
    return keys[order], counts[order], sums[order], k


@numba.njit(cache=True, nogil=True)
def _features_nb(
    counts: NDArray[np.int64], sums: NDArray[np.float32], mode: int, norm: float,
) -> NDArray[np.float32]:
    """(m, 4) features of cells with these point counts and colour sums (as _voxelise_nb)."""
    m = counts.shape[0]
    scale = 1.0
    if mode == 2 and m > 0:
        scale = 1.0 / float(np.median(counts.astype(np.float64)))
    feats = np.empty((m, 4), np.float32)
    for j in range(m):
        c = counts[j]
        inv = 1.0 / c
        feats[j, 1] = sums[j, 0] * inv
        feats[j, 2] = sums[j, 1] * inv
        feats[j, 3] = sums[j, 2] * inv
        if mode >= 1:
            v = np.log1p(float(c) * scale) / norm
            feats[j, 0] = v if v < 1.0 else 1.0
        else:
            feats[j, 0] = 1.0
    return feats


TABLE_CELLS_PER_POINT = 128
""":func:`voxelise_sparse` sorts the points' keys where a grid has more than this many cells
per point, else it fills a table over the grid's cells (clearing it costs about what sorting
that many points does: alone, the two crossed at 700-800 points on the 200,000-cell workspace;
in the live chain on the lab's 700-point workspaces the table was 0.04 ms slower a grid)."""


def voxelise_sparse(
    points_b: NDArray[np.floating], spec: GridSpec, count_mode: str = "occupancy"
) -> SparseGrid:
    """The occupied cells of an (N, 6) base-frame XYZRGB cloud (metres, colour in [0, 1]) in
    ``spec``: ``voxelise(points_b, spec, count_mode)`` without the empty cells
    (:class:`SparseGrid`; ``.dense()`` is that grid exactly).

    Raises:
        CloudError: the array is not (N, 6).
        ConfigError: an unknown ``count_mode``.
    """
    if count_mode not in COUNT_MODES:
        raise ConfigError(f"grid: count_mode must be one of {COUNT_MODES}, got {count_mode!r}")
    P = _check_points(points_b)
    nx, ny, nz = spec.shape_xyz
    lo = np.asarray(spec.min_m, np.float64)
    inv_cell = 1.0 / np.asarray(spec.cell_m, np.float64)
    norm = _REL_COUNT_NORM if count_mode == "rel_count" else _LOG_COUNT_NORM
    gather = _cells_sorted_nb if nx * ny * nz > TABLE_CELLS_PER_POINT * len(P) \
        else _cells_table_nb
    cells, counts, sums, n_in = gather(P, lo, inv_cell, nx, ny, nz)
    return SparseGrid(spec, cells, _features_nb(counts, sums, _MODE_CODE[count_mode], norm),
                      int(n_in))
