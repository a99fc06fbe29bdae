"""Calibration: camera-to-base (chessboard + MoCap, PnP; or a table-plane fit) and base-to-robot
(rough alignment + ICP).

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
from posevox.calibration.plane import (
    PlaneCalibrationResult,
    base_frame_on_plane,
    calibrate_plane,
    fit_plane_ransac,
    intrinsics_from_organised,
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
    "PlaneCalibrationResult",
    "RobotCalibrationResult",
    "T_from_extrinsics",
    "base_frame_on_plane",
    "calibrate_base_to_robot",
    "calibrate_camera_from_folder",
    "calibrate_camera_to_base",
    "calibrate_plane",
    "find_central_corner",
    "fit_plane_ransac",
    "intrinsics_from_organised",
    "load_T_c2b",
    "load_calibration",
    "read_centroids_csv",
    "read_points_csv",
    "save_calibration",
    "update_calibration",
]
