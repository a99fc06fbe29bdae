"""The bench-plane fit reused over the frames of one camera while the camera and the bench stay
where they were (the live chain; issue 18).

:func:`posevox.runtime.level.level_frame` fits the bench afresh on every frame: RANSAC over
point triples and three least-squares refits, 3-6 ms a Kinect v2 frame on one core, the largest
stage after the nets. A camera on a stand and a bench do not move between frames, so
:class:`LevelTracker` fits once and then only checks each frame against the plane it holds:

1. in one pass, the frame levelled by the kept fit (the points of the workspace, as a fresh
   :func:`~posevox.runtime.level.level_frame` with that fit gives them) and every k-th point
   within ``band_m`` of the kept plane (k chosen so that about ``check_points`` of them are
   bench);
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

While a fit is kept, the live chain hands the tracker the camera's cloud itself
(:meth:`LevelTracker.from_camera`): the kept correction composed with ``T_c2b`` takes every
point to the levelled frame in the one pass that would otherwise make the base-frame cloud, so
a frame costs one pass over its points instead of two (issue 18).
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
from posevox.runtime.pipeline import stage_timer
from posevox.voxels.grid import kept_points_nb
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
def _apply_and_sample_nb(
    P: NDArray[np.float32], M: NDArray[np.float64], lo: NDArray[np.float64],
    hi: NDArray[np.float64], band: float, stride: int,
) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    # one pass: every point through M (base -> levelled, or camera -> levelled), those in
    # [lo, hi) kept as points_to_base_in_box keeps them (the same float64 expressions, so the
    # same bits), and every stride-th of the points within the footprint and |z| <= band of
    # the levelled frame, where the kept plane is z = 0, sampled for the check (counted among
    # those points: the same sample from a camera-frame cloud as from its base-frame cut)
    n = P.shape[0]
    keep = np.empty(n, np.int64)
    xyz = np.empty((n, 3), np.float32)
    sample = np.empty((n // stride + 1, 3), np.float64)
    k = 0
    m = 0
    c = 0
    for i in range(n):
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        bx = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]
        by = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]
        bz = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]
        # NaN fails every comparison: no-return points are dropped here
        if bx >= lo[0] and bx < hi[0] and by >= lo[1] and by < hi[1]:
            if bz >= lo[2] and bz < hi[2]:
                keep[k] = i
                xyz[k, 0] = bx
                xyz[k, 1] = by
                xyz[k, 2] = bz
                k += 1
            if abs(bz) <= band:
                if c % stride == 0:
                    sample[m, 0] = bx
                    sample[m, 1] = by
                    sample[m, 2] = bz
                    m += 1
                c += 1
    return kept_points_nb(P, keep, xyz, k), sample[:m]


@numba.njit(cache=True, nogil=True)
def _check_nb(
    sample: NDArray[np.float64], inlier_m: float
) -> tuple[int, float, float, NDArray[np.float64]]:
    # the inliers' count, median signed distance, 1.4826 MAD and the 3 x 3 scatter matrix
    # of their coordinates about their mean
    d = sample[:, 2]
    inl = np.abs(d) <= inlier_m
    n_in = int(inl.sum())
    scatter = np.zeros((3, 3), np.float64)
    if n_in < 3:
        return n_in, math.nan, math.nan, scatter
    di = d[inl]
    med = np.median(di)
    spread = 1.4826 * np.median(np.abs(di - med))
    Q = sample[inl]
    mean = np.zeros(3, np.float64)
    for i in range(n_in):
        for a in range(3):
            mean[a] += Q[i, a]
    mean /= n_in
    for i in range(n_in):
        for a in range(3):
            for b in range(3):
                scatter[a, b] += (Q[i, a] - mean[a]) * (Q[i, b] - mean[b])
    return n_in, med, spread, scatter


def _check(sample: NDArray[np.float64], cfg: LevelConfig) -> PlaneCheck:
    """The check of a kept plane from the band's points in its levelled frame (z: the signed
    distance from the plane)."""
    n = len(sample)
    n_in, med, spread, scatter = _check_nb(np.ascontiguousarray(sample, np.float64),
                                           float(cfg.inlier_m))
    if n_in < 3:
        return PlaneCheck(n, n_in / max(n, 1), math.nan, math.nan, math.nan)
    _, vecs = np.linalg.eigh(scatter)
    tilt = math.degrees(math.acos(min(1.0, abs(float(vecs[2, 0])))))
    return PlaneCheck(n, n_in / n, float(med), float(spread), tilt)


def _levelled_pass(
    points: NDArray[np.floating], M: NDArray[np.float64], workspace: Workspace,
    cfg: LevelConfig, stride: int,
) -> tuple[NDArray[np.float32], NDArray[np.float64]]:
    """``points`` through ``M`` (to the levelled frame): those in the workspace, and the band's
    sample for the check (:func:`_apply_and_sample_nb`)."""
    P = np.ascontiguousarray(points, dtype=np.float32)
    lo = np.asarray(workspace.min_m, np.float64)
    hi = np.asarray(workspace.max_m, np.float64)
    # the sample reaches below the workspace floor: the footprint in x, y, the band in z
    return _apply_and_sample_nb(P, np.asarray(M, np.float64), lo, hi, float(cfg.band_m),
                                max(1, int(stride)))


def _apply(
    points_b: NDArray[np.floating], T_fix: NDArray[np.float64], workspace: Workspace,
    cfg: LevelConfig, stride: int,
) -> tuple[NDArray[np.float32], PlaneCheck]:
    out, sample = _levelled_pass(points_b, T_fix, workspace, cfg, stride)
    return out, _check(sample, cfg)


def check_plane(
    points_b: NDArray[np.floating], T_fix: NDArray[np.float64], workspace: Workspace,
    cfg: LevelConfig, stride: int,
) -> PlaneCheck:
    """Check a base-frame cloud against the bench plane that ``T_fix`` (base -> levelled)
    lays on z = 0: every ``stride``-th point within ``cfg.band_m`` of it inside the workspace
    footprint (see :class:`PlaneCheck`)."""
    return _apply(points_b, T_fix, workspace, cfg, stride)[1]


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
        why = self._why_not_kept()
        if why is None:
            out, c = _apply(points_b, self.kept_T, self.workspace, self.cfg, self.stride)
            why = self._moved(c)
            if why is None:
                return self._reused(out, c)
        out, corr = level_frame(points_b, self.workspace, self.cfg)
        self.reset()
        self.age = 0
        if corr.applied:
            self.kept = corr
            self.stride = max(1, corr.n_band // self.reuse.check_points)
            self.base_check = check_plane(points_b, corr.T, self.workspace, self.cfg,
                                          self.stride)
        return out, replace(corr, reuse=f"fitted: {why}")

    def from_camera(
        self, points_c: NDArray[np.floating], T_c2b: NDArray[np.float64],
        times_ms: dict[str, float] | None = None,
    ) -> tuple[NDArray[np.float32], LevelCorrection] | None:
        """:meth:`__call__` on the (N, 6) camera-frame cloud itself, in one pass: the kept
        correction composed with ``T_c2b`` moves every point straight into the levelled frame
        (no base-frame cloud is made), the points of the workspace kept and the band's sampled
        for the check. None where the kept fit cannot serve this frame (none kept, a refit due,
        or the check says the plane moved): the caller moves the frame to the base frame and
        calls the tracker, which fits it afresh. ``times_ms`` gets the pass as ``to_base`` and
        the check as ``level``.

        The points are those of ``to_base`` then :meth:`__call__` within float32 rounding (one
        transform in float64 instead of two with a float32 cloud between)."""
        if not self.cfg.enabled or self._why_not_kept() is not None:
            return None
        with stage_timer(times_ms, "to_base"):
            M = self.kept_T @ np.asarray(T_c2b, np.float64)
            out, sample = _levelled_pass(points_c, M, self.workspace, self.cfg, self.stride)
        with stage_timer(times_ms, "level"):
            c = _check(sample, self.cfg)
            if self._moved(c) is not None:
                return None
            return self._reused(out, c)

    @property
    def kept_T(self) -> NDArray[np.float64]:
        """The kept correction (base -> levelled)."""
        assert self.kept is not None
        return np.asarray(self.kept.T, np.float64)

    @property
    def _base(self) -> PlaneCheck:
        assert self.base_check is not None
        return self.base_check

    def _reused(self, out: NDArray[np.float32], c: PlaneCheck
                ) -> tuple[NDArray[np.float32], LevelCorrection]:
        assert self.kept is not None
        self.age += 1
        note = (f"reused: fitted {self.age} frame(s) ago; offset "
                f"{c.offset_m * 1e3:+.2f} mm, tilt {c.tilt_deg:.3f} deg, spread "
                f"x{c.spread_m / max(self._base.spread_m, 1e-9):.2f}, share "
                f"x{c.share / max(self._base.share, 1e-9):.2f}")
        return out, replace(self.kept, reuse=note)

    def _why_not_kept(self) -> str | None:
        """Why the kept fit cannot serve the next frame whatever its points (None: it may)."""
        if self.kept is None or self.base_check is None:
            return "no fit kept" if self.kept is None else "no check"
        if self.age + 1 >= self.reuse.every:
            return f"every {self.reuse.every} frames"
        return None

    def _moved(self, c: PlaneCheck) -> str | None:
        """Why a frame's check says the plane moved (None: it stayed)."""
        r, b = self.reuse, self._base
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
