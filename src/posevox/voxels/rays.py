"""Which pixels of an organised cloud can hold a point of a base-frame box (issue 18).

A depth camera's organised cloud puts the point of pixel (row v, column u) on that pixel's ray.
A ray that never meets the box (the workspace with the bench band below it) cannot give a
point in it, so :func:`points_to_base_in_box_rows` reads only the pixels whose ray can: a span of
columns per row (:class:`RaySpans`), found once per camera and calibration. On a Kinect v2 at
the Table I viewpoint that is about half the frame.

The rays come from the cloud itself: :func:`fit_pinhole` fits ``u = fx x / z + cx``,
``v = fy y / z + cy`` to the finite points of a frame and refuses a cloud whose points stray
from their pixels (not a pinhole back-projection: a registered or undistorted cloud, a cloud
that is not organised). The spans are widened by a margin in metres (the box) and in pixels
(rows and columns), and :meth:`RaySpans.fits` checks a few points of every later frame against
the model, so that a point inside the box is never left out: the cut cloud is the one that
:func:`~posevox.voxels.points_to_base_in_box` gives, point for point.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import NDArray

from posevox.errors import CloudError
from posevox.frames import check_T
from posevox.voxels.grid import kept_points_nb

__all__ = ["RaySpans", "fit_pinhole", "points_to_base_in_box_rows", "ray_spans"]


@dataclass(frozen=True)
class RaySpans:
    """Per row of an organised (H, W) cloud, the columns ``[start, stop)`` whose rays can meet
    a base-frame box (:func:`ray_spans`).

    Attributes:
        shape: (H, W) of the clouds it is for.
        spans: (H, 2) int64 column ranges (``start == stop``: none in that row).
        pinhole: (fx, fy, cx, cy) fitted to the cloud (pixels, columns u, rows v).
        max_err_px: the fit's largest distance of a point from its pixel.
        T_c2b, min_m, max_m: the calibration and the box they were found for.
    """

    shape: tuple[int, int]
    spans: NDArray[np.int64]
    pinhole: tuple[float, float, float, float]
    max_err_px: float
    T_c2b: tuple[tuple[float, ...], ...]
    min_m: tuple[float, ...]
    max_m: tuple[float, ...]

    @property
    def share(self) -> float:
        """The share of the frame's pixels read."""
        h, w = self.shape
        return float((self.spans[:, 1] - self.spans[:, 0]).sum()) / float(h * w)

    def fits(self, points_c: NDArray[np.floating], shape: tuple[int, int] | None,
             T_c2b: NDArray[np.floating], min_m: tuple[float, ...], max_m: tuple[float, ...],
             tol_px: float = 0.5, n_probe: int = 64) -> bool:
        """Whether these spans serve a frame: the same shape, calibration and box, and
        ``n_probe`` of its finite points (spread over the frame) within ``tol_px`` of the
        pixels the pinhole model puts them at."""
        if shape is None or tuple(shape) != self.shape:
            return False
        if tuple(float(v) for v in min_m) != self.min_m or tuple(
                float(v) for v in max_m) != self.max_m:
            return False
        if not np.array_equal(np.asarray(T_c2b, np.float64), np.asarray(self.T_c2b)):
            return False
        P = np.asarray(points_c)
        idx = np.linspace(0, P.shape[0] - 1, 4 * n_probe).astype(np.int64)
        Q = P[idx, :3].astype(np.float64)
        ok = np.isfinite(Q).all(axis=1) & (Q[:, 2] > 0)
        idx, Q = idx[ok][:n_probe], Q[ok][:n_probe]
        if len(idx) == 0:
            return True  # nothing finite: nothing to cut
        fx, fy, cx, cy = self.pinhole
        w = self.shape[1]
        du = fx * Q[:, 0] / Q[:, 2] + cx - (idx % w)
        dv = fy * Q[:, 1] / Q[:, 2] + cy - (idx // w)
        return bool(np.all(np.hypot(du, dv) <= tol_px))


def fit_pinhole(
    points_c: NDArray[np.floating], shape: tuple[int, int], max_points: int = 20_000
) -> tuple[tuple[float, float, float, float], float]:
    """Fit ``u = fx x / z + cx``, ``v = fy y / z + cy`` to an organised (H * W, 3+) camera-frame
    cloud (metres; row-major pixels, NaN = no return).

    Returns:
        ((fx, fy, cx, cy), the largest distance in pixels of a point from its pixel under the
        model, over the points used (up to ``max_points``, evenly spread)).

    Raises:
        CloudError: the cloud does not have ``H * W`` rows, or too few finite points.
    """
    P = np.asarray(points_c)
    h, w = int(shape[0]), int(shape[1])
    if P.ndim != 2 or P.shape[0] != h * w or P.shape[1] < 3:
        raise CloudError(f"rays: expected an organised ({h} x {w}, 3+) cloud, got {P.shape}")
    idx = np.flatnonzero(np.isfinite(P[:, :3]).all(axis=1) & (P[:, 2] > 0))
    if len(idx) < 10:
        raise CloudError(f"rays: {len(idx)} finite points, too few to fit the camera")
    idx = idx[np.linspace(0, len(idx) - 1, min(max_points, len(idx))).astype(np.int64)]
    Q = P[idx, :3].astype(np.float64)
    a, b = Q[:, 0] / Q[:, 2], Q[:, 1] / Q[:, 2]
    u, v = (idx % w).astype(np.float64), (idx // w).astype(np.float64)
    fx, cx = np.linalg.lstsq(np.c_[a, np.ones_like(a)], u, rcond=None)[0]
    fy, cy = np.linalg.lstsq(np.c_[b, np.ones_like(b)], v, rcond=None)[0]
    err = float(np.hypot(fx * a + cx - u, fy * b + cy - v).max())
    return (float(fx), float(fy), float(cx), float(cy)), err


def ray_spans(
    points_c: NDArray[np.floating],
    shape: tuple[int, int],
    T_c2b: NDArray[np.floating],
    min_m: tuple[float, ...],
    max_m: tuple[float, ...],
    *,
    margin_m: float = 0.02,
    margin_px: int = 2,
    max_err_px: float = 0.25,
) -> RaySpans | None:
    """The column span per row of the pixels whose rays (from :func:`fit_pinhole` on this
    frame) meet the box ``[min_m, max_m)`` widened by ``margin_m``, the spans widened by
    ``margin_px`` columns and taken over ``margin_px`` rows either side; None where the cloud is
    not a pinhole back-projection (a point farther than ``max_err_px`` from its pixel).

    Args:
        points_c: (H * W, 3+) organised camera-frame cloud (metres, NaN = no return).
        shape: (H, W).
        T_c2b: (4, 4) camera pose in the base frame.
        min_m, max_m: the base-frame box.
    """
    T = check_T(T_c2b, "T_c2b")
    h, w = int(shape[0]), int(shape[1])
    try:
        (fx, fy, cx, cy), err = fit_pinhole(points_c, (h, w))
    except CloudError:
        return None
    if not err <= max_err_px:
        return None
    uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    d_c = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], axis=-1).reshape(-1, 3)
    d_b = d_c @ T[:3, :3].T
    o = T[:3, 3]
    lo = np.asarray(min_m, np.float64) - margin_m
    hi = np.asarray(max_m, np.float64) + margin_m
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lo - o) / d_b
        t1 = (hi - o) / d_b
    t_near = np.where(d_b == 0, np.where((o >= lo) & (o <= hi), -np.inf, np.inf),
                      np.minimum(t0, t1)).max(axis=1)
    t_far = np.where(d_b == 0, np.where((o >= lo) & (o <= hi), np.inf, -np.inf),
                     np.maximum(t0, t1)).min(axis=1)
    hit = ((t_far >= np.maximum(t_near, 0.0)) & (t_far > 0)).reshape(h, w)
    spans = np.zeros((h, 2), np.int64)
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), w)
    last = np.where(hit.any(axis=1), w - 1 - hit[:, ::-1].argmax(axis=1), -1)
    for r in range(h):
        r0, r1 = max(0, r - margin_px), min(h, r + margin_px + 1)
        f, la = int(first[r0:r1].min()), int(last[r0:r1].max())
        if la >= f:
            spans[r] = (max(0, f - margin_px), min(w, la + margin_px + 1))
    return RaySpans((h, w), spans, (fx, fy, cx, cy), err,
                    tuple(tuple(float(v) for v in row) for row in T),
                    tuple(float(v) for v in min_m), tuple(float(v) for v in max_m))


