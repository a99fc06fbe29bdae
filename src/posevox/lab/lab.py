"""The simulated lab: bench, Kinect, MoCap and an object, producing labelled RGB-D samples.

Typical use::

    lab = Lab(LabConfig(object="mug"), seed=0)
    s = lab.sample(np.random.default_rng([0, 17]))
    s.rgb, s.depth_m           # what the Kinect reports (camera frame, NaN = no return)
    s.x_m, s.y_m, s.yaw_deg    # what the MoCap reports (base frame)
    s.T_o2b_true, lab.T_c2b    # the truth

    # The lab's own object (markers, sensor effects) at any pose, e.g. leaning, among distractors
    # kept in place over a whole recording:
    layout = lab.place_distractors(np.random.default_rng(1), keep_out=[(0.5, 0.25, 0.1)])
    s = lab.capture(T_o2b, np.random.default_rng([0, 18]), distractors=layout)

Other cameras (``LabConfig.for_camera("xtion")``: the preset's intrinsics, range and depth
model), per-sample randomisation of the cell (``LabConfig(randomise=RandomisationConfig.
sim2real())``: bench height and tilt, camera pose, object lean, depth model and noise level,
table look, light), real meshes as distractors (``distractors_from=DIR``) and scenes without
the object (``lab.sample(rng, present=False)``) are all in :class:`LabConfig` and
:meth:`Lab.sample`.

and for any other scene (a calibration chessboard with per-face colours, say)::

    frame = lab.render([(board_mesh, T_board2b)])      # bench and floor included
    frame = render_meshes([(board_mesh, T_board2b)], CameraConfig(...), scenery=False)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError, InputError
from posevox.frames import T_from_Rt, T_from_xyz_yaw, check_T, invert, yaw_deg_from_T
from posevox.lab.camera import CameraConfig, LightConfig, camera_pose
from posevox.lab.mocap import MARKER_LAYOUTS, marker_mesh, mocap_pose, place_markers
from posevox.lab.objects import load_mesh, make_object
from posevox.lab.randomise import (
    RandomisationConfig,
    Stance,
    axis_angle_R,
    table_albedo,
    tilt_on_bench,
)
from posevox.lab.render import Body, Renderer, RenderResult, StaticPlane
from posevox.lab.scene import (
    BENCH_AREA_M,
    BENCH_RGB,
    FLOOR_RGB,
    bench_mesh,
    distractor_meshes,
    floor_mesh,
    footprint_xy,
    place_distractors,
    sample_upright_pose,
)
from posevox.lab.sensor import NoiseConfig, sensor_depth, sensor_rgb
from posevox.lab.triangulation import (
    ActiveStereoConfig,
    StructuredLightConfig,
    active_stereo_depth,
    structured_light_depth,
)
from posevox.sensing.camera import DEPTH_PRINCIPLES, Intrinsics, camera_preset, points_from_depth
from posevox.workspace import DEFAULT_WORKSPACE, Workspace

__all__ = [
    "REDRAW_REASONS",
    "DistractorLayout",
    "Frame",
    "Lab",
    "LabConfig",
    "LabSample",
    "mesh_files",
    "render_meshes",
    "scenery_bodies",
]

_N_DISTRACTOR_SHAPES = 8
_MESH_FILES = (".ply", ".obj")

REDRAW_REASONS = ("out_of_view", "no_visible_pixel")
"""Why a drawn placement was refused and drawn again (:attr:`LabSample.redraws`):
``out_of_view``: part of the object would fall outside the image or the camera's range;
``no_visible_pixel``: rendered, no pixel of the object had a depth return (hidden behind
distractors, or every return lost)."""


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
        distractors_from: a folder of PLY / OBJ meshes (real scans, in their own colours) to
            draw the distractors from, instead of coloured primitives; the object's own file is
            left out.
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
    distractors_from: str | None = None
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
        x0, y0, x1, y1 = self.placement_area_m
        if not 0.0 <= self.bench_margin_m < min(x1 - x0, y1 - y0) / 2:
            raise ConfigError(f"lab.bench_margin_m out of range, got {self.bench_margin_m}")
        if not self.bench_thickness_m > 0:
            raise ConfigError(f"lab.bench_thickness_m must be > 0, got {self.bench_thickness_m}")
        if self.floor_z_m is not None and not self.floor_z_m < -self.bench_thickness_m:
            raise ConfigError(f"lab.floor_z_m must be below the bench, got {self.floor_z_m}")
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


@dataclass
class Frame:
    """A rendered frame of arbitrary meshes (:meth:`Lab.render`, :func:`render_meshes`).

    Attributes:
        rgb: (H, W, 3) uint8.
        depth_m: (H, W) float32 camera-frame depth, metres, NaN = no return.
        body_index: (H, W) int16: k = the k-th mesh passed, -2 = bench or floor, -1 = nothing.
        T_c2b: (4, 4) the camera pose.
        intrinsics: the image intrinsics.
    """

    rgb: NDArray[np.uint8]
    depth_m: NDArray[np.float32]
    body_index: NDArray[np.int16]
    T_c2b: NDArray[np.float64]
    intrinsics: Intrinsics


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


def scenery_bodies(cfg: LabConfig) -> list[Body]:
    """The static bodies of a lab: the bench and, unless disabled, the floor (base frame)."""
    bodies = [Body(bench_mesh(cfg.bench_thickness_m, cfg.bench_area_m), name="bench")]
    if cfg.floor_z_m is not None:
        bodies.append(Body(floor_mesh(cfg.floor_z_m), name="floor"))
    return bodies


DepthFn = Callable[[RenderResult, np.random.Generator], NDArray[np.float32]]


def _frame(
    result: RenderResult,
    light: LightConfig,
    noise: NoiseConfig,
    depth: DepthFn,
    rng: np.random.Generator,
    colour_result: RenderResult | None = None,
) -> Frame:
    r_depth, r_rgb = rng.spawn(2)
    return Frame(
        rgb=sensor_rgb(colour_result or result, light, noise, r_rgb),
        depth_m=depth(result, r_depth),
        body_index=result.body_index,
        T_c2b=result.T_c2b,
        intrinsics=result.intrinsics,
    )


def _tof(camera: CameraConfig, noise: NoiseConfig) -> DepthFn:
    return lambda result, rng: sensor_depth(result, camera, noise, rng)


def render_meshes(
    meshes_with_poses: Sequence[tuple[trimesh.Trimesh, ArrayLike]],
    camera: CameraConfig | None = None,
    light: LightConfig | None = None,
    *,
    scenery: bool = True,
    noise: NoiseConfig | None = None,
    rng: np.random.Generator | None = None,
    supersample: int = 1,
    nthreads: int = 0,
) -> Frame:
    """Render any coloured meshes at any poses through a camera (for calibration and tests).

    Args:
        meshes_with_poses: ``(mesh, T_x2b)`` pairs: a trimesh in its own frame x (metres; face,
            vertex or texture colour; per-face colour keeps edges sharp) and its (4, 4) pose in
            the base frame.
        camera: the camera; default the lab's Kinect v2 placement.
        light: the light; default :class:`LightConfig`.
        scenery: include the bench (top at z = 0) and the floor.
        noise: sensor effects to apply (with ``rng``); None = exact depth and colour.
        rng: the generator for the noise (default seed 0).
        supersample: an odd k >= 1; colour is averaged over k x k rays per pixel (anti-aliased
            edges); depth stays the centre ray's.
        nthreads: Open3D ray-casting threads (0 = all).

    Returns:
        A :class:`Frame` (rgb, depth_m, body_index, T_c2b, intrinsics).
    """
    camera = camera or CameraConfig()
    light = light or LightConfig()
    bodies = [(Body(m, name=f"mesh {k}"), T) for k, (m, T) in enumerate(meshes_with_poses)]
    static = scenery_bodies(LabConfig()) if scenery else []
    noise = noise or NoiseConfig.off()
    return _render(bodies, camera, light, static, noise, _tof(camera, noise),
                   rng or np.random.default_rng(0), supersample, nthreads)


def _render(
    bodies: Sequence[tuple[Body, ArrayLike]],
    camera: CameraConfig,
    light: LightConfig,
    static: Sequence[Body],
    noise: NoiseConfig,
    depth: DepthFn,
    rng: np.random.Generator,
    supersample: int,
    nthreads: int,
    renderer: Renderer | None = None,
) -> Frame:
    if supersample < 1 or supersample % 2 == 0:
        raise ConfigError(f"supersample must be an odd integer >= 1, got {supersample}")
    if supersample == 1:
        renderer = renderer or Renderer(camera, light, static, nthreads=nthreads)
        return _frame(renderer.render(bodies), light, noise, depth, rng)
    k = supersample
    intr = camera.intrinsics
    # Pixel (u, v) of the fine grid has its centre at ((u + 0.5) / k - 0.5) of the coarse grid,
    # so the middle ray of each k x k block is the coarse pixel's centre ray.
    fine = intr.scaled(k)
    big = Renderer(dataclasses.replace(camera, intrinsics=fine), light, static,
                   nthreads=nthreads).render(bodies)
    colour = big.colour
    colour[big.body_index == -1] = np.asarray(light.background_rgb, np.float32) / 255.0
    h, w = intr.height, intr.width
    mean = colour.reshape(h, k, w, k, 3).mean(axis=(1, 3)).astype(np.float32)
    c = slice(k // 2, None, k)
    centre = RenderResult(
        depth_m=big.depth_m[c, c], void=big.void[c, c], body_index=big.body_index[c, c],
        albedo=big.albedo[c, c], shade=big.shade[c, c], cos_incidence=big.cos_incidence[c, c],
        T_c2b=big.T_c2b, intrinsics=intr,
    )
    smooth = dataclasses.replace(centre, albedo=mean, shade=np.ones((h, w), np.float32),
                                 body_index=np.zeros((h, w), np.int16))
    return _frame(centre, light, noise, depth, rng, colour_result=smooth)


def _rows(T: NDArray[np.float64]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in T)


def _rgb01(rgb: tuple[int, int, int]) -> tuple[float, float, float]:
    return (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0)


def mesh_files(folder: str | Path, *, exclude: str | Path | None = None) -> list[Path]:
    """The PLY and OBJ meshes of a folder (sorted by name), without ``exclude``.

    Raises:
        InputError: the folder is missing or holds no mesh (other than ``exclude``).
    """
    d = Path(folder)
    if not d.is_dir():
        raise InputError(f"{d}: no such folder of distractor meshes")
    skip = Path(exclude).resolve() if exclude is not None else None
    files = sorted(p for p in d.iterdir()
                   if p.is_file() and p.suffix.lower() in _MESH_FILES and p.resolve() != skip)
    if not files:
        other = " other than the object's own" if skip is not None and skip.parent == d.resolve() \
            else ""
        raise InputError(f"{d}: holds no PLY or OBJ mesh{other} to draw distractors from")
    return files


@dataclass
class _Scene:
    """One sample's cell: where the bench and camera are, how it is lit and sensed."""

    renderer: Renderer
    camera: CameraConfig
    light: LightConfig
    T_bench2b: NDArray[np.float64]
    depth_model: str
    noise_scale: float = 1.0
    table_look: str | None = None
    table_area_m: tuple[float, float, float, float] = BENCH_AREA_M
    lean_dir_rad: float = 0.0
    lean_u: float = 0.0

    @property
    def moved_bench(self) -> bool:
        return not np.array_equal(self.T_bench2b, np.eye(4))


