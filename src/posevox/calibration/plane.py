"""Camera-to-base calibration from a table: a robust plane fit to one cloud of the empty (or
nearly empty) bench, for users with neither a chessboard nor a MoCap.

The plane gives what matters most to the estimator - the base frame's height and tilt (on the
simulated copy of a real frame, 1 cm of height error moved stage 1 by 8.7 cm, a 3.4 degree tilt by
4 cm) - but not where on the plane the origin is, nor which way x points: those come from two
points the user gives (``origin_c``, ``x_towards_c``: e.g. a bench corner and a point along its
long edge, read off the cloud in any viewer), or from the documented default below.

Method: Open3D's RANSAC ``segment_plane`` on the cloud (optionally cut to ``max_range_m``), then
a least-squares refit on its inliers (:func:`posevox.sensing.plane.plane_lsq`), twice, the second
time keeping the points within 3 robust sigma of the table's own noise; the normal is turned
towards the camera, so base z is up.

Base frame:

* **z**: the plane's normal towards the camera; the plane is z = 0.
* **origin**: ``origin_c`` projected onto the plane; by default, the point where the optical
  axis meets the plane, moved by half the default workspace (-0.5 m along x, -0.25 m along y),
  so that the paper's 1 x 0.5 m workspace is centred where the camera looks.
* **x**: towards ``x_towards_c`` (projected onto the plane); by default the image's x axis (left
  to right in the image) projected onto the plane, so that y points away from the camera, as in
  the paper's set-up (camera on the y < 0 side, robot beyond y = 0.5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox.errors import CalibrationError, InputError
from posevox.frames import T_from_Rt, invert
from posevox.sensing.camera import Intrinsics
from posevox.sensing.plane import plane_lsq
from posevox.workspace import DEFAULT_WORKSPACE

__all__ = [
    "PlaneCalibrationResult",
    "base_frame_on_plane",
    "calibrate_plane",
    "fit_plane_ransac",
    "intrinsics_from_organised",
]

MIN_POINTS = 500


@dataclass
class PlaneCalibrationResult:
    """A camera-to-base calibration from a table plane.

    Attributes:
        T_c2b: (4, 4) the camera pose in the base frame (metres), ``p_b = T_c2b p_c``.
        normal_c: (3,) the plane's unit normal in the camera frame, towards the camera.
        offset_m: the camera's distance to the plane, metres (``normal_c . p + offset_m = 0``
            on the plane).
        inliers: points within the final inlier band; n_points: points fitted.
        residuals_m: (inliers,) signed distances of the inliers to the plane, metres.
        tilt_deg: the angle between the optical axis and the plane's normal (0 = looking
            straight down at it).
        intrinsics: the cloud's intrinsics where known (an organised cloud or an RGB-D capture).
        warnings: what a user should look at (a small inlier share, a far plane).
    """

    T_c2b: NDArray[np.float64]
    normal_c: NDArray[np.float64]
    offset_m: float
    inliers: int
    n_points: int
    residuals_m: NDArray[np.float64]
    tilt_deg: float
    intrinsics: Intrinsics | None = None
    warnings: tuple[str, ...] = ()

    def residuals_json(self) -> dict[str, Any]:
        """The ``plane_*`` entries of the calibration file's ``residuals``."""
        r = self.residuals_m
        return {
            "plane_rms_m": round(float(np.sqrt(np.mean(r**2))), 6),
            "plane_median_abs_m": round(float(np.median(np.abs(r))), 6),
            "plane_inliers": int(self.inliers),
            "plane_points": int(self.n_points),
            "plane_camera_height_m": round(float(self.offset_m), 6),
            "plane_view_tilt_deg": round(float(self.tilt_deg), 4),
        }


