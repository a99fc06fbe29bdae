"""A whole simulated collection session: what the paper's hardware would give a user.

``simulate_session`` writes, under one folder, the three inputs of the calibration and labelling
commands, each with a ``truth.json`` to compare their results against:

* ``chessboard/``: board images seen by the camera and the MoCap centroids of their 4 markers;
* ``robot/``: the calibration device's points in the robot frame and as the MoCap saw them;
* ``recording/``: a ROS bag of Kinect clouds and a MoCap CSV of the object moved to many poses.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from posevox.errors import ConfigError, InputError
from posevox.lab.camera import CameraConfig
from posevox.lab.chessboard import ChessboardConfig, simulate_chessboard_session
from posevox.lab.lab import Lab, LabConfig
from posevox.lab.recording import RecordingConfig, record_session
from posevox.lab.robot_cell import RobotCellConfig, simulate_robot_session
from posevox.sensing.camera import KINECT_V2_DEPTH

__all__ = ["SessionConfig", "simulate_session"]

# The sub-folders a session writes; a failed session removes them again.
SESSION_PARTS = ("chessboard", "robot", "recording")


@dataclass(frozen=True)
class SessionConfig:
    """What a simulated session records.

    Attributes:
        object: a built-in object or a coloured mesh file.
        placements: object placements in the recording (>= 2).
        boards: chessboard placements (>= 1).
        downscale: the recording's Kinect resolution is divided by this (>= 1; the chessboard
            images keep the full resolution).
        distractors: objects standing still on the bench through the recording.
        mocap_format: "motive" (OptiTrack Motive CSV export) or "plain".
        bag_format: "ros1", "sqlite3" or "mcap".
        seed: seed of every random draw.
    """

    object: str = "detergent"
    placements: int = 8
    boards: int = 20
    downscale: int = 1
    distractors: int = 0
    mocap_format: str = "motive"
    bag_format: str = "ros1"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.downscale < 1 or self.placements < 2 or self.boards < 1:
            raise ConfigError("--downscale >= 1, --placements >= 2 and --boards >= 1 are needed")

    def recording(self) -> RecordingConfig:
        """The recording's config."""
        return RecordingConfig(
            lab=LabConfig(
                object=self.object,
                camera=CameraConfig(intrinsics=KINECT_V2_DEPTH.scaled(1.0 / self.downscale)),
                n_distractors=self.distractors,
            ),
            n_placements=self.placements,
            mocap_format=self.mocap_format,
            bag_format=self.bag_format,
            # The default events fall on placements 2, 4 and 6; a shorter session has fewer.
            lost_placements=tuple(i for i in (2,) if i < self.placements),
            dropout_placements=tuple(i for i in (4,) if i < self.placements),
            tilted_placements=tuple(i for i in (6,) if i < self.placements),
        )


def simulate_session(out: str | Path, cfg: SessionConfig) -> dict[str, Any]:
    """Write a simulated session into ``out`` (absent or empty) and return a summary.

    Every config is built before anything is written; if any part fails, what was written is
    removed and ``out`` is left as it was (absent or empty).

    Returns:
        ``{"out", "n_images", "n_clouds", "topic"}``.

    Raises:
        InputError: ``out`` exists and is not empty, or the object is unknown (named).
    """
    root = Path(out)
    if root.exists() and any(root.iterdir()):
        raise InputError(f"{root}: exists and is not empty")
    rec = cfg.recording()
    r_board, r_robot = np.random.default_rng(cfg.seed).spawn(2)
    lab = Lab(LabConfig(object=cfg.object), seed=cfg.seed)
    created = not root.exists()
    try:
        board = simulate_chessboard_session(
            lab, ChessboardConfig(n_placements=cfg.boards), root / "chessboard", r_board
        )
        simulate_robot_session(RobotCellConfig(), root / "robot", r_robot)
        truth = record_session(rec, root / "recording", seed=cfg.seed)
    except BaseException:
        for part in SESSION_PARTS:
            shutil.rmtree(root / part, ignore_errors=True)
        if created:
            shutil.rmtree(root, ignore_errors=True)
        raise
    return {
        "out": str(root),
        "n_images": len(board["images"]),
        "n_clouds": len(truth["frames"]),
        "topic": truth["topic"],
    }
