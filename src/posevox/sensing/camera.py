"""Pinhole intrinsics and depth back-projection, shared by real sensors, the lab and calibration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import ConfigError, InputError

__all__ = ["KINECT_V2_DEPTH", "Intrinsics", "points_from_depth"]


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


# Microsoft Kinect v2 depth camera (512 x 424, about 70.6 x 60 degrees field of view), with the
# typical factory intrinsics reported by libfreenect2 / iai_kinect2 for the IR camera; colour is
# registered to the depth image, as iai_kinect2's "sd" topics publish it.
KINECT_V2_DEPTH = Intrinsics(width=512, height=424, fx=365.456, fy=365.456, cx=254.878, cy=205.395)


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
    d = np.where(np.isfinite(d) & (d > 0), d, np.nan).astype(np.float32)
    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    x = (u - intrinsics.cx) / intrinsics.fx * d
    y = (v - intrinsics.cy) / intrinsics.fy * d
    out = np.empty((h, w, 6), dtype=np.float32)
    out[..., 0] = x
    out[..., 1] = y
    out[..., 2] = d
    if rgb is None:
        out[..., 3:] = 0.5
    else:
        c = np.asarray(rgb)
        if c.shape != (h, w, 3):
            raise InputError(f"rgb: shape {c.shape} does not match depth {d.shape}")
        out[..., 3:] = c.astype(np.float32) / 255.0
    return out.reshape(-1, 6)
