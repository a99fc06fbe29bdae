"""``sim:OBJECT``: the lab's camera as a live source, the lab moving the object now and then.

The object rests at a random upright pose on the bench, then slides and turns (a minimum-jerk
move, :class:`posevox.lab.recording.Trajectory`) to the next, as a person rearranging the bench
would, so that a user sees the chain follow it. Each frame is the lab's capture (sensor effects
on; the unmarked object by default, as a grasping trial sees it) with the true pose as
``truth``, stamped at the camera rate.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np

from posevox.errors import ConfigError
from posevox.frames import yaw_deg_from_T
from posevox.lab.lab import Lab, LabConfig
from posevox.lab.recording import CAMERA_EPOCH_NS, RecordingConfig, Trajectory
from posevox.sensing.cloud import PointCloud
from posevox.sensing.sources import Source, SourceFrame

__all__ = ["LabSource"]


class LabSource(Source):
    """The simulated lab's camera watching one object that is moved now and then.

    Args:
        obj: a built-in object name or a coloured mesh file (``posevox.lab.make_object``).
        n_frames: frames to give.
        rate_hz: the camera rate (stamps advance by 1 / rate_hz).
        rest_s, move_s: how long the object rests at each placement and how long a move takes.
        markers: draw the MoCap markers (the marked object of data collection).
        n_distractors: clutter standing still on the bench, clear of the object's path.
        seed: seeds the placements, the clutter and the sensor noise.

    Attributes:
        T_c2b: the lab's true camera pose (what a calibration would give).
        object_name: the key of ``SourceFrame.truth``.
    """

    kind = "sim"

    def __init__(
        self,
        obj: str,
        *,
        n_frames: int = 100,
        rate_hz: float = 10.0,
        rest_s: float = 2.0,
        move_s: float = 1.0,
        markers: bool = False,
        n_distractors: int = 0,
        seed: int = 0,
    ) -> None:
        super().__init__(f"sim:{obj}")
        if n_frames < 1 or not rate_hz > 0:
            raise ConfigError(f"sim: n_frames >= 1 and rate_hz > 0, got {n_frames}, {rate_hz}")
        lab_cfg = LabConfig(object=obj, markers=markers, n_distractors=n_distractors)
        duration_s = n_frames / rate_hz
        n_placements = max(2, math.ceil(duration_s / (rest_s + move_s)) + 1)
        self.config = RecordingConfig(
            lab=lab_cfg, n_placements=n_placements, rest_s=rest_s, move_s=move_s, lead_s=0.0,
            cloud_rate_hz=rate_hz, lost_placements=(), dropout_placements=(),
            tilted_placements=(), lost_s=0.0, dropout_s=0.0,
        )
        self.lab = Lab(lab_cfg, seed=seed)
        rng = np.random.default_rng(seed)
        r_traj, r_layout, self._r_noise = rng.spawn(3)
        self.layout = self.lab.place_distractors(r_layout)
        self.trajectory = Trajectory(self.config, self.lab, r_traj, self.layout)
        self.T_c2b = self.lab.T_c2b
        self.n_frames = n_frames
        self.rate_hz = rate_hz
        self.object_name = obj

    def __len__(self) -> int:
        return self.n_frames

    def __iter__(self) -> Iterator[SourceFrame]:
        intr = self.lab.intrinsics
        for i in range(self.n_frames):
            t = i / self.rate_hz
            T = self.trajectory.pose(t)
            s = self.lab.capture(T, self._r_noise.spawn(1)[0], distractors=self.layout)
            stamp = CAMERA_EPOCH_NS + round(t * 1e9)
            cloud = PointCloud(s.points_c(), shape=(intr.height, intr.width), stamp_ns=stamp)
            truth = {self.object_name: (float(T[0, 3]), float(T[1, 3]), yaw_deg_from_T(T))}
            yield SourceFrame(i, f"sim frame {i}", stamp, cloud=cloud, truth=truth)
