"""Objects for the simulated lab: procedural models of the paper's test objects, and user meshes.

Every object lives in its own **object frame** ``o``: z up, resting on z = 0, origin on the
object's vertical axis, and yaw 0 = the most prominent feature (handle, spout, rose) pointing
along +x. Its label (x, y, yaw) is the pose of that frame in the base frame, as a MoCap rigid
body's pivot would be.

The built-ins are sized for a parallel gripper (handles 1.2-2.4 cm thick, every object within
15 cm of its axis so it fits the paper's 30 x 30 cm rotation crop) and coloured per face:

=================  ==================================================================
``detergent``      purple bottle (11 x 7.4 x 22 cm), loop handle at +x, white cap at -x
``watering_pot``   blue can, spout rising towards +x with a white sprinkler rose, back handle
``mug``            black-over-white mug (8.2 cm across, 9.5 cm high), black handle at +x
``ladle``          green water dipper: an open cup standing on its base, long handle along +x
=================  ==================================================================

A user mesh (PLY, OBJ, GLB, ... anything trimesh reads, with vertex, face or texture colour) is
taken in its own frame unchanged: z up, resting on z = 0 (the YCB object set's scans,
https://www.ycbbenchmarks.com, CC BY 4.0, may need a translation to rest on z = 0).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import InputError

__all__ = ["corner_colours", "load_mesh", "make_object", "object_names"]

RGB = tuple[float, float, float]

_PURPLE: RGB = (0.45, 0.18, 0.62)
_BLUE: RGB = (0.12, 0.35, 0.80)
_WHITE: RGB = (0.94, 0.94, 0.94)
_LIGHT_GREY: RGB = (0.78, 0.78, 0.80)
_BLACK: RGB = (0.06, 0.06, 0.06)
_GREEN: RGB = (0.15, 0.65, 0.25)
_DARK_GREEN: RGB = (0.10, 0.48, 0.18)


# --------------------------------------------------------------------------------------------
# mesh building blocks
# --------------------------------------------------------------------------------------------


def _hull(points: ArrayLike) -> trimesh.Trimesh:
    """The convex hull of (N, 3) points: a closed, outward-oriented mesh."""
    return trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))


def _rounded_rect(half_x: float, half_y: float, r: float, z: float, n: int = 8) -> NDArray:
    """(4n, 3) points of a rectangle with rounded corners (radius r) at height z."""
    pts = []
    for cx, cy, a0 in (
        (half_x - r, half_y - r, 0.0),
        (-half_x + r, half_y - r, 0.5 * np.pi),
        (-half_x + r, -half_y + r, np.pi),
        (half_x - r, -half_y + r, 1.5 * np.pi),
    ):
        a = a0 + np.linspace(0.0, 0.5 * np.pi, n)
        pts.append(np.stack([cx + r * np.cos(a), cy + r * np.sin(a), np.full(n, z)], axis=1))
    return np.concatenate(pts)


def _circle(r: float, z: float, n: int = 40, cx: float = 0.0, cy: float = 0.0) -> NDArray:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.stack([cx + r * np.cos(a), cy + r * np.sin(a), np.full(n, z)], axis=1)


def _tube(path: ArrayLike, radius: float | ArrayLike, sides: int = 14) -> trimesh.Trimesh:
    """A closed tube of circular section swept along a polyline.

    Args:
        path: (N, 3) centre-line points, N >= 2.
        radius: the tube radius in metres, one value or one per path point.
        sides: vertices per ring.
    """
    P = np.asarray(path, dtype=np.float64)
    n = len(P)
    radii = np.broadcast_to(np.asarray(radius, dtype=np.float64), (n,))
    tang = np.gradient(P, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    # Parallel transport of the ring frame, so the tube does not twist along the path.
    ref = np.array([0.0, 0.0, 1.0]) if abs(tang[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(tang[0], ref)
    u /= np.linalg.norm(u)
    a = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    rings = []
    for i in range(n):
        if i > 0:
            u = u - np.dot(u, tang[i]) * tang[i]
            u /= np.linalg.norm(u)
        w = np.cross(tang[i], u)
        rings.append(P[i] + radii[i] * (np.outer(np.cos(a), u) + np.outer(np.sin(a), w)))
    V = np.concatenate([*rings, P[:1], P[-1:]])
    faces = []
    for i in range(n - 1):
        for j in range(sides):
            a0, a1 = i * sides + j, i * sides + (j + 1) % sides
            b0, b1 = a0 + sides, a1 + sides
            faces += [[a0, a1, b1], [a0, b1, b0]]
    start, end = n * sides, n * sides + 1
    for j in range(sides):
        faces.append([start, (j + 1) % sides, j])
        last = (n - 1) * sides
        faces.append([end, last + j, last + (j + 1) % sides])
    mesh = trimesh.Trimesh(V, np.asarray(faces), process=False)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _revolve(profile_rz: ArrayLike, sections: int = 48) -> trimesh.Trimesh:
    """A surface of revolution about the z axis from an (N, 2) profile of (radius, z) points.

    A profile that starts and ends on the axis (radius 0) gives a closed mesh.
    """
    mesh = trimesh.creation.revolve(np.asarray(profile_rz, dtype=np.float64), sections=sections)
    trimesh.repair.fix_normals(mesh)
    return mesh


def _disc(radius: float, thickness: float, centre: ArrayLike, axis: ArrayLike) -> trimesh.Trimesh:
    """A closed cylinder (a disc) centred at ``centre`` with its axis along ``axis``."""
    T = trimesh.geometry.align_vectors([0.0, 0.0, 1.0], np.asarray(axis, dtype=np.float64))
    T[:3, 3] = np.asarray(centre, dtype=np.float64)
    return trimesh.creation.cylinder(radius=radius, height=thickness, sections=32, transform=T)


Painter = Callable[[NDArray[np.float64]], NDArray[np.float64]]


def _assemble(parts: list[tuple[trimesh.Trimesh, RGB | Painter]]) -> trimesh.Trimesh:
    """Concatenate parts into one mesh with per-face colours.

    Each part comes with an RGB colour in [0, 1] or a painter: a function from the (F, 3) face
    centroids (object frame, metres) to (F, 3) colours.
    """
    verts, faces, cols = [], [], []
    offset = 0
    for mesh, paint in parts:
        V = np.asarray(mesh.vertices, dtype=np.float64)
        F = np.asarray(mesh.faces, dtype=np.int64)
        centroids = V[F].mean(axis=1)
        c = paint(centroids) if callable(paint) else np.tile(np.asarray(paint), (len(F), 1))
        verts.append(V)
        faces.append(F + offset)
        cols.append(c)
        offset += len(V)
    rgb = np.clip(np.concatenate(cols) * 255.0 + 0.5, 0, 255).astype(np.uint8)
    rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
    return trimesh.Trimesh(
        np.concatenate(verts), np.concatenate(faces), face_colors=rgba, process=False
    )


# --------------------------------------------------------------------------------------------
# the four procedural test objects
# --------------------------------------------------------------------------------------------


def _detergent() -> trimesh.Trimesh:
    """Purple detergent bottle: rounded box body, shoulder, white cap at -x, loop handle at +x."""
    hx, hy = 0.055, 0.037
    body = _hull(
        np.concatenate(
            [
                _rounded_rect(hx - 0.004, hy - 0.004, 0.016, 0.0),
                _rounded_rect(hx, hy, 0.02, 0.006),
                _rounded_rect(hx, hy, 0.02, 0.165),
                _rounded_rect(hx - 0.012, hy - 0.008, 0.015, 0.19),
            ]
        )
    )
    cap_x = -0.025
    neck = _hull(np.concatenate([_circle(0.019, 0.18, cx=cap_x), _circle(0.019, 0.205, cx=cap_x)]))
    cap = _hull(np.concatenate([_circle(0.021, 0.203, cx=cap_x), _circle(0.021, 0.222, cx=cap_x)]))
    # The handle loop rises from the shoulder, arcs over and comes down outside the +x face,
    # leaving a finger hole between it and the body.
    t = np.linspace(0.0, 1.0, 24)
    a = np.pi * (1.0 - t)  # from the back of the loop (pi) to its front (0)
    handle_path = np.stack(
        [0.045 + 0.032 * np.cos(a), np.zeros_like(a), 0.165 + 0.05 * np.sin(a)], axis=1
    )
    handle_path = np.concatenate([handle_path, [[0.077, 0.0, 0.13], [0.06, 0.0, 0.11]]])
    handle = _tube(handle_path, 0.011)
    return _assemble([(body, _PURPLE), (neck, _PURPLE), (cap, _WHITE), (handle, _PURPLE)])


def _watering_pot() -> trimesh.Trimesh:
    """Blue watering pot: tapered can, spout rising along +x to a white rose, back handle."""
    body = _hull(
        np.concatenate([_circle(0.058, 0.0), _circle(0.062, 0.006), _circle(0.052, 0.14)])
    )
    lid = _hull(np.concatenate([_circle(0.03, 0.139, cx=-0.01), _circle(0.027, 0.148, cx=-0.01)]))
    base = np.array([0.045, 0.0, 0.03])
    tip = np.array([0.118, 0.0, 0.158])
    spout = _tube(np.linspace(base, tip, 10), np.linspace(0.012, 0.008, 10))
    direction = (tip - base) / np.linalg.norm(tip - base)
    rose_back = _disc(0.014, 0.012, tip + 0.004 * direction, direction)
    rose = _disc(0.026, 0.008, tip + 0.012 * direction, direction)
    # The rose's perforated face is a shade darker than its rim, as on a real sprinkler.
    face_centre = tip + 0.016 * direction

    def rose_paint(c: NDArray[np.float64]) -> NDArray[np.float64]:
        on_face = np.abs((c - face_centre) @ direction) < 1e-3
        return np.where(on_face[:, None], np.asarray(_LIGHT_GREY), np.asarray(_WHITE))

    a = np.linspace(0.0, np.pi, 20)
    handle_path = np.stack(
        [-0.06 - 0.035 * np.sin(a), np.zeros_like(a), 0.085 + 0.05 * np.cos(a)], axis=1
    )
    handle = _tube(handle_path, 0.009)
    return _assemble(
        [(body, _BLUE), (lid, _BLUE), (spout, _BLUE), (rose_back, _WHITE), (rose, rose_paint),
         (handle, _BLUE)]
    )


def _mug() -> trimesh.Trimesh:
    """Black-and-white mug: open cup (black upper band, white below and inside), handle at +x."""
    R, H, wall, floor, band_z = 0.041, 0.095, 0.004, 0.007, 0.052
    # A profile vertex at band_z puts a face boundary where the black band starts.
    cup = _revolve([(0.0, 0.0), (R - 0.002, 0.0), (R, 0.002), (R, band_z), (R, H),
                    (R - wall, H), (R - wall, floor), (0.0, floor)])

    def cup_paint(c: NDArray[np.float64]) -> NDArray[np.float64]:
        r = np.hypot(c[:, 0], c[:, 1])
        black = (r > R - 0.0015) & (c[:, 2] > band_z)
        return np.where(black[:, None], np.asarray(_BLACK), np.asarray(_WHITE))

    a = np.linspace(-0.5 * np.pi, 0.5 * np.pi, 22)
    handle_path = np.stack(
        [0.036 + 0.034 * np.cos(a), np.zeros_like(a), 0.05 + 0.03 * np.sin(a)], axis=1
    )
    handle = _tube(handle_path, 0.0065)
    return _assemble([(cup, cup_paint), (handle, _BLACK)])


def _ladle() -> trimesh.Trimesh:
    """Green water ladle (dipper): an open cup standing on its base, a long handle along +x."""
    R, H, wall, floor = 0.058, 0.085, 0.003, 0.004
    cup = _revolve([(0.0, 0.0), (R - 0.004, 0.0), (R - 0.001, 0.003), (R, H), (R - wall, H),
                    (R - wall - 0.001, floor), (0.0, floor)])
    handle_path = np.linspace([0.05, 0.0, 0.072], [0.13, 0.0, 0.096], 12)
    handle = _tube(handle_path, np.linspace(0.011, 0.009, 12))
    knob = trimesh.creation.icosphere(subdivisions=2, radius=0.012)
    knob.apply_translation([0.13, 0.0, 0.096])
    return _assemble([(cup, _GREEN), (handle, _DARK_GREEN), (knob, _DARK_GREEN)])


_BUILDERS: dict[str, Callable[[], trimesh.Trimesh]] = {
    "detergent": _detergent,
    "watering_pot": _watering_pot,
    "mug": _mug,
    "ladle": _ladle,
}

_MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf", ".stl", ".off")


def object_names() -> list[str]:
    """The names of the built-in procedural objects."""
    return list(_BUILDERS)


# --------------------------------------------------------------------------------------------
# user meshes and colour
# --------------------------------------------------------------------------------------------


def load_mesh(path: str | Path) -> trimesh.Trimesh:
    """Read a coloured triangle mesh (PLY, OBJ, GLB, ...) in its own frame, unchanged.

    The mesh frame is taken as the object frame: z up, resting on z = 0, its origin and x axis
    define the label. Scenes (GLB with several nodes) are flattened into one mesh. Colour may be
    per vertex, per face or a texture (converted to vertex colours); none gives grey.

    Raises:
        InputError: naming the file, when it is missing, unreadable or holds no triangles.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: mesh file not found")
    try:
        loaded = trimesh.load(p, force="mesh", process=False)
    except Exception as err:  # trimesh raises many types for a bad file
        raise InputError(f"{p}: not a readable mesh ({type(err).__name__}: {err})") from err
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(f"{p}: the file holds no triangles")
    V = np.asarray(loaded.vertices)
    if not np.all(np.isfinite(V)):
        raise InputError(f"{p}: vertices contain NaN or infinity")
    return loaded


