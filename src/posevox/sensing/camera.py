"""Pinhole intrinsics, depth back-projection (:meth:`Intrinsics.rays_c`, :func:`points_from_depth`),
the one reader of intrinsics files (:func:`read_intrinsics`, ROS camera_info too) and the presets
of real RGB-D cameras, shared by real sensors, the lab and calibration."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from posevox._io import parse_yaml, read_text
from posevox.errors import ConfigError, InputError

__all__ = [
    "CAMERA_PRESETS",
    "D435_COLOUR_640",
    "DEPTH_PRINCIPLES",
    "KINECT_V2_DEPTH",
    "XTION_REGISTERED_640",
    "CameraPreset",
    "Intrinsics",
    "camera_preset",
    "camera_preset_names",
    "points_from_depth",
    "read_intrinsics",
]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of a depth image with registered colour.

    Attributes:
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (the centre of pixel (0, 0) is at 0.0).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise ConfigError(f"intrinsics: width and height must be positive, got {self}")
        if not (self.fx > 0 and self.fy > 0):
            raise ConfigError(f"intrinsics: fx and fy must be positive, got {self}")

    @property
    def K(self) -> NDArray[np.float64]:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_c: NDArray[np.floating], min_z_m: float = 1e-6
                ) -> NDArray[np.float64]:
        """(N, 2) pixel coordinates (u, v) of (N, >=3) camera-frame points (metres); NaN for a
        point not in front of the camera (z <= ``min_z_m``) or not finite."""
        P = np.asarray(points_c, np.float64)
        with np.errstate(invalid="ignore"):
            z = np.where(P[:, 2] > min_z_m, P[:, 2], np.nan)
            return np.stack([self.fx * P[:, 0] / z + self.cx, self.fy * P[:, 1] / z + self.cy],
                            axis=1)

    def pixels(self, points_c: NDArray[np.floating], min_z_m: float = 1e-6
               ) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """The pixel (column u, row v) each camera-frame point falls in (rounded to the nearest
        centre) and whether it falls inside the image in front of the camera; u, v are 0 where
        it does not."""
        uv = np.rint(self.project(points_c, min_z_m))
        with np.errstate(invalid="ignore"):
            ok = (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (
                uv[:, 1] < self.height)
        uv = np.where(ok[:, None], uv, 0.0).astype(np.int64)
        return uv[:, 0], uv[:, 1], ok

    def rays_c(self, u: NDArray[np.floating], v: NDArray[np.floating]) -> NDArray[np.float64]:
        """(N, 3) ray directions in the camera frame through pixels ``(u, v)`` (columns, rows;
        (N,) each, the centre of pixel (0, 0) at 0.0), with z = 1: a point at depth z on the
        ray is ``z * ray`` (the pinhole back-projection; :meth:`project` inverts it)."""
        uu, vv = np.asarray(u, np.float64), np.asarray(v, np.float64)
        return np.stack([(uu - self.cx) / self.fx, (vv - self.cy) / self.fy,
                         np.ones_like(uu)], axis=-1)

    def scaled(self, factor: float) -> Intrinsics:
        """The same camera sampled ``factor`` times as finely (0.25: a quarter of the pixels per
        side; 3: a 3 x 3 supersampling grid).

        Pixel centres are at integer coordinates, so a pixel edge sits at -0.5 and the principal
        point maps as ``(c + 0.5) * factor - 0.5``; the size is rounded down to whole pixels.
        """
        if not factor > 0:
            raise ConfigError(f"intrinsics: the scale factor must be positive, got {factor}")
        return Intrinsics(
            width=int(np.floor(self.width * factor + 1e-9)),
            height=int(np.floor(self.height * factor + 1e-9)),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
        )

    def to_json(self) -> dict[str, Any]:
        """The ``intrinsics`` entry of dataset.json and calibration files."""
        return {
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
        }

    @classmethod
    def from_json(cls, data: Any, where: str = "intrinsics") -> Intrinsics:
        """Parse an ``intrinsics`` object; errors name ``where`` and the missing key."""
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected an object with width, height, fx, fy, cx, cy")
        try:
            return cls(
                width=int(data["width"]),
                height=int(data["height"]),
                fx=float(data["fx"]),
                fy=float(data["fy"]),
                cx=float(data["cx"]),
                cy=float(data["cy"]),
            )
        except KeyError as err:
            raise InputError(f"{where}: missing key {err.args[0]!r}") from err
        except (TypeError, ValueError) as err:
            raise InputError(f"{where}: {err}") from err


def read_intrinsics(path: str | os.PathLike[str]) -> tuple[Intrinsics, float | None]:
    """The intrinsics of a JSON or YAML file and its depth scale (metres per unit) where it
    gives one: the keys ``width``, ``height``, ``fx``, ``fy``, ``cx``, ``cy`` (bare, or under
    ``intrinsics`` beside ``depth_scale_m``), or a ROS ``sensor_msgs/CameraInfo`` as
    ``camera_calibration`` writes it (``image_width``, ``image_height``, ``camera_matrix.data``).

    Raises:
        InputError: unreadable, not JSON / YAML, or none of these layouts (naming the file and
            the key).
    """
    p = Path(path)
    text = read_text(p, "intrinsics file")
    if p.suffix.lower() == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as err:
            raise InputError(f"{p}: unreadable ({err})") from err
    else:
        data = parse_yaml(text, str(p))
    if isinstance(data, dict) and "camera_matrix" in data and "image_width" in data:
        try:
            K = [float(v) for v in data["camera_matrix"]["data"]]
            return Intrinsics(int(data["image_width"]), int(data["image_height"]), K[0], K[4],
                              K[2], K[5]), None
        except (KeyError, IndexError, TypeError, ValueError) as err:
            raise InputError(f"{p}: camera_info: expected camera_matrix.data of 9 numbers"
                             ) from err
    scale = data.get("depth_scale_m") if isinstance(data, dict) else None
    if isinstance(data, dict) and isinstance(data.get("intrinsics"), dict):
        data = data["intrinsics"]
    return Intrinsics.from_json(data, where=str(p)), None if scale is None else float(scale)


# Microsoft Kinect v2 depth camera (512 x 424, about 70.6 x 60 degrees field of view), with the
# typical factory intrinsics reported by libfreenect2 / iai_kinect2 for the IR camera; colour is
# registered to the depth image, as iai_kinect2's "sd" topics publish it.
KINECT_V2_DEPTH = Intrinsics(width=512, height=424, fx=365.456, fy=365.456, cx=254.878, cy=205.395)

# Kinect v1 / Asus Xtion / PrimeSense depth registered to the colour camera, as openni_launch's
# and openni2_launch's depth_registered/points publish XYZRGB: the colour camera's OpenNI default
# projection (fx = fy = 525 at 640 x 480). Real Kinect frames (the Point Cloud Library's test
# data) re-project exactly with it (bench/sensor_realism.py fits fx 525.0, cx 319.5-320).
XTION_REGISTERED_640 = Intrinsics(width=640, height=480, fx=525.0, fy=525.0, cx=319.5, cy=239.5)

# RealSense D435 depth aligned to its colour camera at 640 x 480 (rs2 align_to color, or
# realsense-ros align_depth): one unit's factory colour intrinsics, those of NVlabs' 6-DOF
# GraspNet demo captures.
D435_COLOUR_640 = Intrinsics(width=640, height=480, fx=616.4, fy=616.2, cx=310.3, cy=236.6)

DEPTH_PRINCIPLES = ("time_of_flight", "structured_light", "active_stereo")


@dataclass(frozen=True)
class CameraPreset:
    """A real RGB-D camera as posevox simulates it (``posevox generate --camera NAME``).

    Attributes:
        name: the preset's name.
        description: the camera and the stream the intrinsics describe.
        intrinsics: the output depth image (colour registered to it).
        min_range_m, max_range_m: depths outside give no return.
        principle: ``"time_of_flight"``, ``"structured_light"`` or ``"active_stereo"``.
        baseline_m: projector (structured light) or second imager (stereo) distance along the
            camera's x axis; None for time of flight.
        matching_focal_px: the focal length (pixels) at which disparity is matched, where it
            differs from the output image's (registered or aligned streams); None for time of
            flight.
        occluder_baseline_m: the distance along x, from the output (colour) camera, of the
            projector or second imager whose occlusion leaves holes beside near objects
            (None = ``baseline_m``).
        registration_offset_m: the depth camera's x in the output camera's frame where depth
            is registered to colour (0 = none).
        sources: where the numbers come from.
    """

    name: str
    description: str
    intrinsics: Intrinsics
    min_range_m: float
    max_range_m: float
    principle: str
    baseline_m: float | None = None
    matching_focal_px: float | None = None
    occluder_baseline_m: float | None = None
    registration_offset_m: float = 0.0
    sources: str = ""

    def __post_init__(self) -> None:
        if self.principle not in DEPTH_PRINCIPLES:
            raise ConfigError(f"camera preset {self.name}: principle must be one of "
                              f"{DEPTH_PRINCIPLES}, got {self.principle!r}")
        if not 0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(f"camera preset {self.name}: need 0 <= min_range_m < max_range_m")

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready description (dataset.json's ``sensor``)."""
        return {
            "preset": self.name,
            "description": self.description,
            "intrinsics": self.intrinsics.to_json(),
            "min_range_m": self.min_range_m,
            "max_range_m": self.max_range_m,
            "principle": self.principle,
            "baseline_m": self.baseline_m,
            "matching_focal_px": self.matching_focal_px,
            "occluder_baseline_m": self.occluder_baseline_m,
            "registration_offset_m": self.registration_offset_m,
            "sources": self.sources,
        }