def fit_plane_ransac(
    points_c: ArrayLike,
    *,
    distance_m: float = 0.005,
    iterations: int = 2000,
    seed: int = 0,
    where: str = "cloud",
) -> tuple[NDArray[np.float64], float, NDArray[np.bool_]]:
    """The dominant plane of a cloud: Open3D RANSAC, then least-squares refits on its inliers
    (:func:`posevox.sensing.plane.plane_lsq`, the bench fit's too).

    The table of a camera-frame cloud is found by Open3D's ``segment_plane`` rather than the
    bench's :func:`posevox.sensing.plane.fit_plane`: the two find tables within 0.1 mm and
    0.05 deg of each other, but a registration downstream of the table's base frame (the
    references of ``bench/real_frames.py import-npz``) moved to another basin with the other
    fit (issue 31), so the references made with this one stay.

    Args:
        points_c: (N, 3+) points (camera frame, metres); NaN rows are ignored.
        distance_m: RANSAC's inlier distance.
        iterations: RANSAC iterations.
        seed: Open3D's random seed (the same cloud gives the same plane).
        where: names the input in errors.

    Returns:
        (normal (3,), offset d, inlier mask (N,)): the plane ``n . p + d = 0`` with ``d >= 0``
        (the normal points to the side the camera's origin is on).

    Raises:
        CalibrationError: fewer than 500 finite points, or no plane with that many inliers.
    """
    import open3d as o3d

    P = np.asarray(points_c, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] < 3:
        raise InputError(f"{where}: expected (N, 3+) points, got shape {P.shape}")
    if not distance_m > 0:
        raise InputError(f"{where}: the RANSAC distance must be positive, got {distance_m}")
    finite = np.isfinite(P[:, :3]).all(axis=1)
    idx = np.flatnonzero(finite)
    if len(idx) < MIN_POINTS:
        raise CalibrationError(f"{where}: {len(idx)} finite points; a plane fit needs at least "
                               f"{MIN_POINTS}")
    Q = P[idx, :3]
    o3d.utility.random.seed(int(seed))
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Q))
    _model, inl = pc.segment_plane(distance_threshold=float(distance_m), ransac_n=3,
                                   num_iterations=int(iterations))
    if len(inl) < MIN_POINTS:
        raise CalibrationError(f"{where}: the largest plane holds {len(inl)} points within "
                               f"{distance_m * 1000:g} mm (fewer than {MIN_POINTS})")
    inside = np.zeros(len(Q), dtype=bool)
    inside[np.asarray(inl)] = True
    thr = distance_m
    for k in range(2):
        n, c = plane_lsq(Q[inside])
        r = Q @ n - n @ c
        if k == 1:
            sig = 1.4826 * float(np.median(np.abs(r[inside] - np.median(r[inside]))))
            thr = min(distance_m, max(3.0 * sig, 1e-4))
        inside = np.abs(r) <= thr
    n, c = plane_lsq(Q[inside])
    d = float(-n @ c)
    if d < 0:
        n, d = -n, -d
    mask = np.zeros(len(P), dtype=bool)
    mask[idx[inside]] = True
    return n, d, mask


def _on_plane(p: NDArray[np.float64], n: NDArray[np.float64], d: float) -> NDArray[np.float64]:
    return p - (n @ p + d) * n


