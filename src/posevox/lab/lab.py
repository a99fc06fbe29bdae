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

and for any other scene (a calibration chessboard with per-face colours, say)::

    frame = lab.render([(board_mesh, T_board2b)])      # bench and floor included
    frame = render_meshes([(board_mesh, T_board2b)], CameraConfig(...), scenery=False)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError
from posevox.frames import T_from_xyz_yaw, check_T, yaw_deg_from_T
from posevox.lab.camera import CameraConfig, LightConfig
from posevox.lab.mocap import MARKER_LAYOUTS, marker_mesh, mocap_pose, place_markers
from posevox.lab.objects import make_object
from posevox.lab.render import Body, Renderer, RenderResult
from posevox.lab.scene import (
    bench_mesh,
    distractor_meshes,
    floor_mesh,
    footprint_xy,
    place_distractors,
    sample_upright_pose,
)
from posevox.lab.sensor import NoiseConfig, sensor_depth, sensor_rgb
from posevox.sensing.camera import Intrinsics, points_from_depth
from posevox.workspace import BENCH_SIZE_M

__all__ = [
    "DistractorLayout",
    "Frame",
    "Lab",
    "LabConfig",
    "LabSample",
    "render_meshes",
    "scenery_bodies",
]

_N_DISTRACTOR_SHAPES = 8


