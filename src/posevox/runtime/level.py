"""Re-levelling: fit the bench plane in each frame and lay it back on z = 0 before voxelising.

The paper's workspace assumes a perfect base frame: the bench at z = 0, its floor 5 cm above.
A real one is a few millimetres and a degree or two off (a table-plane fit, a MoCap ground
plane, a warped board, a camera mount that moved), and the nets see the object's slice above
the floor move by as much: on a real frame a 1 cm height error moved stage 1's answer by 8.7 cm
and a 3.4 degree tilt by 4 cm (issue 7). Where the bench is visible it says where it is, so each
frame can be corrected before voxelising:

1. the base-frame points within ``band_m`` of z = 0 inside the workspace footprint, subsampled
   to at most ``max_points`` (a fixed stride: deterministic);
2. RANSAC over plane hypotheses from point triples (walls and sides, beyond 45 degrees,
   left out), the plane holding most points within ``inlier_m`` wins (Fischler and Bolles
   1981); objects and clutter stand above it and are not inliers;
3. least-squares refits (the smallest principal axis of the inliers), the last one on the
   points within 3 robust sigma of the plane (steps 1-3: the one bench fit,
   :func:`posevox.geometry.bench.fit_bench_plane`);
4. checks: enough inliers, spread over the footprint in both directions (a strip of bench
   cannot fix the tilt about its own axis), tilt and height within bounds; else the frame is
   left as it is, with the reason;
5. the correction :func:`posevox.frames.T_plane_to_xy` (smallest rotation about the plane's
   point under the workspace centre, then the height shift) applied to the points, which are
   then cut to the workspace.

A pose found in the levelled frame goes back with :meth:`LevelCorrection.to_base` (the object
stands on the fitted plane): sideways changes are d (1 - cos tilt), under 1 mm at 4 degrees.

:func:`level_frame` is a pure function of (base-frame points, workspace, options): the live
chain calls it once per frame and shares its output between runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import CloudError
from posevox.frames import T_plane_to_xy
from posevox.geometry.bench import fit_bench_plane
from posevox.runs.config import LevelConfig
from posevox.voxels import points_to_base_in_box, select_in_box
from posevox.workspace import Workspace

__all__ = ["LevelConfig", "LevelCorrection", "bench_correction", "level_box", "level_frame",
           "runtime_level"]

_EYE = tuple(tuple(float(v) for v in r) for r in np.eye(4))


@dataclass(frozen=True)
class LevelCorrection:
    """What re-levelling found in one frame (base frame, metres and degrees).

    Attributes:
        applied: the correction was applied to the points.
        reason: why not (empty when applied).
        dz_m: height of the fitted bench plane above z = 0 under the workspace centre
            (positive: the bench sits higher than the base frame says).
        tilt_deg: angle between the fitted plane's normal and base z.
        slope_x_deg, slope_y_deg: the plane's rise along base x and y (degrees; positive: the
            bench rises towards +x / +y).
        n_band: points within ``band_m`` of z = 0 (all of them, before subsampling).
        n_inliers: of the fitted (subsampled) points, those within ``inlier_m`` of the plane.
        residual_mm: robust standard deviation of the inliers about the plane (1.4826 MAD).
        T_fix: (4, 4) rows, the base -> levelled transform applied (identity when not applied).
        reuse: where a :class:`~posevox.runtime.level_reuse.LevelTracker` levelled the frame,
            whether the kept fit was reused (and its check) or the frame fitted afresh (and
            why); empty where the frame was fitted alone.
        calibration_off: the bench was found, but tilted or raised beyond the correctable
            range (``LevelConfig.max_tilt_deg``, ``max_dz_m``): ``T_c2b`` is plainly wrong, and
            a pose found on such a frame is not given (:meth:`refusal` says why). Uncorrected,
            a ``T_c2b`` turned 6 degrees about y put a lab run's answers 19 cm off (issue 29).
    """

    applied: bool
    reason: str = ""
    dz_m: float = math.nan
    tilt_deg: float = math.nan
    slope_x_deg: float = math.nan
    slope_y_deg: float = math.nan
    n_band: int = 0
    n_inliers: int = 0
    residual_mm: float = math.nan
    T_fix: tuple[tuple[float, ...], ...] = field(default=_EYE, repr=False)
    reuse: str = ""
    calibration_off: bool = False

    def refusal(self) -> str:
        """Why a frame levelled so gets no pose (empty where it gets one): the fitted plane's
        tilt and height against the base frame, and what to do."""
        if not self.calibration_off:
            return ""
        return (f"T_c2b looks wrong: the bench plane was found tilted {self.tilt_deg:.1f} deg "
                f"(rising {self.slope_x_deg:+.1f} deg along x, {self.slope_y_deg:+.1f} deg along "
                f"y) and {self.dz_m * 100:+.1f} cm off z = 0 under the workspace centre, beyond "
                "what re-levelling corrects; calibrate the camera again (posevox calibrate "
                "plane or camera)")

    @property
    def T(self) -> NDArray[np.float64]:
        """``T_fix`` as a (4, 4) array."""
        return np.asarray(self.T_fix, np.float64)

    def to_base(self, x_m: float, y_m: float, yaw_deg: float) -> tuple[float, float, float]:
        """A pose found in the levelled frame, in the caller's base frame: the point (x, y, 0)
        of the levelled bench taken back, its yaw from the object's x axis taken back and
        projected. The identity where no correction was applied (or the pose is NaN)."""
        if not self.applied or not (math.isfinite(x_m) and math.isfinite(y_m)):
            return x_m, y_m, yaw_deg
        T = self.T
        R = T[:3, :3]
        p = R.T @ (np.array([x_m, y_m, 0.0]) - T[:3, 3])
        if not math.isfinite(yaw_deg):
            return float(p[0]), float(p[1]), yaw_deg
        a = math.radians(yaw_deg)
        u = R.T @ np.array([math.cos(a), math.sin(a), 0.0])
        return float(p[0]), float(p[1]), math.degrees(math.atan2(u[1], u[0])) % 360.0

    def from_base(self, x_m: float, y_m: float, yaw_deg: float) -> tuple[float, float, float]:
        """The inverse of :meth:`to_base`: a pose of the caller's base frame (the object on the
        fitted plane under (x, y)) in the levelled frame, e.g. a training label."""
        if not self.applied or not (math.isfinite(x_m) and math.isfinite(y_m)):
            return x_m, y_m, yaw_deg
        T = self.T
        R = T[:3, :3]
        z = -(R[2, 0] * x_m + R[2, 1] * y_m + T[2, 3]) / R[2, 2]  # on the plane
        p = R @ np.array([x_m, y_m, z]) + T[:3, 3]
        if not math.isfinite(yaw_deg):
            return float(p[0]), float(p[1]), yaw_deg
        # the object's x axis lies in the plane and projects on (cos, sin) of the yaw
        a = math.radians(yaw_deg)
        n = R[2]  # the plane's normal in the base frame
        v = np.array([math.cos(a), math.sin(a), 0.0])
        v[2] = -(n[0] * v[0] + n[1] * v[1]) / n[2]
        u = R @ v
        return float(p[0]), float(p[1]), math.degrees(math.atan2(u[1], u[0])) % 360.0

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict (NaN becomes null; ``T_fix`` left out where not applied)."""

        def num(v: float, nd: int = 6) -> float | None:
            return None if not math.isfinite(v) else round(float(v), nd)

        out: dict[str, Any] = {
            "applied": self.applied,
            "reason": self.reason,
            "dz_m": num(self.dz_m),
            "tilt_deg": num(self.tilt_deg, 4),
            "slope_x_deg": num(self.slope_x_deg, 4),
            "slope_y_deg": num(self.slope_y_deg, 4),
            "n_band": self.n_band,
            "n_inliers": self.n_inliers,
            "residual_mm": num(self.residual_mm, 3),
        }
        if self.reuse:
            out["reuse"] = self.reuse
        if self.calibration_off:
            out["calibration_off"] = True
        if self.applied:
            out["T_fix"] = [[round(v, 9) for v in r] for r in self.T_fix]
        return out


