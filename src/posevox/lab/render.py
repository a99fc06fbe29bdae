"""Ray-cast rendering of coloured meshes with Open3D's ``RaycastingScene``.

Each mesh becomes a :class:`Body`: one ``RaycastingScene`` built once in the mesh's own frame.
A body is moved by transforming the camera rays into its frame (``p_x = T_b2x p_b``), never by
rebuilding its scene, and only the rays whose pixels fall inside the projection of its bounding
box are cast; the static scenery (bench, floor) is cast once per :class:`Renderer` and cached.
For a 512 x 424 frame this makes a sample cost a few thousand rays instead of 217k
(``bench/generate.py`` measures both ways).

Colour: per-face colours give flat faces with sharp edges (a chessboard); per-vertex colours are
interpolated with the hit's barycentric coordinates. Shading is Lambertian with one directional
light plus ambient light (:class:`~posevox.lab.camera.LightConfig`); there are no shadows.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import InputError
from posevox.frames import check_T, invert
from posevox.lab.camera import CameraConfig, LightConfig, camera_pose, pixel_directions_c
from posevox.lab.objects import corner_colours
from posevox.sensing.camera import Intrinsics

__all__ = ["STATIC", "Body", "RenderResult", "Renderer", "StaticPlane", "o3d_tensor"]

STATIC = -2
"""``RenderResult.body_index`` of pixels that see the static scenery (bench, floor)."""


def o3d_tensor(a: NDArray[Any]) -> o3d.core.Tensor:
    """A contiguous copy of a numpy array as an Open3D tensor (same dtype)."""
    return o3d.core.Tensor.from_numpy(np.array(a, order="C", copy=True))


class Body:
    """A triangle mesh prepared for ray casting, in its own frame ``x``.

    Args:
        mesh: the mesh (metres, its own frame) with face, vertex or texture colour.
        void_faces: optional (F,) bool, faces the depth camera returns nothing from (the MoCap
            markers); their pixels are reported in ``RenderResult.void``.
        name: for messages.
        corner_rgb: optional (F, 3, 3) corner colours in [0, 1] instead of the mesh's own.
    """

    def __init__(
        self,
        mesh: trimesh.Trimesh,
        *,
        void_faces: NDArray[np.bool_] | None = None,
        name: str = "mesh",
        corner_rgb: NDArray[np.float32] | None = None,
    ) -> None:
        V = np.asarray(mesh.vertices, dtype=np.float32)
        F = np.asarray(mesh.faces, dtype=np.uint32)
        if len(F) == 0:
            raise InputError(f"{name}: the mesh has no triangles")
        if not np.all(np.isfinite(V)):
            raise InputError(f"{name}: vertices contain NaN or infinity")
        self.name = name
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d_tensor(V), o3d_tensor(F))
        self.corner_rgb = corner_colours(mesh) if corner_rgb is None else corner_rgb
        if void_faces is None:
            self.void_faces = np.zeros(len(F), dtype=bool)
        else:
            self.void_faces = np.asarray(void_faces, dtype=bool)
            if self.void_faces.shape != (len(F),):
                raise InputError(f"{name}: void_faces must have shape ({len(F)},)")
        lo, hi = V.min(axis=0).astype(np.float64), V.max(axis=0).astype(np.float64)
        self.corners_x = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )

    @classmethod
    def from_parts(cls, parts: Sequence[tuple[trimesh.Trimesh, bool]], name: str = "mesh") -> Body:
        """One body from several meshes in the same frame, each ``(mesh, is_void)``.

        Each part keeps its own colour (face, vertex or texture); void parts (markers) return
        no depth.
        """
        V, F, rgb, void = [], [], [], []
        offset = 0
        for mesh, is_void in parts:
            V.append(np.asarray(mesh.vertices, dtype=np.float64))
            F.append(np.asarray(mesh.faces, dtype=np.int64) + offset)
            rgb.append(corner_colours(mesh))
            void.append(np.full(len(mesh.faces), is_void))
            offset += len(mesh.vertices)
        merged = trimesh.Trimesh(np.concatenate(V), np.concatenate(F), process=False)
        return cls(merged, void_faces=np.concatenate(void), name=name,
                   corner_rgb=np.concatenate(rgb))

    def recoloured(self, rgb: ArrayLike) -> Body:
        """The same geometry (shared scene) painted one colour, RGB in [0, 1]."""
        out = object.__new__(Body)
        out.__dict__.update(self.__dict__)
        c = np.asarray(rgb, dtype=np.float32).reshape(1, 1, 3)
        out.corner_rgb = np.broadcast_to(c, self.corner_rgb.shape)
        return out


@dataclass(frozen=True)
class StaticPlane:
    """A flat rectangle of the scenery cast analytically (a ray-plane intersection, no mesh):
    the z = 0 plane of its frame over ``area_m`` = (x0, y0, x1, y1) of that frame, seen from
    either side. Far cheaper per frame than a mesh cast for a full-frame table or floor.

    Attributes:
        T_p2b: (4, 4) the plane's frame in the base frame (its z axis is the normal).
        area_m: the rectangle in the plane's frame, metres.
        rgb: its colour in [0, 1], where ``albedo`` is not given.
        albedo: a function from the (N, 2) hit points (plane frame, metres) to (N, 3) colour
            in [0, 1] (a table's wood grain).
        name: for messages.
    """

    T_p2b: tuple[tuple[float, ...], ...]
    area_m: tuple[float, float, float, float]
    rgb: tuple[float, float, float] = (0.5, 0.5, 0.5)
    albedo: Callable[[NDArray[np.float64]], NDArray[np.float32]] | None = None
    name: str = "plane"


@functools.lru_cache(maxsize=8)
def _camera_rays(intrinsics: Intrinsics) -> NDArray[np.float64]:
    """(N, 3) pixel ray directions in the camera frame (z = 1), read-only, cached per camera."""
    d_c = pixel_directions_c(intrinsics).reshape(-1, 3)
    d_c.setflags(write=False)
    return d_c


@dataclass
class RenderResult:
    """The exact (noise-free) render of one frame; every image is (H, W) in pixel rows.

    Attributes:
        depth_m: (H, W) float32 depth of the first hit along the optical axis (camera z),
            metres; NaN where the ray hits nothing. Void faces (markers) are hits here.
        void: (H, W) bool, the first hit is a void face (a marker): the sensor returns nothing.
        body_index: (H, W) int16, which body the first hit is on: k for the k-th body passed
            to :meth:`Renderer.render`, :data:`STATIC` for the scenery, -1 for no hit.
        albedo: (H, W, 3) float32 surface colour in [0, 1] (0 where no hit).
        shade: (H, W) float32 Lambertian factor ``ambient + diffuse * max(0, n . l)``.
        cos_incidence: (H, W) float32 cosine between the surface normal and the reversed ray
            (1 = facing the camera, 0 = grazing); 0 where no hit.
        T_c2b: (4, 4) the camera pose, base frame.
        intrinsics: the image intrinsics.
    """

    depth_m: NDArray[np.float32]
    void: NDArray[np.bool_]
    body_index: NDArray[np.int16]
    albedo: NDArray[np.float32]
    shade: NDArray[np.float32]
    cos_incidence: NDArray[np.float32]
    T_c2b: NDArray[np.float64]
    intrinsics: Intrinsics

    @property
    def colour(self) -> NDArray[np.float32]:
        """(H, W, 3) float32 shaded colour in [0, 1+]: ``albedo * shade``."""
        return self.albedo * self.shade[..., None]


class _Layers:
    """Flat per-pixel buffers of the nearest hit so far (shading is done per hit, in _cast)."""

    def __init__(self, n: int) -> None:
        self.t = np.full(n, np.inf, dtype=np.float32)
        self.body = np.full(n, -1, dtype=np.int16)
        self.albedo = np.zeros((n, 3), dtype=np.float32)
        self.shade = np.zeros(n, dtype=np.float32)
        self.cos = np.zeros(n, dtype=np.float32)
        self.void = np.zeros(n, dtype=bool)

    def copy(self) -> _Layers:
        out = object.__new__(_Layers)
        out.__dict__.update({k: v.copy() for k, v in self.__dict__.items()})
        return out


class Renderer:
    """Renders bodies at poses through one fixed camera.

    Args:
        camera: the camera (intrinsics, pose).
        light: the light used for shading.
        static: bodies that never move (bench, floor), each a :class:`Body` in the base frame or
            a ``(body, T_x2b)`` pair; cast once here.
        nthreads: threads for Open3D's ray casting (0 = all cores).
        planes: flat scenery cast analytically (:class:`StaticPlane`), after ``static``.
    """

    def __init__(
        self,
        camera: CameraConfig,
        light: LightConfig | None = None,
        static: Sequence[Body | tuple[Body, ArrayLike]] = (),
        *,
        nthreads: int = 0,
        planes: Sequence[StaticPlane] = (),
    ) -> None:
        self.camera = camera
        self.light = light if light is not None else LightConfig()
        self.intrinsics = camera.intrinsics
        self.T_c2b = camera_pose(camera)
        self._T_b2c = invert(self.T_c2b)
        self._nthreads = nthreads
        d_c = _camera_rays(self.intrinsics)
        self._dirs_b = d_c @ self.T_c2b[:3, :3].T
        self._dirs_len = np.linalg.norm(self._dirs_b, axis=1)
        self._unit_b = (self._dirs_b / self._dirs_len[:, None]).astype(np.float32)
        self._origin_b = self.T_c2b[:3, 3].copy()
        self._all = np.arange(len(d_c), dtype=np.int64)
        self._static = _Layers(len(d_c))
        for item in static:
            body, T = item if isinstance(item, tuple) else (item, np.eye(4))
            self._cast(self._static, body, check_T(T, f"pose of {body.name}"), STATIC)
        for plane in planes:
            self._cast_plane(self._static, plane)

    def render(self, bodies: Sequence[tuple[Body, ArrayLike]]) -> RenderResult:
        """Render the static scenery plus each ``(body, T_x2b)`` (body pose, base frame, metres)."""
        layers = self._static.copy()
        for k, (body, T_x2b) in enumerate(bodies):
            self._cast(layers, body, check_T(T_x2b, f"pose of {body.name}"), k)
        return self._finish(layers)

    # ---------------------------------------------------------------------------------------

    def _pixels(self, body: Body, T_x2b: NDArray[np.float64]) -> NDArray[np.int64] | None:
        """Flat indices of the pixels inside the projection of the body's bounding box."""
        intr = self.intrinsics
        T_x2c = self._T_b2c @ T_x2b
        P = self.corners_in(body, T_x2c)
        if np.any(P[:, 2] < 1e-3):  # a corner behind the camera: cast every ray
            return self._all
        u, v = intr.project(P).T
        u0, u1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, intr.width)
        v0, v1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, intr.height)
        if u0 >= u1 or v0 >= v1:
            return None
        cols = np.arange(u0, u1, dtype=np.int64)
        rows = np.arange(v0, v1, dtype=np.int64)
        return (rows[:, None] * intr.width + cols[None, :]).ravel()

    @staticmethod
    def corners_in(body: Body, T_x2c: NDArray[np.float64]) -> NDArray[np.float64]:
        """The body's 8 bounding-box corners mapped by ``T_x2c``, (8, 3)."""
        return body.corners_x @ T_x2c[:3, :3].T + T_x2c[:3, 3]

    def _cast(self, layers: _Layers, body: Body, T_x2b: NDArray[np.float64], index: int) -> None:
        idx = self._pixels(body, T_x2b)
        if idx is None:
            return
        R = T_x2b[:3, :3]
        rays = np.empty((len(idx), 6), dtype=np.float32)
        rays[:, :3] = R.T @ (self._origin_b - T_x2b[:3, 3])
        rays[:, 3:] = self._dirs_b[idx] @ R  # R.T @ d for each row
        ans = body.scene.cast_rays(o3d_tensor(rays), nthreads=self._nthreads)
        t = ans["t_hit"].numpy()
        hit = t < layers.t[idx]
        if not hit.any():
            return
        sel = idx[hit]
        prim = ans["primitive_ids"].numpy()[hit].astype(np.int64)
        uv = ans["primitive_uvs"].numpy()[hit]
        # Open3D's (u, v) weight corners 1 and 2: p = (1 - u - v) p0 + u p1 + v p2.
        w = np.stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1)
        layers.albedo[sel] = np.einsum("nk,nkc->nc", w, body.corner_rgb[prim])
        n_b = ans["primitive_normals"].numpy()[hit] @ R.T.astype(np.float32)
        # Face the normal towards the camera: meshes from scans are not always consistently wound.
        cos = -np.einsum("nc,nc->n", n_b, self._unit_b[sel])
        n_b[cos < 0] *= -1.0
        light = self.light
        lambert = np.maximum(n_b @ light.direction_b.astype(np.float32), 0.0)
        layers.shade[sel] = light.ambient + light.diffuse * lambert
        layers.cos[sel] = np.minimum(np.abs(cos), 1.0)
        layers.t[sel] = t[hit]
        layers.body[sel] = index
        layers.void[sel] = body.void_faces[prim]

    def _cast_plane(self, layers: _Layers, plane: StaticPlane) -> None:
        T = check_T(plane.T_p2b, f"pose of {plane.name}")
        n, p0 = T[:3, 2], T[:3, 3]
        D = self._dirs_b
        # Element-wise products, not a BLAS call: BLAS threads crawl on a shared machine.
        dn = D[:, 0] * n[0] + D[:, 1] * n[1] + D[:, 2] * n[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = float(n @ (p0 - self._origin_b)) / dn
        idx = np.flatnonzero((t > 0) & (t < layers.t))  # NaN and inf fail both
        if len(idx) == 0:
            return
        ti, Di = t[idx], D[idx]
        o = self._origin_b - p0
        qx = o @ T[:3, 0] + ti * (Di[:, 0] * T[0, 0] + Di[:, 1] * T[1, 0] + Di[:, 2] * T[2, 0])
        qy = o @ T[:3, 1] + ti * (Di[:, 0] * T[0, 1] + Di[:, 1] * T[1, 1] + Di[:, 2] * T[2, 1])
        x0, y0, x1, y1 = plane.area_m
        inside = (qx >= x0) & (qx <= x1) & (qy >= y0) & (qy <= y1)
        sel, ti = idx[inside], ti[inside]
        if len(sel) == 0:
            return
        q = np.stack([qx[inside], qy[inside]], axis=1)
        # The ray meets the side facing the camera: that side's normal is -sign(d . n) n.
        towards = dn[sel] < 0
        nl = float(n @ self.light.direction_b)
        lambert = np.where(towards, max(nl, 0.0), max(-nl, 0.0)).astype(np.float32)
        layers.shade[sel] = self.light.ambient + self.light.diffuse * lambert
        layers.cos[sel] = np.minimum(np.abs(dn[sel] / self._dirs_len[sel]), 1.0)
        layers.t[sel] = ti
        layers.body[sel] = STATIC
        layers.void[sel] = False
        layers.albedo[sel] = (plane.albedo(q) if plane.albedo is not None
                              else np.asarray(plane.rgb, dtype=np.float32))

    def _finish(self, layers: _Layers) -> RenderResult:
        h, w = self.intrinsics.height, self.intrinsics.width
        depth = layers.t.copy()
        depth[~np.isfinite(depth)] = np.nan
        return RenderResult(
            depth_m=depth.reshape(h, w),
            void=layers.void.reshape(h, w),
            body_index=layers.body.reshape(h, w),
            albedo=layers.albedo.reshape(h, w, 3),
            shade=layers.shade.reshape(h, w),
            cos_incidence=layers.cos.reshape(h, w),
            T_c2b=self.T_c2b.copy(),
            intrinsics=self.intrinsics,
        )
