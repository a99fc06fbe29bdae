"""``posevox calibrate camera`` and ``posevox calibrate robot`` (the paper's two calibrations) and
``posevox calibrate plane`` (camera-to-base from a table-plane fit)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["load_intrinsics", "register"]


def register(sub: Any) -> None:
    """Add ``calibrate`` (with ``camera``, ``robot`` and ``plane``) to the ``posevox``
    subcommands."""
    cal = sub.add_parser(
        "calibrate",
        help="camera-to-base (chessboard + MoCap) or base-to-robot (device + ICP) calibration",
        description="Write or update a calibration file (YAML: T_c2b, intrinsics, T_b2r, "
        "residuals, date) that every --calib option reads.",
    )
    which = cal.add_subparsers(dest="which", metavar="WHICH", required=True)
    _register_camera(which)
    _register_robot(which)
    _register_plane(which)


def _register_camera(which: Any) -> None:
    """``calibrate camera``: T_c2b by PnP on the chessboard's central corner."""
    cam = which.add_parser(
        "camera",
        help="T_c2b from chessboard images and the MoCap centroids of its 4 markers",
        description="Find the chessboard's central corner in each image (sub-pixel), pair it "
        "with the MoCap centroid of the board's 4 markers, and solve a robust PnP for T_c2b.",
    )
    cam.add_argument("--images", required=True, metavar="DIR", help="folder of board images")
    cam.add_argument(
        "--centroids",
        required=True,
        metavar="CSV",
        help="CSV with header image,x,y,z: the markers' centroid per image file "
        "(base frame, metres)",
    )
    cam.add_argument(
        "--intrinsics",
        required=True,
        metavar="FILE|kinect_v2",
        help="a JSON/YAML file with width, height, fx, fy, cx, cy (or holding them "
        "under 'intrinsics', or a ROS camera_info YAML), or 'kinect_v2'",
    )
    cam.add_argument(
        "--pattern",
        required=True,
        metavar="COLSxROWS",
        help="inner corners of the board, both odd, e.g. 7x5",
    )
    cam.add_argument("--out", required=True, metavar="CALIB.yaml", help="calibration file")
    cam.add_argument(
        "--update",
        action="store_true",
        help="keep the other entries (T_b2r) of an existing --out file",
    )
    cam.add_argument("--ransac-px", type=float, default=2.0, help="RANSAC threshold (px)")
    cam.add_argument(
        "--outlier-px",
        type=float,
        default=1.0,
        help="warn about pairs whose reprojection error exceeds this (px)",
    )
    cam.add_argument("--json", action="store_true", help="print the result as one JSON object")
    cam.set_defaults(func=_camera)


def _register_robot(which: Any) -> None:
    """``calibrate robot``: T_b2r by a rough alignment and ICP."""
    rob = which.add_parser(
        "robot",
        help="T_b2r from device points in the robot frame and the same points seen by the MoCap",
        description="Align the MoCap points (base frame) to the robot points (robot frame): a "
        "rough alignment (--rough, or --paired for a closed-form fit of rows that correspond), "
        "then Open3D ICP; prints the residual per point.",
    )
    rob.add_argument(
        "--robot-points",
        required=True,
        metavar="CSV",
        help="x,y,z of the device in the robot frame (metres)",
    )
    rob.add_argument(
        "--mocap-points",
        required=True,
        metavar="CSV",
        help="x,y,z of the device's marker in the base frame (metres)",
    )
    start = rob.add_mutually_exclusive_group(required=True)
    start.add_argument(
        "--rough",
        nargs=6,
        type=float,
        metavar=("X", "Y", "Z", "ROLL", "PITCH", "YAW"),
        help="rough pose of the robot base in the base frame: metres and degrees "
        "(fixed-axis roll, pitch, yaw as in URDF)",
    )
    start.add_argument(
        "--paired",
        action="store_true",
        help="row i of both files is the same point: start from the Kabsch fit",
    )
    rob.add_argument(
        "--max-distance-m",
        type=float,
        default=0.05,
        help="ICP's largest match distance (default 0.05 m)",
    )
    rob.add_argument(
        "--out",
        required=True,
        metavar="CALIB.yaml",
        help="calibration file to write; T_c2b etc. of an existing one are kept",
    )
    rob.add_argument("--json", action="store_true", help="print the result as one JSON object")
    rob.set_defaults(func=_robot)


