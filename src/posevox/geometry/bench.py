"""The object's points as a classical pipeline finds them: fit the bench plane, keep what stands
above it inside the workspace, take the largest connected cluster.

Used by the model-free baselines (:mod:`posevox.baselines`) and to fuse their reference from
labelled views. posevox's own chain needs none of it (its networks see the workspace grid).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from posevox.errors import ConfigError
from posevox.sensing.plane import PlaneFit, fit_plane, refit_plane
from posevox.workspace import Workspace

__all__ = [
    "BenchFit",
    "BenchPlane",
    "Segment",
    "SegmentConfig",
    "bench_plane",
    "clusters_above_bench",
    "fit_bench_plane",
    "segment_object",
]


@dataclass(frozen=True)
class SegmentConfig:
    """How the object is cut out of a base-frame cloud.

    Attributes:
        plane_band_m: bench candidates are the points within +- this of z = 0 (the calibrated
            base frame puts the bench there, give or take a calibration error).
        plane_threshold_m: RANSAC inlier distance to the plane.
        plane_iterations: RANSAC hypotheses.
        plane_samples: at most this many candidates go into RANSAC (an even stride over them).
        min_height_m: object points stand at least this high above the fitted plane (depth
            noise of the bench stays below it).
        cluster_cell_m: cell of the occupancy grid whose 26-connected components are the
            clusters.
        seed: the RANSAC generator's seed (the same cloud gives the same plane).
    """

    plane_band_m: float = 0.03
    plane_threshold_m: float = 0.004
    plane_iterations: int = 100
    plane_samples: int = 3000
    min_height_m: float = 0.01
    cluster_cell_m: float = 0.01
    seed: int = 0

    def __post_init__(self) -> None:
        if not (
            self.plane_band_m > 0
            and self.plane_threshold_m > 0
            and self.plane_iterations >= 1
            and self.plane_samples >= 3
            and self.min_height_m >= 0
            and self.cluster_cell_m > 0
        ):
            raise ConfigError(f"segment: sizes must be positive, counts >= 1: {self}")


@dataclass(frozen=True)
class BenchPlane:
    """The bench as a plane ``normal . p + offset = 0`` (base frame, unit normal, z up).

    Attributes:
        normal: (3,) unit normal with a positive z.
        offset_m: the plane's offset (metres).
        n_inliers: the candidates within the RANSAC threshold (0: no fit, the plane z = 0).
    """

    normal: NDArray[np.float64]
    offset_m: float
    n_inliers: int

    def height_m(self, points_b: NDArray[np.floating]) -> NDArray[np.floating]:
        """(N,) signed heights of (N, 3+) points above the plane (metres; float32 points give
        float32 heights)."""
        P = np.asarray(points_b)[:, :3]
        return P @ self.normal.astype(P.dtype) + P.dtype.type(self.offset_m)

    @property
    def tilt_deg(self) -> float:
        """The angle between the plane's normal and the base z axis (degrees)."""
        return float(np.degrees(np.arccos(np.clip(self.normal[2], -1.0, 1.0))))


@dataclass(frozen=True)
class BenchFit:
    """What :func:`fit_bench_plane` found (base frame, metres).

    Attributes:
        plane: the fitted plane (its inliers among ``points``), or None where there was too
            little bench (``n_band`` below the minimum) or no level plane among it.
        points: (M, 3) float64 the band's points the plane was fitted to (evenly subsampled).
        n_band: the points within the band in the footprint (all of them, before
            subsampling).
        stride: the subsample's stride over them.
    """

    plane: PlaneFit | None
    points: NDArray[np.float64]
    n_band: int
    stride: int = 1


