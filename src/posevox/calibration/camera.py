"""Camera-to-base calibration, as in the paper: a chessboard whose 4 MoCap markers have their
centroid on the board's central corner.

Each placement of the board gives one pair: the markers' centroid in the base frame (from the
MoCap) and the central corner's pixel (OpenCV's chessboard detector, refined to sub-pixel). Many
placements through the workspace, then a robust perspective-n-point solve (RANSAC, then
Levenberg-Marquardt on the inliers) give ``T_c2b`` and the reprojection error of every pair.

The central corner's pixel is taken from a homography fitted to *all* detected corners of the
board (each refined with ``cv2.cornerSubPix``), evaluated at the central grid point: the board is
planar and the image (rectified, as iai_kinect2 publishes it) is a pinhole projection, so this
is exact in the noise-free case and averages the detection noise of ~35 corners.

Inputs on disk (:func:`calibrate_camera_from_folder`): a folder of images and a CSV
``image,x,y,z`` giving, for each image file name, the markers' centroid in the base frame
(metres). The board has ``cols x rows`` inner corners, both odd so that a central corner exists.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from posevox._io import read_csv_columns
from posevox.errors import CalibrationError, InputError
from posevox.frames import T_from_Rt, apply_T, invert
from posevox.sensing.camera import Intrinsics

__all__ = [
    "CameraCalibrationResult",
    "calibrate_camera_from_folder",
    "calibrate_camera_to_base",
    "find_central_corner",
    "read_centroids_csv",
]

MIN_PAIRS = 6
_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def _gray(image: NDArray[Any], where: str) -> NDArray[np.uint8]:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    if img.ndim != 2:
        raise InputError(f"{where}: expected an (H, W) or (H, W, 3) image, got {img.shape}")
    if img.dtype != np.uint8:
        if np.issubdtype(img.dtype, np.floating):
            img = np.clip(img * 255.0 + 0.5, 0, 255)
        elif img.dtype == np.uint16:
            img = img // 257
        img = img.astype(np.uint8)
    return np.ascontiguousarray(img)


def find_central_corner(
    image: NDArray[Any],
    pattern: tuple[int, int],
    *,
    where: str = "image",
) -> NDArray[np.float64] | None:
    """The sub-pixel (u, v) of a chessboard's central inner corner, or None if not found.

    Args:
        image: (H, W) grey or (H, W, 3) RGB image, uint8 (or float in [0, 1]).
        pattern: (cols, rows) inner corners, both odd.
        where: the image's name for messages.

    Returns:
        (2,) float64 pixel coordinates (column, row; pixel centres at integers).
    """
    cols, rows = pattern
    if cols < 3 or rows < 3 or cols % 2 == 0 or rows % 2 == 0:
        raise InputError(f"pattern {cols}x{rows}: expected odd numbers of inner corners (>= 3)")
    gray = _gray(image, where)
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    found, corners = cv2.findChessboardCorners(gray, (cols, rows), flags=flags)
    if not found or corners is None or len(corners) != cols * rows:
        return None
    pts = corners.reshape(rows, cols, 2)
    spacing = float(
        min(
            np.linalg.norm(np.diff(pts, axis=1), axis=2).min(),
            np.linalg.norm(np.diff(pts, axis=0), axis=2).min(),
        )
    )
    # The search window must stay inside one square, or it locks onto the neighbour corner.
    half = int(max(2, min(11, math.floor(spacing / 2.5))))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 1e-4)
    refined = cv2.cornerSubPix(gray, corners.astype(np.float32), (half, half), (-1, -1), criteria)
    img_pts = refined.reshape(-1, 2).astype(np.float64)
    grid = np.array([[c, r] for r in range(rows) for c in range(cols)], dtype=np.float64)
    H, _ = cv2.findHomography(grid, img_pts, 0)
    if H is None:
        return img_pts[(rows // 2) * cols + cols // 2]
    centre = H @ np.array([cols // 2, rows // 2, 1.0])
    return np.asarray(centre[:2] / centre[2], dtype=np.float64)


@dataclass
class CameraCalibrationResult:
    """A camera-to-base calibration.

    Attributes:
        T_c2b: (4, 4) camera pose in the base frame, metres.
        residuals_px: (N,) reprojection error of every pair, pixels (outliers included).
        inliers: (N,) True for pairs the final fit used.
        names: (N,) the pairs' names (image files) for messages.
        warnings: one line per suspicious pair (an outlier) or weak configuration.
    """

    T_c2b: NDArray[np.float64]
    residuals_px: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    names: list[str]
    warnings: list[str] = field(default_factory=list)

    def residuals_json(self) -> dict[str, Any]:
        """The ``residuals`` entries of a calibration file."""
        r = self.residuals_px
        return {
            "camera_px": [round(float(v), 4) for v in r],
            "camera_pairs": list(self.names),
            "camera_inlier": [bool(v) for v in self.inliers],
            "camera_rms_px": round(float(np.sqrt(np.mean(r[self.inliers] ** 2))), 4),
        }


def _project(T_b2c: NDArray[np.float64], K: NDArray[np.float64], P_b: NDArray[np.float64]) -> Any:
    P_c = apply_T(T_b2c, P_b)
    uv = P_c[:, :2] / P_c[:, 2:3]
    return np.stack([K[0, 0] * uv[:, 0] + K[0, 2], K[1, 1] * uv[:, 1] + K[1, 2]], axis=1), P_c[:, 2]


def calibrate_camera_to_base(
    pixels_uv: ArrayLike,
    points_b: ArrayLike,
    intrinsics: Intrinsics,
    *,
    names: list[str] | None = None,
    ransac_px: float = 2.0,
    outlier_px: float = 1.0,
    where: str = "calibration",
) -> CameraCalibrationResult:
    """Solve ``T_c2b`` from pairs of a base-frame point and its pixel (robust PnP).

    Args:
        pixels_uv: (N, 2) pixel coordinates (column, row) of the central corner.
        points_b: (N, 3) the same points in the base frame (MoCap marker centroid), metres.
        intrinsics: the camera's pinhole intrinsics (the images are rectified).
        names: (N,) names of the pairs for messages (default: their indices).
        ransac_px: RANSAC inlier threshold in pixels.
        outlier_px: pairs whose final reprojection error exceeds this get a warning.
        where: the input's name for messages.

    Raises:
        CalibrationError: fewer than 6 pairs, points on a line, or no consistent solution.
    """
    if not (ransac_px > 0 and outlier_px > 0):
        raise InputError(
            f"{where}: ransac_px and outlier_px must be positive, got {ransac_px}, {outlier_px}"
        )
    uv = np.asarray(pixels_uv, dtype=np.float64).reshape(-1, 2)
    Pb = np.asarray(points_b, dtype=np.float64).reshape(-1, 3)
    n = uv.shape[0]
    labels = names if names is not None else [str(i) for i in range(n)]
    if Pb.shape[0] != n or len(labels) != n:
        raise InputError(f"{where}: {n} pixels but {Pb.shape[0]} points")
    if n < MIN_PAIRS:
        raise CalibrationError(
            f"{where}: {n} chessboard detections with MoCap centroids; expected at least "
            f"{MIN_PAIRS} placements spread over the workspace"
        )
    if not (np.isfinite(uv).all() and np.isfinite(Pb).all()):
        raise InputError(f"{where}: NaN or infinite pixel or point")
    sv = np.linalg.svd(Pb - Pb.mean(axis=0), compute_uv=False)
    if sv[1] < 0.02 * math.sqrt(n):  # every point within ~2 cm of one line
        raise CalibrationError(
            f"{where}: the {n} board positions lie on a line; move the board across the workspace"
        )
    K = intrinsics.K
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        Pb.reshape(-1, 1, 3),
        uv.reshape(-1, 1, 2),
        K,
        None,
        iterationsCount=2000,
        reprojectionError=float(ransac_px),
        confidence=0.999,
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not ok or inl is None or len(inl) < MIN_PAIRS:
        got = 0 if inl is None else len(inl)
        raise CalibrationError(
            f"{where}: no camera pose fits at least {MIN_PAIRS} of the {n} pairs within "
            f"{ransac_px} px (best: {got}); check the intrinsics and the centroid file"
        )
    inliers = np.zeros(n, dtype=bool)
    inliers[np.asarray(inl, dtype=np.int64).reshape(-1)] = True
    for _ in range(2):  # refine on the inliers, then let pairs rejoin or leave once
        rvec, tvec = cv2.solvePnPRefineLM(
            Pb[inliers].reshape(-1, 1, 3), uv[inliers].reshape(-1, 1, 2), K, None, rvec, tvec
        )
        R, _ = cv2.Rodrigues(rvec)
        T_b2c = T_from_Rt(R, np.asarray(tvec).reshape(3))
        proj, z = _project(T_b2c, K, Pb)
        res = np.linalg.norm(proj - uv, axis=1)
        new = (res <= ransac_px) & (z > 0)
        if new.sum() < MIN_PAIRS or np.array_equal(new, inliers):
            break
        inliers = new
    T_c2b = invert(T_b2c)
    warnings = [
        f"{where}: pair {labels[i]}: reprojection error {res[i]:.2f} px > {outlier_px} px"
        + ("" if inliers[i] else " (outlier, not used)")
        for i in range(n)
        if res[i] > outlier_px
    ]
    if inliers.sum() < 10:
        warnings.append(
            f"{where}: only {int(inliers.sum())} pairs used; 15 or more spread over "
            "the workspace give a steadier T_c2b"
        )
    return CameraCalibrationResult(
        T_c2b=T_c2b, residuals_px=res, inliers=inliers, names=labels, warnings=warnings
    )


def read_centroids_csv(path: str | os.PathLike[str]) -> dict[str, NDArray[np.float64]]:
    """Read ``image,x,y,z`` rows: image file name -> (3,) marker centroid (base frame, metres).

    Raises :class:`InputError` naming the file and line for missing columns, bad numbers and
    repeated image names.
    """
    p = Path(path)
    col, rows = read_csv_columns(
        p,
        ("image", "x", "y", "z"),
        what="centroid file",
        expected="image,x,y,z (base frame, metres)",
    )
    out: dict[str, NDArray[np.float64]] = {}
    for k, row in rows:
        name = row[col["image"]].strip()
        try:
            xyz = np.array([float(row[col[c]]) for c in ("x", "y", "z")])
        except ValueError as err:
            raise InputError(f"{p}: line {k}: x, y, z must be numbers ({err})") from err
        if not np.isfinite(xyz).all():
            raise InputError(f"{p}: line {k}: x, y, z must be finite")
        if name in out:
            raise InputError(f"{p}: line {k}: image {name!r} appears twice")
        out[name] = xyz
    return out


def calibrate_camera_from_folder(
    images: str | os.PathLike[str],
    centroids_csv: str | os.PathLike[str],
    intrinsics: Intrinsics,
    pattern: tuple[int, int],
    *,
    ransac_px: float = 2.0,
    outlier_px: float = 1.0,
) -> CameraCalibrationResult:
    """Detect the board in every image that has a centroid, then :func:`calibrate_camera_to_base`.

    Images without a detected board are skipped with a warning; images the CSV names but the
    folder lacks are an error.
    """
    folder = Path(images)
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of images")
    cents = read_centroids_csv(centroids_csv)
    if not cents:
        raise CalibrationError(f"{centroids_csv}: no rows; expected one per board placement")
    uv: list[NDArray[np.float64]] = []
    pts: list[NDArray[np.float64]] = []
    names: list[str] = []
    skipped: list[str] = []
    for name, xyz in cents.items():
        f = folder / name
        if not f.is_file():
            raise InputError(f"{centroids_csv}: image {name!r} is not in {folder}")
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise InputError(f"{f}: not a readable image")
        if img.shape != (intrinsics.height, intrinsics.width):
            raise InputError(
                f"{f}: image is {img.shape[1]}x{img.shape[0]}, the intrinsics are "
                f"{intrinsics.width}x{intrinsics.height}"
            )
        c = find_central_corner(img, pattern, where=str(f))
        if c is None:
            skipped.append(name)
            continue
        uv.append(c)
        pts.append(xyz)
        names.append(name)
    if len(names) < MIN_PAIRS:
        raise CalibrationError(
            f"{folder}: the {pattern[0]}x{pattern[1]} chessboard was found in {len(names)} of "
            f"{len(cents)} images; expected at least {MIN_PAIRS} (check --pattern: inner corners)"
        )
    res = calibrate_camera_to_base(
        np.array(uv),
        np.array(pts),
        intrinsics,
        names=names,
        ransac_px=ransac_px,
        outlier_px=outlier_px,
        where=str(folder),
    )
    res.warnings[:0] = [
        f"{folder / s}: no {pattern[0]}x{pattern[1]} chessboard found; skipped" for s in skipped
    ]
    return res
