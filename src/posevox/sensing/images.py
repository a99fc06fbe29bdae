"""RGB-D image pairs: colour and depth PNGs (OpenCV) and NumPy captures, to organised clouds.

Depth PNGs are single-channel uint16 in units of ``depth_scale_m`` (the dataset's
``depth_scale_m``, 1 mm by default, as RealSense and Kinect drivers write them); 0 means no return.
Colour PNGs are 8-bit RGB(A) (OpenCV's BGR order is converted here; alpha is dropped) registered
to the depth image.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_write_bytes
from posevox.errors import CloudError, InputError
from posevox.sensing.camera import Intrinsics, points_from_depth
from posevox.sensing.cloud import PointCloud
from posevox.sensing.files import describe_error

__all__ = [
    "RGBDFrame",
    "cloud_from_rgbd",
    "read_depth_png",
    "read_rgb_png",
    "read_rgbd_npz",
    "read_rgbd_pair",
    "write_depth_png",
    "write_rgb_png",
]

_U16_MAX = np.iinfo(np.uint16).max


@dataclass
class RGBDFrame:
    """One RGB-D capture with registered colour.

    Attributes:
        rgb: (H, W, 3) uint8 colour.
        depth_m: (H, W) float32 depth along the optical axis in metres, NaN = no return.
        intrinsics: the depth camera's pinhole intrinsics (H, W must match).
        arrays: any other arrays the source held (e.g. ``object_points_cam_m`` of NVlabs'
            6-DOF GraspNet RealSense demo captures), by name.
    """

    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    intrinsics: Intrinsics
    arrays: dict[str, NDArray[Any]] = field(default_factory=dict)

    def cloud(self) -> PointCloud:
        """The organised XYZRGB cloud in the camera frame (shape (H, W), NaN = no return)."""
        return cloud_from_rgbd(self.rgb, self.depth_m, self.intrinsics, where="rgbd frame")


def cloud_from_rgbd(
    rgb: NDArray[np.uint8] | None,
    depth_m: NDArray[np.floating],
    intrinsics: Intrinsics,
    *,
    where: str = "rgbd",
    stamp_ns: int | None = None,
) -> PointCloud:
    """Back-project a depth image (and registered colour) to an organised camera-frame cloud.

    Args:
        rgb: (H, W, 3) uint8 colour, or None (grey, ``has_colour=False``).
        depth_m: (H, W) depth in metres; 0 or NaN = no return.
        intrinsics: pinhole intrinsics whose width x height is W x H.
        where: names the input in error messages (e.g. the depth file).

    Raises:
        CloudError: shapes disagree with the intrinsics, or no pixel has a return.
    """
    d = np.asarray(depth_m)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise CloudError(
            f"{where}: depth is {d.shape[1] if d.ndim > 1 else '?'}x{d.shape[0] if d.ndim else '?'}"
            f" but the intrinsics say {intrinsics.width}x{intrinsics.height}"
        )
    if rgb is not None and np.asarray(rgb).shape != (intrinsics.height, intrinsics.width, 3):
        raise CloudError(
            f"{where}: colour has shape {np.asarray(rgb).shape}, expected "
            f"({intrinsics.height}, {intrinsics.width}, 3) to match the depth"
        )
    try:
        pts = points_from_depth(d, intrinsics, rgb)
    except InputError as err:
        raise CloudError(f"{where}: {err}") from err
    if not np.isfinite(pts[:, 2]).any():
        raise CloudError(f"{where}: no pixel has a depth return")
    return PointCloud(
        points=pts,
        frame="camera",
        shape=(intrinsics.height, intrinsics.width),
        stamp_ns=stamp_ns,
        has_colour=rgb is not None,
    )


def _cv2() -> Any:
    import cv2

    return cv2


def _imread(p: Path) -> NDArray[Any]:
    if not p.is_file():
        raise CloudError(f"{p}: no such file")
    cv2 = _cv2()
    try:
        raw = np.fromfile(p, dtype=np.uint8)
        img = cv2.imdecode(raw, cv2.IMREAD_UNCHANGED)
    except Exception as err:  # OpenCV raises cv2.error on some damaged files
        raise CloudError(f"{p}: not a readable image ({describe_error(err)})") from err
    if img is None:
        raise CloudError(f"{p}: not a readable image")
    return np.asarray(img)


def read_rgb_png(path: str | os.PathLike[str]) -> NDArray[np.uint8]:
    """Read an 8-bit colour image (PNG or anything OpenCV reads) as (H, W, 3) uint8 RGB."""
    p = Path(path)
    img = _imread(p)
    cv2 = _cv2()
    if img.dtype != np.uint8:
        raise CloudError(f"{p}: colour image must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        return np.ascontiguousarray(np.repeat(img[:, :, None], 3, axis=2))
    if img.ndim == 3 and img.shape[2] == 3:
        return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    if img.ndim == 3 and img.shape[2] == 4:
        return np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_BGRA2RGB))
    raise CloudError(f"{p}: colour image has an unexpected shape {img.shape}")


def read_depth_png(
    path: str | os.PathLike[str], depth_scale_m: float = 0.001
) -> NDArray[np.float32]:
    """Read a single-channel uint16 depth PNG as (H, W) float32 metres, NaN where it is 0."""
    p = Path(path)
    if not depth_scale_m > 0:
        raise InputError(f"{p}: depth_scale_m must be positive, got {depth_scale_m}")
    img = _imread(p)
    if img.ndim != 2 or img.dtype != np.uint16:
        raise CloudError(
            f"{p}: depth image must be single-channel uint16, got {img.dtype} shape {img.shape}"
        )
    d = img.astype(np.float32) * np.float32(depth_scale_m)
    d[img == 0] = np.nan
    return d


def read_rgbd_pair(
    rgb_path: str | os.PathLike[str],
    depth_path: str | os.PathLike[str],
    intrinsics: Intrinsics,
    depth_scale_m: float = 0.001,
    *,
    stamp_ns: int | None = None,
) -> PointCloud:
    """Read a colour PNG and a depth PNG and back-project them to an organised camera-frame cloud.

    Raises:
        CloudError: a file is missing or unreadable, the sizes disagree with each other or with
            the intrinsics, or the depth has no return at all. The message names the file.
    """
    rgb = read_rgb_png(rgb_path)
    depth = read_depth_png(depth_path, depth_scale_m)
    if rgb.shape[:2] != depth.shape:
        raise CloudError(
            f"{rgb_path}: colour is {rgb.shape[1]}x{rgb.shape[0]} but depth {depth_path} is "
            f"{depth.shape[1]}x{depth.shape[0]}"
        )
    return cloud_from_rgbd(rgb, depth, intrinsics, where=str(depth_path), stamp_ns=stamp_ns)


def _encode_png(p: Path, img: NDArray[Any]) -> bytes:
    cv2 = _cv2()
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise InputError(f"{p}: OpenCV could not encode the image")
    return bytes(buf.tobytes())


def write_rgb_png(path: str | os.PathLike[str], rgb: NDArray[np.uint8]) -> None:
    """Write (H, W, 3) uint8 RGB as a PNG, atomically."""
    p = Path(path)
    c = np.asarray(rgb)
    if c.ndim != 3 or c.shape[2] != 3 or c.dtype != np.uint8:
        raise InputError(f"{p}: colour must be (H, W, 3) uint8, got {c.dtype} shape {c.shape}")
    atomic_write_bytes(p, _encode_png(p, np.ascontiguousarray(c[:, :, ::-1])))


def write_depth_png(
    path: str | os.PathLike[str], depth_m: NDArray[np.floating], depth_scale_m: float = 0.001
) -> None:
    """Write (H, W) depth in metres as a uint16 PNG in units of ``depth_scale_m``, atomically.

    NaN, zero and negative depths are written as 0 (no return). Depths are rounded to the nearest
    unit. A depth beyond ``65535 * depth_scale_m`` cannot be written and raises
    :class:`InputError` (choose a larger ``depth_scale_m``).
    """
    p = Path(path)
    if not depth_scale_m > 0:
        raise InputError(f"{p}: depth_scale_m must be positive, got {depth_scale_m}")
    d = np.asarray(depth_m, dtype=np.float64)
    if d.ndim != 2:
        raise InputError(f"{p}: depth must be (H, W), got shape {d.shape}")
    valid = np.isfinite(d) & (d > 0)
    units = np.zeros(d.shape, dtype=np.float64)
    units[valid] = np.rint(d[valid] / depth_scale_m)
    if units.max(initial=0.0) > _U16_MAX:
        raise InputError(
            f"{p}: depth {float(d[valid].max()):.3f} m exceeds the uint16 range of "
            f"{_U16_MAX * depth_scale_m:.3f} m at depth_scale_m={depth_scale_m}"
        )
    # A positive depth below half a unit would round to 0, i.e. "no return"; keep it a return.
    units[valid & (units == 0)] = 1
    atomic_write_bytes(p, _encode_png(p, units.astype(np.uint16)))


def read_rgbd_npz(path: str | os.PathLike[str]) -> RGBDFrame:
    """Read an RGB-D capture stored as ``.npz`` with ``rgb``, ``depth_m`` and ``K``.

    The layout of NVlabs' 6-DOF GraspNet RealSense demo captures: ``rgb`` (H, W, 3) uint8,
    ``depth_m`` (H, W) float metres (NaN or 0 = no return), ``K`` the 3x3 camera matrix; every
    other array is kept in :attr:`RGBDFrame.arrays`.

    Raises:
        CloudError: the file is missing, unreadable, lacks a key, or has inconsistent shapes.
    """
    p = Path(path)
    if not p.is_file():
        raise CloudError(f"{p}: no such file")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: np.asarray(z[k]) for k in z.files}
    except Exception as err:  # zipfile / numpy format errors on damaged files
        raise CloudError(f"{p}: not a readable .npz file ({describe_error(err)})") from err
    missing = [k for k in ("rgb", "depth_m", "K") if k not in arrays]
    if missing:
        raise CloudError(f"{p}: missing array(s) {missing} (has {sorted(arrays)})")
    rgb, depth, K = arrays.pop("rgb"), arrays.pop("depth_m"), arrays.pop("K")
    if depth.ndim != 2:
        raise CloudError(f"{p}: depth_m must be (H, W), got shape {depth.shape}")
    h, w = depth.shape
    if rgb.shape != (h, w, 3) or rgb.dtype != np.uint8:
        raise CloudError(f"{p}: rgb must be ({h}, {w}, 3) uint8, got {rgb.dtype} {rgb.shape}")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise CloudError(f"{p}: K must be a finite 3x3 matrix, got shape {K.shape}")
    try:
        intr = Intrinsics(width=w, height=h, fx=float(K[0, 0]), fy=float(K[1, 1]),
                          cx=float(K[0, 2]), cy=float(K[1, 2]))
    except InputError as err:
        raise CloudError(f"{p}: bad K ({err})") from err
    d = depth.astype(np.float32)
    d[~(np.isfinite(d) & (d > 0))] = np.nan
    return RGBDFrame(rgb=np.ascontiguousarray(rgb), depth_m=d, intrinsics=intr, arrays=arrays)