def runtime_level(cfg: LevelConfig) -> LevelConfig:
    """A run's re-levelling as the runtime applies it: its options, with the correctable range
    (``max_tilt_deg``, ``max_dz_m``) at least :class:`LevelConfig`'s defaults. The range is a
    check of the calibration, not a property of the training: a run trained while the bound
    was 5 cm corrects what a new run corrects (a bench 5.3 cm off under a ``T_c2b`` turned 6
    degrees about y, issue 29) and refuses the same frames."""
    if not cfg.enabled:
        return cfg
    d = LevelConfig()
    return replace(cfg, max_tilt_deg=max(cfg.max_tilt_deg, d.max_tilt_deg),
                   max_dz_m=max(cfg.max_dz_m, d.max_dz_m))


def level_box(
    workspace: Workspace, cfg: LevelConfig
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The base-frame box (min_m, max_m) a frame must be cut to before :func:`level_frame`:
    the workspace, reaching down to ``-cfg.band_m`` so that the bench is in it (just the
    workspace when levelling is off)."""
    lo = workspace.min_m
    if cfg.enabled:
        lo = (lo[0], lo[1], min(lo[2], -_reach_m(workspace, cfg)))
    return tuple(lo), tuple(workspace.max_m)


def _reach_m(workspace: Workspace, cfg: LevelConfig) -> float:
    """How far below z = 0 the bench can lie in the footprint: the band, or with ``widen`` the
    lowest corner of the steepest and lowest plane that is still corrected."""
    if not cfg.widen:
        return cfg.band_m
    lo, hi = workspace.min_m, workspace.max_m
    half_diag = 0.5 * math.hypot(hi[0] - lo[0], hi[1] - lo[1])
    return cfg.max_dz_m + math.tan(math.radians(cfg.max_tilt_deg)) * half_diag + cfg.inlier_m


def _refuse(reason: str, n_band: int = 0, **kw: Any) -> LevelCorrection:
    return LevelCorrection(False, reason, n_band=n_band, **kw)


def bench_correction(
    points_b: NDArray[np.floating], workspace: Workspace, cfg: LevelConfig
) -> LevelCorrection:
    """Fit the bench plane near z = 0 in a base-frame cloud and return the correction.

    Args:
        points_b: (N, 3+) base-frame points (metres), e.g. cut to :func:`level_box`; points
            outside the workspace footprint or farther than ``cfg.band_m`` from z = 0 are
            ignored, NaN rows too.
        workspace: the workspace: its footprint holds the bench, its centre is the pivot.
        cfg: the options (:class:`~posevox.runs.config.LevelConfig`).

    Returns:
        A :class:`LevelCorrection` of the plane of
        :func:`posevox.geometry.bench.fit_bench_plane`; ``applied`` False with the reason where
        the frame shows too little bench, or a plane beyond the bounds.
    """
    P = np.asarray(points_b)
    if P.ndim != 2 or P.shape[1] < 3:
        raise CloudError(f"level: expected an (N, 3+) array of base-frame points, got {P.shape}")
    if not cfg.enabled:
        return _refuse("off")
    lo, hi = workspace.min_m, workspace.max_m
    fit = fit_bench_plane(P, lo, hi, band_m=cfg.band_m, inlier_m=cfg.inlier_m,
                          iterations=cfg.iterations, max_points=cfg.max_points,
                          min_band=cfg.min_inliers, widen=cfg.widen, seed=0)
    n_band = fit.n_band
    if n_band < cfg.min_inliers:
        return _refuse(
            f"no bench: {n_band} points within {cfg.band_m * 100:g} cm of z = 0 in the "
            f"workspace footprint (< {cfg.min_inliers})", n_band)
    if fit.plane is None:
        return _refuse("no level plane among the band's points (only walls and sides)", n_band)
    Q, normal, centre, inl = fit.points, fit.plane.normal, fit.plane.centre, fit.plane.inliers
    stride = fit.stride
    m = len(Q)
    n_in = int((np.abs((Q - centre) @ normal) <= cfg.inlier_m).sum())
    r = (Q[inl] - centre) @ normal
    resid_mm = float(1.4826 * np.median(np.abs(r - np.median(r)))) * 1e3 if len(r) else math.nan
    cx = 0.5 * (lo[0] + hi[0])
    cy = 0.5 * (lo[1] + hi[1])
    # the plane: normal . (p - centre) = 0  ->  z(x, y)
    dz = float(centre[2] - (normal[0] * (cx - centre[0]) + normal[1] * (cy - centre[1]))
               / normal[2])
    tilt = float(math.degrees(math.acos(min(1.0, float(normal[2])))))
    sx = float(math.degrees(math.atan2(-normal[0], normal[2])))
    sy = float(math.degrees(math.atan2(-normal[1], normal[2])))
    stats: dict[str, Any] = {"dz_m": dz, "tilt_deg": tilt, "slope_x_deg": sx,
                             "slope_y_deg": sy, "n_inliers": n_in, "residual_mm": resid_mm}
    need = max(cfg.min_inliers // stride, 3) if stride > 1 else cfg.min_inliers
    if n_in < need:
        return _refuse(f"bench plane not found: the best plane holds {n_in} of {m} band points "
                       f"(< {need})", n_band, **stats)
    xy = Q[inl, :2]
    d = xy - xy.mean(axis=0)
    spread = float(np.sqrt(max(np.linalg.eigvalsh(d.T @ d / len(d))[0], 0.0)))
    if spread < cfg.min_spread_m:
        return _refuse(f"bench seen over too narrow an area (spread {spread * 100:.1f} cm < "
                       f"{cfg.min_spread_m * 100:g} cm): tilt not measurable", n_band, **stats)
    if tilt > cfg.max_tilt_deg or abs(dz) > cfg.max_dz_m:
        return _refuse(f"bench plane beyond the correctable range (height {dz * 100:+.1f} cm, "
                       f"tilt {tilt:.1f} deg; at most {cfg.max_dz_m * 100:g} cm, "
                       f"{cfg.max_tilt_deg:g} deg): check the calibration", n_band,
                       calibration_off=True, **stats)
    T = T_plane_to_xy(normal, (cx, cy, dz))
    return LevelCorrection(True, "", n_band=n_band,
                           T_fix=tuple(tuple(float(v) for v in row) for row in T), **stats)


def level_frame(
    points_b: NDArray[np.floating], workspace: Workspace, cfg: LevelConfig
) -> tuple[NDArray[np.float32], LevelCorrection]:
    """Re-level one frame: fit the bench, correct the points, cut them to the workspace.

    Args:
        points_b: (N, 6) base-frame XYZRGB points (metres), cut to :func:`level_box` (points
            beyond it are cut away all the same).
        workspace: the workspace (footprint, floor, pivot).
        cfg: the options; ``cfg.enabled`` False only cuts to the workspace.

    Returns:
        (points, correction): the (M, 6) float32 points inside the workspace after the
        correction (or without one where it was not applied) and the
        :class:`LevelCorrection`.
    """
    P = np.asarray(points_b)
    if P.ndim != 2 or P.shape[1] != 6:
        raise CloudError(f"level: expected an (N, 6) XYZRGB array, got {P.shape}")
    corr = bench_correction(P, workspace, cfg)
    if not corr.applied:
        return select_in_box(P, workspace.min_m, workspace.max_m), corr
    return points_to_base_in_box(P, corr.T, workspace.min_m, workspace.max_m), corr
