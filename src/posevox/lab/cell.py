"""The cell a sample is captured in: where the bench and the camera are, how the scene is lit,
which depth model senses it (:class:`Cell`), drawn per sample under ``LabConfig.randomise``
(:func:`draw_cell`), and the depth image that model makes of a render (:func:`cell_depth`).

Each part of the cell draws from its own child of the sample's generator (bench, camera, depth
model, table, light, lean), so that switching one randomisation on or off leaves the others'
draws as they were.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from posevox.frames import T_from_Rt
from posevox.lab.camera import CameraConfig, LightConfig, camera_pose
from posevox.lab.config import LabConfig
from posevox.lab.randomise import axis_angle_R, table_albedo
from posevox.lab.render import Body, Renderer, RenderResult, StaticPlane
from posevox.lab.scene import BENCH_AREA_M, BENCH_RGB, FLOOR_RGB, bench_mesh, floor_mesh
from posevox.lab.sensor import sensor_depth
from posevox.lab.triangulation import active_stereo_depth, structured_light_depth

__all__ = ["Cell", "cell_depth", "draw_cell", "scenery_bodies"]


@dataclass
class Cell:
    """One sample's cell: where the bench and camera are, how it is lit and sensed.

    Attributes:
        renderer: the ray-casting scene of the bench and floor, seen through ``camera``.
        camera: the camera (its pose jittered under ``randomise.camera_*``).
        light: the light.
        T_bench2b: (4, 4) the pose of the bench's top (its z = 0 plane) in the base frame.
        depth_model: the depth model that senses the frame.
        noise_scale: the multiplier of that model's noise.
        table_look: the drawn table texture, or None for the plain bench.
        table_area_m: (x0, y0, x1, y1) of the table, base frame, metres.
        lean_dir_rad, lean_u: the direction and share of the allowed lean an object takes.
    """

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
        """Whether the bench stands elsewhere than the base frame's z = 0."""
        return not np.array_equal(self.T_bench2b, np.eye(4))


def scenery_bodies(cfg: LabConfig) -> list[Body]:
    """The static bodies of a lab: the bench and, unless disabled, the floor (base frame)."""
    bodies = [Body(bench_mesh(cfg.bench_thickness_m, cfg.bench_area_m), name="bench")]
    if cfg.floor_z_m is not None:
        bodies.append(Body(floor_mesh(cfg.floor_z_m), name="floor"))
    return bodies


def draw_cell(cfg: LabConfig, rng: np.random.Generator, renderer: Renderer, nthreads: int = 0
              ) -> Cell:
    """The cell of one sample under ``cfg.randomise`` (the nominal one where it is off).

    Args:
        cfg: the lab.
        rng: the sample's cell generator; its six children draw the bench, the camera, the
            depth model, the table, the light and the lean.
        renderer: the lab's nominal scene, kept where the scenery does not move.
        nthreads: Open3D ray-casting threads of a new scene (0 = all).
    """
    rc = cfg.randomise
    r_bench, r_cam, r_model, r_table, r_light, r_lean = rng.spawn(6)
    T_bench2b = _bench_pose(cfg, r_bench)
    camera = _camera(cfg, r_cam)
    model = str(r_model.choice(rc.depth_models)) if rc.depth_models else cfg.depth_model
    lo, hi = rc.noise_scale
    scale = float(np.exp(r_model.uniform(np.log(lo), np.log(hi)))) if hi > lo else lo
    light = _light(cfg, r_light)
    look = str(r_table.choice(rc.table_looks)) if rc.table_looks else None
    area = cfg.bench_area_m
    if rc.table_looks or rc.table_margin_m[1] > 0:
        m = r_table.uniform(*rc.table_margin_m, 4)
        a = cfg.placement_area_m
        area = (a[0] - m[0], a[1] - m[1], a[2] + m[2], a[3] + m[3])
    lean_dir, lean_u = float(r_lean.uniform(0.0, 2 * np.pi)), float(r_lean.random())
    if rc.moves_scenery:
        planes = _scenery_planes(cfg, T_bench2b, area, look, r_table)
        renderer = Renderer(camera, light, nthreads=nthreads, planes=planes)
    return Cell(renderer=renderer, camera=camera, light=light, T_bench2b=T_bench2b,
                depth_model=model, noise_scale=scale, table_look=look, table_area_m=area,
                lean_dir_rad=lean_dir, lean_u=lean_u)