def base_frame_on_plane(
    normal_c: ArrayLike,
    offset_m: float,
    *,
    origin_c: ArrayLike | None = None,
    x_towards_c: ArrayLike | None = None,
    where: str = "plane",
) -> NDArray[np.float64]:
    """``T_c2b`` of the base frame on a plane ``n . p + d = 0`` (camera frame, metres).

    Args:
        normal_c: (3,) the plane's normal (either sign; turned towards the camera).
        offset_m: ``d``.
        origin_c: (3,) a camera-frame point whose projection is the origin; default: where the
            optical axis meets the plane, less half the default workspace along x and y.
        x_towards_c: (3,) a camera-frame point towards which x points (projected); default:
            the image x axis projected onto the plane.
        where: names the input in errors.

    Raises:
        CalibrationError: the optical axis misses the plane (default origin), or the x axis
            is degenerate (perpendicular to the plane, or the two points coincide).
    """
    n = np.asarray(normal_c, dtype=np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    d = float(offset_m)
    if d < 0:
        n, d = -n, -d
    if x_towards_c is not None:
        if origin_c is None:
            raise InputError(f"{where}: an x axis point needs an origin point too")
        o = _on_plane(np.asarray(origin_c, dtype=np.float64).reshape(3), n, d)
        x = _on_plane(np.asarray(x_towards_c, dtype=np.float64).reshape(3), n, d) - o
        if np.linalg.norm(x) < 1e-3:
            raise CalibrationError(f"{where}: the x axis point lies within 1 mm of the origin on "
                                   "the plane")
    else:
        x = np.array([1.0, 0.0, 0.0]) - n[0] * n
        if np.linalg.norm(x) < 0.1:
            raise CalibrationError(f"{where}: the image x axis is nearly perpendicular to the "
                                   "plane; give the origin and x axis points")
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    if origin_c is not None:
        o = _on_plane(np.asarray(origin_c, dtype=np.float64).reshape(3), n, d)
    else:
        if n[2] > -1e-3:  # n . (0, 0, t) + d = 0 needs t = -d / n_z > 0
            raise CalibrationError(f"{where}: the optical axis does not meet the plane in front "
                                   "of the camera; give the origin point")
        centre = np.array([0.0, 0.0, -d / n[2]])
        sx, sy = DEFAULT_WORKSPACE.size_m[:2]
        o = centre - 0.5 * sx * x - 0.5 * sy * y
    T_b2c = T_from_Rt(np.stack([x, y, n], axis=1), o)
    return invert(T_b2c)


def intrinsics_from_organised(
    points_c: ArrayLike, shape: tuple[int, int], *, max_residual_px: float = 0.5
) -> Intrinsics | None:
    """The pinhole intrinsics of an organised cloud, fitted to its own grid.

    Pixel ``(u, v)`` of point ``(x, y, z)`` is ``u = fx x / z + cx``, ``v = fy y / z + cy``; a
    least-squares fit over the finite points gives fx, cx, fy, cy. None where fewer than 100
    points are finite or the fit is off by more than ``max_residual_px`` (not a pinhole grid).
    """
    P = np.asarray(points_c, dtype=np.float64)[:, :3]
    h, w = shape
    if len(P) != h * w:
        return None
    v, u = np.divmod(np.arange(h * w, dtype=np.float64), w)
    ok = np.isfinite(P).all(axis=1) & (P[:, 2] > 0)
    if ok.sum() < 100:
        return None
    out = []
    for pix, c in ((u, 0), (v, 1)):
        A = np.stack([P[ok, c] / P[ok, 2], np.ones(int(ok.sum()))], axis=1)
        (f, c0), *_ = np.linalg.lstsq(A, pix[ok], rcond=None)
        if not f > 0 or np.abs(A @ [f, c0] - pix[ok]).max() > max_residual_px:
            return None
        out.append((float(f), float(c0)))
    return Intrinsics(width=w, height=h, fx=out[0][0], fy=out[1][0], cx=out[0][1], cy=out[1][1])


def _pixel_on_plane(px: ArrayLike, intr: Intrinsics, n: NDArray[np.float64], d: float,
                    what: str, where: str) -> NDArray[np.float64]:
    u, v = (float(c) for c in np.asarray(px, dtype=np.float64).reshape(2))
    ray = intr.rays_c(np.array([u]), np.array([v]))[0]
    denom = float(n @ ray)
    if denom >= -1e-9:
        raise CalibrationError(f"{where}: the ray of the {what} pixel ({u:g}, {v:g}) does not "
                               "meet the plane in front of the camera")
    return np.asarray((-d / denom) * ray, dtype=np.float64)


def calibrate_plane(
    points_c: ArrayLike,
    *,
    origin_c: ArrayLike | None = None,
    x_towards_c: ArrayLike | None = None,
    origin_px: ArrayLike | None = None,
    x_towards_px: ArrayLike | None = None,
    distance_m: float = 0.005,
    max_range_m: float | None = None,
    intrinsics: Intrinsics | None = None,
    seed: int = 0,
    where: str = "cloud",
) -> PlaneCalibrationResult:
    """``T_c2b`` from the dominant plane of one cloud (see the module docstring).

    Args:
        points_c: (N, 3+) the cloud, camera frame, metres (NaN rows ignored).
        origin_c, x_towards_c: camera-frame points for the origin and the x direction (both
            projected onto the plane); defaults as documented.
        origin_px, x_towards_px: the same as pixels (u, v) of the image, whose rays meet the
            plane there (needs ``intrinsics``); instead of the points.
        distance_m: RANSAC's inlier distance.
        max_range_m: ignore points farther than this from the camera (a wall or the floor
            beyond the table).
        intrinsics: the cloud's intrinsics, written into the calibration file where given.
        seed: RANSAC's seed.
        where: names the input in errors and warnings.

    Returns:
        A :class:`PlaneCalibrationResult`.
    """
    P = np.asarray(points_c, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] < 3:
        raise InputError(f"{where}: expected (N, 3+) points, got shape {P.shape}")
    P = P[:, :3]
    if max_range_m is not None:
        with np.errstate(invalid="ignore"):
            P = P[np.linalg.norm(P, axis=1) <= max_range_m]
    n, d, inl = fit_plane_ransac(P, distance_m=distance_m, seed=seed, where=where)
    for px, what in ((origin_px, "origin"), (x_towards_px, "x axis")):
        if px is not None and intrinsics is None:
            raise InputError(f"{where}: the {what} as a pixel needs the cloud's intrinsics (an "
                             "organised cloud, or an RGB-D capture with K)")
    if origin_px is not None:
        assert intrinsics is not None
        origin_c = _pixel_on_plane(origin_px, intrinsics, n, d, "origin", where)
    if x_towards_px is not None:
        assert intrinsics is not None
        x_towards_c = _pixel_on_plane(x_towards_px, intrinsics, n, d, "x axis", where)
    T = base_frame_on_plane(n, d, origin_c=origin_c, x_towards_c=x_towards_c, where=where)
    n_points = int(np.isfinite(P).all(axis=1).sum())
    res = P[inl] @ n + d
    tilt = math.degrees(math.acos(min(1.0, abs(float(n[2])))))
    warnings = []
    share = int(inl.sum()) / max(n_points, 1)
    if share < 0.2:
        warnings.append(f"{where}: the plane holds only {share:.0%} of the points; is the table "
                        "the largest plane in view (a wall or the floor would win)? try "
                        "--max-range-m")
    return PlaneCalibrationResult(T_c2b=T, normal_c=n, offset_m=d, inliers=int(inl.sum()),
                                  n_points=n_points, residuals_m=res, tilt_deg=tilt,
                                  intrinsics=intrinsics, warnings=tuple(warnings))
