"""What defines a simulated lab: :class:`LabConfig`, saved beside every generated dataset.

The object, the camera (its intrinsics, placement and depth model with its effects), the light,
the MoCap markers, the clutter, the bench and the per-sample randomisation of the cell. A real
camera's preset: :meth:`LabConfig.for_camera`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from numpy.typing import ArrayLike

from posevox.errors import ConfigError
from posevox.frames import check_T
from posevox.lab.camera import CameraConfig, LightConfig
from posevox.lab.mocap import MARKER_LAYOUTS
from posevox.lab.randomise import RandomisationConfig
from posevox.lab.scene import BENCH_AREA_M
from posevox.lab.sensor import NoiseConfig
from posevox.lab.triangulation import ActiveStereoConfig, StructuredLightConfig
from posevox.sensing.camera import DEPTH_PRINCIPLES, Intrinsics, camera_preset
from posevox.workspace import DEFAULT_WORKSPACE, Workspace

__all__ = ["LabConfig"]


@dataclass(frozen=True)
class LabConfig:
    """Everything that defines a simulated lab, saved beside every generated dataset.

    Attributes:
        object: a built-in object name (``posevox.lab.object_names()``) or a mesh file path.
        camera: the RGB-D camera (intrinsics, placement, range).
        light: the scene light.
        noise: the Kinect v2 time-of-flight depth effects, and the colour effects of every
            depth model (``NoiseConfig.off()`` for exact depth and colour).
        depth_model: ``"time_of_flight"`` (Kinect v2, ``noise``), ``"structured_light"``
            (Kinect v1 / Xtion / PrimeSense, ``structured_light``) or ``"active_stereo"``
            (RealSense D435, ``active_stereo``).
        structured_light, active_stereo: those models' effects (``posevox.lab.triangulation``).
        markers: draw the MoCap markers (voids in depth): the paper's marked object. False
            gives the unmarked object (labels are still MoCap-style).
        n_markers: markers on the object (3-8).
        marker_radius_m: marker sphere radius (the paper's markers are small: 3-4 mm).
        marker_layout: "spread" over the object, or "back" = opposite the +x feature.
        marker_seed: seeds where the markers go (one marked object per seed).
        mocap_noise_m: standard deviation of each measured marker coordinate (the paper's
            "0.2 mm error per marker").
        n_distractors: distractors placed on the bench, clear of the object.
        distractors_near: of those, how many stand right beside the object (touching it or a
            couple of centimetres away, on any side: in front of it, they hide part of it), as
            on a real cluttered table; the others anywhere on the bench.
        distractors_from: a folder of PLY / OBJ meshes (real scans, in their own colours) to
            draw the distractors from, instead of coloured primitives; the object's own file is
            left out.
        backgrounds_from: real captures of the user's cell from this camera (anything
            ``posevox.sensing.open_source`` reads: a folder of PLY / PCD clouds, RGB-D pairs or
            ``.npz`` captures, a recording), camera frame; each sample renders the object into
            one of them, occluded by the real depth (:mod:`posevox.lab.backgrounds`). The
            camera and the bench are then the captures': ``randomise`` may not move them.
        bench_margin_m: the object footprint stays this far inside the placement area.
        bench_thickness_m: board thickness (its top is z = 0).
        floor_z_m: height of the floor under the bench, base frame; None = no floor.
        workspace: the box of the base frame the dataset looks at (dataset.json's
            ``workspace``); objects and distractors are placed over its x, y footprint, and the
            bench covers the paper's 1 x 0.5 m board and that footprint.
        randomise: per-sample randomisation of the cell (``posevox.lab.randomise``); the
            default draws nothing.
        max_redraws: placements drawn per sample before giving up (the camera sees no place
            where the object fits, or it is always hidden).
    """

    object: str = "detergent"
    camera: CameraConfig = field(default_factory=CameraConfig)
    light: LightConfig = field(default_factory=LightConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    depth_model: str = "time_of_flight"
    structured_light: StructuredLightConfig = field(default_factory=StructuredLightConfig)
    active_stereo: ActiveStereoConfig = field(default_factory=ActiveStereoConfig)
    markers: bool = True
    n_markers: int = 4
    marker_radius_m: float = 0.004
    marker_layout: str = "spread"
    marker_seed: int = 0
    mocap_noise_m: float = 0.0002
    n_distractors: int = 0
    distractors_near: int = 0
    distractors_from: str | None = None
    backgrounds_from: str | None = None
    bench_margin_m: float = 0.0
    bench_thickness_m: float = 0.02
    floor_z_m: float | None = -0.75
    workspace: Workspace = DEFAULT_WORKSPACE
    randomise: RandomisationConfig = field(default_factory=RandomisationConfig)
    max_redraws: int = 200

    def __post_init__(self) -> None:
        if not isinstance(self.object, str) or not self.object:
            raise ConfigError(f"lab.object must be an object name or a mesh path: {self.object!r}")
        if self.depth_model not in DEPTH_PRINCIPLES:
            raise ConfigError(f"lab.depth_model must be one of {DEPTH_PRINCIPLES}, got "
                              f"{self.depth_model!r}")
        if not 3 <= self.n_markers <= 8:
            raise ConfigError(f"lab.n_markers must be 3-8, got {self.n_markers}")
        if not 0.0005 <= self.marker_radius_m <= 0.02:
            raise ConfigError(f"lab.marker_radius_m must be 0.5-20 mm, got {self.marker_radius_m}")
        if self.marker_layout not in MARKER_LAYOUTS:
            raise ConfigError(
                f"lab.marker_layout must be one of {MARKER_LAYOUTS}, got {self.marker_layout!r}"
            )
        if not 0.0 <= self.mocap_noise_m <= 0.01:
            raise ConfigError(f"lab.mocap_noise_m must be in [0, 0.01] m, got {self.mocap_noise_m}")
        if not 0 <= self.n_distractors <= 20:
            raise ConfigError(f"lab.n_distractors must be 0-20, got {self.n_distractors}")
        if not 0 <= self.distractors_near <= self.n_distractors:
            raise ConfigError(f"lab.distractors_near must be 0-{self.n_distractors} (the "
                              f"distractors), got {self.distractors_near}")
        x0, y0, x1, y1 = self.placement_area_m
        if not 0.0 <= self.bench_margin_m < min(x1 - x0, y1 - y0) / 2:
            raise ConfigError(f"lab.bench_margin_m out of range, got {self.bench_margin_m}")
        if not self.bench_thickness_m > 0:
            raise ConfigError(f"lab.bench_thickness_m must be > 0, got {self.bench_thickness_m}")
        if self.floor_z_m is not None and not self.floor_z_m < -self.bench_thickness_m:
            raise ConfigError(f"lab.floor_z_m must be below the bench, got {self.floor_z_m}")
        r = self.randomise
        if self.backgrounds_from is not None and (
                r.camera_shift_m or r.camera_turn_deg or r.bench_height_m or r.bench_tilt_deg):
            raise ConfigError("lab.backgrounds_from: the real captures fix the camera and the "
                              "bench; randomise.camera_* and randomise.bench_* must be 0")
        if isinstance(self.max_redraws, bool) or not 1 <= self.max_redraws <= 100_000:
            raise ConfigError(f"lab.max_redraws must be 1-100000, got {self.max_redraws}")

    @classmethod
    def for_camera(
        cls,
        name: str,
        *,
        T_c2b: ArrayLike | None = None,
        intrinsics: Intrinsics | None = None,
        **fields: Any,
    ) -> LabConfig:
        """A lab seen through a real camera's preset (``posevox.sensing.camera_preset``).

        Args:
            name: ``kinect_v2``, ``xtion`` (also ``kinect_v1``, ``primesense``) or ``d435``.
            T_c2b: (4, 4) the camera pose in the base frame (metres), e.g. from a calibration
                file; default the paper's placement (1 m from the bench centre, 45 degrees down).
            intrinsics: the image's intrinsics instead of the preset's (a calibration's); the
                depth model keeps the preset's matching focal length and baseline.
            fields: any other :class:`LabConfig` field.

        Raises:
            InputError: an unknown camera name.
        """
        preset = camera_preset(name)
        T = None if T_c2b is None else tuple(tuple(float(v) for v in row)
                                             for row in check_T(T_c2b, "T_c2b"))
        camera = CameraConfig(
            intrinsics=intrinsics or preset.intrinsics, T_c2b=T, model=preset.name,
            min_range_m=preset.min_range_m, max_range_m=preset.max_range_m,
        )
        extra: dict[str, Any] = {"camera": camera, "depth_model": preset.principle}
        if preset.principle == "structured_light":
            assert preset.baseline_m is not None and preset.matching_focal_px is not None
            extra["structured_light"] = StructuredLightConfig(
                baseline_m=preset.baseline_m, focal_px=preset.matching_focal_px,
                shadow_baseline_m=preset.occluder_baseline_m,
                registration_offset_m=preset.registration_offset_m)
        elif preset.principle == "active_stereo":
            assert preset.baseline_m is not None and preset.matching_focal_px is not None
            extra["active_stereo"] = ActiveStereoConfig(
                baseline_m=preset.baseline_m, focal_px=preset.matching_focal_px,
                occlusion_baseline_m=preset.occluder_baseline_m)
        extra.update(fields)
        return cls(**extra)

    @property
    def placement_area_m(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1): where objects and distractors stand, the workspace's footprint
        (base frame, metres); the paper's board for the default workspace."""
        lo, hi = self.workspace.min_m, self.workspace.max_m
        return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    @property
    def bench_area_m(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) of the board drawn without randomisation: the paper's board and the
        placement area together."""
        a, b = BENCH_AREA_M, self.placement_area_m
        return (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))

    def depth_config(self, model: str | None = None) -> dict[str, Any]:
        """The JSON description of a depth model's effects (default the lab's own)."""
        m = model or self.depth_model
        if m == "structured_light":
            return self.structured_light.to_json()
        if m == "active_stereo":
            return self.active_stereo.to_json()
        return self.noise.to_json()

    def describe(self) -> dict[str, Any]:
        """The sensor description for dataset.json: camera, depth model and noise (with
        sources), MoCap, the randomisation."""
        out: dict[str, Any] = {
            "camera": self.camera.to_json(),
            "depth_model": self.depth_model,
            "noise": self.noise.to_json(),
        }
        if self.depth_model != "time_of_flight":
            out[self.depth_model] = self.depth_config()
        out["mocap"] = {
            "markers_visible": self.markers,
            "n_markers": self.n_markers,
            "marker_radius_m": self.marker_radius_m,
            "marker_layout": self.marker_layout,
            "noise_m_per_marker_axis": self.mocap_noise_m,
        }
        if self.randomise.active:
            out["randomise"] = self.randomise.to_json()
        return out