def cell_depth(cfg: LabConfig, result: RenderResult, cell: Cell, rng: np.random.Generator
               ) -> NDArray[np.float32]:
    """The (H, W) float32 depth image (metres, NaN = no return) the cell's depth model makes of
    ``result``, its noise scaled by the cell's ``noise_scale``."""
    cam, k = cell.camera, cell.noise_scale
    if cell.depth_model == "structured_light":
        return structured_light_depth(result, cam, cfg.structured_light, rng, k)
    if cell.depth_model == "active_stereo":
        return active_stereo_depth(result, cam, cfg.active_stereo, rng, k)
    noise = cfg.noise if k == 1.0 else dataclasses.replace(
        cfg.noise, axial_scale=cfg.noise.axial_scale * k)
    return sensor_depth(result, cam, noise, rng)


def _bench_pose(cfg: LabConfig, r: np.random.Generator) -> NDArray[np.float64]:
    """The bench top's (4, 4) pose: raised or lowered and tilted about the placement area's
    centre (``randomise.bench_*``), else the identity."""
    rc = cfg.randomise
    if not (rc.bench_height_m or rc.bench_tilt_deg):
        return np.eye(4)
    h = float(r.uniform(-rc.bench_height_m, rc.bench_height_m))
    tilt = math.radians(float(r.uniform(0.0, rc.bench_tilt_deg)))
    az = float(r.uniform(0.0, 2 * np.pi))
    R = axis_angle_R(np.array([math.cos(az), math.sin(az), 0.0]), tilt)
    x0, y0, x1, y1 = cfg.placement_area_m
    pivot = np.array([(x0 + x1) / 2, (y0 + y1) / 2, 0.0])
    return T_from_Rt(R, pivot + np.array([0.0, 0.0, h]) - R @ pivot)


def _camera(cfg: LabConfig, r: np.random.Generator) -> CameraConfig:
    """The camera, shifted and turned about its nominal pose (``randomise.camera_*``)."""
    rc = cfg.randomise
    if not (rc.camera_shift_m or rc.camera_turn_deg):
        return cfg.camera
    T_nom = camera_pose(cfg.camera)
    shift = r.uniform(-rc.camera_shift_m, rc.camera_shift_m, 3)
    axis = r.standard_normal(3)
    turn = axis_angle_R(axis, math.radians(float(r.uniform(0, rc.camera_turn_deg))))
    T = T_from_Rt(turn @ T_nom[:3, :3], T_nom[:3, 3] + shift)
    return dataclasses.replace(cfg.camera, T_c2b=_rows(T))


def _light(cfg: LabConfig, r: np.random.Generator) -> LightConfig:
    """The light from a random direction above the bench, of random strength
    (``randomise.light``)."""
    if not cfg.randomise.light:
        return cfg.light
    el = math.radians(float(r.uniform(30.0, 90.0)))
    az = float(r.uniform(0.0, 2 * np.pi))
    return dataclasses.replace(
        cfg.light,
        towards_light_b=(math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)),
        ambient=float(r.uniform(0.25, 0.6)), diffuse=float(r.uniform(0.4, 0.9)),
    )


def _scenery_planes(
    cfg: LabConfig,
    T_bench2b: NDArray[np.float64],
    area: tuple[float, float, float, float],
    look: str | None,
    r_table: np.random.Generator,
) -> list[StaticPlane]:
    """The moved table (its ``look``'s texture drawn from ``r_table``) and the floor."""
    # The moved table and the floor as analytic planes: a full-frame mesh cast of each would
    # cost more than the rest of the sample. The table has no edge thickness then.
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
    return planes


def _rows(T: NDArray[np.float64]) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in T)


def _rgb01(rgb: tuple[int, int, int]) -> tuple[float, float, float]:
    return (rgb[0] / 255.0, rgb[1] / 255.0, rgb[2] / 255.0)
