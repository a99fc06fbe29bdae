"""Calibration: camera-to-base (chessboard + MoCap, PnP) and base-to-robot (rough alignment + ICP).

``load_calibration(path)`` reads the YAML file every ``--calib`` option takes (a hand-written file
with only ``T_c2b`` loads); ``load_T_c2b(path)`` returns just that 4x4 matrix.
"""

from posevox.calibration.camera import (
    CameraCalibrationResult,
    calibrate_camera_from_folder,
    calibrate_camera_to_base,
    find_central_corner,
    read_centroids_csv,
)
from posevox.calibration.io import (
    CALIBRATION_FORMAT,
    Calibration,
    load_calibration,
    load_T_c2b,
    save_calibration,
    update_calibration,
)
from posevox.calibration.robot import (
    RobotCalibrationResult,
    T_from_extrinsics,
    calibrate_base_to_robot,
    read_points_csv,
)

__all__ = [
    "CALIBRATION_FORMAT",
    "Calibration",
    "CameraCalibrationResult",
    "RobotCalibrationResult",
    "T_from_extrinsics",
    "calibrate_base_to_robot",
    "calibrate_camera_from_folder",
    "calibrate_camera_to_base",
    "find_central_corner",
    "load_T_c2b",
    "load_calibration",
    "read_centroids_csv",
    "read_points_csv",
    "save_calibration",
    "update_calibration",
]