def _register_plane(which: Any) -> None:
    """``calibrate plane``: T_c2b from a table-plane fit."""
    pl = which.add_parser(
        "plane",
        help="T_c2b from a RANSAC plane fit to one cloud of the table (no chessboard, no MoCap)",
        description="Fit the dominant plane of CLOUD (Open3D RANSAC, then least squares): the "
        "plane is the base frame's z = 0, its normal towards the camera is z. The origin and x "
        "axis come from --origin / --x-axis-to (camera-frame points, metres) or --origin-px / "
        "--x-axis-px (pixels of an organised cloud); by default the optical axis meets the plane "
        "at the centre of the paper's 1 x 0.5 m workspace and x follows the image's x axis.",
    )
    pl.add_argument("cloud", metavar="CLOUD",
                    help="a PLY / PCD cloud (camera frame, metres) or a RealSense-style .npz "
                    "(rgb, depth_m, K) of the table")
    pl.add_argument("--out", required=True, metavar="CALIB.yaml", help="calibration file")
    pl.add_argument("--origin", type=float, nargs=3, metavar=("X", "Y", "Z"),
                    help="a camera-frame point (metres) whose projection on the plane is the "
                    "base origin (e.g. a bench corner)")
    pl.add_argument("--x-axis-to", type=float, nargs=3, metavar=("X", "Y", "Z"),
                    help="a camera-frame point (metres) the base x axis points to (needs "
                    "--origin or --origin-px)")
    pl.add_argument("--origin-px", type=float, nargs=2, metavar=("U", "V"),
                    help="the origin as a pixel of an organised cloud (its ray meets the plane)")
    pl.add_argument("--x-axis-px", type=float, nargs=2, metavar=("U", "V"),
                    help="the x axis point as a pixel of an organised cloud")
    pl.add_argument("--distance-mm", type=float, default=5.0,
                    help="RANSAC inlier distance in millimetres (default 5)")
    pl.add_argument("--max-range-m", type=float, default=None,
                    help="ignore points farther than this from the camera (a wall, the floor)")
    pl.add_argument("--update", action="store_true",
                    help="keep the other entries (T_b2r) of an existing --out file")
    pl.add_argument("--json", action="store_true", help="print the result as one JSON object")
    pl.set_defaults(func=_plane)


def load_intrinsics(spec: str) -> Any:
    """Intrinsics from ``"kinect_v2"`` or a JSON/YAML file (plain, nested, or ROS camera_info:
    :func:`posevox.sensing.camera.read_intrinsics`)."""
    from posevox.sensing.camera import KINECT_V2_DEPTH, read_intrinsics

    if spec == "kinect_v2":
        return KINECT_V2_DEPTH
    return read_intrinsics(Path(spec))[0]


def _pattern(text: str) -> tuple[int, int]:
    from posevox.errors import InputError

    try:
        c, r = (int(v) for v in text.lower().split("x"))
    except ValueError as err:
        raise InputError(f"--pattern {text!r}: expected COLSxROWS inner corners, e.g. 7x5") from err
    if c < 3 or r < 3 or c % 2 == 0 or r % 2 == 0:
        # Checked before any image is read: the central corner exists only for odd counts.
        raise InputError(f"--pattern {text!r}: expected odd numbers of inner corners (>= 3)")
    return c, r


def _camera(args: argparse.Namespace) -> int:
    from posevox.calibration import calibrate_camera_from_folder, update_calibration

    intr = load_intrinsics(args.intrinsics)
    res = calibrate_camera_from_folder(
        args.images,
        args.centroids,
        intr,
        _pattern(args.pattern),
        ransac_px=args.ransac_px,
        outlier_px=args.outlier_px,
    )
    out = Path(args.out)
    update_calibration(
        out, "camera", res.residuals_json(), keep_other=args.update, T_c2b=res.T_c2b,
        intrinsics=intr,
    )
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    summary = {
        "out": str(out),
        "pairs": len(res.names),
        "inliers": int(res.inliers.sum()),
        "rms_px": res.residuals_json()["camera_rms_px"],
        "max_px": round(float(res.residuals_px[res.inliers].max()), 4),
        "T_c2b": [[round(float(v), 6) for v in row] for row in res.T_c2b],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"T_c2b from {summary['inliers']} of {summary['pairs']} board placements: "
            f"reprojection rms {summary['rms_px']} px, max {summary['max_px']} px -> {out}"
        )
    return 0