def make_object(name_or_path: str) -> trimesh.Trimesh:
    """A built-in object by name (see :func:`object_names`) or a user mesh by file path.

    Returns:
        A trimesh in the object frame (metres) with per-face or per-vertex colour.

    Raises:
        InputError: naming the object, for an unknown name or a bad mesh file.
    """
    if name_or_path in _BUILDERS:
        return _BUILDERS[name_or_path]()
    p = Path(name_or_path)
    if p.suffix.lower() in _MESH_SUFFIXES or p.exists():
        return load_mesh(p)
    raise InputError(
        f"unknown object {name_or_path!r}: use one of {', '.join(_BUILDERS)} or a mesh file "
        f"({', '.join(_MESH_SUFFIXES)})"
    )


def corner_colours(mesh: trimesh.Trimesh) -> NDArray[np.float32]:
    """The colour of each triangle corner, (F, 3, 3) float32 RGB in [0, 1].

    Per-face colour gives three equal corners (sharp edges between faces, as a chessboard
    needs); per-vertex colour gives the vertex colours (interpolated across the face when
    rendered); a texture is sampled at the vertices; a mesh without colour is mid grey.
    """
    F = np.asarray(mesh.faces, dtype=np.int64)
    visual = mesh.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        try:
            visual = visual.to_color()
        except Exception:  # a texture without UVs or image: fall back to grey below
            visual = None
    kind = getattr(visual, "kind", None)
    if visual is not None and kind == "face":
        c = np.asarray(visual.face_colors, dtype=np.float32)[:, :3] / 255.0
        return np.repeat(c[:, None, :], 3, axis=1)
    if visual is not None and kind == "vertex":
        c = np.asarray(visual.vertex_colors, dtype=np.float32)[:, :3] / 255.0
        return np.ascontiguousarray(c[F])
    return np.full((len(F), 3, 3), 0.5, dtype=np.float32)
