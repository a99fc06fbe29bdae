"""What the lab gives: a labelled capture (:class:`LabSample`) and the clutter it stands among
(:class:`DistractorLayout`)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from posevox.lab.render import Body
from posevox.sensing.camera import Intrinsics, points_from_depth

__all__ = ["REDRAW_REASONS", "DistractorLayout", "LabSample"]

REDRAW_REASONS = ("out_of_view", "no_visible_pixel")
"""Why a drawn placement was refused and drawn again (:attr:`LabSample.redraws`):
``out_of_view``: part of the object would fall outside the image or the camera's range;
``no_visible_pixel``: rendered, no pixel of the object had a depth return (hidden behind
distractors, or every return lost)."""


@dataclass
class LabSample:
    """One labelled capture. Images are (H, W) in the depth camera's pixel grid.

    Attributes:
        rgb: (H, W, 3) uint8 registered colour.
        depth_m: (H, W) float32 depth along the optical axis (camera frame), metres, NaN = no
            return; what the sensor reports, with every effect switched on in the config.
        x_m, y_m, yaw_deg: the MoCap label: the fitted pose of the object frame in the base
            frame (metres, degrees in [0, 360)); NaN for a scene without the object.
        T_o2b_true: (4, 4) the exact object pose; T_o2b_mocap: (4, 4) the MoCap's fit (all NaN
            for a scene without the object).
        T_c2b: (4, 4) the exact camera pose the frame was rendered from (with
            ``randomise.camera_*`` off, ``Lab.T_c2b``; on, a jittered copy of it).
        intrinsics: the depth image intrinsics.
        object_mask: (H, W) bool, pixels whose ray first hits the object (markers excluded).
        marker_mask: (H, W) bool, pixels whose ray first hits a marker (voids in depth).
        depth_exact_m: (H, W) float32 noise-free depth (markers and out-of-range are NaN).
        distractors_T: poses (4, 4) of the distractors placed, base frame.
        present: False for a scene without the object (:meth:`Lab.sample` ``present=False``).
        redraws: placements refused before this one, by reason (:data:`REDRAW_REASONS`).
        T_bench2b: (4, 4) the pose of the rendered bench's top (its z = 0 plane) in the base
            frame: the identity unless ``randomise.bench_*`` moved it.
        depth_model, noise_scale: the depth model and noise multiplier the frame was made with.
    """

    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    x_m: float
    y_m: float
    yaw_deg: float
    T_o2b_true: NDArray[np.float64]
    T_o2b_mocap: NDArray[np.float64]
    T_c2b: NDArray[np.float64]
    intrinsics: Intrinsics
    object_mask: NDArray[np.bool_]
    marker_mask: NDArray[np.bool_]
    depth_exact_m: NDArray[np.float32]
    distractors_T: list[NDArray[np.float64]]
    present: bool = True
    redraws: dict[str, int] = field(default_factory=lambda: dict.fromkeys(REDRAW_REASONS, 0))
    T_bench2b: NDArray[np.float64] = field(default_factory=lambda: np.eye(4))
    depth_model: str = "time_of_flight"
    noise_scale: float = 1.0

    @property
    def n_object_px(self) -> int:
        """Object pixels with a depth return."""
        return int((self.object_mask & np.isfinite(self.depth_m)).sum())

    @property
    def label(self) -> tuple[float, float, float]:
        """(x_m, y_m, yaw_deg), the MoCap label."""
        return (self.x_m, self.y_m, self.yaw_deg)

    def points_c(self) -> NDArray[np.float32]:
        """The organised cloud, (H * W, 6) float32 XYZRGB in the camera frame (NaN = no return)."""
        return points_from_depth(self.depth_m, self.intrinsics, self.rgb)


@dataclass(frozen=True)
class DistractorLayout:
    """Distractors standing on the bench (:meth:`Lab.place_distractors`), reusable across frames.

    Attributes:
        bodies: the distractor shapes, each painted its colour.
        T_d2b: (4, 4) pose of each in the base frame (upright, on z = 0), metres.
        radii_m: radius of each one's footprint about its vertical axis, metres.
    """

    bodies: tuple[Body, ...] = ()
    T_d2b: tuple[NDArray[np.float64], ...] = ()
    radii_m: tuple[float, ...] = ()

    def __len__(self) -> int:
        return len(self.bodies)

    def clear_of(self, x_m: float, y_m: float, radius_m: float, gap_m: float = 0.01) -> bool:
        """Whether a circle (base frame, metres) keeps ``gap_m`` from every distractor."""
        return all(
            np.hypot(x_m - T[0, 3], y_m - T[1, 3]) >= radius_m + r + gap_m
            for T, r in zip(self.T_d2b, self.radii_m)
        )
