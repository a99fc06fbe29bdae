"""The bench, the floor, distractors, and where things are placed on the bench.

Base frame (the paper's, set by the MoCap ground plane): origin at one corner of the 1.0 x 0.5 m
white board, x along the 1 m edge, y along the 0.5 m edge, z up, the board's top surface at
z = 0. The robot stands beyond y = 0.5, the camera before y = 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import ConvexHull

from posevox.errors import ConfigError
from posevox.frames import rot_z
from posevox.workspace import BENCH_SIZE_M

__all__ = [
    "BENCH_AREA_M",
    "bench_mesh",
    "distractor_meshes",
    "floor_mesh",
    "footprint_xy",
    "place_distractors",
    "sample_upright_pose",
]

BENCH_RGB = (235, 235, 230)
FLOOR_RGB = (120, 105, 90)


def _coloured(mesh: trimesh.Trimesh, rgb: tuple[int, int, int]) -> trimesh.Trimesh:
    mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=[*rgb, 255])
    return mesh


BENCH_AREA_M = (0.0, 0.0, BENCH_SIZE_M[0], BENCH_SIZE_M[1])
"""The paper's board as an area (x0, y0, x1, y1) of the base frame, metres."""


def bench_mesh(
    thickness_m: float = 0.02, area_m: tuple[float, float, float, float] = BENCH_AREA_M
) -> trimesh.Trimesh:
    """A white board over ``area_m`` = (x0, y0, x1, y1), its top at z = 0, ``thickness_m``
    thick; by default the paper's [0, 1] x [0, 0.5] m board."""
    x0, y0, x1, y1 = area_m
    box = trimesh.creation.box(extents=(x1 - x0, y1 - y0, thickness_m))
    box.apply_translation(((x0 + x1) / 2, (y0 + y1) / 2, -thickness_m / 2))
    return _coloured(box, BENCH_RGB)


def floor_mesh(z_m: float = -0.75, half_size_m: float = 4.0) -> trimesh.Trimesh:
    """A square floor at height ``z_m`` (base frame) centred under the bench, two triangles."""
    cx, cy = BENCH_SIZE_M[0] / 2, BENCH_SIZE_M[1] / 2
    h = half_size_m
    V = np.array(
        [[cx - h, cy - h, z_m], [cx + h, cy - h, z_m], [cx + h, cy + h, z_m], [cx - h, cy + h, z_m]]
    )
    mesh = trimesh.Trimesh(V, [[0, 1, 2], [0, 2, 3]], process=False)
    return _coloured(mesh, FLOOR_RGB)


def footprint_xy(mesh: trimesh.Trimesh) -> NDArray[np.float64]:
    """The (K, 2) convex hull of the mesh's vertices projected on its xy plane (object frame)."""
    xy = np.asarray(mesh.vertices, dtype=np.float64)[:, :2]
    return xy[ConvexHull(xy).vertices]


def sample_upright_pose(
    footprint: NDArray[np.float64],
    rng: np.random.Generator,
    margin_m: float = 0.0,
    area_m: tuple[float, float, float, float] = BENCH_AREA_M,
) -> tuple[float, float, float]:
    """A random upright pose with the whole footprint inside an area of the bench.

    The yaw is uniform in [0, 360) degrees; given the yaw, x and y are uniform over every
    position that keeps the rotated footprint at least ``margin_m`` inside ``area_m`` =
    (x0, y0, x1, y1) (base frame, metres; by default the paper's board).

    Returns:
        (x_m, y_m, yaw_deg) of the object frame in the base frame.
    """
    yaw_deg = float(rng.uniform(0.0, 360.0))
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    fp = footprint @ R.T
    lo = np.asarray(area_m[:2]) + margin_m - fp.min(axis=0)
    hi = np.asarray(area_m[2:]) - margin_m - fp.max(axis=0)
    if np.any(hi < lo):
        raise ConfigError(
            f"object footprint {np.ptp(fp, axis=0).round(3).tolist()} m does not fit in the "
            f"{area_m[2] - area_m[0]:g} x {area_m[3] - area_m[1]:g} m placement area with "
            f"margin {margin_m} m"
        )
    x, y = rng.uniform(lo, hi)
    return float(x), float(y), yaw_deg


