"""The plane fit of a cloud: RANSAC over point triples, then robust least-squares refits.

The bench near z = 0 of a base-frame cloud is found with it
(:func:`posevox.geometry.bench.fit_bench_plane`: the classical segmentation, and the frame's
re-levelling, :mod:`posevox.runtime.level`); the table that calibrates a camera
(:func:`posevox.calibration.calibrate_plane`) shares its least-squares plane
(:func:`plane_lsq`) behind Open3D's RANSAC (why: :func:`posevox.calibration.fit_plane_ransac`).

1. :func:`ransac_plane`: plane hypotheses from point triples (Fischler and Bolles 1981), drawn
   from a seeded generator (the same points give the same plane), scored on an evenly spread
   subset of the points by their inliers; optionally only hypotheses within ``max_tilt_deg``
   of the z axis (walls and object sides left out).
2. :func:`refit_plane`: three least-squares fits (the smallest principal axis of the inliers),
   the last one on the points within 3 robust sigma of the plane (1.4826 MAD, at most the
   inlier distance, at least ``floor_m``): the bottoms of objects and flying pixels just off it
   no longer pull it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["PlaneFit", "fit_plane", "plane_lsq", "ransac_plane", "refit_plane"]

SCORE_POINTS = 500
"""RANSAC scores its hypotheses on about this many of the points (an even stride)."""


@dataclass(frozen=True)
class PlaneFit:
    """A plane ``normal . (p - centre) = 0`` fitted to (M, 3) points (their frame, metres).

    Attributes:
        normal: (3,) unit normal, z >= 0.
        centre: (3,) the centroid of the last fit's inliers (a point of the plane).
        inliers: (M,) the points within the last threshold of the plane.
    """

    normal: NDArray[np.float64]
    centre: NDArray[np.float64]
    inliers: NDArray[np.bool_]

    @property
    def offset_m(self) -> float:
        """``d`` of the plane ``normal . p + d = 0``."""
        return float(-self.normal @ self.centre)


def plane_lsq(Q: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(unit normal with n_z >= 0, centroid) of the least-squares plane of (M, 3) points."""
    c = Q.mean(axis=0)
    D = Q - c
    _, vecs = np.linalg.eigh(D.T @ D)
    n = vecs[:, 0]
    return (n if n[2] >= 0 else -n), c


def ransac_plane(
    Q: NDArray[np.float64], *, inlier_m: float, iterations: int, seed: int = 0,
    max_tilt_deg: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The best of ``iterations`` plane hypotheses through triples of the (M, 3) points:
    (unit normal with n_z >= 0, a point of it), or None where no triple spans a plane (within
    ``max_tilt_deg`` of z, where given)."""
    m = len(Q)
    rng = np.random.default_rng(seed)  # deterministic: the same points give the same plane
    tri = rng.integers(0, m, (iterations, 3))
    a, b, c = Q[tri[:, 0]], Q[tri[:, 1]], Q[tri[:, 2]]
    nrm = np.cross(b - a, c - a)
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-9
    nrm[ok] /= ln[ok, None]
    nrm *= np.where(nrm[:, 2:3] < 0, -1.0, 1.0)
    if max_tilt_deg is not None:
        ok &= nrm[:, 2] >= math.cos(math.radians(max_tilt_deg))
    if not ok.any():
        return None
    nrm, a = nrm[ok], a[ok]
    # hypotheses are scored on a fixed subset (every k-th point), the winner refit on all
    S = Q[:: max(1, m // SCORE_POINTS)]
    dist = np.abs(S @ nrm.T - np.einsum("hd,hd->h", nrm, a)[None, :])
    best = int((dist <= inlier_m).sum(axis=0).argmax())
    return nrm[best], a[best]


def refit_plane(
    Q: NDArray[np.float64], normal: NDArray[np.float64], centre: NDArray[np.float64],
    inlier_m: float, *, floor_m: float = 0.001,
) -> PlaneFit:
    """Least-squares refits of the plane hypothesis ``normal . (p - centre) = 0`` on its
    inliers among the (M, 3) points ``Q`` (see the module docstring)."""
    inl = np.abs((Q - centre) @ normal) <= inlier_m
    thr = inlier_m
    for k in range(3):
        if inl.sum() < 3:
            break
        normal, centre = plane_lsq(Q[inl])
        r = (Q - centre) @ normal
        if k == 1:
            # the last refit keeps 3 robust sigma of the plane's own noise (at most inlier_m)
            sig = 1.4826 * float(np.median(np.abs(r[inl] - np.median(r[inl]))))
            thr = min(inlier_m, max(floor_m, 3.0 * sig))
        inl = np.abs(r) <= thr
    return PlaneFit(np.asarray(normal, np.float64), np.asarray(centre, np.float64), inl)


def fit_plane(
    Q: NDArray[np.float64], *, inlier_m: float, iterations: int, seed: int = 0,
    max_tilt_deg: float | None = None, floor_m: float = 0.001,
) -> PlaneFit | None:
    """:func:`ransac_plane` then :func:`refit_plane` on (M, 3) points; None where RANSAC finds
    no plane."""
    hyp = ransac_plane(Q, inlier_m=inlier_m, iterations=iterations, seed=seed,
                       max_tilt_deg=max_tilt_deg)
    if hyp is None:
        return None
    return refit_plane(Q, hyp[0], hyp[1], inlier_m, floor_m=floor_m)
