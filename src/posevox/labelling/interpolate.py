"""The rigid body's pose at a cloud's stamp, and whether that pose is a trustworthy label.

For each query time ``t`` (on the MoCap clock) :func:`label_poses` takes the MoCap rows just
before and just after ``t`` and decides, in this order:

``mocap_too_far``
    ``t`` is outside the stream, or the rows around it are more than ``max_gap_s`` apart (a
    dropout: the nearest MoCap sample is too far in time to interpolate).
``tracking_lost``
    one of the two rows has no pose (the body was not tracked), or the tracked rows within
    ``motion_window_s`` of ``t`` span less than ``motion_window_s`` in total, too little to tell
    whether the body was still.
``moving``
    the least-squares linear velocity of the tracked rows within ``+-motion_window_s`` exceeds
    ``max_speed_m_s``, or their angular velocity exceeds ``max_angular_speed_deg_s``. A fit over
    the window rather than a difference of neighbouring rows keeps MoCap noise (0.2 mm per
    marker at 120 Hz would otherwise read as 30 mm/s) far below the threshold.
``tilted``
    the body's z axis is more than ``max_tilt_deg`` from the base z axis: not standing upright,
    so (x, y, yaw) does not describe its pose.

Otherwise the pose is the linear interpolation of the two positions and the SLERP of the two
orientations, and the label is ``(x, y, yaw)`` of that pose (yaw of the body's x axis about base
z; 0 where the body is as it was when the rigid body was defined).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from posevox.errors import ConfigError
from posevox.frames import tilt_deg_from_T
from posevox.labelling.mocap import MocapTrack

__all__ = ["DROP_REASONS", "MotionLimits", "PoseLabels", "label_poses", "poses_at"]

DROP_REASONS = ("mocap_too_far", "tracking_lost", "moving", "tilted")


@dataclass(frozen=True)
class MotionLimits:
    """When an interpolated MoCap pose is kept as a label.

    Attributes:
        max_gap_s: the rows before and after a stamp must be at most this far apart (seconds).
        motion_window_s: half-width of the window over which velocity is fitted (seconds).
        max_speed_m_s: largest kept linear speed of the rigid body (metres per second).
        max_angular_speed_deg_s: largest kept angular speed (degrees per second).
        max_tilt_deg: largest kept angle between the body's z axis and the base z axis.
    """

    max_gap_s: float = 0.025
    motion_window_s: float = 0.1
    max_speed_m_s: float = 0.02
    max_angular_speed_deg_s: float = 10.0
    max_tilt_deg: float = 5.0

    def __post_init__(self) -> None:
        for name in ("max_gap_s", "motion_window_s", "max_speed_m_s", "max_angular_speed_deg_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"labelling.{name} must be positive, got {getattr(self, name)}")
        if not 0 < self.max_tilt_deg <= 180:
            raise ConfigError(
                f"labelling.max_tilt_deg must be in (0, 180], got {self.max_tilt_deg}"
            )


@dataclass
class PoseLabels:
    """The outcome for M query times.

    Attributes:
        T_o2b: (M, 4, 4) interpolated body poses, base frame (NaN where no pose could be made).
        reason: (M,) object array: None where kept, else one of :data:`DROP_REASONS`.
        speed_m_s: (M,) fitted linear speed (NaN where not measured).
        angular_speed_deg_s: (M,) fitted angular speed (NaN where not measured).
        tilt_deg: (M,) tilt of the body's z axis (NaN where no pose).
        dt_s: (M,) distance in time to the nearest MoCap row (seconds).
    """

    T_o2b: NDArray[np.float64]
    reason: NDArray[np.object_]
    speed_m_s: NDArray[np.float64]
    angular_speed_deg_s: NDArray[np.float64]
    tilt_deg: NDArray[np.float64]
    dt_s: NDArray[np.float64]

    @property
    def kept(self) -> NDArray[np.bool_]:
        """(M,) True where the pose is a label."""
        return np.array([r is None for r in self.reason], dtype=bool)

    def counts(self) -> dict[str, int]:
        """Dropped samples per reason (every reason present, zero included)."""
        return {r: int(sum(1 for x in self.reason if x == r)) for r in DROP_REASONS}


def _bracket(stamps: NDArray[np.int64], t: NDArray[np.int64]) -> tuple[NDArray, NDArray]:
    i1 = np.searchsorted(stamps, t, side="left")
    i1c = np.clip(i1, 0, len(stamps) - 1)
    exact = stamps[i1c] == t
    i0 = np.where(exact, i1c, np.clip(i1 - 1, 0, len(stamps) - 1))
    return i0, i1c


def poses_at(track: MocapTrack, t_ns: ArrayLike) -> NDArray[np.float64]:
    """(M, 4, 4) poses at MoCap-clock times ``t_ns``, interpolated between tracked rows only.

    Position is linear and rotation SLERP between the nearest tracked rows before and after;
    NaN outside the tracked span. Used for motion signals; labels use :func:`label_poses`.
    """
    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    ok = track.tracked
    out = np.full((t.shape[0], 4, 4), np.nan)
    if ok.sum() < 2:
        return out
    s = track.stamp_ns[ok]
    P = track.position_m[ok]
    Q = track.quat_xyzw[ok]
    inside = (t >= s[0]) & (t <= s[-1])
    i0, i1 = _bracket(s, t[inside])
    out[inside] = _interp(s, P, Q, i0, i1, t[inside])
    return out


def _interp(
    s: NDArray[np.int64],
    P: NDArray[np.float64],
    Q: NDArray[np.float64],
    i0: NDArray[np.int64],
    i1: NDArray[np.int64],
    t: NDArray[np.int64],
) -> NDArray[np.float64]:
    span = (s[i1] - s[i0]).astype(np.float64)
    w = np.where(span > 0, (t - s[i0]) / np.where(span > 0, span, 1.0), 0.0)
    out = np.tile(np.eye(4), (len(t), 1, 1))
    if len(t) == 0:
        return out
    out[:, :3, 3] = P[i0] + w[:, None] * (P[i1] - P[i0])
    r0 = Rotation.from_quat(Q[i0])
    delta = (r0.inv() * Rotation.from_quat(Q[i1])).as_rotvec()
    out[:, :3, :3] = (r0 * Rotation.from_rotvec(delta * w[:, None])).as_matrix()
    return out


def _velocity(t_s: NDArray[np.float64], Y: NDArray[np.float64]) -> NDArray[np.float64]:
    tc = t_s - t_s.mean()
    return np.asarray((tc[:, None] * (Y - Y.mean(axis=0))).sum(axis=0) / (tc @ tc))


def label_poses(track: MocapTrack, t_ns: ArrayLike, limits: MotionLimits) -> PoseLabels:
    """Interpolated poses and keep/drop decisions at MoCap-clock times ``t_ns`` (ns, shape (M,)).

    See the module docstring for the rules and their order.
    """
    t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    m = t.shape[0]
    s = track.stamp_ns
    ok = track.tracked
    T = np.full((m, 4, 4), np.nan)
    reason = np.full(m, None, dtype=object)
    speed = np.full(m, np.nan)
    omega = np.full(m, np.nan)
    tilt = np.full(m, np.nan)
    i0, i1 = _bracket(s, t)
    near = np.minimum(np.abs(t - s[i0]), np.abs(s[i1] - t)) / 1e9
    gap_ns = limits.max_gap_s * 1e9
    win_ns = round(limits.motion_window_s * 1e9)
    for k in range(m):
        if t[k] < s[0] or t[k] > s[-1] or s[i1[k]] - s[i0[k]] > gap_ns:
            reason[k] = "mocap_too_far"
            continue
        if not (ok[i0[k]] and ok[i1[k]]):
            reason[k] = "tracking_lost"
            continue
        T[k] = _interp(
            s, track.position_m, track.quat_xyzw, i0[k : k + 1], i1[k : k + 1], t[k : k + 1]
        )[0]
        R = T[k, :3, :3]
        tilt[k] = float(tilt_deg_from_T(T[k]))
        lo = np.searchsorted(s, t[k] - win_ns, side="left")
        hi = np.searchsorted(s, t[k] + win_ns, side="right")
        sel = np.arange(lo, hi)[ok[lo:hi]]
        if sel.size < 3 or s[sel[-1]] - s[sel[0]] < win_ns:
            reason[k] = "tracking_lost"
            continue
        ts = (s[sel] - t[k]) / 1e9
        speed[k] = float(np.linalg.norm(_velocity(ts, track.position_m[sel])))
        rel = (Rotation.from_matrix(R).inv() * Rotation.from_quat(track.quat_xyzw[sel])).as_rotvec()
        omega[k] = float(np.degrees(np.linalg.norm(_velocity(ts, rel))))
        if speed[k] > limits.max_speed_m_s or omega[k] > limits.max_angular_speed_deg_s:
            reason[k] = "moving"
        elif tilt[k] > limits.max_tilt_deg:
            reason[k] = "tilted"
    return PoseLabels(
        T_o2b=T, reason=reason, speed_m_s=speed, angular_speed_deg_s=omega, tilt_deg=tilt, dt_s=near
    )