@numba.njit(cache=True, nogil=True)
def _to_base_rows_nb(
    P: NDArray[np.float32], M: NDArray[np.float64], lo: NDArray[np.float64],
    hi: NDArray[np.float64], spans: NDArray[np.int64], w: int,
) -> NDArray[np.float32]:
    n = 0
    for r in range(spans.shape[0]):
        n += spans[r, 1] - spans[r, 0]
    keep = np.empty(n, np.int64)
    out_xyz = np.empty((n, 3), np.float32)
    k = 0
    for r in range(spans.shape[0]):
        for i in range(r * w + spans[r, 0], r * w + spans[r, 1]):
            x, y, z = P[i, 0], P[i, 1], P[i, 2]
            bx = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]
            by = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]
            bz = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
            # NaN fails every comparison: no-return points are dropped here
            if bx >= lo[0] and bx < hi[0] and by >= lo[1] and by < hi[1] and bz >= lo[2] \
                    and bz < hi[2]:
                keep[k] = i
                out_xyz[k, 0] = bx
                out_xyz[k, 1] = by
                out_xyz[k, 2] = bz
                k += 1
    return kept_points_nb(P, keep, out_xyz, k)


def points_to_base_in_box_rows(
    points_c: NDArray[np.floating],
    T_c2b: NDArray[np.floating],
    min_m: tuple[float, ...],
    max_m: tuple[float, ...],
    spans: RaySpans,
) -> NDArray[np.float32]:
    """:func:`~posevox.voxels.points_to_base_in_box` reading only the pixels of ``spans``: the
    same points in the same order where every point in the box lies in a span (what
    :func:`ray_spans` and :meth:`RaySpans.fits` make sure of).

    Args:
        points_c: (H * W, 6) organised camera-frame XYZRGB cloud, row-major.
        T_c2b: (4, 4) camera pose in the base frame.
        min_m, max_m: the base-frame box.
        spans: the frame's :class:`RaySpans`.
    """
    P = np.asarray(points_c)
    h, w = spans.shape
    if P.ndim != 2 or P.shape[1] != 6 or P.shape[0] != h * w:
        raise CloudError(f"cloud: expected an organised ({h * w}, 6) XYZRGB array, got {P.shape}")
    M = check_T(T_c2b, "T_c2b")
    if not math.isfinite(spans.max_err_px):
        raise CloudError("rays: spans without a camera fit")
    return _to_base_rows_nb(np.ascontiguousarray(P, dtype=np.float32), M,
                            np.asarray(min_m, np.float64), np.asarray(max_m, np.float64),
                            spans.spans, w)
