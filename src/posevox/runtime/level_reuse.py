"""The bench-plane fit reused over the frames of one camera while the camera and the bench stay
where they were (the live chain; issue 18).

:func:`posevox.runtime.level.level_frame` fits the bench afresh on every frame: RANSAC over
point triples and three least-squares refits, 3-6 ms a Kinect v2 frame on one core, the largest
stage after the nets. A camera on a stand and a bench do not move between frames, so
:class:`LevelTracker` fits once and then only checks each frame against the plane it holds:

1. every k-th point of the frame within ``band_m`` of the kept plane (k chosen so that about
   ``check_points`` of them are bench), in one pass;
2. of those, the share within ``inlier_m`` of the plane, their median distance from it
   (offset), their robust spread (1.4826 MAD) and the tilt of their least-squares plane against
   the kept one;
3. the frame is fitted again (:func:`~posevox.runtime.level.level_frame`) when the offset or
   the tilt exceed their bounds, when the spread grows or the inlier share falls by more than
   their ratios against the same check on the frame of the fit, or every ``every`` frames;
   else the kept correction is applied.

A frame whose plane moved by more than about a millimetre or a tenth of a degree is refitted
on that frame, so the reused correction is within the fit's own noise of a fresh one (the fit
of one frame to the next moves by hundredths of a millimetre here). The line says which:
``LevelCorrection.reuse``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba
import numpy as np
from numpy.typing import NDArray

from posevox.errors import ConfigError
from posevox.runs.config import LevelConfig
from posevox.runtime.level import LevelCorrection, level_frame
from posevox.voxels import points_to_base_in_box
from posevox.workspace import Workspace

__all__ = ["LevelReuse", "LevelTracker", "PlaneCheck", "check_plane"]


@dataclass(frozen=True)
class LevelReuse:
    """When a kept bench-plane fit is used again (:class:`LevelTracker`).

    Attributes:
        every: fit afresh at least every this many frames (1: every frame, no reuse).
        max_offset_m: the check's inliers lie a median of at most this from the kept plane.
        max_tilt_deg: the check's least-squares plane is tilted at most this against it.
        max_spread_ratio: their robust spread is at most this times that of the same check on
            the fitted frame.
        min_share_ratio: their share among the band's points is at least this times the
            fitted frame's.
        check_points: about this many bench points are checked per frame.
    """

    every: int = 30
    max_offset_m: float = 0.001
    max_tilt_deg: float = 0.1
    max_spread_ratio: float = 1.5
    min_share_ratio: float = 0.9
    check_points: int = 1000

    def __post_init__(self) -> None:
        if not (self.every >= 1 and self.max_offset_m > 0 and self.max_tilt_deg > 0
                and self.max_spread_ratio >= 1.0 and 0.0 < self.min_share_ratio <= 1.0
                and self.check_points >= 50):
            raise ConfigError(
                "level reuse: need every >= 1, max_offset_m > 0, max_tilt_deg > 0, "
                f"max_spread_ratio >= 1, 0 < min_share_ratio <= 1, check_points >= 50: {self}"
            )


@dataclass(frozen=True)
class PlaneCheck:
    """One frame against a kept plane (:func:`check_plane`; metres and degrees).

    Attributes:
        n_band: checked points within the band of the plane.
        share: of those, the share within ``inlier_m`` of it.
        offset_m: the inliers' median signed distance from it (along its normal).
        spread_m: their robust standard deviation about that median (1.4826 MAD).
        tilt_deg: the angle between their least-squares plane and it (NaN: too few).
    """

    n_band: int
    share: float
    offset_m: float
    spread_m: float
    tilt_deg: float


@numba.njit(cache=True, nogil=True)
def _band_sample_nb(
    P: NDArray[np.float32], plane: NDArray[np.float64], lo: NDArray[np.float64],
    hi: NDArray[np.float64], band: float, stride: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    # every stride-th row within the footprint and |n . p - d| <= band: (K, 3) points, (K,) d
    n_max = (P.shape[0] + stride - 1) // stride
    pts = np.empty((n_max, 3), np.float64)
    dist = np.empty(n_max, np.float64)
    k = 0
    for i in range(0, P.shape[0], stride):
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        if not (x >= lo[0] and x < hi[0] and y >= lo[1] and y < hi[1]):
            continue  # NaN fails too
        d = plane[0] * x + plane[1] * y + plane[2] * z - plane[3]
        if abs(d) <= band:
            pts[k, 0] = x
            pts[k, 1] = y
            pts[k, 2] = z
            dist[k] = d
            k += 1
    return pts[:k], dist[:k]


def _plane_of(corr: LevelCorrection) -> NDArray[np.float64]:
    """(n_x, n_y, n_z, d) of the bench plane a correction lays on z = 0, base frame."""
    R = corr.T[:3, :3]
    t = corr.T[:3, 3]
    n = R[2]  # the levelled z axis in the base frame
    return np.r_[n, -t[2]]


def check_plane(
    points_b: NDArray[np.floating], plane: NDArray[np.float64], workspace: Workspace,
    cfg: LevelConfig, stride: int,
) -> PlaneCheck:
    """Check a base-frame cloud against a bench plane ``n . p = d`` (``plane`` (4,), unit
    ``n``): every ``stride``-th point within ``cfg.band_m`` of it inside the workspace
    footprint (see :class:`PlaneCheck`)."""
    P = np.ascontiguousarray(points_b, dtype=np.float32)
    lo = np.asarray(workspace.min_m[:2], np.float64)
    hi = np.asarray(workspace.max_m[:2], np.float64)
    pts, d = _band_sample_nb(P, np.asarray(plane, np.float64), lo, hi, float(cfg.band_m),
                             max(1, int(stride)))
    inl = np.abs(d) <= cfg.inlier_m
    n_in = int(inl.sum())
    if n_in < 3:
        return PlaneCheck(len(d), n_in / max(len(d), 1), math.nan, math.nan, math.nan)
    di = d[inl]
    med = float(np.median(di))
    spread = 1.4826 * float(np.median(np.abs(di - med)))
    Q = pts[inl]
    C = Q - Q.mean(axis=0)
    _, vecs = np.linalg.eigh(C.T @ C)
    normal = vecs[:, 0]
    cos_t = abs(float(normal @ plane[:3]))
    tilt = math.degrees(math.acos(min(1.0, cos_t)))
    return PlaneCheck(len(d), n_in / len(d), med, spread, tilt)


class LevelTracker:
    """Re-levelling of one camera's frames with the fit reused (see the module docstring).

    Args:
        workspace, cfg: as :func:`~posevox.runtime.level.level_frame`.
        reuse: when the kept fit is used again (:class:`LevelReuse`).
    """

    def __init__(self, workspace: Workspace, cfg: LevelConfig, reuse: LevelReuse) -> None:
        self.workspace = workspace
        self.cfg = cfg
        self.reuse = reuse
        self.kept: LevelCorrection | None = None
        self.base_check: PlaneCheck | None = None
        self.stride = 1
        self.age = 0  # frames since the kept fit

    def reset(self) -> None:
        """Forget the kept fit: the next frame is fitted afresh."""
        self.kept = None
        self.base_check = None

    def __call__(
        self, points_b: NDArray[np.floating]
    ) -> tuple[NDArray[np.float32], LevelCorrection]:
        """Re-level one frame: (N, 6) base-frame points cut to
        :func:`~posevox.runtime.level.level_box` -> the (M, 6) float32 points inside the
        workspace and the correction, as :func:`~posevox.runtime.level.level_frame` gives them;
        ``LevelCorrection.reuse`` says whether the kept fit was used and why not."""
        if not self.cfg.enabled:
            return level_frame(points_b, self.workspace, self.cfg)
        why = self._why_refit(points_b)
        if why is None:
            assert self.kept is not None
            self.age += 1
            c = self._last
            note = (f"reused: fitted {self.age} frame(s) ago; offset "
                    f"{c.offset_m * 1e3:+.2f} mm, tilt {c.tilt_deg:.3f} deg, spread "
                    f"x{c.spread_m / max(self._base.spread_m, 1e-9):.2f}, share "
                    f"x{c.share / max(self._base.share, 1e-9):.2f}")
            out = points_to_base_in_box(points_b, self.kept.T, self.workspace.min_m,
                                        self.workspace.max_m)
            return out, replace(self.kept, reuse=note)
        out, corr = level_frame(points_b, self.workspace, self.cfg)
        self.reset()
        self.age = 0
        if corr.applied:
            self.kept = corr
            self.stride = max(1, corr.n_band // self.reuse.check_points)
            self.base_check = check_plane(points_b, _plane_of(corr), self.workspace, self.cfg,
                                          self.stride)
        return out, replace(corr, reuse=f"fitted: {why}")

    @property
    def _base(self) -> PlaneCheck:
        assert self.base_check is not None
        return self.base_check

    def _why_refit(self, points_b: NDArray[np.floating]) -> str | None:
        """Why this frame is fitted afresh, or None to reuse the kept fit."""
        r = self.reuse
        if self.kept is None or self.base_check is None:
            return "no fit kept" if self.kept is None else "no check"
        if self.age + 1 >= r.every:
            return f"every {r.every} frames"
        c = check_plane(points_b, _plane_of(self.kept), self.workspace, self.cfg, self.stride)
        self._last = c
        b = self.base_check
        if not (c.n_band >= 3 and math.isfinite(c.offset_m)):
            return f"only {c.n_band} bench points near the kept plane"
        if abs(c.offset_m) > r.max_offset_m:
            return f"moved: offset {c.offset_m * 1e3:+.2f} mm (> {r.max_offset_m * 1e3:g} mm)"
        if not c.tilt_deg <= r.max_tilt_deg:
            return f"moved: tilt {c.tilt_deg:.3f} deg (> {r.max_tilt_deg:g} deg)"
        if c.spread_m > r.max_spread_ratio * max(b.spread_m, 1e-4):
            return (f"moved: spread {c.spread_m * 1e3:.2f} mm (> {r.max_spread_ratio:g} x "
                    f"{b.spread_m * 1e3:.2f} mm)")
        if c.share < r.min_share_ratio * b.share:
            return f"moved: inlier share {c.share:.2f} (< {r.min_share_ratio:g} x {b.share:.2f})"
        return None
