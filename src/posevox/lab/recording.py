"""A simulated data-collection session, recorded as real hardware would record it.

As in the paper, the marked object is placed at a random pose on the bench, left still for a
while, then moved (slid and turned, a minimum-jerk motion) to the next pose. Two streams record
it on two clocks:

* the Kinect: organised clouds at ``cloud_rate_hz``, written to a ROS bag (ROS 1, or ROS 2 with
  sqlite3 or MCAP storage) on ``/kinect2/sd/points`` in iai_kinect2's layout, stamped with the
  camera PC's clock;
* the MoCap: the rigid body's pose at ``mocap_rate_hz`` (the lab's markers measured with noise
  and fitted, as a real rigid body is), as a Motive CSV export (take time, y up) or a plain CSV
  (its own epoch clock, z up), with a stretch of lost tracking (empty cells) and a dropout (rows
  missing) in some rest periods, and one placement where the object leans (tilted).

Every frame is the lab's own capture of the object (:meth:`Lab.capture`: its markers as voids and
the sensor effects, leaning or not), among ``lab.n_distractors`` distractors that stand still for
the whole session, as clutter on a real bench does; the object's rests and moves keep clear of
them.

``truth.json`` holds the true camera pose, the true clock offset and, per cloud, the true pose at
the capture instant with what happened then, for tests to compare against.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from posevox._io import atomic_write_json
from posevox.config import config_to_dict
from posevox.errors import ConfigError
from posevox.frames import T_from_Rt, angle_diff_deg, tilt_deg_from_T
from posevox.lab.lab import DistractorLayout, Lab, LabConfig
from posevox.lab.mocap import mocap_pose
from posevox.lab.scene import footprint_xy, sample_upright_pose
from posevox.labelling.mocap import MocapTrack, write_motive_csv, write_plain_csv
from posevox.sensing.bags import write_bag_clouds
from posevox.sensing.cloud import PointCloud

__all__ = ["CAMERA_EPOCH_NS", "RecordingConfig", "Trajectory", "record_session"]

# The camera PC's clock at the start of the take (an arbitrary Unix time).
CAMERA_EPOCH_NS = 1_700_000_000_000_000_000


@dataclass(frozen=True)
class RecordingConfig:
    """A simulated collection session.

    Attributes:
        lab: the lab (object, camera, sensor noise, MoCap marker noise, and
            ``n_distractors``: clutter placed once, fixed for the whole session).
        n_placements: poses the object is placed at.
        rest_s: how long it stays still at each pose.
        move_s: how long each move takes.
        lead_s: MoCap time before the first and after the last cloud.
        cloud_rate_hz: Kinect frame rate.
        mocap_rate_hz: MoCap frame rate.
        clock_offset_s: the camera clock minus the MoCap clock, beyond the epochs (Motive counts
            from 0 at the take's start, the camera from :data:`CAMERA_EPOCH_NS`; a plain CSV
            counts from the same epoch, so the offset is just this).
        mocap_format: ``"motive"`` or ``"plain"``.
        rigid_body: the rigid body's name in a Motive export.
        bag_format: ``"ros1"``, ``"sqlite3"`` or ``"mcap"``.
        topic: the cloud topic.
        lost_placements: placements during whose rest the body is not tracked for ``lost_s``.
        dropout_placements: placements during whose rest ``dropout_s`` of MoCap rows are missing.
        tilted_placements: placements where the object leans by ``tilt_deg``.
    """

    lab: LabConfig = field(default_factory=LabConfig)
    n_placements: int = 8
    rest_s: float = 1.0
    move_s: float = 0.6
    lead_s: float = 0.5
    cloud_rate_hz: float = 10.0
    mocap_rate_hz: float = 120.0
    clock_offset_s: float = 0.2371
    mocap_format: str = "motive"
    rigid_body: str = "object"
    bag_format: str = "ros1"
    topic: str = "/kinect2/sd/points"
    lost_placements: tuple[int, ...] = (2,)
    lost_s: float = 0.4
    dropout_placements: tuple[int, ...] = (4,)
    dropout_s: float = 0.35
    tilted_placements: tuple[int, ...] = (6,)
    tilt_deg: float = 12.0

    def __post_init__(self) -> None:
        if self.n_placements < 2:
            raise ConfigError("recording.n_placements must be >= 2")
        if not (
            self.rest_s > 0
            and self.move_s > 0
            and self.cloud_rate_hz > 0
            and self.mocap_rate_hz > 0
        ):
            raise ConfigError("recording: durations and rates must be positive")
        if self.mocap_format not in ("motive", "plain"):
            raise ConfigError(f"recording.mocap_format: motive or plain, got {self.mocap_format!r}")
        if max(self.lost_s, self.dropout_s) > 0.6 * self.rest_s:
            raise ConfigError("recording: lost_s and dropout_s must fit inside a rest period")
        for name in ("lost_placements", "dropout_placements", "tilted_placements"):
            if any(not 0 <= p < self.n_placements for p in getattr(self, name)):
                raise ConfigError(f"recording.{name}: placements are 0..{self.n_placements - 1}")


def _path_clear(
    a: tuple[float, float, float] | None,
    b: tuple[float, float, float],
    lab: Lab,
    distractors: DistractorLayout,
) -> bool:
    """Whether the object, sliding straight from rest ``a`` to rest ``b``, misses the distractors.

    The object is its footprint circle (any yaw), widened for a leaning placement.
    """
    radius = lab.object_radius_m + 0.02
    p_b = np.array(b[:2])
    p_a = p_b if a is None else np.array(a[:2])
    d = p_b - p_a
    for T, r in zip(distractors.T_d2b, distractors.radii_m):
        c = T[:2, 3]
        u = float(np.clip((c - p_a) @ d / max(float(d @ d), 1e-12), 0.0, 1.0))
        if np.linalg.norm(p_a + u * d - c) < radius + r + 0.01:
            return False
    return True


def _min_jerk(u: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    u = np.clip(u, 0.0, 1.0)
    return 10 * u**3 - 15 * u**4 + 6 * u**5, 30 * u**2 - 60 * u**3 + 30 * u**4


class Trajectory:
    """The object's true motion: rests at placements joined by minimum-jerk moves."""

    def __init__(
        self,
        cfg: RecordingConfig,
        lab: Lab,
        rng: np.random.Generator,
        distractors: DistractorLayout | None = None,
    ) -> None:
        self.cfg = cfg
        fp = footprint_xy(lab.object_mesh)
        margin = 0.03
        self.poses: list[tuple[float, float, float]] = []
        for i in range(cfg.n_placements):
            for _ in range(500):
                pose = sample_upright_pose(fp, rng, margin)
                if distractors is None or _path_clear(
                    self.poses[-1] if self.poses else None, pose, lab, distractors
                ):
                    break
            else:
                raise ConfigError(
                    f"recording: no path for placement {i} clear of the "
                    f"{len(distractors or ())} distractors; use fewer"
                )
            self.poses.append(pose)
        self.tilt_axis = [
            (lambda a: np.array([np.cos(a), np.sin(a), 0.0]))(rng.uniform(0, 2 * np.pi))
            for _ in range(cfg.n_placements)
        ]
        self.period = cfg.rest_s + cfg.move_s
        self.t0 = cfg.lead_s
        self.t_end = self.t0 + cfg.n_placements * cfg.rest_s + (cfg.n_placements - 1) * cfg.move_s
        V = np.asarray(lab.object_mesh.vertices, dtype=np.float64)
        self._verts = V

    def rest_interval(self, i: int) -> tuple[float, float]:
        start = self.t0 + i * self.period
        return start, start + self.cfg.rest_s

    def _state(self, t: float) -> tuple[NDArray[np.float64], float, NDArray[np.float64], float]:
        """(x, y, yaw_deg) and tilt rotvec at time t, plus the progress rate (1/s) of a move."""
        k = (t - self.t0) / self.period
        i = int(np.clip(np.floor(k), 0, self.cfg.n_placements - 1))
        into = t - (self.t0 + i * self.period)
        a = np.array(self.poses[i])
        tilt_a = self._tilt(i)
        if into <= self.cfg.rest_s or i == self.cfg.n_placements - 1:
            return a, 0.0, tilt_a, 0.0
        u = (into - self.cfg.rest_s) / self.cfg.move_s
        s, ds = _min_jerk(np.array([u]))
        b = np.array(self.poses[i + 1])
        delta = b - a
        delta[2] = float(angle_diff_deg(b[2], a[2]))
        tilt = tilt_a + float(s[0]) * (self._tilt(i + 1) - tilt_a)
        return a + float(s[0]) * delta, float(ds[0]) / self.cfg.move_s, tilt, float(s[0])

    def _tilt(self, i: int) -> NDArray[np.float64]:
        if i in self.cfg.tilted_placements:
            return np.asarray(self.tilt_axis[i] * np.radians(self.cfg.tilt_deg))
        return np.zeros(3)

    def pose(self, t: float) -> NDArray[np.float64]:
        """(4, 4) the true T_o2b at time t (seconds from the take's start)."""
        (x, y, yaw), _, tilt, _ = self._state(t)
        R = (
            Rotation.from_rotvec(tilt).as_matrix()
            @ Rotation.from_euler("z", yaw, degrees=True).as_matrix()
        )
        # The object rests on its lowest point, upright or leaning: that point touches the bench.
        z = -float((self._verts @ R.T)[:, 2].min()) + 0.0
        return T_from_Rt(R, [x, y, z])

    def speeds(self, t: float, h: float = 1e-3) -> tuple[float, float]:
        """True linear (m/s) and angular (deg/s) speed at time t, by central differences."""
        A, B = self.pose(t - h), self.pose(t + h)
        v = float(np.linalg.norm(B[:3, 3] - A[:3, 3]) / (2 * h))
        w = float(np.degrees(Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()) / (2 * h))
        return v, w


