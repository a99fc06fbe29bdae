"""Voxel grids over boxes of the base frame: the workspace grid (stage 1) and the crop (stage 2).

A grid is an axis-aligned box of the base frame cut into ``nx x ny x nz`` cells. Tensors are laid
out ``(C, nz, ny, nx)``, i.e. torch's ``(C, D, H, W)`` with width, height, depth = x, y, z: the
paper's bird's-eye arrangement, "as if the sensor is placed on the top of the workbench".
Channels: 0 the occupancy feature, 1-3 the mean RGB of the points in the cell (0 where empty).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from posevox.errors import CloudError, ConfigError
from posevox.frames import apply_T, check_T
from posevox.workspace import Workspace

__all__ = [
    "COUNT_MODES",
    "N_FEATURES",
    "GridSpec",
    "crop_grid",
    "points_to_base",
    "points_to_base_in_box",
    "select_in_box",
    "voxelise",
    "voxelise_numpy",
    "workspace_grid",
]

N_FEATURES = 4
# "occupancy": 1 where a cell holds a point; "log_count": log(1 + n) / log(1 + 32) clipped to 1,
# which keeps the density cue (near surfaces get more points) without letting it dominate.
# "rel_count": log(1 + n / m) / log(1 + 8) clipped to 1, m the median count of the grid's
# non-empty cells: the same cue whatever the cloud's density (a sensor with a quarter of the
# points gives a quarter of n and of m).
COUNT_MODES = ("occupancy", "log_count", "rel_count")
_LOG_COUNT_NORM = float(np.log1p(32.0))
_REL_COUNT_NORM = float(np.log1p(8.0))
_MODE_CODE = {"occupancy": 0, "log_count": 1, "rel_count": 2}


@dataclass(frozen=True)
class GridSpec:
    """A voxel grid: a box of the base frame and its cell counts.

    Attributes:
        min_m: the lower corner (x, y, z) of the box in metres, base frame.
        size_m: the box size (x, y, z) in metres.
        shape_xyz: cells along x, y, z (nx, ny, nz). The tensor is (C, nz, ny, nx).
    """

    min_m: tuple[float, float, float]
    size_m: tuple[float, float, float]
    shape_xyz: tuple[int, int, int]

    def __post_init__(self) -> None:
        if len(self.min_m) != 3 or len(self.size_m) != 3 or len(self.shape_xyz) != 3:
            raise ConfigError(f"grid: min_m, size_m and shape_xyz need 3 values each, got {self}")
        if not all(np.isfinite(self.min_m)) or not all(s > 0 for s in self.size_m):
            raise ConfigError(f"grid: min_m must be finite and size_m positive, got {self}")
        if not all(isinstance(n, int) and n > 0 for n in self.shape_xyz):
            raise ConfigError(f"grid: shape_xyz must be positive integers, got {self.shape_xyz}")

    @property
    def cell_m(self) -> tuple[float, float, float]:
        """The cell size (x, y, z) in metres."""
        return (
            self.size_m[0] / self.shape_xyz[0],
            self.size_m[1] / self.shape_xyz[1],
            self.size_m[2] / self.shape_xyz[2],
        )

    @property
    def tensor_shape(self) -> tuple[int, int, int, int]:
        """(C, nz, ny, nx)."""
        nx, ny, nz = self.shape_xyz
        return (N_FEATURES, nz, ny, nx)

    def cell_of(self, points_b: NDArray[np.floating]) -> NDArray[np.int64]:
        """The (N, 3) integer cell index (ix, iy, iz) of base-frame points (no bounds check)."""
        lo = np.asarray(self.min_m)
        cell = np.asarray(self.cell_m)
        return np.floor((np.asarray(points_b, np.float64)[:, :3] - lo) / cell).astype(np.int64)


def workspace_grid(
    workspace: Workspace, shape_xyz: tuple[int, int, int] = (100, 50, 40)
) -> GridSpec:
    """The stage-1 grid over the whole workspace (the paper: 100 x 50 x 40 cells of 1 cm)."""
    return GridSpec(tuple(workspace.min_m), workspace.size_m, tuple(shape_xyz))  # type: ignore[arg-type]


def crop_grid(
    centre_xy_m: tuple[float, float],
    box_m: tuple[float, float, float],
    z_min_m: float,
    shape_xyz: tuple[int, int, int] = (60, 60, 80),
) -> GridSpec:
    """The stage-2 crop: a box of ``box_m`` (x, y, z metres) centred on ``centre_xy_m`` in x, y,
    from ``z_min_m`` (the workspace bottom) upwards (the paper: 30 x 30 x 40 cm, 60 x 60 x 80
    cells).
    """
    cx, cy = float(centre_xy_m[0]), float(centre_xy_m[1])
    return GridSpec(
        (cx - box_m[0] / 2.0, cy - box_m[1] / 2.0, float(z_min_m)),
        (float(box_m[0]), float(box_m[1]), float(box_m[2])),
        tuple(shape_xyz),  # type: ignore[arg-type]
    )


def points_to_base(
    points_c: NDArray[np.floating], T_c2b: NDArray[np.floating]
) -> NDArray[np.float32]:
    """Map an (N, 6) XYZRGB camera-frame cloud to the base frame (colour kept; NaN stays NaN).

    Raises:
        CloudError: the array is not (N, 3) or (N, 6).
        InputError: ``T_c2b`` is not a rigid 4x4 transform.
    """
    P = np.asarray(points_c, dtype=np.float32)
    if P.ndim != 2 or P.shape[1] not in (3, 6):
        raise CloudError(f"cloud: expected an (N, 3) or (N, 6) XYZRGB array, got {P.shape}")
    T = check_T(T_c2b, "T_c2b")
    out = np.empty((P.shape[0], 6), np.float32)
    out[:, :3] = apply_T(T, P[:, :3])
    out[:, 3:] = P[:, 3:6] if P.shape[1] == 6 else 0.5
    return out


def select_in_box(
    points_b: NDArray[np.float32], min_m: tuple[float, ...], max_m: tuple[float, ...]
) -> NDArray[np.float32]:
    """The rows of an (N, 6) base-frame cloud inside ``[min_m, max_m)`` (NaN rows dropped)."""
    P = np.asarray(points_b, np.float32)
    lo = np.asarray(min_m, np.float32)
    hi = np.asarray(max_m, np.float32)
    with np.errstate(invalid="ignore"):
        keep = np.all((P[:, :3] >= lo) & (P[:, :3] < hi), axis=1)
    return P[keep]


@numba.njit(cache=True, nogil=True)
def _to_base_in_box_nb(
    P: NDArray[np.float32], M: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]
) -> NDArray[np.float32]:
    n = P.shape[0]
    keep = np.empty(n, np.int64)
    k = 0
    for i in range(n):
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        bx = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]
        by = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]
        bz = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
        # NaN fails every comparison: no-return points are dropped here
        if bx >= lo[0] and bx < hi[0] and by >= lo[1] and by < hi[1] and bz >= lo[2] and bz < hi[2]:
            keep[k] = i
            k += 1
    out = np.empty((k, 6), np.float32)
    for j in range(k):
        i = keep[j]
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        out[j, 0] = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]
        out[j, 1] = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]
        out[j, 2] = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
        for c in range(3, 6):
            out[j, c] = P[i, c]
    return out


@numba.njit(cache=True, nogil=True)
def kept_points_nb(
    P: NDArray[np.float32], keep: NDArray[np.int64], xyz: NDArray[np.float32], k: int
) -> NDArray[np.float32]:
    """(k, 6) float32: the first ``k`` kept points, their already moved x, y, z (``xyz``) beside
    the colour of the source rows ``keep`` of the (N, 6) cloud ``P``: the last step of the
    one-pass voxeliser front ends (:mod:`posevox.voxels.rays`, the level-reuse pass)."""
    out = np.empty((k, 6), np.float32)
    for j in range(k):
        i = keep[j]
        out[j, 0] = xyz[j, 0]
        out[j, 1] = xyz[j, 1]
        out[j, 2] = xyz[j, 2]
        for c in range(3, 6):
            out[j, c] = P[i, c]
    return out


def points_to_base_in_box(
    points_c: NDArray[np.floating],
    T_c2b: NDArray[np.floating],
    min_m: tuple[float, ...],
    max_m: tuple[float, ...],
) -> NDArray[np.float32]:
    """The points of an (N, 6) camera-frame cloud that fall in the base-frame box
    ``[min_m, max_m)``, moved to the base frame, in one pass (NaN points dropped).

    The same as ``select_in_box(points_to_base(P, T_c2b), min_m, max_m)``, without the
    intermediate full-size copies (a Kinect v2 frame is 217,088 points, of which a few thousand
    lie in the workspace).
    """
    P = np.asarray(points_c)
    if P.ndim != 2 or P.shape[1] != 6:
        raise CloudError(f"cloud: expected an (N, 6) XYZRGB array, got {P.shape}")
    M = check_T(T_c2b, "T_c2b")
    return _to_base_in_box_nb(
        np.ascontiguousarray(P, dtype=np.float32),
        M,
        np.asarray(min_m, np.float64),
        np.asarray(max_m, np.float64),
    )


@numba.njit(cache=True, nogil=True, inline="always")
def cell_of_nb(
    P: NDArray[np.float32], i: int, lo: NDArray[np.float64], inv_cell: NDArray[np.float64],
    nx: int, ny: int, nz: int,
) -> tuple[int, int, int]:
    """(ix, iy, iz) of the cell point ``i`` of ``P`` falls in, or (-1, -1, -1) outside the grid
    of ``nx x ny x nz`` cells from ``lo`` (NaN fails every comparison: dropped too)."""
    fx = (P[i, 0] - lo[0]) * inv_cell[0]
    fy = (P[i, 1] - lo[1]) * inv_cell[1]
    fz = (P[i, 2] - lo[2]) * inv_cell[2]
    if not (fx >= 0.0 and fy >= 0.0 and fz >= 0.0):
        return -1, -1, -1
    ix = int(fx)
    iy = int(fy)
    iz = int(fz)
    if ix >= nx or iy >= ny or iz >= nz:
        return -1, -1, -1
    return ix, iy, iz


@numba.njit(cache=True, nogil=True)
def _voxelise_nb(
    P: NDArray[np.float32],
    lo: NDArray[np.float64],
    inv_cell: NDArray[np.float64],
    nx: int,
    ny: int,
    nz: int,
    mode: int,
    norm: float,
    out: NDArray[np.float32],
) -> int:
    count = np.zeros((nz, ny, nx), np.int32)
    n_in = 0
    for i in range(P.shape[0]):
        ix, iy, iz = cell_of_nb(P, i, lo, inv_cell, nx, ny, nz)
        if ix < 0:
            continue
        count[iz, iy, ix] += 1
        out[1, iz, iy, ix] += P[i, 3]
        out[2, iz, iy, ix] += P[i, 4]
        out[3, iz, iy, ix] += P[i, 5]
        n_in += 1
    scale = 1.0
    if mode == 2 and n_in > 0:
        nonempty = count.ravel()[count.ravel() > 0]
        scale = 1.0 / float(np.median(nonempty.astype(np.float64)))
    for z in range(nz):
        for y in range(ny):
            for x in range(nx):
                c = count[z, y, x]
                if c > 0:
                    inv = 1.0 / c
                    out[1, z, y, x] *= inv
                    out[2, z, y, x] *= inv
                    out[3, z, y, x] *= inv
                    if mode >= 1:
                        v = np.log1p(float(c) * scale) / norm
                        out[0, z, y, x] = v if v < 1.0 else 1.0
                    else:
                        out[0, z, y, x] = 1.0
    return n_in


def _check_points(points_b: NDArray[np.floating]) -> NDArray[np.float32]:
    P = np.asarray(points_b)
    if P.ndim != 2 or P.shape[1] != 6:
        raise CloudError(f"cloud: expected an (N, 6) XYZRGB array, got {P.shape}")
    return np.ascontiguousarray(P, dtype=np.float32)


def voxelise(
    points_b: NDArray[np.floating],
    spec: GridSpec,
    count_mode: str = "occupancy",
    out: NDArray[np.float32] | None = None,
) -> tuple[NDArray[np.float32], int]:
    """Voxelise an (N, 6) base-frame XYZRGB cloud (metres, colour in [0, 1]) into ``spec``.

    Points outside the box or with NaN coordinates are dropped. A point on the lower face of a
    cell belongs to it; the upper faces of the box are outside.

    Args:
        points_b: (N, 6) float array in the base frame.
        spec: the grid.
        count_mode: "occupancy", "log_count" or "rel_count" (channel 0, see ``COUNT_MODES``).
        out: optional zeroed (4, nz, ny, nx) float32 array to fill (saves an allocation).

    Returns:
        (grid, n_in): the (4, nz, ny, nx) float32 grid and the number of points that fell in it.
    """
    if count_mode not in COUNT_MODES:
        raise ConfigError(f"grid: count_mode must be one of {COUNT_MODES}, got {count_mode!r}")
    P = _check_points(points_b)
    nx, ny, nz = spec.shape_xyz
    if out is None:
        out = np.zeros(spec.tensor_shape, np.float32)
    elif out.shape != spec.tensor_shape or out.dtype != np.float32:
        raise ConfigError(
            f"grid: out must be float32 {spec.tensor_shape}, got {out.dtype} {out.shape}"
        )
    lo = np.asarray(spec.min_m, np.float64)
    inv_cell = 1.0 / np.asarray(spec.cell_m, np.float64)
    n_in = _voxelise_nb(
        P,
        lo,
        inv_cell,
        nx,
        ny,
        nz,
        _MODE_CODE[count_mode],
        _REL_COUNT_NORM if count_mode == "rel_count" else _LOG_COUNT_NORM,
        out,
    )
    return out, int(n_in)


def voxelise_numpy(
    points_b: NDArray[np.floating], spec: GridSpec, count_mode: str = "occupancy"
) -> tuple[NDArray[np.float32], int]:
    """The same as :func:`voxelise` with NumPy ``bincount`` (the reference and the baseline)."""
    if count_mode not in COUNT_MODES:
        raise ConfigError(f"grid: count_mode must be one of {COUNT_MODES}, got {count_mode!r}")
    P = _check_points(points_b)
    nx, ny, nz = spec.shape_xyz
    lo = np.asarray(spec.min_m, np.float64)
    inv_cell = 1.0 / np.asarray(spec.cell_m, np.float64)
    with np.errstate(invalid="ignore"):
        f = (P[:, :3].astype(np.float64) - lo) * inv_cell
        keep = np.all(f >= 0.0, axis=1)
        idx = np.zeros_like(f, dtype=np.int64)
        idx[keep] = f[keep].astype(np.int64)
    keep &= (idx[:, 0] < nx) & (idx[:, 1] < ny) & (idx[:, 2] < nz)
    idx = idx[keep]
    flat = (idx[:, 2] * ny + idx[:, 1]) * nx + idx[:, 0]
    n_cells = nx * ny * nz
    count = np.bincount(flat, minlength=n_cells).astype(np.float32)
    out = np.zeros((N_FEATURES, n_cells), np.float32)
    nonzero = count > 0
    for ch in range(3):
        s = np.bincount(flat, weights=P[keep, 3 + ch], minlength=n_cells).astype(np.float32)
        out[1 + ch, nonzero] = s[nonzero] / count[nonzero]
    if count_mode == "log_count":
        out[0] = np.minimum(np.log1p(count) / _LOG_COUNT_NORM, 1.0)
    elif count_mode == "rel_count":
        m = float(np.median(count[nonzero])) if nonzero.any() else 1.0
        out[0] = np.minimum(np.log1p(count / m) / _REL_COUNT_NORM, 1.0)
    else:
        out[0] = nonzero
    return out.reshape(spec.tensor_shape), int(keep.sum())