def _read_plane_cloud(path: str) -> tuple[Any, Any]:
    """(points (N, 3) camera frame, intrinsics or None) of a PLY / PCD / .npz file."""
    from posevox.calibration import intrinsics_from_organised
    from posevox.sensing.files import read_cloud
    from posevox.sensing.images import read_rgbd_npz

    if Path(path).suffix.lower() == ".npz":
        frame = read_rgbd_npz(path)
        return frame.cloud().xyz_m, frame.intrinsics
    cloud = read_cloud(path)
    intr = intrinsics_from_organised(cloud.xyz_m, cloud.shape) if cloud.shape else None
    return cloud.xyz_m, intr


def _plane(args: argparse.Namespace) -> int:
    from posevox.calibration import calibrate_plane, update_calibration
    from posevox.errors import InputError

    if args.x_axis_to is not None and args.x_axis_px is not None:
        raise InputError("give --x-axis-to or --x-axis-px, not both")
    if args.origin is not None and args.origin_px is not None:
        raise InputError("give --origin or --origin-px, not both")
    if (args.x_axis_to is not None or args.x_axis_px is not None) and (
            args.origin is None and args.origin_px is None):
        raise InputError("an x axis point needs the origin too (--origin or --origin-px)")
    if not args.distance_mm > 0:
        raise InputError(f"--distance-mm must be positive, got {args.distance_mm}")
    points, intr = _read_plane_cloud(args.cloud)
    res = calibrate_plane(
        points, origin_c=args.origin, x_towards_c=args.x_axis_to, origin_px=args.origin_px,
        x_towards_px=args.x_axis_px, distance_m=args.distance_mm / 1000.0,
        max_range_m=args.max_range_m, intrinsics=intr, where=args.cloud,
    )
    out = Path(args.out)
    update_calibration(out, "plane", res.residuals_json(), keep_other=args.update,
                       T_c2b=res.T_c2b, intrinsics=res.intrinsics)
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    summary = {
        "out": str(out),
        **res.residuals_json(),
        "intrinsics": None if res.intrinsics is None else res.intrinsics.to_json(),
        "T_c2b": [[round(float(v), 6) for v in row] for row in res.T_c2b],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"T_c2b from a plane of {res.inliers} of {res.n_points} points: residual rms "
            f"{summary['plane_rms_m'] * 1000:.2f} mm, camera {res.offset_m:.3f} m above it, "
            f"viewing {res.tilt_deg:.1f} deg from its normal -> {out}"
        )
    return 0


def _robot(args: argparse.Namespace) -> int:
    from posevox.calibration import (
        T_from_extrinsics,
        calibrate_base_to_robot,
        read_points_csv,
        update_calibration,
    )
    from posevox.frames import invert

    Pr = read_points_csv(args.robot_points)
    Pb = read_points_csv(args.mocap_points)
    T_init = None if args.paired else invert(T_from_extrinsics(*args.rough))
    res = calibrate_base_to_robot(
        Pr,
        Pb,
        T_init=T_init,
        max_correspondence_m=args.max_distance_m,
        where=f"{args.robot_points} + {args.mocap_points}",
    )
    out = Path(args.out)
    update_calibration(out, "robot", res.residuals_json(), T_b2r=res.T_b2r)
    summary = {
        "out": str(out),
        "points": len(Pb),
        "rms_mm": round(float(np.sqrt(np.mean(res.residuals_m**2))) * 1000, 4),
        "max_mm": round(float(res.residuals_m.max()) * 1000, 4),
        "T_b2r": [[round(float(v), 6) for v in row] for row in res.T_b2r],
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"T_b2r from {summary['points']} points: residual rms {summary['rms_mm']} mm, "
            f"max {summary['max_mm']} mm -> {out}"
        )
        for i, r in enumerate(res.residuals_m):
            print(f"  point {i}: {r * 1000:.3f} mm (robot point {res.matches[i]})")
    return 0