@dataclass(frozen=True)
class LabConfig:
    """Everything that defines a simulated lab, saved beside every generated dataset.

    Attributes:
        object: a built-in object name (``posevox.lab.object_names()``) or a mesh file path.
        camera: the RGB-D camera (intrinsics, placement, range).
        light: the scene light.
        noise: the sensor effects (``NoiseConfig.off()`` for exact depth).
        markers: draw the MoCap markers (voids in depth): the paper's marked object. False
            gives the unmarked object (labels are still MoCap-style).
        n_markers: markers on the object (3-8).
        marker_radius_m: marker sphere radius (the paper's markers are small: 3-4 mm).
        marker_layout: "spread" over the object, or "back" = opposite the +x feature.
        marker_seed: seeds where the markers go (one marked object per seed).
        mocap_noise_m: standard deviation of each measured marker coordinate (the paper's
            "0.2 mm error per marker").
        n_distractors: coloured primitives placed on the bench, clear of the object.
        bench_margin_m: the object footprint stays this far inside the bench edges.
        bench_thickness_m: board thickness (its top is z = 0).
        floor_z_m: height of the floor under the bench, base frame; None = no floor.
    """

    object: str = "detergent"
    camera: CameraConfig = field(default_factory=CameraConfig)
    light: LightConfig = field(default_factory=LightConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    markers: bool = True
    n_markers: int = 4
    marker_radius_m: float = 0.004
    marker_layout: str = "spread"
    marker_seed: int = 0
    mocap_noise_m: float = 0.0002
    n_distractors: int = 0
    bench_margin_m: float = 0.0
    bench_thickness_m: float = 0.02
    floor_z_m: float | None = -0.75

    def __post_init__(self) -> None:
        if not isinstance(self.object, str) or not self.object:
            raise ConfigError(f"lab.object must be an object name or a mesh path: {self.object!r}")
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
        if not 0.0 <= self.bench_margin_m < min(BENCH_SIZE_M) / 2:
            raise ConfigError(f"lab.bench_margin_m out of range, got {self.bench_margin_m}")
        if not self.bench_thickness_m > 0:
            raise ConfigError(f"lab.bench_thickness_m must be > 0, got {self.bench_thickness_m}")
        if self.floor_z_m is not None and not self.floor_z_m < -self.bench_thickness_m:
            raise ConfigError(f"lab.floor_z_m must be below the bench, got {self.floor_z_m}")

    def describe(self) -> dict[str, Any]:
        """The sensor description for dataset.json: camera, noise (with sources), MoCap."""
        return {
            "camera": self.camera.to_json(),
            "noise": self.noise.to_json(),
            "mocap": {
                "markers_visible": self.markers,
                "n_markers": self.n_markers,
                "marker_radius_m": self.marker_radius_m,
                "marker_layout": self.marker_layout,
                "noise_m_per_marker_axis": self.mocap_noise_m,
            },
        }


@dataclass
class LabSample:
    """One labelled capture. Images are (H, W) in the depth camera's pixel grid.

    Attributes:
        rgb: (H, W, 3) uint8 registered colour.
        depth_m: (H, W) float32 depth along the optical axis (camera frame), metres, NaN = no
            return; what the sensor reports, with every effect switched on in the config.
        x_m, y_m, yaw_deg: the MoCap label: the fitted pose of the object frame in the base
            frame (metres, degrees in [0, 360)).
        T_o2b_true: (4, 4) the exact object pose; T_o2b_mocap: (4, 4) the MoCap's fit.
        T_c2b: (4, 4) the exact camera pose.
        intrinsics: the depth image intrinsics.
        object_mask: (H, W) bool, pixels whose ray first hits the object (markers excluded).
        marker_mask: (H, W) bool, pixels whose ray first hits a marker (voids in depth).
        depth_exact_m: (H, W) float32 noise-free depth (markers and out-of-range are NaN).
        distractors_T: poses (4, 4) of the distractors placed, base frame.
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
    bodies = [Body(bench_mesh(cfg.bench_thickness_m), name="bench")]
    if cfg.floor_z_m is not None:
        bodies.append(Body(floor_mesh(cfg.floor_z_m), name="floor"))
    return bodies


def _frame(
    result: RenderResult,
    camera: CameraConfig,
    light: LightConfig,
    noise: NoiseConfig,
    rng: np.random.Generator,
    colour_result: RenderResult | None = None,
) -> Frame:
    r_depth, r_rgb = rng.spawn(2)
    return Frame(
        rgb=sensor_rgb(colour_result or result, light, noise, r_rgb),
        depth_m=sensor_depth(result, camera, noise, r_depth),
        body_index=result.body_index,
        T_c2b=result.T_c2b,
        intrinsics=result.intrinsics,
    )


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
    return _render(bodies, camera, light, static, noise or NoiseConfig.off(),
                   rng or np.random.default_rng(0), supersample, nthreads)


def _render(
    bodies: Sequence[tuple[Body, ArrayLike]],
    camera: CameraConfig,
    light: LightConfig,
    static: Sequence[Body],
    noise: NoiseConfig,
    rng: np.random.Generator,
    supersample: int,
    nthreads: int,
    renderer: Renderer | None = None,
) -> Frame:
    if supersample < 1 or supersample % 2 == 0:
        raise ConfigError(f"supersample must be an odd integer >= 1, got {supersample}")
    if supersample == 1:
        renderer = renderer or Renderer(camera, light, static, nthreads=nthreads)
        return _frame(renderer.render(bodies), camera, light, noise, rng)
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
    return _frame(centre, camera, light, noise, rng, colour_result=smooth)


class Lab:
    """The bench, camera, MoCap and object of one :class:`LabConfig`, ready to sample.

    The ray-casting scenes are built once here (object with its markers, bench, floor,
    distractor shapes); each sample only moves them.

    Args:
        cfg: the lab.
        seed: seeds the shapes of the distractors (their placement and colour come from each
            sample's generator).
        nthreads: Open3D ray-casting threads (0 = all cores).

    Raises:
        InputError: an unknown object or a bad mesh file (named).
        ConfigError: an object too large for the bench.
    """

    def __init__(self, cfg: LabConfig, seed: int = 0, *, nthreads: int = 0) -> None:
        self.cfg = cfg
        self.object_mesh = make_object(cfg.object)
        self.markers_o = place_markers(
            self.object_mesh, cfg.n_markers, cfg.marker_radius_m,
            layout=cfg.marker_layout, seed=cfg.marker_seed,
        )
        self._object = Body(self.object_mesh, name=cfg.object)
        self._footprint = footprint_xy(self.object_mesh)
        if cfg.markers:
            spheres = marker_mesh(self.markers_o, cfg.marker_radius_m)
            self._object = Body.from_parts([(self.object_mesh, False), (spheres, True)],
                                           name=cfg.object)
            self._footprint = footprint_xy(
                trimesh.Trimesh(np.concatenate([self.object_mesh.vertices, spheres.vertices]))
            )
        self.object_radius_m = float(np.linalg.norm(self._footprint, axis=1).max())
        if 2 * (self.object_radius_m + cfg.bench_margin_m) > min(BENCH_SIZE_M):
            raise ConfigError(
                f"{cfg.object}: object reaches {self.object_radius_m:.3f} m from its axis, too "
                f"large for the {BENCH_SIZE_M[0]} x {BENCH_SIZE_M[1]} m bench at every yaw"
            )
        self._static_bodies = scenery_bodies(cfg)
        self._renderer = Renderer(cfg.camera, cfg.light, self._static_bodies, nthreads=nthreads)
        self._nthreads = nthreads
        shapes = distractor_meshes(np.random.default_rng([seed, 1]), _N_DISTRACTOR_SHAPES)
        self._distractors = [Body(m, name=f"distractor {i}") for i, m in enumerate(shapes)]
        self._distractor_radii = [float(np.linalg.norm(footprint_xy(m), axis=1).max())
                                  for m in shapes]

    @property
    def T_c2b(self) -> NDArray[np.float64]:
        """(4, 4) the true camera pose in the base frame."""
        return self._renderer.T_c2b.copy()

    @property
    def intrinsics(self) -> Intrinsics:
        """The depth image intrinsics."""
        return self._renderer.intrinsics

    def place_distractors(
        self,
        rng: np.random.Generator,
        *,
        keep_out: Sequence[tuple[float, float, float]] = (),
        n: int | None = None,
    ) -> DistractorLayout:
        """Draw a distractor layout: shapes, bench positions, yaws and colours.

        Args:
            rng: the generator (shape choice, placement and colour all draw from it).
            keep_out: circles (x_m, y_m, radius_m) on the bench to stay clear of, base frame.
            n: how many (default ``cfg.n_distractors``); fewer stand where the bench is full.

        Returns:
            A :class:`DistractorLayout`, to pass to :meth:`capture` or :meth:`sample` for every
            frame that should see the same scene.
        """
        n = self.cfg.n_distractors if n is None else n
        if not 0 <= n <= 20:
            raise ConfigError(f"n_distractors must be 0-20, got {n}")
        if n == 0:
            return DistractorLayout()
        choice = rng.integers(0, len(self._distractors), n)
        radii = [self._distractor_radii[i] for i in choice]
        bodies, poses, placed_radii = [], [], []
        for k, dx, dy, dyaw in place_distractors(radii, keep_out, rng):
            bodies.append(self._distractors[choice[k]].recoloured(rng.uniform(0.1, 0.9, 3)))
            poses.append(T_from_xyz_yaw(dx, dy, 0.0, np.radians(dyaw)))
            placed_radii.append(radii[k])
        return DistractorLayout(tuple(bodies), tuple(poses), tuple(placed_radii))

    def sample(
        self,
        rng: np.random.Generator,
        *,
        pose: tuple[float, float, float] | None = None,
        distractors: DistractorLayout | None = None,
    ) -> LabSample:
        """One capture of the object at a random (or given) upright pose.

        Args:
            rng: the sample's generator, e.g. ``np.random.default_rng([seed, index])``; the
                pose, distractors, MoCap noise and sensor noise draw from separate children of
                it, so switching sensor effects leaves the pose and label unchanged.
            pose: (x_m, y_m, yaw_deg) of the object in the base frame instead of a random one.
            distractors: keep this layout instead of drawing a new one around the object; a
                random pose is then drawn clear of it (a given pose is the caller's to keep
                clear).

        Returns:
            A :class:`LabSample`.
        """
        r_pose, r_distractors, r_mocap, r_sensor = rng.spawn(4)
        if pose is not None:
            x, y, yaw = (float(v) for v in pose)
        else:
            for _ in range(200):
                x, y, yaw = sample_upright_pose(self._footprint, r_pose, self.cfg.bench_margin_m)
                if distractors is None or distractors.clear_of(x, y, self.object_radius_m):
                    break
            else:
                raise ConfigError(
                    f"{self.cfg.object}: no place on the bench clear of the "
                    f"{len(distractors or ())} distractors"
                )
        if distractors is None:
            distractors = self.place_distractors(
                r_distractors, keep_out=[(x, y, self.object_radius_m)]
            )
        T_o2b = T_from_xyz_yaw(x, y, 0.0, np.radians(yaw))
        return self._capture(T_o2b, distractors, r_mocap, r_sensor)

    def capture(
        self,
        T_o2b: ArrayLike,
        rng: np.random.Generator,
        *,
        distractors: DistractorLayout | None = None,
    ) -> LabSample:
        """One capture of the lab's own object, with its markers, at any pose.

        Unlike :meth:`render`, the object carries its MoCap markers (voids in the depth), the
        sensor effects of ``cfg.noise`` apply, and the MoCap label is fitted as in
        :meth:`sample`; the pose may lean (a tilted object) or float (held in a hand).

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
        return self._capture(T, distractors or DistractorLayout(), r_mocap, r_sensor)

    def _capture(
        self,
        T_o2b: NDArray[np.float64],
        distractors: DistractorLayout,
        r_mocap: np.random.Generator,
        r_sensor: np.random.Generator,
    ) -> LabSample:
        bodies: list[tuple[Body, NDArray[np.float64]]] = [(self._object, T_o2b)]
        bodies += list(zip(distractors.bodies, distractors.T_d2b))
        result = self._renderer.render(bodies)
        T_fit = mocap_pose(self.markers_o, T_o2b, self.cfg.mocap_noise_m, r_mocap)
        r_depth, r_rgb = r_sensor.spawn(2)
        cam = self.cfg.camera
        with np.errstate(invalid="ignore"):
            valid = ~result.void & (result.depth_m >= cam.min_range_m) & (
                result.depth_m <= cam.max_range_m)
        exact = np.where(valid, result.depth_m, np.float32(np.nan))
        return LabSample(
            rgb=sensor_rgb(result, self.cfg.light, self.cfg.noise, r_rgb),
            depth_m=sensor_depth(result, self.cfg.camera, self.cfg.noise, r_depth),
            x_m=float(T_fit[0, 3]),
            y_m=float(T_fit[1, 3]),
            yaw_deg=yaw_deg_from_T(T_fit),
            T_o2b_true=T_o2b,
            T_o2b_mocap=T_fit,
            T_c2b=result.T_c2b,
            intrinsics=result.intrinsics,
            object_mask=(result.body_index == 0) & ~result.void,
            marker_mask=(result.body_index == 0) & result.void,
            depth_exact_m=exact,
            distractors_T=[T.copy() for T in distractors.T_d2b],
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
            noise: apply this lab's sensor effects (drawn from ``rng``); False = exact.
            rng: generator for the noise (default seed 0).
            supersample: odd k; colour averaged over k x k rays per pixel.

        Returns:
            A :class:`Frame`; ``body_index`` k is the k-th mesh, -2 the bench or floor.
        """
        cfg = self.cfg
        bodies = [(Body(m, name=f"mesh {k}"), T) for k, (m, T) in enumerate(meshes_with_poses)]
        return _render(bodies, cfg.camera, cfg.light, self._static_bodies,
                       cfg.noise if noise else NoiseConfig.off(), rng or np.random.default_rng(0),
                       supersample, self._nthreads, renderer=self._renderer)