CAMERA_PRESETS: dict[str, CameraPreset] = {
    "kinect_v2": CameraPreset(
        name="kinect_v2",
        description="Microsoft Kinect v2 (time of flight), 512 x 424 depth with registered "
        "colour (iai_kinect2 sd topics)",
        intrinsics=KINECT_V2_DEPTH,
        min_range_m=0.5,
        max_range_m=4.5,
        principle="time_of_flight",
        sources="intrinsics: libfreenect2 / iai_kinect2 factory IR values; range: Microsoft",
    ),
    "xtion": CameraPreset(
        name="xtion",
        description="Asus Xtion / PrimeSense / Microsoft Kinect v1 (structured light), 640 x 480 "
        "depth registered to colour (OpenNI depth_registered)",
        intrinsics=XTION_REGISTERED_640,
        min_range_m=0.45,
        max_range_m=4.0,
        principle="structured_light",
        baseline_m=0.075,
        matching_focal_px=570.3,
        occluder_baseline_m=0.05,
        registration_offset_m=-0.025,
        sources="intrinsics: OpenNI defaults (colour 525 px, infrared 570.3 px); baseline 7.5 cm "
        "and 1/8 px disparity: Konolige & Mihelich 2011; projector 5 cm and infrared camera "
        "2.5 cm either side of the colour camera (holes 42 mm / 'left', narrower 'right' on a "
        "real frame, bench/sensor_realism.py); range: returns from about 0.45 m (the spec's "
        "0.8-3.5 m is the recommended range)",
    ),
    "d435": CameraPreset(
        name="d435",
        description="Intel RealSense D435 (active stereo), depth matched at 1280 x 720 and "
        "aligned to the 640 x 480 colour camera",
        intrinsics=D435_COLOUR_640,
        min_range_m=0.28,
        max_range_m=3.0,
        principle="active_stereo",
        baseline_m=0.050,
        matching_focal_px=640.0,
        occluder_baseline_m=0.077,
        sources="baseline 50 mm, ideal range 0.3-3 m, min-z ~0.28 m at 1280 x 720: Intel D400 "
        "datasheet; colour intrinsics of one unit (6-DOF GraspNet demo captures); holes beside "
        "near objects as an occluder 77 mm away makes them, measured on those captures aligned "
        "to colour (74-84 mm, bench/sensor_realism.py)",
    ),
}
"""The cameras ``posevox generate --camera`` knows, by name (see :func:`camera_preset`)."""