def record_session(
    cfg: RecordingConfig, out: str | os.PathLike[str], *, seed: int = 0
) -> dict[str, Any]:
    """Simulate a collection session and write it to ``out`` as a user's recording.

    Writes ``out/clouds.bag`` (or the ``clouds`` ROS 2 folder), ``out/mocap.csv`` and
    ``out/truth.json``; returns the truth (see the module docstring).
    """
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    r_traj, r_mocap, r_cloud = rng.spawn(3)
    lab = Lab(cfg.lab, seed=seed)
    # Spawned after the first three so that a session without distractors stays as it was.
    layout = lab.place_distractors(rng.spawn(1)[0])
    traj = Trajectory(cfg, lab, r_traj, layout)

    # MoCap rows on the take clock, with a tracking loss and a dropout inside rest periods.
    t_m = np.arange(0.0, traj.t_end + cfg.lead_s, 1.0 / cfg.mocap_rate_hz)
    lost = np.zeros(t_m.shape, dtype=bool)
    keep = np.ones(t_m.shape, dtype=bool)
    events: list[dict[str, Any]] = []
    for i in cfg.lost_placements:
        a, b = traj.rest_interval(i)
        mid = (a + b) / 2
        lo, hi = mid - cfg.lost_s / 2, mid + cfg.lost_s / 2
        lost |= (t_m >= lo) & (t_m <= hi)
        events.append({"kind": "tracking_lost", "from_s": lo, "to_s": hi})
    for i in cfg.dropout_placements:
        a, b = traj.rest_interval(i)
        mid = (a + b) / 2
        lo, hi = mid - cfg.dropout_s / 2, mid + cfg.dropout_s / 2
        keep &= ~((t_m >= lo) & (t_m <= hi))
        events.append({"kind": "dropout", "from_s": lo, "to_s": hi})
    pos = np.full((t_m.size, 3), np.nan)
    quat = np.full((t_m.size, 4), np.nan)
    for j, t in enumerate(t_m):
        if not keep[j] or lost[j]:
            continue
        T_fit = mocap_pose(lab.markers_o, traj.pose(float(t)), cfg.lab.mocap_noise_m, r_mocap)
        pos[j] = T_fit[:3, 3]
        quat[j] = Rotation.from_matrix(T_fit[:3, :3]).as_quat()
    mocap_epoch_ns = 0 if cfg.mocap_format == "motive" else CAMERA_EPOCH_NS
    stamps_m = mocap_epoch_ns + np.round(t_m * 1e9).astype(np.int64)
    track = MocapTrack(
        stamp_ns=stamps_m[keep],
        position_m=pos[keep],
        quat_xyzw=quat[keep],
        lines=np.arange(int(keep.sum()), dtype=np.int64),
    )
    mocap_path = root / "mocap.csv"
    if cfg.mocap_format == "motive":
        write_motive_csv(
            mocap_path,
            track,
            rigid_body=cfg.rigid_body,
            frame_rate_hz=cfg.mocap_rate_hz,
            up_axis="y",
        )
    else:
        write_plain_csv(mocap_path, track)
    offset_ns = CAMERA_EPOCH_NS + round(cfg.clock_offset_s * 1e9) - mocap_epoch_ns

    # Kinect clouds on the camera clock.
    t_c = np.arange(traj.t0, traj.t_end, 1.0 / cfg.cloud_rate_hz)
    frames: list[dict[str, Any]] = []

    def clouds() -> Iterator[PointCloud]:
        for t in t_c:
            T = traj.pose(float(t))
            r = r_cloud.spawn(1)[0]
            pts = lab.capture(T, r, distractors=layout).points_c()
            v, w = traj.speeds(float(t))
            stamp = CAMERA_EPOCH_NS + round((t + cfg.clock_offset_s) * 1e9)
            frames.append(
                {
                    "stamp_ns": int(stamp),
                    "t_s": float(t),
                    "T_o2b": T.tolist(),
                    "speed_m_s": v,
                    "angular_speed_deg_s": w,
                    "tilt_deg": float(tilt_deg_from_T(T)),
                }
            )
            yield PointCloud(
                pts, shape=(lab.intrinsics.height, lab.intrinsics.width), stamp_ns=int(stamp)
            )

    bag = root / ("clouds.bag" if cfg.bag_format == "ros1" else "clouds")
    write_bag_clouds(bag, cfg.topic, clouds(), fmt=cfg.bag_format)
    truth = {
        "T_c2b": lab.T_c2b.tolist(),
        "intrinsics": lab.intrinsics.to_json(),
        "clock_offset_ns": int(offset_ns),
        "mocap": str(mocap_path),
        "recording": str(bag),
        "topic": cfg.topic,
        "rigid_body": cfg.rigid_body,
        "mocap_format": cfg.mocap_format,
        "events": events,
        "rests": [list(traj.rest_interval(i)) for i in range(cfg.n_placements)],
        "tilted_rests": [list(traj.rest_interval(i)) for i in cfg.tilted_placements],
        "frames": frames,
        "distractors_T_d2b": [T.tolist() for T in layout.T_d2b],
        "config": config_to_dict(cfg),
    }
    atomic_write_json(root / "truth.json", truth)
    return truth
