"""The offset between the camera's clock and the MoCap's clock, given or estimated.

Convention: ``offset_ns = cloud clock - MoCap clock``, so a cloud stamped ``stamp_ns`` was taken
at MoCap time ``stamp_ns - offset_ns``.

Estimator (:func:`estimate_clock_offset`): the offset that best aligns the *motion* seen by the two
streams. From the clouds, the centroid of the points inside the workspace (base frame, through
``T_c2b``) is taken per frame; whenever the object is moved the centroid moves with it (static
clutter only scales the motion), so ``d_k = |c_{k+1} - c_k|`` is a profile of how much moved
between frames ``k`` and ``k+1``. The MoCap gives the same profile for a trial offset ``o``:
``e_k(o) = |p(t_{k+1} - o) - p(t_k - o)|`` with ``p`` the tracked positions interpolated in time.
The estimate maximises the Pearson correlation of ``d`` and ``e(o)``:

1. coarse: both profiles as speeds on a uniform 10 ms grid, cross-correlated with an FFT over
   every offset that leaves at least half of the shorter stream overlapping;
2. fine: the exact correlation of ``d`` and ``e(o)`` on a 0.5 ms grid within +-3 coarse steps of
   the coarse peak, and a parabola through the best three values.

A recording with pauses between placements (the way the paper collects data) gives sharp peaks;
a score below ``min_score`` means the streams do not share recognisable motion, and a clear
error asks for the offset instead of guessing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.signal import correlate

from posevox.errors import LabellingError
from posevox.frames import apply_T
from posevox.labelling.mocap import MocapTrack
from posevox.sensing.cloud import PointCloud
from posevox.workspace import DEFAULT_WORKSPACE, Workspace

__all__ = ["ClockOffset", "cloud_centroid_b", "estimate_clock_offset"]

_COARSE_NS = 10_000_000
_FINE_NS = 500_000


@dataclass(frozen=True)
class ClockOffset:
    """A clock offset between the streams.

    Attributes:
        offset_ns: cloud clock minus MoCap clock, nanoseconds.
        estimated: False where the user gave it.
        score: the correlation of the two motion profiles at the offset (1 = identical; NaN
            where given).
        n_pairs: consecutive cloud pairs the score was computed on.
    """

    offset_ns: int
    estimated: bool
    score: float = float("nan")
    n_pairs: int = 0


def cloud_centroid_b(
    cloud: PointCloud,
    T_c2b: ArrayLike,
    workspace: Workspace = DEFAULT_WORKSPACE,
    *,
    stride: int = 3,
) -> NDArray[np.float64]:
    """The (3,) centroid (base frame, metres) of a cloud's points inside ``workspace``.

    Every ``stride``-th point is used (the centroid barely changes, the cost does); NaN where no
    point falls inside.
    """
    xyz = cloud.points[::stride, :3]
    xyz = xyz[np.isfinite(xyz).all(axis=1)]
    if xyz.shape[0] == 0:
        return np.full(3, np.nan)
    pts_b = apply_T(T_c2b, xyz.astype(np.float64))
    inside = pts_b[workspace.contains(pts_b)]
    if inside.shape[0] < 10:
        return np.full(3, np.nan)
    return np.asarray(inside.mean(axis=0), dtype=np.float64)


def _positions(track: MocapTrack) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    ok = track.tracked
    if ok.sum() < 2:
        raise LabellingError(f"{track.source}: fewer than 2 tracked MoCap rows")
    return track.stamp_ns[ok].astype(np.float64), track.position_m[ok]


def _p_at(ts: NDArray[np.float64], P: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray:
    out = np.stack([np.interp(t, ts, P[:, a]) for a in range(3)], axis=-1)
    out[(t < ts[0]) | (t > ts[-1])] = np.nan
    return out


def _pearson(a: NDArray[np.float64], b: NDArray[np.float64]) -> tuple[float, int]:
    ok = np.isfinite(a) & np.isfinite(b)
    n = int(ok.sum())
    if n < 5:
        return float("nan"), n
    x, y = a[ok] - a[ok].mean(), b[ok] - b[ok].mean()
    den = float(np.sqrt((x @ x) * (y @ y)))
    return (float(x @ y) / den if den > 0 else float("nan")), n


def estimate_clock_offset(
    track: MocapTrack,
    stamps_ns: ArrayLike,
    centroids_b: ArrayLike,
    *,
    min_score: float = 0.5,
    where: str = "recording",
) -> ClockOffset:
    """Estimate ``offset_ns`` (cloud clock - MoCap clock) from object motion; see the module doc.

    Args:
        track: the MoCap stream (its own clock).
        stamps_ns: (K,) cloud stamps (camera clock), increasing.
        centroids_b: (K, 3) workspace centroids of the clouds (:func:`cloud_centroid_b`), NaN
            where a cloud had none.
        min_score: the smallest correlation accepted.
        where: the recording's name, for messages.

    Raises:
        LabellingError: too few clouds, no motion in either stream, or a score below
            ``min_score``; the message suggests giving the offset.
    """
    t = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    C = np.asarray(centroids_b, dtype=np.float64).reshape(-1, 3)
    hint = "give the offset with --clock-offset-s"
    if t.shape[0] < 10 or C.shape[0] != t.shape[0]:
        raise LabellingError(
            f"{where}: {t.shape[0]} clouds; at least 10 are needed to estimate "
            f"the clock offset ({hint})"
        )
    ts, P = _positions(track)
    d = np.linalg.norm(np.diff(C, axis=0), axis=1)
    dt = np.diff(t).astype(np.float64)
    typical = float(np.median(dt))
    d[dt > 3 * typical] = np.nan  # a gap in the recording is not motion
    if not np.nanstd(d) > 0:
        raise LabellingError(f"{where}: the clouds show no motion to align with the MoCap ({hint})")
    # 1. coarse: speeds on a uniform grid, FFT cross-correlation.
    mid = (t[:-1] + t[1:]) / 2.0
    ok = np.isfinite(d)
    grid_c = np.arange(mid[ok][0], mid[ok][-1], _COARSE_NS)
    v_c = np.interp(grid_c, mid[ok], d[ok] / dt[ok])
    grid_m = np.arange(ts[0] + typical, ts[-1] - typical, _COARSE_NS)
    if grid_m.size < 10 or grid_c.size < 10:
        # name the stream that is short: a truncated MoCap export is not the bag's fault
        short = []
        if grid_m.size < 10:
            need = (2 * typical + 10 * _COARSE_NS) / 1e9
            short.append(f"{track.source}: the MoCap stream covers {(ts[-1] - ts[0]) / 1e9:.2f} s "
                         f"({len(ts)} rows; at least {need:.2f} s needed)")
        if grid_c.size < 10:
            short.append(f"{where}: the clouds cover {(t[-1] - t[0]) / 1e9:.2f} s (at least "
                         f"{10 * _COARSE_NS / 1e9:.2f} s needed)")
        raise LabellingError(
            f"{'; '.join(short)}: too short to align the clocks (a truncated file?); {hint}"
        )
    half = typical / 2
    v_m = (
        np.linalg.norm(_p_at(ts, P, grid_m + half) - _p_at(ts, P, grid_m - half), axis=1) / typical
    )
    a, b = v_c - v_c.mean(), v_m - v_m.mean()
    xc = correlate(a, b, mode="full", method="fft")
    lags = np.arange(-(b.size - 1), a.size)  # grid_c[i] <-> grid_m[i - lag]
    overlap = np.minimum(a.size, lags + b.size) - np.maximum(0, lags)
    need = 0.5 * min(a.size, b.size)
    xc = np.where(overlap >= need, xc / np.maximum(overlap, 1), -np.inf)
    lag = int(lags[int(np.argmax(xc))])
    coarse = float(grid_c[0] - grid_m[0] + lag * _COARSE_NS)

    # 2. fine: exact displacement correlation around the coarse peak.
    def score(o: float) -> tuple[float, int]:
        tf = t.astype(np.float64)
        e = np.linalg.norm(_p_at(ts, P, tf[1:] - o) - _p_at(ts, P, tf[:-1] - o), axis=1)
        return _pearson(d, e)

    offsets = coarse + np.arange(-3 * _COARSE_NS, 3 * _COARSE_NS + 1, _FINE_NS, dtype=np.float64)
    scores = np.array([score(o)[0] for o in offsets])
    if not np.isfinite(scores).any():
        raise LabellingError(f"{where}: the clouds and the MoCap do not overlap in time ({hint})")
    j = int(np.nanargmax(scores))
    best = float(offsets[j])
    if 0 < j < len(offsets) - 1 and np.isfinite(scores[j - 1 : j + 2]).all():
        y0, y1, y2 = scores[j - 1 : j + 2]
        den = y0 - 2 * y1 + y2
        if den < 0:
            best += 0.5 * (y0 - y2) / den * _FINE_NS
    s, n = score(best)
    if not s >= min_score:
        raise LabellingError(
            f"{where}: the cloud and MoCap motion agree poorly at the best offset "
            f"{best / 1e9:.3f} s (correlation {s:.2f} < {min_score}); {hint}"
        )
    return ClockOffset(offset_ns=round(best), estimated=True, score=s, n_pairs=n)
