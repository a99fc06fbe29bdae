"""The simulated RGB-D camera (a Kinect v2 by default) and the scene light.

The camera frame is the optical frame: x right, y down, z forward; depth is the z coordinate of a
point in this frame (not the ray length), as a Kinect reports it.

Default placement, after the paper ("installed around 1 m from the workbench and at 45-degree
angle looking down"): the optical axis points at the bench centre (0.5, 0.25, 0) from 1.0 m away,
45 degrees below horizontal, heading along +y, so the camera stands on the long side of the bench
at y < 0 (at about (0.5, -0.46, 0.71)) and the robot on the far side (y > 0.5).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import ConfigError
from posevox.frames import check_T
from posevox.sensing.camera import KINECT_V2_DEPTH, Intrinsics

__all__ = ["CameraConfig", "LightConfig", "camera_pose", "pixel_directions_c"]


@dataclass(frozen=True)
class CameraConfig:
    """Where the camera is and what it sees.

    Attributes:
        intrinsics: pinhole intrinsics of the depth image (colour is registered to it).
        distance_m: distance from the optical centre to ``target_b`` along the optical axis.
        elevation_deg: angle of the optical axis below the horizontal (90 = straight down).
        azimuth_deg: heading of the optical axis in the base xy plane, from +x towards +y
            (90 = looking along +y).
        roll_deg: rotation of the image about the optical axis (0 = image x axis horizontal).
        target_b: the base-frame point (metres) the optical axis passes through.
        T_c2b: an explicit camera pose (4x4 rows, metres); when given it replaces the look-at
            placement above.
        min_range_m, max_range_m: depths outside this range give no return (Kinect v2:
            0.5-4.5 m, as Microsoft specifies it).
        model: the camera preset (``posevox.sensing.camera_preset``) it was made from, if any;
            a description only.
    """

    intrinsics: Intrinsics = KINECT_V2_DEPTH
    distance_m: float = 1.0
    elevation_deg: float = 45.0
    azimuth_deg: float = 90.0
    roll_deg: float = 0.0
    target_b: tuple[float, float, float] = (0.5, 0.25, 0.0)
    T_c2b: tuple[tuple[float, ...], ...] | None = None
    min_range_m: float = 0.5
    max_range_m: float = 4.5
    model: str | None = None

    def __post_init__(self) -> None:
        if not self.distance_m > 0:
            raise ConfigError(f"camera.distance_m must be positive, got {self.distance_m}")
        if not -90.0 < self.elevation_deg <= 90.0:
            raise ConfigError(f"camera.elevation_deg must be in (-90, 90]: {self.elevation_deg}")
        if len(self.target_b) != 3 or not np.all(np.isfinite(self.target_b)):
            raise ConfigError(f"camera.target_b must be 3 finite numbers, got {self.target_b}")
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise ConfigError(
                f"camera: need 0 <= min_range_m < max_range_m, got {self.min_range_m}, "
                f"{self.max_range_m}"
            )
        if self.T_c2b is not None:
            try:
                check_T(self.T_c2b, "camera.T_c2b")
            except Exception as err:
                raise ConfigError(str(err)) from err

    def _model_name(self) -> str:
        if self.model is not None:
            return f"{self.model} (simulated)"
        return "Kinect v2 (simulated)" if self.intrinsics == KINECT_V2_DEPTH else "pinhole"

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready description (for dataset.json's ``sensor`` entry)."""
        return {
            "model": self._model_name(),
            "intrinsics": self.intrinsics.to_json(),
            "distance_m": self.distance_m,
            "elevation_deg": self.elevation_deg,
            "azimuth_deg": self.azimuth_deg,
            "roll_deg": self.roll_deg,
            "target_b": list(self.target_b),
            "T_c2b": None if self.T_c2b is None else [list(r) for r in self.T_c2b],
            "min_range_m": self.min_range_m,
            "max_range_m": self.max_range_m,
        }


@dataclass(frozen=True)
class LightConfig:
    """A directional light plus ambient light for Lambertian shading.

    A surface of albedo ``a`` with unit normal ``n`` is drawn as
    ``a * (ambient + diffuse * max(0, n . l))``, with ``l`` the unit vector towards the light.

    Attributes:
        towards_light_b: direction from the scene towards the light, base frame (normalised).
        ambient, diffuse: the two weights, each in [0, 2].
        background_rgb: colour (0-255) of pixels whose ray hits nothing.
    """

    towards_light_b: tuple[float, float, float] = (0.3, -0.5, 1.0)
    ambient: float = 0.4
    diffuse: float = 0.6
    background_rgb: tuple[int, int, int] = field(default=(35, 35, 40))

    def __post_init__(self) -> None:
        v = np.asarray(self.towards_light_b, dtype=np.float64)
        if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
            raise ConfigError(f"light.towards_light_b must be a non-zero 3-vector, got {v}")
        if not (0.0 <= self.ambient <= 2.0 and 0.0 <= self.diffuse <= 2.0):
            raise ConfigError(f"light: ambient and diffuse must be in [0, 2], got {self}")
        if len(self.background_rgb) != 3 or not all(0 <= c <= 255 for c in self.background_rgb):
            raise ConfigError(f"light.background_rgb must be 3 values in 0-255, got {self}")

    @property
    def direction_b(self) -> NDArray[np.float64]:
        """The unit vector towards the light, base frame."""
        v = np.asarray(self.towards_light_b, dtype=np.float64)
        return v / np.linalg.norm(v)


def camera_pose(cfg: CameraConfig) -> NDArray[np.float64]:
    """The camera pose ``T_c2b`` (4x4, metres) of a :class:`CameraConfig`.

    The look-at placement puts the optical centre at ``target_b - distance_m * forward`` with
    ``forward`` given by the elevation and azimuth; image x is horizontal (before roll), image y
    points down the slope.
    """
    if cfg.T_c2b is not None:
        return check_T(cfg.T_c2b, "camera.T_c2b")
    el = np.radians(cfg.elevation_deg)
    az = np.radians(cfg.azimuth_deg)
    forward = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    # Straight down has no horizontal heading: take image x along the azimuth's right-hand side.
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        right = np.array([np.sin(az), -np.cos(az), 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    roll = np.radians(cfg.roll_deg)
    x_c = np.cos(roll) * right + np.sin(roll) * down
    y_c = np.cross(forward, x_c)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2] = x_c, y_c, forward
    T[:3, 3] = np.asarray(cfg.target_b, dtype=np.float64) - cfg.distance_m * forward
    T[np.abs(T) < 1e-15] = 0.0  # cos(90 deg) round-off, so dataset.json reads cleanly
    return T


def pixel_directions_c(intrinsics: Intrinsics) -> NDArray[np.float64]:
    """(H, W, 3) ray directions in the camera frame through each pixel centre, with z = 1
    (:meth:`posevox.sensing.camera.Intrinsics.rays_c` of every pixel).

    Because z = 1, the ray parameter of a hit is the hit's depth (z in the camera frame).
    Pixel (u, v) = (column, row) has its centre at u, v (the Intrinsics convention).
    """
    u = np.arange(intrinsics.width, dtype=np.float64)
    v = np.arange(intrinsics.height, dtype=np.float64)
    uu, vv = np.meshgrid(u, v)
    return intrinsics.rays_c(uu, vv)
