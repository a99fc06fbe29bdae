"""Real captures of the user's own cell as the lab's backgrounds (``generate --backgrounds SRC``).

A user takes a few captures of the cell with its camera, empty or cluttered, without the object
(minutes, no MoCap). Each lab sample then draws one of them and renders the object into it: per
pixel, the nearer of the lab's bodies (the object, the lab's distractors) and the capture's real
return wins, so real things in front of the object hide it; the capture's real bench, clutter,
noise, holes and colours replace the lab's bench and floor wherever the capture has a return
(the lab's bench shows only where it has none). The object is placed on free bench: a placement
whose footprint covers a real point standing more than :data:`CLUTTER_MIN_Z_M` above the bench
is drawn again. Scenes without the object (``--negatives``) are then real scenes of the cell.

The captures are read with :func:`posevox.sensing.sources.open_source` (a folder of PLY / PCD
clouds, of RGB-D PNG pairs or ``.npz`` captures, or a recording), in the camera frame of the
camera the dataset is generated for: its ``T_c2b`` and intrinsics (``generate --calib``). Each
cloud is projected into that camera's image, the nearest return per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from posevox.errors import InputError
from posevox.frames import apply_T, rot_z
from posevox.sensing.camera import Intrinsics

__all__ = ["CLUTTER_MIN_Z_M", "Background", "composite", "load_backgrounds"]

# A real point this high above the bench (base frame, m) is clutter the object cannot stand in.
CLUTTER_MIN_Z_M = 0.012
# Clutter this high and above is not on the bench (a lamp, a person, the ceiling): ignored.
CLUTTER_MAX_Z_M = 0.6


@dataclass(frozen=True)
class Background:
    """One real capture in the lab camera's image.

    Attributes:
        name: where it came from (the file or message).
        depth_m: (H, W) float32 depth along the optical axis, NaN where no return.
        rgb: (H, W, 3) uint8 colour of those returns (0 where none).
        clutter: a KD-tree of the (M, 2) base-frame x, y (m) of the returns standing on the
            bench (:data:`CLUTTER_MIN_Z_M` to :data:`CLUTTER_MAX_Z_M` above it).
    """

    name: str
    depth_m: NDArray[np.float32]
    rgb: NDArray[np.uint8]
    clutter: cKDTree

    def clear_of(self, footprint_xy_m: NDArray[np.float64], x_m: float, y_m: float,
                 yaw_deg: float, radius_m: float) -> bool:
        """Whether the object's footprint polygon (object frame, (K, 2) m, convex, in order)
        at (x, y, yaw) covers no clutter point (``radius_m``: its farthest point's reach)."""
        if self.clutter.n == 0:
            return True
        near = self.clutter.query_ball_point([x_m, y_m], radius_m)
        if not near:
            return True
        t = np.radians(yaw_deg)
        d = np.asarray(self.clutter.data)[near] - (x_m, y_m)
        local = d @ rot_z(t)[:2, :2]
        return not bool(_inside_convex(footprint_xy_m, local).any())


def _inside_convex(poly: NDArray[np.float64], pts: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(N,) whether each point lies inside the convex polygon ``poly`` (either winding)."""
    a, b = poly, np.roll(poly, -1, axis=0)
    cross = (b[:, 0] - a[:, 0])[None] * (pts[:, 1:2] - a[:, 1][None]) \
        - (b[:, 1] - a[:, 1])[None] * (pts[:, 0:1] - a[:, 0][None])
    return np.asarray(np.all(cross >= 0, axis=1) | np.all(cross <= 0, axis=1))


def project_cloud(points_c: NDArray[np.float32], intr: Intrinsics
                  ) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
    """(N, 6) camera-frame XYZRGB (rgb in [0, 1]) to an (H, W) depth image and its (H, W, 3)
    colour, keeping the nearest return of each pixel (NaN depth where none)."""
    h, w = intr.height, intr.width
    depth = np.full((h, w), np.nan, np.float32)
    rgb = np.zeros((h, w, 3), np.uint8)
    u, v, ok = intr.pixels(points_c, min_z_m=1e-3)
    P, u, v = points_c[ok], u[ok], v[ok]
    order = np.argsort(-P[:, 2], kind="stable")  # far first: the nearest is written last
    P, u, v = P[order], u[order], v[order]
    depth[v, u] = P[:, 2]
    rgb[v, u] = np.clip(np.rint(P[:, 3:6] * 255.0), 0, 255).astype(np.uint8)
    return depth, rgb


def load_backgrounds(source: str | Path, T_c2b: NDArray[np.float64], intr: Intrinsics
                     ) -> list[Background]:
    """Every capture of ``source`` (anything :func:`~posevox.sensing.sources.open_source`
    reads, in the camera frame of ``T_c2b``) as a :class:`Background` in that camera's image.

    Raises:
        InputError: the source cannot be opened, a capture cannot be read, or it holds none
            (named).
    """
    from posevox.sensing.sources import open_source

    out: list[Background] = []
    with open_source(source, intrinsics=intr) as src:
        for frame in src:
            if frame.cloud is None:
                raise InputError(f"backgrounds {source}: {frame.name}: {frame.error}")
            P = frame.cloud.points
            depth, rgb = project_cloud(P, intr)
            ok = np.isfinite(P[:, :3]).all(axis=1)
            xyz_b = apply_T(T_c2b, P[ok, :3].astype(np.float64))
            z = xyz_b[:, 2]
            on = (z > CLUTTER_MIN_Z_M) & (z < CLUTTER_MAX_Z_M)
            if not np.isfinite(depth).any():
                raise InputError(f"backgrounds {source}: {frame.name}: no return falls in the "
                                 f"camera's {intr.width} x {intr.height} image")
            out.append(Background(frame.name, depth, rgb, cKDTree(xyz_b[on, :2])))
    if not out:
        raise InputError(f"backgrounds {source}: no capture in it")
    return out


def composite(
    rgb: NDArray[np.uint8], depth_m: NDArray[np.float32], exact_m: NDArray[np.float32],
    body_index: NDArray[np.integer], bg: Background,
) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.bool_]]:
    """The lab's frame (its sensor ``rgb`` and ``depth_m``, the noise-free ``exact_m`` and
    each pixel's ``body_index``: >= 0 a body, < 0 the bench, floor or nothing) composed with a
    real capture: a lab body wins where it is nearer than the real return or there is none,
    the real return wins elsewhere, and the lab's bench only where the capture has no return.

    Returns:
        rgb, depth_m and the (H, W) mask of the pixels the lab's frame kept.
    """
    if bg.depth_m.shape != depth_m.shape:
        raise InputError(f"background {bg.name}: {bg.depth_m.shape[::-1]} pixels, the lab's "
                         f"camera has {depth_m.shape[::-1]}")
    real = np.isfinite(bg.depth_m)
    body = body_index >= 0
    with np.errstate(invalid="ignore"):
        # a body with no exact depth (a marker's void) still hides what lies behind it
        nearer = body & (~real | ~np.isfinite(exact_m) | (exact_m < bg.depth_m))
    keep = nearer | ~real
    out_rgb = np.where(keep[..., None], rgb, bg.rgb)
    out_depth = np.where(keep, depth_m, bg.depth_m).astype(np.float32)
    return out_rgb, out_depth, keep