class Lab:
    """The bench, camera, MoCap and object of one :class:`LabConfig`, ready to sample.

    The ray-casting scenes are built once here (object with its markers, bench, floor,
    distractor shapes); each sample only moves them.

    Args:
        cfg: the lab.
        seed: seeds the shapes of the primitive distractors (their placement and colour come
            from each sample's generator).
        nthreads: Open3D ray-casting threads (0 = all cores).

    Raises:
        InputError: an unknown object, a bad mesh file or a distractor folder without meshes
            (named).
        ConfigError: an object too large for the placement area.
    """

    def __init__(self, cfg: LabConfig, seed: int = 0, *, nthreads: int = 0) -> None:
        self.cfg = cfg
        self.object_mesh = make_object(cfg.object)
        self.markers_o = place_markers(
            self.object_mesh, cfg.n_markers, cfg.marker_radius_m,
            layout=cfg.marker_layout, seed=cfg.marker_seed,
        )
        self._object = Body(self.object_mesh, name=cfg.object)
        vertices = np.asarray(self.object_mesh.vertices, dtype=np.float64)
        if cfg.markers:
            spheres = marker_mesh(self.markers_o, cfg.marker_radius_m)
            self._object = Body.from_parts([(self.object_mesh, False), (spheres, True)],
                                           name=cfg.object)
            vertices = np.concatenate([vertices, spheres.vertices])
        self._footprint = footprint_xy(trimesh.Trimesh(vertices)) if cfg.markers else \
            footprint_xy(self.object_mesh)
        self._hull_o = np.asarray(trimesh.convex.convex_hull(vertices).vertices, np.float64)
        self.object_radius_m = float(np.linalg.norm(self._footprint, axis=1).max())
        x0, y0, x1, y1 = cfg.placement_area_m
        if 2 * (self.object_radius_m + cfg.bench_margin_m) > min(x1 - x0, y1 - y0):
            raise ConfigError(
                f"{cfg.object}: object reaches {self.object_radius_m:.3f} m from its axis, too "
                f"large for the {x1 - x0:g} x {y1 - y0:g} m placement area at every yaw"
            )
        self._static_bodies = scenery_bodies(cfg)
        self._renderer = Renderer(cfg.camera, cfg.light, self._static_bodies, nthreads=nthreads)
        self._nthreads = nthreads
        self._real_distractors = cfg.distractors_from is not None
        if cfg.distractors_from is not None:
            own = cfg.object if Path(cfg.object).is_file() else None
            shapes = [load_mesh(p) for p in mesh_files(cfg.distractors_from, exclude=own)]
            names = [p.stem for p in mesh_files(cfg.distractors_from, exclude=own)]
        else:
            shapes = distractor_meshes(np.random.default_rng([seed, 1]), _N_DISTRACTOR_SHAPES)
            names = [f"distractor {i}" for i in range(len(shapes))]
        self._distractors = [Body(m, name=n) for m, n in zip(shapes, names)]
        self._distractor_radii = [float(np.linalg.norm(footprint_xy(m), axis=1).max())
                                  for m in shapes]
        self._stance = Stance(self.object_mesh) if cfg.randomise.object_tilt_deg > 0 else None
        self._nominal = _Scene(renderer=self._renderer, camera=cfg.camera, light=cfg.light,
                               T_bench2b=np.eye(4), depth_model=cfg.depth_model)

    @property
    def T_c2b(self) -> NDArray[np.float64]:
        """(4, 4) the nominal camera pose in the base frame (what dataset.json holds)."""
        return self._renderer.T_c2b.copy()

    @property
    def intrinsics(self) -> Intrinsics:
        """The depth image intrinsics."""
        return self._renderer.intrinsics

    # ------------------------------------------------------------------------------ scenes

    def _draw_scene(self, rng: np.random.Generator) -> _Scene:
        """The cell of one sample under ``cfg.randomise`` (the nominal one where it is off)."""
        cfg, rc = self.cfg, self.cfg.randomise
        r_bench, r_cam, r_model, r_table, r_light, r_lean = rng.spawn(6)
        T_bench2b = np.eye(4)
        if rc.bench_height_m or rc.bench_tilt_deg:
            h = float(r_bench.uniform(-rc.bench_height_m, rc.bench_height_m))
            tilt = math.radians(float(r_bench.uniform(0.0, rc.bench_tilt_deg)))
            az = float(r_bench.uniform(0.0, 2 * np.pi))
            R = axis_angle_R(np.array([math.cos(az), math.sin(az), 0.0]), tilt)
            x0, y0, x1, y1 = cfg.placement_area_m
            pivot = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
            T_bench2b = T_from_Rt(R, pivot + np.array([0.0, 0.0, h]) - R @ pivot)
        camera = cfg.camera
        if rc.camera_shift_m or rc.camera_turn_deg:
            T_nom = camera_pose(cfg.camera)
            shift = r_cam.uniform(-rc.camera_shift_m, rc.camera_shift_m, 3)
            axis = r_cam.standard_normal(3)
            turn = axis_angle_R(axis, math.radians(float(r_cam.uniform(0, rc.camera_turn_deg))))
            T = T_from_Rt(turn @ T_nom[:3, :3], T_nom[:3, 3] + shift)
            camera = dataclasses.replace(cfg.camera, T_c2b=tuple(tuple(float(v) for v in row)
                                                                 for row in T))
        model = str(r_model.choice(rc.depth_models)) if rc.depth_models else cfg.depth_model
        lo, hi = rc.noise_scale
        scale = float(np.exp(r_model.uniform(np.log(lo), np.log(hi)))) if hi > lo else lo
        light = cfg.light
        if rc.light:
            el = math.radians(float(r_light.uniform(30.0, 90.0)))
            az = float(r_light.uniform(0.0, 2 * np.pi))
            light = dataclasses.replace(
                cfg.light,
                towards_light_b=(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az),
                                 math.sin(el)),
                ambient=float(r_light.uniform(0.25, 0.6)), diffuse=float(r_light.uniform(0.4, 0.9)),
            )
        look = str(r_table.choice(rc.table_looks)) if rc.table_looks else None
        area = cfg.bench_area_m
        if rc.table_looks or rc.table_margin_m[1] > 0:
            m = r_table.uniform(*rc.table_margin_m, 4)
            a = cfg.placement_area_m
            area = (a[0] - m[0], a[1] - m[1], a[2] + m[2], a[3] + m[3])
        lean_dir, lean_u = float(r_lean.uniform(0.0, 2 * np.pi)), float(r_lean.random())
        renderer = self._renderer
        if rc.moves_scenery:
            # The moved table and the floor as analytic planes: a full-frame mesh cast of each
            # would cost more than the rest of the sample. The table has no edge thickness then.
            albedo = None
            if look is not None:
                r_look = r_table.spawn(1)[0]

                def albedo(xy: NDArray[np.float64], look: str = look,
                           r: np.random.Generator = r_look) -> NDArray[np.float32]:
                    return table_albedo(look, xy, r)

            planes = [StaticPlane(T_p2b=_rows(T_bench2b), area_m=area, name="bench",
                                  rgb=_rgb01(BENCH_RGB), albedo=albedo)]
            if cfg.floor_z_m is not None:
                f = 4.0
                cx, cy = (area[0] + area[2]) / 2, (area[1] + area[3]) / 2
                planes.append(StaticPlane(
                    T_p2b=_rows(T_from_Rt(np.eye(3), [0.0, 0.0, cfg.floor_z_m])),
                    area_m=(cx - f, cy - f, cx + f, cy + f), name="floor",
                    rgb=_rgb01(FLOOR_RGB)))
            renderer = Renderer(camera, light, nthreads=self._nthreads, planes=planes)
        return _Scene(renderer=renderer, camera=camera, light=light, T_bench2b=T_bench2b,
                      depth_model=model, noise_scale=scale, table_look=look, table_area_m=area,
                      lean_dir_rad=lean_dir, lean_u=lean_u)

    def _object_T(self, x: float, y: float, yaw_deg: float, scene: _Scene
                  ) -> NDArray[np.float64]:
        """The object's pose in the base frame standing at (x, y, yaw) on the scene's bench."""
        rc = self.cfg.randomise
        lean = 0.0
        if self._stance is not None and rc.object_tilt_deg > 0:
            limit = 0.5 * self._stance.tip_angle_deg(scene.lean_dir_rad - math.radians(yaw_deg))
            lean = math.radians(scene.lean_u * min(rc.object_tilt_deg, limit))
        if lean == 0.0 and not scene.moved_bench:
            return T_from_xyz_yaw(x, y, 0.0, np.radians(yaw_deg))
        T_on_bench = tilt_on_bench(self._hull_o, math.radians(yaw_deg), scene.lean_dir_rad, lean)
        T_on_bench[:2, 3] = (x, y)
        return scene.T_bench2b @ T_on_bench

    def _in_view(self, T_o2b: NDArray[np.float64], scene: _Scene) -> bool:
        """Whether the whole object (its convex hull) projects inside the image, within range."""
        T_o2c = invert(scene.renderer.T_c2b) @ T_o2b
        P = self._hull_o @ T_o2c[:3, :3].T + T_o2c[:3, 3]
        cam, intr = scene.camera, scene.renderer.intrinsics
        z = P[:, 2]
        if np.any(z < max(cam.min_range_m, 1e-3)) or np.any(z > cam.max_range_m):
            return False
        u = intr.fx * P[:, 0] / z + intr.cx
        v = intr.fy * P[:, 1] / z + intr.cy
        return bool(np.all((u >= -0.5) & (u <= intr.width - 0.5)
                           & (v >= -0.5) & (v <= intr.height - 0.5)))

    def _depth(self, result: RenderResult, scene: _Scene, rng: np.random.Generator
               ) -> NDArray[np.float32]:
        cfg, cam, k = self.cfg, scene.camera, scene.noise_scale
        if scene.depth_model == "structured_light":
            return structured_light_depth(result, cam, cfg.structured_light, rng, k)
        if scene.depth_model == "active_stereo":
            return active_stereo_depth(result, cam, cfg.active_stereo, rng, k)
        noise = cfg.noise if k == 1.0 else dataclasses.replace(
            cfg.noise, axial_scale=cfg.noise.axial_scale * k)
        return sensor_depth(result, cam, noise, rng)

    # ------------------------------------------------------------------------- distractors

    def place_distractors(
        self,
        rng: np.random.Generator,
        *,
        keep_out: Sequence[tuple[float, float, float]] = (),
        n: int | None = None,
        T_bench2b: ArrayLike | None = None,
    ) -> DistractorLayout:
        """Draw a distractor layout: shapes, bench positions, yaws and colours.

        Args:
            rng: the generator (shape choice, placement and colour all draw from it).
            keep_out: circles (x_m, y_m, radius_m) on the bench to stay clear of, base frame.
            n: how many (default ``cfg.n_distractors``); fewer stand where the bench is full.
            T_bench2b: (4, 4) the bench's pose (a randomised bench); default the identity.

        Returns:
            A :class:`DistractorLayout`, to pass to :meth:`capture` or :meth:`sample` for every
            frame that should see the same scene. Primitives are painted a random colour; real
            meshes (``cfg.distractors_from``) keep their own and are drawn without repeats
            while there are enough.
        """
        n = self.cfg.n_distractors if n is None else n
        if not 0 <= n <= 20:
            raise ConfigError(f"n_distractors must be 0-20, got {n}")
        if n == 0:
            return DistractorLayout()
        if self._real_distractors:
            k_all = len(self._distractors)
            choice = rng.choice(k_all, size=n, replace=n > k_all)
        else:
            choice = rng.integers(0, len(self._distractors), n)
        radii = [self._distractor_radii[i] for i in choice]
        bodies, poses, placed_radii = [], [], []
        T_bench = None if T_bench2b is None else check_T(T_bench2b, "T_bench2b")
        for k, dx, dy, dyaw in place_distractors(radii, keep_out, rng,
                                                 area_m=self.cfg.placement_area_m):
            body = self._distractors[choice[k]]
            if not self._real_distractors:
                body = body.recoloured(rng.uniform(0.1, 0.9, 3))
            bodies.append(body)
            T = T_from_xyz_yaw(dx, dy, 0.0, np.radians(dyaw))
            poses.append(T if T_bench is None else T_bench @ T)
            placed_radii.append(radii[k])
        return DistractorLayout(tuple(bodies), tuple(poses), tuple(placed_radii))

    # ----------------------------------------------------------------------------- samples

    def sample(
        self,
        rng: np.random.Generator,
        *,
        pose: tuple[float, float, float] | None = None,
        distractors: DistractorLayout | None = None,
        present: bool = True,
    ) -> LabSample:
        """One capture of the object at a random (or given) pose the camera sees.

        A random placement stands upright (or leaning, under ``randomise.object_tilt_deg``)
        inside the placement area; it is drawn again while any part of the object would fall
        outside the image or the camera's range, or while the rendered object has no pixel
        with a depth return (hidden by distractors, every return lost), up to
        ``cfg.max_redraws`` times; :attr:`LabSample.redraws` counts the refusals by reason.

        Args:
            rng: the sample's generator, e.g. ``np.random.default_rng([seed, index])``; the
                pose, distractors, MoCap noise, sensor noise and the randomised cell draw from
                separate children of it, so switching sensor effects leaves the pose and label
                unchanged.
            pose: (x_m, y_m, yaw_deg) of the object on the bench instead of a random one (used
                as given: never redrawn).
            distractors: keep this layout instead of drawing a new one around the object; a
                random pose is then drawn clear of it (a given pose is the caller's to keep
                clear).
            present: False for a scene without the object (its distractors only): the label
                is NaN and ``present`` False.

        Returns:
            A :class:`LabSample`.

        Raises:
            ConfigError: no placement in ``cfg.max_redraws`` draws was seen by the camera.
        """
        r_pose, r_distractors, r_mocap, r_sensor = rng.spawn(4)
        # Children 0-3 are drawn exactly as before randomisation existed: a lab without it
        # writes the same samples, byte for byte.
        scene = self._nominal if not self.cfg.randomise.active else \
            self._draw_scene(rng.spawn(1)[0])
        redraws = dict.fromkeys(REDRAW_REASONS, 0)
        if not present:
            layout = distractors if distractors is not None else self.place_distractors(
                r_distractors, T_bench2b=scene.T_bench2b)
            return self._capture(None, layout, r_mocap, r_sensor, scene, redraws)
        for _ in range(self.cfg.max_redraws):
            if pose is not None:
                x, y, yaw = (float(v) for v in pose)
            else:
                for _ in range(200):
                    x, y, yaw = sample_upright_pose(self._footprint, r_pose,
                                                    self.cfg.bench_margin_m,
                                                    self.cfg.placement_area_m)
                    if distractors is None or distractors.clear_of(x, y, self.object_radius_m):
                        break
                else:
                    raise ConfigError(
                        f"{self.cfg.object}: no place on the bench clear of the "
                        f"{len(distractors or ())} distractors"
                    )
            T_o2b = self._object_T(x, y, yaw, scene)
            if pose is None and not self._in_view(T_o2b, scene):
                redraws["out_of_view"] += 1
                continue
            layout = distractors if distractors is not None else self.place_distractors(
                r_distractors, keep_out=[(x, y, self.object_radius_m)],
                T_bench2b=scene.T_bench2b)
            s = self._capture(T_o2b, layout, r_mocap, r_sensor, scene, redraws)
            if pose is not None or s.n_object_px > 0:
                return s
            redraws["no_visible_pixel"] += 1
        raise ConfigError(
            f"{self.cfg.object}: the camera saw no placement in {self.cfg.max_redraws} draws "
            f"({redraws['out_of_view']} partly out of view or range, "
            f"{redraws['no_visible_pixel']} without a visible pixel) over the placement area "
            f"{self.cfg.placement_area_m}; check T_c2b, the intrinsics and the workspace"
        )

    def capture(
        self,
        T_o2b: ArrayLike,
        rng: np.random.Generator,
        *,
        distractors: DistractorLayout | None = None,
    ) -> LabSample:
        """One capture of the lab's own object, with its markers, at any pose.

        Unlike :meth:`render`, the object carries its MoCap markers (voids in the depth), the
        sensor effects of the lab's depth model apply, and the MoCap label is fitted as in
        :meth:`sample`; the pose may lean (a tilted object) or float (held in a hand). The cell
        is the nominal one (no randomisation).

        Args:
            T_o2b: (4, 4) the object pose in the base frame, metres; the caller keeps it out of
                the bench and the distractors.
            rng: draws the MoCap and sensor noise.
            distractors: a fixed layout (:meth:`place_distractors`); None = none.

        Returns:
            A :class:`LabSample` (``x_m, y_m, yaw_deg`` from the MoCap fit of ``T_o2b``).
        """
        T = check_T(T_o2b, "T_o2b")
        r_mocap, r_sensor = rng.spawn(2)
        return self._capture(T, distractors or DistractorLayout(), r_mocap, r_sensor,
                             self._nominal, dict.fromkeys(REDRAW_REASONS, 0))

    def _capture(
        self,
        T_o2b: NDArray[np.float64] | None,
        distractors: DistractorLayout,
        r_mocap: np.random.Generator,
        r_sensor: np.random.Generator,
        scene: _Scene,
        redraws: dict[str, int],
    ) -> LabSample:
        bodies: list[tuple[Body, NDArray[np.float64]]] = []
        if T_o2b is not None:
            bodies.append((self._object, T_o2b))
        bodies += list(zip(distractors.bodies, distractors.T_d2b))
        result = scene.renderer.render(bodies)
        nan4 = np.full((4, 4), np.nan)
        T_fit = mocap_pose(self.markers_o, T_o2b, self.cfg.mocap_noise_m, r_mocap) \
            if T_o2b is not None else nan4
        r_depth, r_rgb = r_sensor.spawn(2)
        cam = scene.camera
        with np.errstate(invalid="ignore"):
            valid = ~result.void & (result.depth_m >= cam.min_range_m) & (
                result.depth_m <= cam.max_range_m)
        exact = np.where(valid, result.depth_m, np.float32(np.nan))
        is_object = (result.body_index == 0) if T_o2b is not None else \
            np.zeros(result.body_index.shape, dtype=bool)
        return LabSample(
            rgb=sensor_rgb(result, scene.light, self.cfg.noise, r_rgb),
            depth_m=self._depth(result, scene, r_depth),
            x_m=float(T_fit[0, 3]),
            y_m=float(T_fit[1, 3]),
            yaw_deg=yaw_deg_from_T(T_fit) if T_o2b is not None else math.nan,
            T_o2b_true=T_o2b if T_o2b is not None else nan4.copy(),
            T_o2b_mocap=T_fit,
            T_c2b=result.T_c2b,
            intrinsics=result.intrinsics,
            object_mask=is_object & ~result.void,
            marker_mask=is_object & result.void,
            depth_exact_m=exact,
            distractors_T=[T.copy() for T in distractors.T_d2b],
            present=T_o2b is not None,
            redraws=dict(redraws),
            T_bench2b=scene.T_bench2b.copy(),
            depth_model=scene.depth_model,
            noise_scale=scene.noise_scale,
        )

    def render(
        self,
        meshes_with_poses: Sequence[tuple[trimesh.Trimesh, ArrayLike]],
        *,
        noise: bool = False,
        rng: np.random.Generator | None = None,
        supersample: int = 1,
    ) -> Frame:
        """Render any coloured meshes at any poses on this lab's bench, through its camera.

        Args:
            meshes_with_poses: ``(mesh, T_x2b)`` pairs (see :func:`render_meshes`); the lab's
                own object is not drawn unless passed here, and then without its markers
                (:meth:`capture` draws it as the lab sees it).
            noise: apply this lab's sensor effects (its depth model, drawn from ``rng``);
                False = exact.
            rng: generator for the noise (default seed 0).
            supersample: odd k; colour averaged over k x k rays per pixel.

        Returns:
            A :class:`Frame`; ``body_index`` k is the k-th mesh, -2 the bench or floor.
        """
        cfg = self.cfg
        bodies = [(Body(m, name=f"mesh {k}"), T) for k, (m, T) in enumerate(meshes_with_poses)]
        depth: DepthFn = _tof(cfg.camera, NoiseConfig.off())
        if noise:
            def depth(result: RenderResult, r: np.random.Generator) -> NDArray[np.float32]:
                return self._depth(result, self._nominal, r)
        return _render(bodies, cfg.camera, cfg.light, self._static_bodies,
                       cfg.noise if noise else NoiseConfig.off(), depth,
                       rng or np.random.default_rng(0), supersample, self._nthreads,
                       renderer=self._renderer)