def distractor_meshes(rng: np.random.Generator, n: int = 8) -> list[trimesh.Trimesh]:
    """``n`` simple primitives (boxes and cylinders, 3-8 cm across, 4-12 cm high) on z = 0.

    Each stands in its own frame with its origin on its vertical axis; colour is chosen per
    sample by the lab.
    """
    meshes = []
    for i in range(n):
        h = float(rng.uniform(0.04, 0.12))
        if i % 2 == 0:
            ext = (float(rng.uniform(0.03, 0.08)), float(rng.uniform(0.03, 0.08)), h)
            m = trimesh.creation.box(extents=ext)
        else:
            m = trimesh.creation.cylinder(radius=float(rng.uniform(0.015, 0.04)), height=h,
                                          sections=24)
        m.apply_translation((0.0, 0.0, h / 2))
        meshes.append(m)
    return meshes


def place_distractors(
    radii_m: list[float],
    keep_out: Sequence[tuple[float, float, float]],
    rng: np.random.Generator,
    gap_m: float = 0.01,
    tries: int = 50,
    area_m: tuple[float, float, float, float] = BENCH_AREA_M,
    near: int = 0,
    near_gap_m: tuple[float, float] = (0.0, 0.02),
    near_hull: NDArray[np.float64] | None = None,
    hulls: Sequence[NDArray[np.float64]] | None = None,
) -> list[tuple[int, float, float, float]]:
    """Non-overlapping bench positions for distractors, clear of the object.

    Footprints are circles: distractor ``k`` has radius ``radii_m[k]``; ``keep_out`` lists the
    circles (x, y, radius) to stay clear of, e.g. the object's (empty: anywhere). A distractor that
    finds no free place in ``tries`` draws is left out, so a crowded bench simply holds fewer.
    Centres are drawn over ``area_m`` = (x0, y0, x1, y1) with the circle inside.

    The first ``near`` distractors stand right beside the object, on a side drawn at random:
    with the footprints' convex hulls (``near_hull``: the object's, (K, 2) base frame;
    ``hulls[k]``: distractor k's, its own frame) a gap drawn from ``near_gap_m`` separates them
    along that side's direction (two slabs of support planes, so the bodies never overlap and
    touch at a zero gap); without hulls, their circles (``keep_out[0]``'s and ``radii_m``) are
    that gap apart. The clutter of a real table, where things stand against each other, in
    front of the object and behind it. They keep clear of the other distractors by their
    circles.

    Returns:
        (k, x_m, y_m, yaw_deg) for each distractor placed.
    """
    placed = [(float(x), float(y), float(r)) for x, y, r in keep_out]
    out = []
    x0, y0, x1, y1 = area_m
    for k, r in enumerate(radii_m):
        if 2 * r > min(x1 - x0, y1 - y0):
            continue
        beside = k < near and len(keep_out) > 0
        for _ in range(tries):
            if beside:
                yaw = float(rng.uniform(0.0, 360.0))
                a = float(rng.uniform(0.0, 2 * np.pi))
                g = float(rng.uniform(*near_gap_m))
                u = np.array([np.cos(a), np.sin(a)])
                ox, oy, o_r = placed[0]
                if near_hull is not None and hulls is not None:
                    t = np.radians(yaw)
                    R = rot_z(t)[:2, :2]
                    reach_o = float(np.max((near_hull - [ox, oy]) @ u))
                    reach_d = float(np.max(-(hulls[k] @ R.T) @ u))
                    x, y = np.array([ox, oy]) + (reach_o + reach_d + g) * u
                else:
                    x, y = np.array([ox, oy]) + (o_r + r + g) * u
                x, y = float(x), float(y)
                if not (x0 + r <= x <= x1 - r and y0 + r <= y <= y1 - r):
                    continue
                if all(np.hypot(x - px, y - py) >= r + pr + gap_m
                       for px, py, pr in placed[len(keep_out):]):
                    placed.append((x, y, r))
                    out.append((k, x, y, yaw))
                    break
                continue
            x, y = float(rng.uniform(x0 + r, x1 - r)), float(rng.uniform(y0 + r, y1 - r))
            if all(np.hypot(x - px, y - py) >= r + pr + gap_m for px, py, pr in placed):
                placed.append((x, y, r))
                out.append((k, x, y, float(rng.uniform(0.0, 360.0))))
                break
    return out
