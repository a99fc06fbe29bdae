"""The object's points as a classical pipeline finds them: fit the bench plane, keep what stands
above it inside the workspace, take the largest connected cluster.

Used by the model-free baselines (:mod:`posevox.baselines`) and to fuse their reference from
labelled views. posevox's own chain needs none of it (its networks see the workspace grid).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from posevox.errors import ConfigError
from posevox.workspace import Workspace

__all__ = [
    "BenchPlane",
    "Segment",
    "SegmentConfig",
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
        plane_samples: at most this many candidates go into RANSAC (a random subset).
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


def fit_bench_plane(points_b: ArrayLike, cfg: SegmentConfig | None = None) -> BenchPlane:
    """RANSAC plane through the points near z = 0 of a base-frame cloud, refined by least
    squares on its inliers.

    Args:
        points_b: (N, 3+) base-frame points (NaN rows ignored).
        cfg: see :class:`SegmentConfig`.

    Returns:
        The plane; where fewer than 50 candidates lie near z = 0 (a cloud cut to the
        workspace, a bench out of view), the plane z = 0 with ``n_inliers`` 0.
    """
    cfg = cfg or SegmentConfig()
    P = np.asarray(points_b)
    with np.errstate(invalid="ignore"):
        cand = P[np.abs(P[:, 2]) < cfg.plane_band_m, :3].astype(np.float64)
    z0 = BenchPlane(np.array([0.0, 0.0, 1.0]), 0.0, 0)
    if len(cand) < 50:
        return z0
    rng = np.random.default_rng(cfg.seed)
    if len(cand) > cfg.plane_samples:
        cand = cand[rng.choice(len(cand), cfg.plane_samples, replace=False)]
    tri = cand[rng.integers(0, len(cand), (cfg.plane_iterations, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    if not ok.any():
        return z0
    n = n[ok] / norm[ok, None]
    n *= np.sign(n[:, 2:3] + 1e-12)
    d = -np.einsum("ij,ij->i", n, tri[ok, 0])
    # broadcast, not a matrix product: BLAS threads spin badly on a shared machine for this size
    dist = cand[:, 0:1] * n[:, 0] + cand[:, 1:2] * n[:, 1] + cand[:, 2:3] * n[:, 2] + d
    inl = np.abs(dist) < cfg.plane_threshold_m
    best = int(np.argmax(inl.sum(axis=0)))
    Q = cand[inl[:, best]]
    if len(Q) < 3:
        return z0
    c = Q.mean(axis=0)
    normal = np.linalg.svd(Q - c, full_matrices=False)[2][2]
    normal *= np.sign(normal[2] + 1e-12)
    return BenchPlane(normal, float(-normal @ c), len(Q))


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
    plane = fit_bench_plane(P, cfg)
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
