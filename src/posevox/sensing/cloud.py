"""The point cloud type that flows through posevox."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from posevox.errors import CloudError

__all__ = ["PointCloud", "check_xyzrgb", "units_hint"]


def check_xyzrgb(points: NDArray[np.floating], where: str = "cloud") -> NDArray[np.float32]:
    """Return ``points`` as a float32 (N, 6) XYZRGB array, or raise :class:`CloudError`.

    Accepts (N, 3) (grey colour is added), (N, 6), or organised (H, W, 3|6) arrays. Colour is in
    [0, 1]; NaN coordinates mean no return and are kept.
    """
    try:
        P = np.asarray(points, dtype=np.float32)
    except (TypeError, ValueError) as err:
        raise CloudError(f"{where}: not a numeric array ({err})") from err
    if P.ndim == 3:
        P = P.reshape(-1, P.shape[-1])
    if P.ndim != 2 or P.shape[1] not in (3, 6):
        raise CloudError(f"{where}: expected an (N, 3) or (N, 6) XYZRGB array, got {P.shape}")
    if P.shape[1] == 3:
        P = np.concatenate([P, np.full((P.shape[0], 3), 0.5, np.float32)], axis=1)
    if P.shape[0] == 0:
        raise CloudError(f"{where}: the cloud has no points")
    return P


def units_hint(xyz: NDArray[np.floating]) -> str | None:
    """Why a cloud may have missed the workspace because of its units, or None.

    RGB-D sensors see from about 0.1 m to 10 m: where the median distance of the finite points
    from the camera is above 20 (a typical tabletop scene in millimetres reads 500-2000), the
    cloud is most likely in millimetres (PCL tools and some drivers write them); above 2e4,
    micrometres or a wrong scale.

    Args:
        xyz: (N, 3) camera-frame coordinates as given (NaN allowed).
    """
    P = np.asarray(xyz, np.float64).reshape(-1, 3)
    P = P[np.isfinite(P).all(axis=1)]
    if len(P) == 0:
        return None
    d = float(np.median(np.linalg.norm(P, axis=1)))
    if d <= 20.0:
        return None
    if d <= 2e4:
        return (f"the points lie a median {d:.0f} units from the camera: this cloud looks like "
                "millimetres; posevox takes metres (scale it by 0.001)")
    return (f"the points lie a median {d:.3g} units from the camera: far too far for metres; "
            "check the cloud's units (posevox takes metres)")


@dataclass
class PointCloud:
    """A coloured point cloud.

    Attributes:
        points: (N, 6) float32, x, y, z in metres and r, g, b in [0, 1]; NaN xyz = no return.
        frame: the frame the points are written in ("camera" or "base").
        shape: (height, width) for an organised cloud (N = height * width), else None.
        stamp_ns: the capture time in nanoseconds, where known.
        has_colour: False where the source had no colour (rgb is then 0.5 grey).
    """

    points: NDArray[np.float32]
    frame: str = "camera"
    shape: tuple[int, int] | None = None
    stamp_ns: int | None = None
    has_colour: bool = True

    @property
    def xyz_m(self) -> NDArray[np.float32]:
        """(N, 3) coordinates in metres."""
        return self.points[:, :3]

    @property
    def rgb(self) -> NDArray[np.float32]:
        """(N, 3) colour in [0, 1]."""
        return self.points[:, 3:6]

    def n_valid(self) -> int:
        """The number of points with finite coordinates."""
        return int(np.isfinite(self.points[:, :3]).all(axis=1).sum())
