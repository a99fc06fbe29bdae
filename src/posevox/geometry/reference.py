"""A reference cloud of the object, fused from labelled views: no CAD model, still model-free.

Each labelled view's object points are moved into the object frame with the view's label
(``T_o2b`` = Rz(yaw) and the translation (x, y, 0), the object upright on the bench), merged and
downsampled on a voxel grid. A voxel is kept only where several views put points in it: a
distractor or a stray point moves with the scene, not with the object, so it lands in a
different voxel of the object frame in each view and is voted out. Normals come from the local
covariance of each voxel's neighbours, turned towards the cameras that saw it.

The reference is what ``posevox train`` stores in a run (``RUN/reference.ply``, see
:attr:`posevox.runs.RunFolder.reference_path`) for the refinement of
:class:`posevox.runtime.Estimator`, and what the template and ICP baselines register against.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from posevox._io import atomic_write_bytes
from posevox.errors import InputError, RunError

__all__ = ["Reference", "fuse_views", "read_reference", "write_reference"]


@dataclass(frozen=True)
class Reference:
    """A fused object cloud in the object frame (metres; z up, z = 0 the bench).

    Attributes:
        points_o: (M, 3) float32 voxel centroids, object frame.
        normals_o: (M, 3) float32 unit normals, turned towards the cameras that saw each point.
        rgb: (M, 3) float32 mean colour in [0, 1].
        info: how it was made (voxel_m, radius_m, n_views, min_views, ...), kept in the PLY.
    """

    points_o: NDArray[np.float32]
    normals_o: NDArray[np.float32]
    rgb: NDArray[np.float32]
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.points_o)
        for name in ("points_o", "normals_o", "rgb"):
            a = getattr(self, name)
            if a.ndim != 2 or a.shape != (n, 3):
                raise InputError(f"reference: {name} must be ({n}, 3), got {a.shape}")

    def __len__(self) -> int:
        return len(self.points_o)

    @property
    def radius_m(self) -> float:
        """The largest horizontal distance of a point from the object's vertical axis."""
        if len(self) == 0:
            return 0.0
        return float(np.hypot(self.points_o[:, 0], self.points_o[:, 1]).max())

    @property
    def centre_xy_o(self) -> tuple[float, float]:
        """(x, y) of the body's centre in the object frame (metres): the middle of the points'
        2nd-98th percentile box. A scan's origin can lie off its body (the YCB soup can's
        8.5 cm, the mustard's 3 cm); the centre is where a yaw that cannot be seen (a body of
        revolution, a front-back flip) does not move it."""
        if len(self) == 0:
            return (0.0, 0.0)
        lo, hi = np.percentile(self.points_o[:, :2].astype(np.float64), [2, 98], axis=0)
        c = 0.5 * (lo + hi)
        return (float(c[0]), float(c[1]))

    def tree(self) -> cKDTree:
        """A KD-tree of :attr:`points_o` (built on each call: keep it)."""
        return cKDTree(self.points_o.astype(np.float64))


_SIDES = 4
"""Points are fused per voxel and per side: the azimuth of the direction they were seen from
(object frame), in quarters. The two faces of a thin wall (a cup's rim, a jug's side seen from
inside through its opening) are seen from opposite sides and lie closer than the depth noise;
fused together they would make one sheet between them, which biases the registration by half
the wall's thickness towards the camera (1.2 mm measured on the ladle)."""


def _voxel_keys(
    P: NDArray[np.float64], voxel_m: float, side: NDArray[np.int64]
) -> NDArray[np.int64]:
    ijk = np.floor(P / voxel_m).astype(np.int64)
    # 19 bits per axis (+-262k voxels, far beyond any object at millimetre voxels), 2 for the side
    ijk += 1 << 18
    return (ijk[:, 0] << 40) | (ijk[:, 1] << 21) | (ijk[:, 2] << 2) | side


def _side(d: NDArray[np.float64]) -> NDArray[np.int64]:
    az = np.arctan2(d[:, 1], d[:, 0])
    return (np.floor((az + np.pi) / (2 * np.pi) * _SIDES).astype(np.int64)) % _SIDES


