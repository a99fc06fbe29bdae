"""Frames of any coloured meshes through a lab camera: :func:`render_meshes` (a calibration
chessboard with per-face colours, test scenes), and what :meth:`posevox.lab.Lab.render` draws
on the lab's own bench."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError
from posevox.lab.camera import CameraConfig, LightConfig
from posevox.lab.cell import scenery_bodies
from posevox.lab.config import LabConfig
from posevox.lab.render import Body, Renderer, RenderResult
from posevox.lab.sensor import NoiseConfig, sensor_depth, sensor_rgb
from posevox.sensing.camera import Intrinsics

__all__ = ["DepthFn", "Frame", "render_frame", "render_meshes", "tof_depth"]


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


def tof_depth(camera: CameraConfig, noise: NoiseConfig) -> DepthFn:
    """The Kinect v2 time-of-flight depth of a render under ``noise`` (:func:`sensor_depth`)."""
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
    return render_frame(bodies, camera, light, static, noise, tof_depth(camera, noise),
                        rng or np.random.default_rng(0), supersample, nthreads)


def render_frame(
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
    """Render ``bodies`` at their (4, 4) base-frame poses among the ``static`` ones, then the
    sensor: colour under ``light`` and ``noise``, depth by ``depth`` (both drawn from ``rng``).
    ``supersample`` (odd k) averages colour over k x k rays per pixel; ``renderer`` reuses a
    built scene (k = 1 only). See :func:`render_meshes` for the arguments."""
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
