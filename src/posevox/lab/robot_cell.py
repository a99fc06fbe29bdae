"""A simulated base-to-robot calibration session: the gripper moves a calibration device.

The robot stands on the far side of the bench (the camera is on the near side, y < 0). Its
gripper holds a device carrying one MoCap marker and visits a grid of points above the bench,
given in the robot frame as a controller would report them (with the arm's repeatability as
noise); the MoCap records the marker in the base frame with its own noise. What a user would
collect is written as two CSVs (``x,y,z``): ``robot_points.csv`` and ``mocap_points.csv``, the
latter optionally shuffled and missing a point (ICP needs no correspondences).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_write_json, atomic_write_text
from posevox.errors import ConfigError
from posevox.frames import T_from_xyz_yaw, apply_T, invert

__all__ = ["RobotCellConfig", "simulate_robot_session"]


@dataclass(frozen=True)
class RobotCellConfig:
    """The robot's true placement and the calibration motion.

    Attributes:
        robot_xyz_b: the robot base origin in the base frame, metres: 20 cm beyond the bench's
            far edge (y = 0.5), so that a Franka Panda (0.855 m reach) reaches the near edge
            of the bench from above (at y = 0.83 it did not reach y < 0.1).
        robot_yaw_deg: the robot base's rotation about z (-90: its x axis points to -y, at
            the bench).
        grid: points per axis (x, y, z) of the device grid.
        box_min_b, box_max_b: the base-frame box the grid spans, metres.
        repeatability_m: standard deviation of the device position about the commanded point.
        mocap_noise_m: standard deviation of each measured marker coordinate.
        shuffle: write the MoCap points in a random order.
        n_missed: MoCap points left out (occluded).
    """

    robot_xyz_b: tuple[float, float, float] = (0.52, 0.70, -0.02)
    robot_yaw_deg: float = -88.0
    grid: tuple[int, int, int] = (4, 3, 3)
    box_min_b: tuple[float, float, float] = (0.15, 0.08, 0.05)
    box_max_b: tuple[float, float, float] = (0.85, 0.42, 0.35)
    repeatability_m: float = 0.00002
    mocap_noise_m: float = 0.0002
    shuffle: bool = True
    n_missed: int = 1

    def __post_init__(self) -> None:
        if min(self.grid) < 1 or int(np.prod(self.grid)) - self.n_missed < 4:
            raise ConfigError(f"robot_cell.grid {self.grid} gives too few points")

    @property
    def T_r2b(self) -> NDArray[np.float64]:
        """(4, 4) the true robot base pose in the base frame."""
        x, y, z = self.robot_xyz_b
        return T_from_xyz_yaw(x, y, z, np.radians(self.robot_yaw_deg))


def _write_points(path: Path, P: NDArray[np.float64]) -> None:
    rows = ["x,y,z"] + [f"{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}" for p in P]
    atomic_write_text(path, "\n".join(rows) + "\n")


def simulate_robot_session(
    cfg: RobotCellConfig, out: str | os.PathLike[str], rng: np.random.Generator
) -> dict[str, Any]:
    """Write ``robot_points.csv``, ``mocap_points.csv`` and ``truth.json`` into ``out``.

    Returns:
        The truth: ``T_b2r`` (4x4 list), ``T_r2b``, the number of points of each file.
    """
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(cfg.box_min_b, cfg.box_max_b, cfg.grid)]
    grid_b = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    T_b2r = invert(cfg.T_r2b)
    commanded_r = apply_T(T_b2r, grid_b)
    actual_r = commanded_r + rng.normal(0.0, cfg.repeatability_m, commanded_r.shape)
    measured_b = apply_T(cfg.T_r2b, actual_r) + rng.normal(0.0, cfg.mocap_noise_m, grid_b.shape)
    order = rng.permutation(len(measured_b)) if cfg.shuffle else np.arange(len(measured_b))
    order = order[: len(order) - cfg.n_missed]
    _write_points(root / "robot_points.csv", commanded_r)
    _write_points(root / "mocap_points.csv", measured_b[order])
    truth = {
        "T_b2r": T_b2r.tolist(),
        "T_r2b": cfg.T_r2b.tolist(),
        "n_robot": len(commanded_r),
        "n_mocap": len(order),
    }
    atomic_write_json(root / "truth.json", truth)
    return json.loads(json.dumps(truth))