def _group_sum(
    inv: NDArray[np.intp], vals: NDArray[np.float64], m: int
) -> NDArray[np.float64]:
    """(m, C) sums of the rows of ``vals`` (N, C) by group ``inv`` (N,)."""
    return np.stack(
        [np.bincount(inv, weights=vals[:, i], minlength=m) for i in range(vals.shape[1])], 1
    )


def _normals(
    P: NDArray[np.float64], view_dir: NDArray[np.float64], k: int
) -> NDArray[np.float64]:
    """Unit normals from the covariance of each point's k nearest neighbours, each turned to
    agree with ``view_dir`` (unit, towards the cameras that saw it). Neighbours are searched
    with the view direction as three more coordinates (1 cm per unit), so that the two faces
    of a thin wall, seen from opposite sides, do not mix."""
    n = len(P)
    if n < 3:
        return np.tile([0.0, 0.0, 1.0], (n, 1))
    k = min(k, n)
    _, idx = cKDTree(np.hstack([P, 0.01 * view_dir])).query(np.hstack([P, 0.01 * view_dir]), k=k)
    Q = P[idx] - P[idx].mean(axis=1, keepdims=True)
    C = np.einsum("nki,nkj->nij", Q, Q)
    _, vecs = np.linalg.eigh(C)
    N = vecs[:, :, 0]
    flip = np.einsum("ni,ni->n", N, view_dir) < 0
    N[flip] *= -1.0
    return N