_PRESET_ALIASES = {
    "kinect_v1": "xtion",
    "kinect1": "xtion",
    "primesense": "xtion",
    "asus_xtion": "xtion",
    "kinect2": "kinect_v2",
    "realsense_d435": "d435",
}


def camera_preset_names() -> list[str]:
    """The preset names (aliases: ``kinect_v1`` and ``primesense`` for ``xtion``)."""
    return list(CAMERA_PRESETS)


def camera_preset(name: str) -> CameraPreset:
    """The preset of a real camera by name (case-insensitive; aliases accepted).

    Raises:
        InputError: an unknown name; the message lists the known ones.
    """
    key = str(name).strip().lower().replace("-", "_")
    key = _PRESET_ALIASES.get(key, key)
    if key not in CAMERA_PRESETS:
        raise InputError(
            f"unknown camera {name!r}: use one of {', '.join(CAMERA_PRESETS)} (kinect_v1 and "
            "primesense are xtion)"
        )
    return CAMERA_PRESETS[key]


def points_from_depth(
    depth_m: NDArray[np.floating],
    intrinsics: Intrinsics,
    rgb: NDArray[np.uint8] | None = None,
) -> NDArray[np.float32]:
    """Back-project a depth image to an organised XYZRGB cloud in the camera frame.

    Args:
        depth_m: (H, W) depth along the optical axis in metres; 0 or NaN means no return.
        intrinsics: the depth camera's intrinsics (H, W must match).
        rgb: optional (H, W, 3) uint8 colour registered to the depth image.

    Returns:
        (H * W, 6) float32: x, y, z in metres (NaN where there is no return) and r, g, b in [0, 1]
        (0.5 grey where no colour is given), in row-major pixel order.
    """
    d = np.asarray(depth_m, dtype=np.float32)
    if d.shape != (intrinsics.height, intrinsics.width):
        raise InputError(
            f"depth: shape {d.shape} does not match the intrinsics' "
            f"{intrinsics.height}x{intrinsics.width}"
        )
    h, w = d.shape
    if rgb is None:
        c = np.zeros((0, 0, 3), np.uint8)
    else:
        c = np.asarray(rgb)
        if c.shape != (h, w, 3):
            raise InputError(f"rgb: shape {c.shape} does not match depth {d.shape}")
    out = np.empty((h * w, 6), dtype=np.float32)
    # one pass in float32 (a 640 x 480 image: about 1 ms; the NumPy passes took 11)
    _backproject_nb(d, np.float32(intrinsics.fx), np.float32(intrinsics.fy),
                    np.float32(intrinsics.cx), np.float32(intrinsics.cy), c, rgb is not None,
                    out)
    return out


@numba.njit(cache=True, nogil=True)
def _backproject_nb(d: NDArray[np.float32], fx: np.float32, fy: np.float32, cx: np.float32,
                    cy: np.float32, rgb: NDArray[Any], has_rgb: bool,
                    out: NDArray[np.float32]) -> None:
    """Fill ``out`` (H * W, 6) from the depth image (see :func:`points_from_depth`)."""
    h, w = d.shape
    full = np.float32(255.0)
    for v in range(h):
        fv = np.float32(v)
        for u in range(w):
            k = v * w + u
            z = d[v, u]
            if np.isfinite(z) and z > 0:
                out[k, 0] = (np.float32(u) - cx) / fx * z
                out[k, 1] = (fv - cy) / fy * z
                out[k, 2] = z
            else:
                out[k, 0] = np.nan
                out[k, 1] = np.nan
                out[k, 2] = np.nan
            for j in range(3):
                out[k, 3 + j] = np.float32(rgb[v, u, j]) / full if has_rgb else 0.5
