"""Base-to-robot calibration, as in the paper: the gripper holds a calibration device (a MoCap
marker) through known points of the robot frame while the MoCap records them in the base frame.

A rough alignment, either the user's 6 extrinsic parameters or a closed-form fit where the points
correspond row by row (Kabsch / Umeyama without scale, :func:`posevox.frames.fit_rigid`), is
refined by Open3D's point-to-point ICP to ``T_b2r``; the residual of every point is reported.
ICP needs no correspondences, so the two point lists may come in different orders or lengths
(e.g. a MoCap recording that missed a point).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from posevox._io import read_csv_columns
from posevox.errors import CalibrationError, InputError
from posevox.frames import T_from_Rt, apply_T, fit_rigid

__all__ = [
    "RobotCalibrationResult",
    "T_from_extrinsics",
    "calibrate_base_to_robot",
    "read_points_csv",
]

MIN_POINTS = 4


def T_from_extrinsics(
    x_m: float, y_m: float, z_m: float, roll_deg: float, pitch_deg: float, yaw_deg: float
) -> NDArray[np.float64]:
    """The 4x4 transform of 6 extrinsic parameters: translation (metres) and roll, pitch, yaw
    (degrees, fixed axes x then y then z, ``R = Rz(yaw) Ry(pitch) Rx(roll)``, as in ROS/URDF).
    """
    R = Rotation.from_euler("xyz", [roll_deg, pitch_deg, yaw_deg], degrees=True).as_matrix()
    return T_from_Rt(R, [x_m, y_m, z_m])


@dataclass
class RobotCalibrationResult:
    """A base-to-robot calibration.

    Attributes:
        T_b2r: (4, 4) pose of the base frame in the robot frame, metres (``p_r = T_b2r p_b``).
        residuals_m: (M,) distance from each MoCap point, mapped to the robot frame, to its
            nearest robot point, metres.
        matches: (M,) index of that robot point.
        T_init: (4, 4) the rough alignment ICP started from.
        fitness: Open3D's fraction of MoCap points matched within the ICP distance.
    """

    T_b2r: NDArray[np.float64]
    residuals_m: NDArray[np.float64]
    matches: NDArray[np.int64]
    T_init: NDArray[np.float64]
    fitness: float

    def residuals_json(self) -> dict[str, Any]:
        """The ``residuals`` entries of a calibration file."""
        r = self.residuals_m
        return {
            "robot_m": [round(float(v), 6) for v in r],
            "robot_rms_m": round(float(np.sqrt(np.mean(r**2))), 6),
            "robot_max_m": round(float(r.max()), 6),
        }


def _check_spread(P: NDArray[np.float64], what: str, where: str) -> None:
    if P.shape[0] < MIN_POINTS:
        raise CalibrationError(
            f"{where}: {P.shape[0]} {what} points; expected at least {MIN_POINTS} not on one line"
        )
    sv = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)
    if sv[1] < 0.01 * math.sqrt(P.shape[0]):  # within ~1 cm of a line: rotation about it is free
        raise CalibrationError(
            f"{where}: the {what} points lie on a line (singular values "
            f"{np.round(sv, 4).tolist()} m); move the device off that line"
        )


def calibrate_base_to_robot(
    points_r: ArrayLike,
    points_b: ArrayLike,
    *,
    T_init: ArrayLike | None = None,
    max_correspondence_m: float = 0.05,
    where: str = "robot calibration",
) -> RobotCalibrationResult:
    """Find ``T_b2r`` from device points known in the robot frame and measured in the base frame.

    Args:
        points_r: (N, 3) the device positions the robot was commanded to, robot frame, metres.
        points_b: (M, 3) the device positions the MoCap measured, base frame, metres.
        T_init: (4, 4) rough ``T_b2r`` (e.g. :func:`T_from_extrinsics` of the user's 6
            parameters). None: the points must correspond row by row (N == M) and the Kabsch fit
            is the start.
        max_correspondence_m: ICP's largest point distance for a match; the rough alignment must
            be better than about this.
        where: the input's name for messages.

    Raises:
        CalibrationError: too few points, points on a line, or ICP could not match every MoCap
            point (a poor rough alignment).
    """
    if not max_correspondence_m > 0:
        raise InputError(
            f"{where}: the ICP match distance must be positive, got {max_correspondence_m} m"
        )
    Pr = np.asarray(points_r, dtype=np.float64).reshape(-1, 3)
    Pb = np.asarray(points_b, dtype=np.float64).reshape(-1, 3)
    if not (np.isfinite(Pr).all() and np.isfinite(Pb).all()):
        raise InputError(f"{where}: NaN or infinite point")
    _check_spread(Pr, "robot", where)
    _check_spread(Pb, "MoCap", where)
    if T_init is None:
        if Pr.shape[0] != Pb.shape[0]:
            raise CalibrationError(
                f"{where}: {Pr.shape[0]} robot points but {Pb.shape[0]} MoCap points; without "
                "rows that correspond, give a rough alignment (6 extrinsic parameters)"
            )
        T0 = fit_rigid(Pb, Pr, where=where)
    else:
        T0 = np.asarray(T_init, dtype=np.float64)
    import open3d as o3d

    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Pb))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(Pr))
    reg = o3d.pipelines.registration.registration_icp(
        src,
        dst,
        float(max_correspondence_m),
        T0,
        o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(
            relative_fitness=1e-12, relative_rmse=1e-12, max_iteration=200
        ),
    )
    T = np.asarray(reg.transformation, dtype=np.float64).copy()
    mapped = apply_T(T, Pb)
    dist, idx = cKDTree(Pr).query(mapped)
    if reg.fitness < 1.0 or float(dist.max()) > max_correspondence_m:
        worst = int(np.argmax(dist))
        raise CalibrationError(
            f"{where}: ICP matched {reg.fitness:.0%} of the MoCap points (point {worst} is "
            f"{dist[worst] * 1000:.1f} mm from any robot point); give a closer rough alignment"
        )
    if len(set(idx.tolist())) < len(idx):
        raise CalibrationError(
            f"{where}: two MoCap points match the same robot point; the rough "
            "alignment is ambiguous for this point set"
        )
    return RobotCalibrationResult(
        T_b2r=T,
        residuals_m=np.asarray(dist, dtype=np.float64),
        matches=np.asarray(idx, dtype=np.int64),
        T_init=T0,
        fitness=float(reg.fitness),
    )


def read_points_csv(path: str | os.PathLike[str]) -> NDArray[np.float64]:
    """Read an ``x,y,z`` CSV (metres; extra columns ignored) as (N, 3) float64.

    Raises :class:`InputError` naming the file and line for missing columns and bad numbers.
    """
    p = Path(path)
    col, rows = read_csv_columns(p, ("x", "y", "z"), what="points file", expected="x,y,z (metres)")
    out: list[list[float]] = []
    for line, row in rows:
        try:
            xyz = [float(row[col[c]]) for c in ("x", "y", "z")]
        except ValueError as err:
            raise InputError(f"{p}: line {line}: expected numbers in x, y, z ({err})") from err
        if not all(math.isfinite(v) for v in xyz):
            raise InputError(f"{p}: line {line}: x, y, z must be finite")
        out.append(xyz)
    return np.asarray(out, dtype=np.float64).reshape(-1, 3)