def fuse_views(
    points_b: Sequence[NDArray[np.floating]],
    xy_m: ArrayLike,
    yaw_deg: ArrayLike,
    *,
    camera_b: ArrayLike | None = None,
    radius_m: float | None = None,
    voxel_m: float = 0.004,
    min_view_share: float = 0.1,
    max_points: int = 20000,
    normal_k: int = 16,
) -> Reference:
    """Fuse labelled views of one object into a :class:`Reference` (object frame).

    Args:
        points_b: per view, (N_i, 3+) base-frame points (x, y, z metres, then r, g, b in [0, 1]
            where given) around the object: e.g. the workspace points of a training sample, or
            the points above a fitted bench plane.
        xy_m: (n, 2) the labels' positions (base frame, metres).
        yaw_deg: (n,) the labels' yaws (degrees).
        camera_b: (n, 3) or (3,) the camera position of each view in the base frame (to turn
            the normals outwards); None: normals point away from the object's vertical axis.
        radius_m: keep points within this horizontal distance of the label; None: the median
            over views of the 95th percentile distance of the points within 0.25 m, plus 1 cm.
        voxel_m: the voxel edge of the downsampling grid (metres).
        min_view_share: a voxel is kept when at least ``max(2, ceil(share x n views))`` views
            put a point in it (1 with a single view).
        max_points: at most this many voxels are kept (the best supported).
        normal_k: neighbours for the normals.

    Raises:
        InputError: no view, mismatched lengths, or nothing left to fuse.
    """
    xy = np.asarray(xy_m, np.float64).reshape(-1, 2)
    yaw = np.asarray(yaw_deg, np.float64).reshape(-1)
    n = len(points_b)
    if n == 0 or len(xy) != n or len(yaw) != n:
        raise InputError(
            f"fuse_views: need one label per view, got {n} views, {len(xy)} positions, "
            f"{len(yaw)} yaws"
        )
    if not (voxel_m > 0 and 0 <= min_view_share <= 1 and max_points > 0):
        raise InputError(
            f"fuse_views: voxel_m > 0, min_view_share in [0, 1], max_points > 0: "
            f"{voxel_m}, {min_view_share}, {max_points}"
        )
    cams = None
    if camera_b is not None:
        cams = np.broadcast_to(np.asarray(camera_b, np.float64).reshape(-1, 3), (n, 3))
    clouds = [np.asarray(P, np.float64) for P in points_b]
    if radius_m is None:
        radius_m = _object_radius(clouds, xy)
    # per view: its voxels and their sums (x, y, z, r, g, b, view direction, count), so that
    # each view counts once per voxel in the support
    keys_all, sums_all = [], []
    for v, (P, c, a) in enumerate(zip(clouds, xy, np.radians(yaw))):
        if P.ndim != 2 or P.shape[1] < 3:
            raise InputError(f"fuse_views: view {v} is not an (N, 3+) array: {P.shape}")
        view = _view_voxels(P, c, float(a), None if cams is None else cams[v], radius_m,
                            voxel_m)
        if view is not None:
            keys_all.append(view[0])
            sums_all.append(view[1])
    if not keys_all:
        raise InputError(f"fuse_views: no point within {radius_m:.3f} m of any label")
    uk, inv = np.unique(np.concatenate(keys_all), return_inverse=True)
    S = np.concatenate(sums_all)
    m = len(uk)
    support = np.bincount(inv, minlength=m)  # views per (voxel, side)
    tot = _group_sum(inv, S, m)
    # the vote is on the voxel (all sides); a side of it is kept where a quarter as many views
    # saw it from there (fewer: the noisy edge of its visibility)
    _, vox = np.unique(uk >> 2, return_inverse=True)
    vox_support = np.bincount(vox, weights=support)[vox]
    need = 1 if n == 1 else max(2, math.ceil(min_view_share * n))
    need_side = 1 if n == 1 else max(2, math.ceil(need / 4))
    keep = np.flatnonzero((vox_support >= need) & (support >= need_side))
    if len(keep) > max_points:
        keep = keep[np.argsort(-support[keep], kind="stable")[:max_points]]
    if len(keep) < 3:
        raise InputError(
            f"fuse_views: only {len(keep)} voxels seen by >= {need} of {n} views: too few, or "
            "labels that do not match the clouds"
        )
    count = tot[:, 9]
    sums, csum, dsum = tot[:, 0:3], tot[:, 3:6], tot[:, 6:9]
    pts = sums[keep] / count[keep, None]
    rgb = np.clip(csum[keep] / count[keep, None], 0.0, 1.0)
    dirs = dsum[keep] / (np.linalg.norm(dsum[keep], axis=1, keepdims=True) + 1e-12)
    normals = _normals(pts, dirs, normal_k)
    info = {
        "voxel_m": voxel_m,
        "radius_m": round(float(radius_m), 4),
        "n_views": n,
        "min_views": need,
        "n_points": len(keep),
    }
    return Reference(
        pts.astype(np.float32), normals.astype(np.float32), rgb.astype(np.float32), info
    )


def _object_radius(clouds: Sequence[NDArray[np.float64]], xy: NDArray[np.float64]) -> float:
    """The median over views of the 95th percentile horizontal distance from the label of
    the points within 0.25 m, plus 1 cm (metres); 0.15 m where no view has 10 such points."""
    r95 = []
    for P, c in zip(clouds, xy):
        d = np.hypot(P[:, 0] - c[0], P[:, 1] - c[1])
        d = d[np.isfinite(d) & (d < 0.25)]
        if len(d) >= 10:
            r95.append(np.percentile(d, 95))
    return float(np.median(r95)) + 0.01 if r95 else 0.15