@numba.njit(cache=True, nogil=True)
def _band_subsample_nb(
    P: NDArray[np.floating], lo: NDArray[np.float64], hi: NDArray[np.float64], band: float,
    max_points: int, plane: NDArray[np.float64],
) -> tuple[NDArray[np.float64], int]:
    # the band is |n . p - d| <= band for plane = (n_x, n_y, n_z, d); (0, 0, 1, 0): |z| <= band
    a, b, c, d = plane[0], plane[1], plane[2], plane[3]
    n_band = 0
    for i in range(P.shape[0]):
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        # NaN fails every comparison: no-return rows are skipped
        if abs(a * x + b * y + c * z - d) <= band and x >= lo[0] and x < hi[0] \
                and y >= lo[1] and y < hi[1]:
            n_band += 1
    stride = max(1, (n_band + max_points - 1) // max_points)
    out = np.empty(((n_band + stride - 1) // stride, 3), np.float64)
    k = 0
    j = 0
    for i in range(P.shape[0]):
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        if abs(a * x + b * y + c * z - d) <= band and x >= lo[0] and x < hi[0] \
                and y >= lo[1] and y < hi[1]:
            if k % stride == 0:
                out[j, 0] = x
                out[j, 1] = y
                out[j, 2] = z
                j += 1
            k += 1
    return out[:j], n_band


def _leaves_band(normal: NDArray[np.float64], centre: NDArray[np.float64],
                 lo: tuple[float, ...], hi: tuple[float, ...], band_m: float) -> bool:
    """Whether the plane lies farther than ``band_m`` from z = 0 at a corner of the footprint."""
    for x in (lo[0], hi[0]):
        for y in (lo[1], hi[1]):
            z = centre[2] - (normal[0] * (x - centre[0]) + normal[1] * (y - centre[1])) / normal[2]
            if abs(z) > band_m:
                return True
    return False


def fit_bench_plane(
    points_b: ArrayLike, min_xy_m: tuple[float, ...], max_xy_m: tuple[float, ...], *,
    band_m: float, inlier_m: float, iterations: int, max_points: int, min_band: int = 3,
    widen: bool = False, seed: int = 0, max_tilt_deg: float = 45.0,
) -> BenchFit:
    """The bench plane near z = 0 of a base-frame cloud: the one bench fit of posevox (the
    classical segmentation here, the frame's re-levelling in :mod:`posevox.runtime.level`).

    1. the points within ``band_m`` of z = 0 inside the footprint ``[min_xy_m, max_xy_m)``,
       evenly subsampled to at most ``max_points`` (a fixed stride: deterministic);
    2. the plane of :func:`posevox.sensing.plane.fit_plane` among them: RANSAC over point
       triples (hypotheses steeper than ``max_tilt_deg``, walls and object sides, left out;
       objects and clutter stand above the bench and are not inliers), then robust
       least-squares refits;
    3. with ``widen``, where that plane leaves the band inside the footprint (a steep or high
       bench), the points within ``band_m`` of the plane found, fitted again (with the band
       around z = 0 alone, a 6 degree tilt about y lost the far end and the fit, issue 16).

    Args:
        points_b: (N, 3+) base-frame points (metres); NaN rows are ignored.
        min_xy_m, max_xy_m: the footprint (x, y at least; e.g. a workspace's corners).
        band_m, inlier_m: the band around z = 0 and RANSAC's inlier distance.
        iterations: RANSAC hypotheses; max_points: band points fitted at most.
        min_band: fewer band points than this: no fit (``plane`` None).
        seed: RANSAC's seed.

    Returns:
        A :class:`BenchFit`.
    """
    P32 = np.ascontiguousarray(np.asarray(points_b)[:, :3], dtype=np.float32)
    lo, hi = tuple(min_xy_m[:2]), tuple(max_xy_m[:2])
    lo2, hi2 = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    Q, n_band = _band_subsample_nb(P32, lo2, hi2, float(band_m), int(max_points),
                                   np.array([0.0, 0.0, 1.0, 0.0]))
    stride = -(-n_band // max_points) if n_band else 1
    if n_band < max(min_band, 3):
        return BenchFit(None, Q, n_band, stride)
    fit = fit_plane(Q, inlier_m=inlier_m, iterations=iterations, seed=seed,
                    max_tilt_deg=max_tilt_deg)
    if fit is None:
        return BenchFit(None, Q, n_band, stride)
    if widen and _leaves_band(fit.normal, fit.centre, lo, hi, band_m - inlier_m):
        # a steep or high bench: look again around the plane found, over the whole footprint
        plane = np.r_[fit.normal, float(fit.normal @ fit.centre)]
        Q2, n2 = _band_subsample_nb(P32, lo2, hi2, float(band_m), int(max_points), plane)
        if len(Q2) >= 3:
            Q, n_band = Q2, n2
            fit = refit_plane(Q, fit.normal, fit.centre, inlier_m)
            stride = -(-n_band // max_points)
    return BenchFit(fit, Q, n_band, stride)


def bench_plane(points_b: ArrayLike, workspace: Workspace, cfg: SegmentConfig | None = None
                ) -> BenchPlane:
    """The bench plane of the classical segmentation (:func:`fit_bench_plane` with the
    settings of ``cfg``, in the workspace's footprint).

    Args:
        points_b: (N, 3+) base-frame points (NaN rows ignored).
        workspace: its x, y bounds are the footprint.
        cfg: see :class:`SegmentConfig`.

    Returns:
        The plane; where fewer than 50 points lie near z = 0 (a cloud cut to the workspace, a
        bench out of view), the plane z = 0 with ``n_inliers`` 0.
    """
    cfg = cfg or SegmentConfig()
    fit = fit_bench_plane(points_b, workspace.min_m, workspace.max_m, band_m=cfg.plane_band_m,
                          inlier_m=cfg.plane_threshold_m, iterations=cfg.plane_iterations,
                          max_points=cfg.plane_samples, min_band=50, seed=cfg.seed)
    if fit.plane is None:
        return BenchPlane(np.array([0.0, 0.0, 1.0]), 0.0, 0)
    return BenchPlane(fit.plane.normal, fit.plane.offset_m, int(fit.plane.inliers.sum()))


@dataclass(frozen=True)
class Segment:
    """The object as the classical pipeline finds it.

    Attributes:
        points_b: (K, 6) float32 points of the largest cluster above the bench (base frame).
        plane: the fitted bench plane.
        n_above: points above the plane inside the workspace, all clusters.
        n_clusters: connected clusters above the plane.
    """

    points_b: NDArray[np.float32]
    plane: BenchPlane
    n_above: int
    n_clusters: int


def clusters_above_bench(
    points_b: ArrayLike, workspace: Workspace, cfg: SegmentConfig | None = None
) -> tuple[list[NDArray[np.float32]], BenchPlane, int]:
    """Every connected cluster standing on the bench: the bench plane, the points above it
    inside the workspace's x, y (and below its top), their 26-connected clusters of
    ``cluster_cell_m``.

    Args:
        points_b: (N, 3) or (N, 6) base-frame points (metres; r, g, b in [0, 1]); NaN rows are
            dropped.
        workspace: x, y bounds and the top of the volume to search (its floor is not used: the
            plane is).
        cfg: see :class:`SegmentConfig`.

    Returns:
        The clusters' (K_i, 6) float32 points, largest first; the fitted plane; the number of
        points above the plane inside the workspace.
    """
    cfg = cfg or SegmentConfig()
    P = np.asarray(points_b, np.float32)
    if P.shape[1] == 3:
        P = np.hstack([P, np.full((len(P), 3), 0.5, np.float32)])
    plane = bench_plane(P, workspace, cfg)
    lo, hi = np.asarray(workspace.min_m), np.asarray(workspace.max_m)
    with np.errstate(invalid="ignore"):
        inside = np.all((P[:, :2] >= lo[:2]) & (P[:, :2] < hi[:2]), axis=1) & (P[:, 2] < hi[2])
        Q = P[inside]
        Q = Q[plane.height_m(Q) > cfg.min_height_m]
    if len(Q) == 0:
        return [], plane, 0
    ijk = np.floor((Q[:, :3] - np.array([lo[0], lo[1], Q[:, 2].min()])) / cfg.cluster_cell_m)
    ijk = ijk.astype(np.int64)
    shape = tuple(int(v) + 1 for v in ijk.max(axis=0))
    occ = np.zeros(shape, bool)
    occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    labels, n = ndimage.label(occ, structure=np.ones((3, 3, 3), bool))
    lab = labels[ijk[:, 0], ijk[:, 1], ijk[:, 2]]
    order = np.argsort(-np.bincount(lab, minlength=n + 1)[1:], kind="stable") + 1
    return [Q[lab == k].astype(np.float32) for k in order], plane, len(Q)


def segment_object(
    points_b: ArrayLike, workspace: Workspace, cfg: SegmentConfig | None = None
) -> Segment:
    """Cut the object out of a base-frame cloud: the largest cluster of
    :func:`clusters_above_bench` (which takes the same arguments).

    Returns:
        A :class:`Segment` (empty ``points_b`` where nothing stands above the bench).
    """
    clusters, plane, n_above = clusters_above_bench(points_b, workspace, cfg)
    if not clusters:
        return Segment(np.zeros((0, 6), np.float32), plane, 0, 0)
    return Segment(clusters[0], plane, n_above, len(clusters))
