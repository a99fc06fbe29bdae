"""The fast nets' first layers computed from the occupied cells alone (issue 18).

Both fast nets open with layers that see one column of the grid at a time: the translation
net a (4, 1, 1) patch Conv3d and the 3D-2D collapse (a linear map of the column), the rotation
net a (4, 2, 2) patch Conv3d with stride = kernel. Over an empty patch such a layer gives the
same vector everywhere, ``relu(bias)``, so only the patches holding a point need computing:
the few hundred columns of one object instead of the 5000 (stage 1) or 900 (stage 2) of the
grid, and the dense grid (3.2 MB, 2.3 MB) is never written nor read. The rest of each net runs
as before on the maps these give (:class:`~posevox.nets.inference.FusedTranslationNet`,
:class:`~posevox.nets.inference.FusedRotationNet`).

The results are those of the dense layers up to float rounding (sums in another order):
``tests/nets/test_fronts.py``.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from posevox.voxels.sparse import SparseGrid

__all__ = ["rotation_front", "translation_front"]


@numba.njit(cache=True, nogil=True)
def _translation_front_nb(
    cells: NDArray[np.int64], feats: NDArray[np.float32], nx: int, ny: int, nz: int, kd: int,
    w_patch: NDArray[np.float32], b_patch: NDArray[np.float32], w_col: NDArray[np.float32],
    b_col: NDArray[np.float32], out: NDArray[np.float32],
) -> None:
    c1 = w_patch.shape[0]
    c2 = w_col.shape[0]
    nd = nz // kd
    nf = feats.shape[1]
    rb = np.maximum(b_patch, np.float32(0.0))  # an empty depth block's patch output
    base = b_col.copy()  # an empty column's collapse input is rb in every block
    for o in range(c2):
        s = np.float32(0.0)
        for blk in range(nd):
            for c in range(c1):
                s += w_col[o, blk * c1 + c] * rb[c]
        base[o] += s
    for o in range(c2):
        v = base[o]
        v = v if v > 0.0 else np.float32(0.0)
        for p in range(ny * nx):
            out[o, p] = v
    acc = np.empty(c1, np.float32)
    col_acc = np.empty(c2, np.float32)
    j = 0
    k = cells.shape[0]
    while j < k:
        col = cells[j] // nz
        for o in range(c2):
            col_acc[o] = base[o]
        while j < k and cells[j] // nz == col:
            blk = (cells[j] % nz) // kd
            for c in range(c1):
                acc[c] = b_patch[c]
            while j < k and cells[j] // nz == col and (cells[j] % nz) // kd == blk:
                d = (cells[j] % nz) % kd
                for c in range(c1):
                    s = np.float32(0.0)
                    for f in range(nf):
                        s += w_patch[c, f * kd + d] * feats[j, f]
                    acc[c] += s
                j += 1
            for c in range(c1):
                y = acc[c] if acc[c] > 0.0 else np.float32(0.0)
                dy = y - rb[c]
                if dy != 0.0:
                    for o in range(c2):
                        col_acc[o] += w_col[o, blk * c1 + c] * dy
        for o in range(c2):
            v = col_acc[o]
            out[o, col] = v if v > 0.0 else np.float32(0.0)


def translation_front(
    grid: SparseGrid, kd: int, w_patch: NDArray[np.float32], b_patch: NDArray[np.float32],
    w_col: NDArray[np.float32], b_col: NDArray[np.float32],
) -> NDArray[np.float32]:
    """The translation net's patch layer and 3D-2D collapse (both with their ReLU) on a
    workspace grid's occupied cells.

    Args:
        grid: the (4, nz, ny, nx) grid's cells (:func:`~posevox.voxels.voxelise_sparse`).
        kd: the patch layer's depth (and stride): ``nz`` is a multiple of it.
        w_patch: (C1, 4 * kd), inputs ordered (channel, depth in the block); b_patch: (C1,).
        w_col: (C2, nz / kd * C1), inputs ordered (depth block, C1); b_col: (C2,).

    Returns:
        (C2, ny, nx) float32: the map the 2D body reads.
    """
    nx, ny, nz = grid.spec.shape_xyz
    out = np.empty((w_col.shape[0], ny * nx), np.float32)
    _translation_front_nb(grid.cells, grid.feats, nx, ny, nz, int(kd),
                          np.ascontiguousarray(w_patch, np.float32),
                          np.ascontiguousarray(b_patch, np.float32),
                          np.ascontiguousarray(w_col, np.float32),
                          np.ascontiguousarray(b_col, np.float32), out)
    return out.reshape(-1, ny, nx)


@numba.njit(cache=True, nogil=True)
def _rotation_front_nb(
    cells: NDArray[np.int64], feats: NDArray[np.float32], nx: int, ny: int, nz: int, kd: int,
    kh: int, kw: int, w: NDArray[np.float32], b: NDArray[np.float32], out: NDArray[np.float32],
    top: NDArray[np.float32], acc: NDArray[np.float32], seen: NDArray[np.bool_],
) -> None:
    c1 = w.shape[0]
    nd = nz // kd
    h1 = ny // kh
    w1 = nx // kw
    nf = feats.shape[1]
    for c in range(c1):
        v = b[c] if b[c] > 0.0 else np.float32(0.0)
        for blk in range(nd):
            for p in range(h1 * w1):
                out[blk * c1 + c, p] = v
    for j in range(cells.shape[0]):
        iz = cells[j] % nz
        col = cells[j] // nz
        iy = col // nx
        ix = col % nx
        py = iy // kh
        px = ix // kw
        if py >= h1 or px >= w1:
            continue  # beyond the last whole patch: a strided conv never reads it
        top[py * w1 + px] = 1.0
        blk = iz // kd
        p = py * w1 + px
        if not seen[blk, p]:
            seen[blk, p] = True
            for c in range(c1):
                acc[blk, p, c] = b[c]
        d = iz % kd
        dy = iy % kh
        dx = ix % kw
        for c in range(c1):
            s = np.float32(0.0)
            for f in range(nf):
                s += w[c, f * kd + d, dy, dx] * feats[j, f]
            acc[blk, p, c] += s
    for blk in range(nd):
        for p in range(h1 * w1):
            if seen[blk, p]:
                for c in range(c1):
                    v = acc[blk, p, c]
                    out[blk * c1 + c, p] = v if v > 0.0 else np.float32(0.0)


def rotation_front(
    grid: SparseGrid, k: tuple[int, int, int], w_patch: NDArray[np.float32],
    b_patch: NDArray[np.float32],
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """The rotation net's patch layer (stride = kernel ``k`` = (kd, kh, kw), with its ReLU) and
    its bird's-eye occupancy channel on a crop's occupied cells.

    Args:
        grid: the (4, nz, ny, nx) crop's cells (:func:`~posevox.voxels.voxelise_sparse`).
        k: the patch layer's kernel and stride.
        w_patch: (C1, 4 * kd, kh, kw), inputs ordered (channel, depth in the block); b_patch:
            (C1,).

    Returns:
        ((nz / kd * C1, ny / kh, nx / kw) the patch layer's output, channels ordered (depth
        block, C1); (1, ny / kh, nx / kw) 1 where a column of the patch holds a point).
    """
    nx, ny, nz = grid.spec.shape_xyz
    kd, kh, kw = (int(v) for v in k)
    nd, h1, w1 = nz // kd, ny // kh, nx // kw
    c1 = w_patch.shape[0]
    out = np.empty((nd * c1, h1 * w1), np.float32)
    top = np.zeros(h1 * w1, np.float32)
    acc = np.empty((nd, h1 * w1, c1), np.float32)
    seen = np.zeros((nd, h1 * w1), np.bool_)
    _rotation_front_nb(grid.cells, grid.feats, nx, ny, nz, kd, kh, kw,
                       np.ascontiguousarray(w_patch, np.float32),
                       np.ascontiguousarray(b_patch, np.float32), out, top, acc, seen)
    return out.reshape(-1, h1, w1), top.reshape(1, h1, w1)