def _view_voxels(
    P: NDArray[np.float64],
    c: NDArray[np.float64],
    yaw_rad: float,
    camera_b: NDArray[np.float64] | None,
    radius_m: float,
    voxel_m: float,
) -> tuple[NDArray[np.int64], NDArray[np.float64]] | None:
    """One view's points within ``radius_m`` of its label ``c`` (x, y; yaw ``yaw_rad``), in the
    object frame: the keys of the (voxel, side) cells they fall in and per cell the sums of
    x, y, z, r, g, b, view direction and the count; None where no point is near."""
    ok = np.all(np.isfinite(P[:, :3]), axis=1)
    ok &= np.hypot(P[:, 0] - c[0], P[:, 1] - c[1]) <= radius_m
    Q = P[ok]
    if not len(Q):
        return None
    ca, sa = math.cos(yaw_rad), math.sin(yaw_rad)
    dx, dy = Q[:, 0] - c[0], Q[:, 1] - c[1]
    po = np.stack([ca * dx + sa * dy, -sa * dx + ca * dy, Q[:, 2]], axis=1)
    if camera_b is not None:
        e = camera_b - [c[0], c[1], 0.0]
        cam_o = np.array([ca * e[0] + sa * e[1], -sa * e[0] + ca * e[1], e[2]])
        d = cam_o - po
        d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
    else:
        d = np.zeros_like(po)
        d[:, :2] = po[:, :2]
    rgb = Q[:, 3:6] if Q.shape[1] >= 6 else np.full((len(Q), 3), 0.5)
    uk, inv = np.unique(_voxel_keys(po, voxel_m, _side(d)), return_inverse=True)
    vals = np.hstack([po, rgb, d, np.ones((len(po), 1))])
    return uk, _group_sum(inv, vals, len(uk))


def write_reference(path: str | os.PathLike[str], ref: Reference) -> None:
    """Write a reference as a binary PLY (x y z, nx ny nz float32; red green blue uchar),
    atomically; ``info`` goes into ``comment`` lines."""
    import plyfile

    v = np.empty(
        len(ref),
        dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"),
               ("nz", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")],
    )
    for i, k in enumerate("xyz"):
        v[k] = ref.points_o[:, i]
        v[f"n{k}"] = ref.normals_o[:, i]
    c = np.clip(np.rint(ref.rgb * 255.0), 0, 255).astype(np.uint8)
    v["red"], v["green"], v["blue"] = c[:, 0], c[:, 1], c[:, 2]
    comments = ["posevox reference: object frame, metres, z up, z = 0 the bench"]
    comments += [f"{k} {val}" for k, val in ref.info.items()]
    ply = plyfile.PlyData(
        [plyfile.PlyElement.describe(v, "vertex")], text=False, byte_order="<", comments=comments
    )
    buf = io.BytesIO()
    ply.write(buf)
    atomic_write_bytes(path, buf.getvalue())


def read_reference(path: str | os.PathLike[str]) -> Reference:
    """Read a reference PLY written by :func:`write_reference` (or any PLY with x, y, z and
    nx, ny, nz; colour optional).

    Raises:
        RunError: the file is missing, unreadable or lacks normals (the message names it).
    """
    import plyfile

    p = Path(path)
    if not p.exists():
        raise RunError(f"{p}: no reference cloud")
    try:
        ply = plyfile.PlyData.read(str(p))
        vert = ply["vertex"].data
    except Exception as err:  # plyfile raises many kinds on damaged files
        raise RunError(f"{p}: not a readable PLY file ({type(err).__name__}: {err})") from err
    names = set(vert.dtype.names or ())
    need = {"x", "y", "z", "nx", "ny", "nz"}
    if not need <= names:
        raise RunError(f"{p}: a reference needs {sorted(need)}, the file has {sorted(names)}")
    P = np.stack([np.asarray(vert[k], np.float32) for k in "xyz"], 1)
    N = np.stack([np.asarray(vert[f"n{k}"], np.float32) for k in "xyz"], 1)
    if {"red", "green", "blue"} <= names:
        C = np.stack([np.asarray(vert[k], np.float32) / 255.0 for k in ("red", "green", "blue")], 1)
    else:
        C = np.full_like(P, 0.5)
    if len(P) < 3 or not (np.isfinite(P).all() and np.isfinite(N).all()):
        raise RunError(f"{p}: fewer than 3 points, or NaN in the reference")
    norm = np.linalg.norm(N, axis=1, keepdims=True)
    N = np.where(norm > 0, N / np.maximum(norm, 1e-12), np.float32(0.0)).astype(np.float32)
    info: dict[str, Any] = {}
    for line in ply.comments[1:]:
        k, _, val = str(line).partition(" ")
        info[k] = val
    return Reference(P, N, C.astype(np.float32), info)
