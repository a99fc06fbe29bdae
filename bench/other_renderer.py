"""An independent "other tool" that writes posevox-dataset/1 folders, without posevox.

This is what a user with another renderer (or another camera) would write: it imports nothing
from posevox, reads meshes with plyfile, renders with a *different method* from posevox's lab
and writes the dataset with plyfile, json and csv as docs/dataset-format.md describes.

Rendering method (the lab ray-casts triangles with Open3D; this does not):

* the mesh surface is sampled densely (area-weighted, per frame, about 3 samples per pixel
  footprint), each sample coloured by barycentric interpolation of the scan's vertex colours and
  shaded Lambertian with its own light;
* the samples are splatted into a z-buffer (nearest sample per pixel wins), see-through holes of
  the splatting are filled from their neighbours;
* the table is an analytic plane (ray-plane intersection per pixel) with a procedural wood grain;
* the depth image is then back-projected at pixel centres, as a depth camera does.

Camera and noise: a RealSense-D435-like pinhole (640 x 480, fx ~ 615) by default, with its own
simple stereo-camera noise (:class:`Noise`: axial sigma growing with z^2, 1 mm quantisation,
invalid pixels at depth edges, random dropout, a depth cut-off, a per-frame colour gain and
per-pixel colour noise), or its own structured-light model (:class:`StructuredLight`, a Kinect
v1 / Xtion: disparity in 1/8 px steps with noise averaged over a box correlation window, so the
depth levels spread with z^2; the projector's shadows found with a z-buffer in the projector's
own image; holes at depth edges and on dark surfaces). The labels are exact: (x_m, y_m) of the
mesh origin and yaw_deg about base z.

The cell can differ from the calibration (dataset.json's T_c2b and its z = 0 plane), as a real
one does: the table's height and tilt (:class:`Table` ``height_m``, ``tilt_deg``,
``tilt_axis_deg``: the object and the clutter stand on the tilted table while the labels stay
the objects' true poses), other real scans standing around as clutter (``clutter``), and scenes
without the object (``negatives``: labels.csv ``present`` 0, no label).

    .venv/bin/python bench/other_renderer.py --mesh ../shared/assets/ycb/006_mustard_bottle.ply \
        --out /tmp/other_mustard --n 20 [--camera d435|kinect|xtion] [--seed 0] \
        [--noise stereo|structured_light|none] [--table-height-m 0.006] [--table-tilt-deg 2] \
        [--clutter ../shared/assets/ycb --n-clutter 3] [--negatives 0.2]
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from plyfile import PlyData, PlyElement
from scipy import ndimage

__all__ = [
    "D435",
    "XTION",
    "Camera",
    "Noise",
    "Scan",
    "StructuredLight",
    "Table",
    "load_clutter",
    "load_scan",
    "look_at_T_c2b",
    "render",
    "sample_pose",
    "write_cloud_ply",
    "write_dataset",
    "write_scan_ply",
]

F64 = NDArray[np.float64]


# ------------------------------------------------------------------------------------------
# mesh
# ------------------------------------------------------------------------------------------


@dataclass
class Scan:
    """A coloured triangle mesh in its own frame (metres, z up, resting on z = 0).

    Attributes:
        vertices: (V, 3) float64 metres; faces: (F, 3) int64; colours: (V, 3) float64 in [0, 1].
        name: the file stem.
    """

    vertices: F64
    faces: NDArray[np.int64]
    colours: F64
    name: str

    @property
    def radius_m(self) -> float:
        """Largest horizontal distance of a vertex from the origin."""
        return float(np.hypot(self.vertices[:, 0], self.vertices[:, 1]).max())


def load_scan(path: str | Path, *, recentre: bool = True) -> Scan:
    """Read a PLY mesh with per-vertex colour (plyfile).

    With ``recentre`` the mesh is shifted so that its origin is the centre of its footprint's
    bounding box in x, y and its lowest point is at z = 0 (the YCB scans' origins are off-centre;
    the label is then the footprint centre, which a segmented real cloud can be compared with).
    """
    p = Path(path)
    ply = PlyData.read(str(p))
    v = ply["vertex"]
    V = np.stack([np.asarray(v["x"]), np.asarray(v["y"]), np.asarray(v["z"])], 1).astype(np.float64)
    names = v.data.dtype.names or ()
    if all(c in names for c in ("red", "green", "blue")):
        C = np.stack([np.asarray(v[c]) for c in ("red", "green", "blue")], 1).astype(np.float64)
        if C.max() > 1.0:
            C /= 255.0
    else:
        C = np.full((len(V), 3), 0.6)
    F = np.asarray(np.vstack(ply["face"]["vertex_indices"]), np.int64)
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"{p}: only triangle meshes are supported")
    if recentre:
        lo, hi = V.min(0), V.max(0)
        V = V - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return Scan(V, F, C, p.stem)


def write_scan_ply(scan: Scan, path: str | Path) -> Path:
    """Write the mesh (vertices, colour, faces) as a binary PLY (for other renderers to read)."""
    vert = np.empty(len(scan.vertices), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"),
                                                 ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    for k, c in enumerate("xyz"):
        vert[c] = scan.vertices[:, k]
    rgb = np.clip(np.round(scan.colours * 255), 0, 255).astype(np.uint8)
    for k, c in enumerate(("red", "green", "blue")):
        vert[c] = rgb[:, k]
    face = np.empty(len(scan.faces), dtype=[("vertex_indices", "i4", (3,))])
    face["vertex_indices"] = scan.faces
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    elements = [PlyElement.describe(vert, "vertex"), PlyElement.describe(face, "face")]
    PlyData(elements).write(str(out))
    return out


def _sample_surface(
    scan: Scan, n: int, rng: np.random.Generator
) -> tuple[F64, F64, F64]:
    """n area-weighted surface samples: points (n, 3), colours (n, 3), unit face normals (n, 3)."""
    A = scan.vertices[scan.faces]  # (F, 3, 3)
    cross = np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    f = rng.choice(len(area), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w = np.stack([1 - s, s * (1 - r2), s * r2], 1)  # barycentric, uniform on the triangle
    P = np.einsum("nk,nkd->nd", w, A[f])
    C = np.einsum("nk,nkd->nd", w, scan.colours[scan.faces[f]])
    N = cross[f] / np.maximum(np.linalg.norm(cross[f], axis=1, keepdims=True), 1e-12)
    return P, C, N


def _surface_area(scan: Scan) -> float:
    A = scan.vertices[scan.faces]
    return float(0.5 * np.linalg.norm(np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0]), axis=1).sum())


# ------------------------------------------------------------------------------------------
# camera, noise
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Camera:
    """A pinhole depth camera with registered colour, and its pose.

    Attributes:
        width, height, fx, fy, cx, cy: intrinsics (pixels; pixel centres at integer u, v).
        T_c2b: (4, 4) camera pose in the base frame (optical frame: x right, y down, z forward).
        min_range_m, max_range_m: depths outside give no return.
        model: free text written into dataset.json's "sensor".
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    T_c2b: tuple[tuple[float, ...], ...]
    min_range_m: float = 0.2
    max_range_m: float = 3.0
    model: str = "RealSense D435-like (other renderer)"

    def T(self) -> F64:
        """T_c2b as a (4, 4) array."""
        return np.asarray(self.T_c2b, np.float64)

    def intrinsics_json(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}


def look_at_T_c2b(eye_b: Any, target_b: Any) -> F64:
    """T_c2b of a camera at ``eye_b`` looking at ``target_b`` (base frame), image x horizontal."""
    eye, tgt = np.asarray(eye_b, float), np.asarray(target_b, float)
    z = tgt - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-9:  # straight down: image x along base +x
        x = np.array([1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, y, z, eye
    return T


def D435(T_c2b: F64, **kw: Any) -> Camera:
    """A D435-like 640 x 480 depth camera (intrinsics of the RealSense captures in ../shared)."""
    return Camera(640, 480, 616.4, 616.2, 310.3, 236.6,
                  tuple(tuple(float(v) for v in r) for r in np.asarray(T_c2b)), **kw)


def XTION(T_c2b: F64, **kw: Any) -> Camera:
    """An Xtion / Kinect v1-like 640 x 480 camera, depth registered to colour (fx 525)."""
    kw.setdefault("min_range_m", 0.45)
    kw.setdefault("max_range_m", 4.0)
    kw.setdefault("model", "Xtion / Kinect v1-like (other renderer)")
    return Camera(640, 480, 525.0, 525.0, 319.5, 239.5,
                  tuple(tuple(float(v) for v in r) for r in np.asarray(T_c2b)), **kw)


@dataclass(frozen=True)
class Noise:
    """This tool's own stereo-camera noise (not the lab's Kinect model).

    Attributes:
        sigma0_m, sigma_z2: axial sigma = sigma0_m + sigma_z2 * z^2 (metres, z in metres).
        step_m: depth quantisation (0 = off).
        edge_jump_m, edge_drop: pixels whose 3x3 depth range exceeds edge_jump_m are dropped with
            probability edge_drop (stereo matching fails at depth edges).
        dropout: random share of pixels without return.
        gain, offset, colour_sigma: per-frame colour gain in 1 +- gain per channel, offset +-
            offset (0-1 units), per-pixel Gaussian colour noise (0-1 units).
    """

    sigma0_m: float = 0.0005
    sigma_z2: float = 0.0015
    step_m: float = 0.001
    edge_jump_m: float = 0.03
    edge_drop: float = 0.6
    dropout: float = 0.01
    gain: float = 0.15
    offset: float = 0.04
    colour_sigma: float = 0.012

    @classmethod
    def off(cls) -> Noise:
        return cls(0.0, 0.0, 0.0, 0.03, 0.0, 0.0, 0.0, 0.0, 0.0)

    def to_json(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class StructuredLight:
    """This tool's own structured-light model (a Kinect v1 / Asus Xtion), not the lab's.

    Attributes:
        baseline_m, focal_px: projector-to-camera baseline along +x and the focal length at
            which disparity is measured (Kinect v1: 7.5 cm, ~580 px).
        step_px: disparity quantum (1/8 px), sigma_px: disparity noise, averaged over a
            ``window_px`` x ``window_px`` box (the correlation window) and rescaled.
        shadow_tol_m: a pixel is in the projector's shadow where its depth seen from the
            projector exceeds the projector's z-buffer by more than this.
        edge_jump_m, edge_drop: pixels whose 5 x 5 depth range exceeds the jump are lost with
            probability edge_drop.
        dark_lum: below this colour luminance the drop probability rises to 0.8 at black.
        depth_step_m: output quantisation (1 mm).
        gain, offset, colour_sigma: colour effects as in :class:`Noise`.
    """

    baseline_m: float = 0.075
    focal_px: float = 580.0
    step_px: float = 0.125
    sigma_px: float = 0.06
    window_px: int = 7
    shadow_tol_m: float = 0.01
    edge_jump_m: float = 0.03
    edge_drop: float = 0.7
    dark_lum: float = 0.12
    depth_step_m: float = 0.001
    gain: float = 0.12
    offset: float = 0.04
    colour_sigma: float = 0.012

    def to_json(self) -> dict[str, float]:
        return {"model": "structured light (other renderer)", **self.__dict__}


@dataclass(frozen=True)
class Table:
    """The table top: over [x0, x1] x [y0, y1] (metres) of its own frame, whose z = 0 plane is
    the base frame's raised by ``height_m`` and tilted by ``tilt_deg`` about the horizontal axis
    at ``tilt_axis_deg`` (from base +x) through ``pivot_m`` (a calibration a few millimetres and
    degrees off the real table). The defaults are the calibrated plane itself."""

    x_m: tuple[float, float] = (-0.3, 1.3)
    y_m: tuple[float, float] = (-0.3, 0.8)
    rgb: tuple[float, float, float] = field(default=(0.45, 0.31, 0.20))
    height_m: float = 0.0
    tilt_deg: float = 0.0
    tilt_axis_deg: float = 0.0
    pivot_m: tuple[float, float] = (0.5, 0.25)

    def T_table2b(self) -> F64:
        """(4, 4) the table frame (its top at z = 0) in the base frame."""
        a = math.radians(self.tilt_axis_deg)
        k = np.array([math.cos(a), math.sin(a), 0.0])
        t = math.radians(self.tilt_deg)
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        R = np.eye(3) + math.sin(t) * K + (1 - math.cos(t)) * K @ K
        p = np.array([self.pivot_m[0], self.pivot_m[1], 0.0])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = p + np.array([0.0, 0.0, self.height_m]) - R @ p
        return T


# ------------------------------------------------------------------------------------------
# rendering
# ------------------------------------------------------------------------------------------

_LIGHT_B = np.array([-0.25, 0.35, 1.0]) / np.linalg.norm([-0.25, 0.35, 1.0])


def _rays_c(cam: Camera) -> F64:
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64),
                       np.arange(cam.height, dtype=np.float64))
    return np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1)


def _table(cam: Camera, table: Table, rng: np.random.Generator) -> tuple[F64, F64]:
    """Per-pixel depth (inf = no hit) and colour of the (possibly raised and tilted) table."""
    T = cam.T()
    d_b = _rays_c(cam) @ T[:3, :3].T  # ray directions in the base frame, camera z = 1
    o = T[:3, 3]
    Tt = table.T_table2b()
    n, p0 = Tt[:3, 2], Tt[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (n @ (p0 - o)) / (d_b @ n)
    hit_b = o + t[..., None] * d_b
    p = (hit_b - p0) @ Tt[:3, :3]  # in the table's frame
    hit = (t > 0) & (p[..., 0] >= table.x_m[0]) & (p[..., 0] <= table.x_m[1]) & (
        p[..., 1] >= table.y_m[0]) & (p[..., 1] <= table.y_m[1])
    depth = np.where(hit, t, np.inf)
    # Wood: grain stripes along x with a slow wobble, and plank seams every 0.18 m in y.
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (p[..., 1] * 38 + 0.6 * np.sin(p[..., 0] * 7.0)))
    seam = (np.abs(((p[..., 1] + 0.3) % 0.18) - 0.09) > 0.087).astype(float)
    shade = 0.85 + 0.2 * grain - 0.35 * seam
    rgb = np.clip(np.asarray(table.rgb)[None, None, :] * shade[..., None], 0, 1)
    rgb = np.where(hit[..., None], rgb, 0.0)
    return depth, rgb


def _neighbours(a: F64, fill: float) -> F64:
    """(8, H, W) the 8 neighbours of every pixel (``fill`` outside the image)."""
    p = np.pad(a, 1, constant_values=fill)
    H, W = a.shape
    return np.stack([p[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W]
                     for dy in (-1, 0, 1) for dx in (-1, 0, 1) if (dy, dx) != (0, 0)])


def _splat(scans: list[tuple[Scan, F64]], cam: Camera, rng: np.random.Generator,
           samples_per_pixel: float) -> tuple[F64, F64, NDArray[np.int64]]:
    """Z-buffer of the scans' surface samples: depth (inf = none), colour, index of the scan."""
    H, W = cam.height, cam.width
    T_b2c = np.linalg.inv(cam.T())
    light_c = T_b2c[:3, :3] @ _LIGHT_B
    lins, zs, cs, ids = [], [], [], []
    for k, (scan, T_o2b) in enumerate(scans):
        T_o2c = T_b2c @ T_o2b
        z_centre = float((T_o2c @ np.array([0, 0, 0.05, 1.0]))[2])
        pix_m = max(z_centre, 0.05) / cam.fx
        n = int(min(2_000_000, max(50_000, samples_per_pixel * _surface_area(scan) / pix_m**2)))
        P_o, C, N_o = _sample_surface(scan, n, rng)
        P = P_o @ T_o2c[:3, :3].T + T_o2c[:3, 3]
        N_c = N_o @ T_o2c[:3, :3].T
        N_c *= np.where(np.einsum("nd,nd->n", N_c, P) > 0, -1.0, 1.0)[:, None]  # face the camera
        C = C * (0.45 + 0.55 * np.clip(N_c @ light_c, 0, None))[:, None]
        front = P[:, 2] > 1e-3
        P, C = P[front], C[front]
        u = np.round(P[:, 0] / P[:, 2] * cam.fx + cam.cx).astype(np.int64)
        v = np.round(P[:, 1] / P[:, 2] * cam.fy + cam.cy).astype(np.int64)
        inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
        lins.append(v[inside] * W + u[inside])
        zs.append(P[inside, 2])
        cs.append(C[inside])
        ids.append(np.full(int(inside.sum()), k, np.int64))
    z_flat = np.full(H * W, np.inf)
    c_flat = np.zeros((H * W, 3))
    i_flat = np.full(H * W, -1, np.int64)
    if lins:
        lin = np.concatenate(lins).astype(np.int64)
        idx = np.concatenate(ids).astype(np.int64)
        z, C = np.concatenate(zs).astype(np.float64), np.concatenate(cs).astype(np.float64)
        order = np.lexsort((z, lin))  # by pixel, then nearest first
        lin, z, C, idx = lin[order], z[order], C[order], idx[order]
        first = np.ones(len(lin), bool)
        first[1:] = lin[1:] != lin[:-1]
        z_flat[lin[first]] = z[first]
        c_flat[lin[first]] = C[first]
        i_flat[lin[first]] = idx[first]
    zobj, cobj, iobj = z_flat.reshape(H, W), c_flat.reshape(H, W, 3), i_flat.reshape(H, W)
    # Splatting leaves see-through holes (a far back-face sample, or nothing) where the near
    # surface got no sample; a pixel whose 8 neighbours are mostly (>= 6) nearer by > 1 cm is
    # such a hole: take the neighbours' mean (and their most common scan).
    nb = _neighbours(zobj, np.inf)
    nearer = nb < (zobj[None] - 0.01)
    hole = nearer.sum(0) >= 6
    if hole.any():
        cnb = np.stack([_neighbours(cobj[..., k], 0.0) for k in range(3)], -1)
        w = (nearer & np.isfinite(nb)).astype(float)
        zf = (np.where(np.isfinite(nb), nb, 0) * w).sum(0) / np.maximum(w.sum(0), 1)
        cf = (cnb * w[..., None]).sum(0) / np.maximum(w.sum(0), 1)[..., None]
        inb = _neighbours(iobj.astype(float), -1.0)
        i_nearest = np.take_along_axis(inb, np.argmin(np.where(nearer, nb, np.inf), 0)[None],
                                       0)[0].astype(np.int64)
        zobj = np.where(hole, zf, zobj)
        cobj = np.where(hole[..., None], cf, cobj)
        iobj = np.where(hole, i_nearest, iobj)
    return zobj, cobj, iobj


def render(
    scan: Scan | None,
    T_o2b: F64 | None,
    cam: Camera,
    rng: np.random.Generator,
    *,
    noise: Noise | StructuredLight | None = None,
    table: Table | None = None,
    samples_per_pixel: float = 3.0,
    clutter: list[tuple[Scan, F64]] | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.uint8], NDArray[np.bool_]]:
    """Render one frame by surface splatting into a z-buffer.

    Args:
        scan: the object mesh (object frame); None for a scene without it.
        T_o2b: (4, 4) object pose in the base frame (None with ``scan`` None).
        cam: the camera (intrinsics and T_c2b).
        rng: random generator for the surface samples and the noise.
        noise: the sensor noise (:class:`Noise`, :class:`StructuredLight`; None = exact).
        table: the table plane (None = the default Table()).
        clutter: other scans with their poses in the base frame.

    Returns:
        depth_m (H, W) float32 (camera z, NaN = no return), rgb (H, W, 3) uint8, object_mask.
    """
    table = table or Table()
    scans = ([(scan, T_o2b)] if scan is not None and T_o2b is not None else []) + list(
        clutter or [])
    zobj, cobj, iobj = _splat(scans, cam, rng, samples_per_pixel)
    ztab, ctab = _table(cam, table, rng)
    is_obj = zobj <= ztab
    depth = np.where(is_obj, zobj, ztab)
    rgb = np.where(is_obj[..., None], cobj, ctab)
    if isinstance(noise, StructuredLight):
        depth, rgb = _apply_structured_light(depth, rgb, cam, noise, rng)
    elif noise is not None:
        depth, rgb = _apply_noise(depth, rgb, noise, rng)
    depth = np.where((depth >= cam.min_range_m) & (depth <= cam.max_range_m), depth, np.nan)
    rgb8 = np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)
    target = is_obj & (iobj == 0) & (scan is not None)
    return depth.astype(np.float32), rgb8, target & np.isfinite(depth)


def _colour(rgb: F64, gain: float, offset: float, sigma: float, rng: np.random.Generator) -> F64:
    g = 1.0 + rng.uniform(-gain, gain, 3)
    off = rng.uniform(-offset, offset)
    return np.clip(rgb * g + off + rng.normal(0.0, sigma, rgb.shape), 0.0, 1.0)


def _apply_noise(depth: F64, rgb: F64, nz: Noise, rng: np.random.Generator) -> tuple[F64, F64]:
    d = depth.copy()
    fin = np.isfinite(d)
    d[fin] += rng.normal(0.0, 1.0, fin.sum()) * (nz.sigma0_m + nz.sigma_z2 * d[fin] ** 2)
    if nz.step_m > 0:
        d[fin] = np.round(d[fin] / nz.step_m) * nz.step_m
    big = np.where(fin, d, 10.0)
    rng_3x3 = ndimage.maximum_filter(big, 3) - ndimage.minimum_filter(big, 3)
    edge = (rng_3x3 > nz.edge_jump_m) & (rng.random(d.shape) < nz.edge_drop)
    drop = rng.random(d.shape) < nz.dropout
    d[edge | drop] = np.inf
    return d, _colour(rgb, nz.gain, nz.offset, nz.colour_sigma, rng)


def _apply_structured_light(depth: F64, rgb: F64, cam: Camera, sl: StructuredLight,
                            rng: np.random.Generator) -> tuple[F64, F64]:
    H, W = depth.shape
    fin = np.isfinite(depth)
    # The projector's shadow: every valid pixel's point seen from the projector (at +x, axes
    # parallel), a z-buffer in the projector's image; a point farther than that buffer is dark.
    v, u = np.nonzero(fin)
    z = depth[fin]
    x = (u - cam.cx) / cam.fx * z
    up = np.round((x - sl.baseline_m) / z * cam.fx + cam.cx).astype(np.int64)
    ok = (up >= 0) & (up < W)
    zbuf = np.full((H, W), np.inf)
    np.minimum.at(zbuf, (v[ok], up[ok]), z[ok])
    seen = np.zeros(len(z), bool)
    seen[ok] = z[ok] <= zbuf[v[ok], up[ok]] + sl.shadow_tol_m
    shadow = np.zeros((H, W), bool)
    shadow[v[~seen], u[~seen]] = True
    # Disparity: noise averaged over the correlation window, then 1/8 px steps.
    fb = sl.focal_px * sl.baseline_m
    white = rng.normal(0.0, 1.0, (H, W))
    field_ = ndimage.uniform_filter(white, sl.window_px, mode="reflect") * sl.window_px
    with np.errstate(divide="ignore", invalid="ignore"):
        disp = fb / depth + sl.sigma_px * field_
        disp = np.round(disp / sl.step_px) * sl.step_px
        d = np.where(fin & (disp > 0), fb / disp, np.inf)
    big = np.where(fin, depth, 10.0)
    rng_5x5 = ndimage.maximum_filter(big, 5) - ndimage.minimum_filter(big, 5)
    edge = (rng_5x5 > sl.edge_jump_m) & (rng.random(d.shape) < sl.edge_drop)
    lum = rgb @ np.array([0.299, 0.587, 0.114])
    dark = rng.random(d.shape) < 0.8 * np.clip(1.0 - lum / sl.dark_lum, 0.0, 1.0)
    d[shadow | edge | dark] = np.inf
    if sl.depth_step_m > 0:
        d = np.round(d / sl.depth_step_m) * sl.depth_step_m
    return d, _colour(rgb, sl.gain, sl.offset, sl.colour_sigma, rng)


def cloud_from_depth(depth_m: NDArray[np.float32], rgb: NDArray[np.uint8], cam: Camera
                     ) -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
    """Back-project the valid pixels: xyz (N, 3) float32 camera frame, rgb (N, 3) uint8."""
    r = _rays_c(cam)
    ok = np.isfinite(depth_m)
    xyz = (r[ok] * depth_m[ok][:, None]).astype(np.float32)
    return xyz, rgb[ok]


def write_cloud_ply(path: str | Path, xyz: NDArray[np.float32], rgb: NDArray[np.uint8]) -> None:
    """A binary little-endian PLY with x y z (float) and red green blue (uchar), via plyfile."""
    vert = np.empty(len(xyz), dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"),
                                     ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    vert["x"], vert["y"], vert["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    vert["red"], vert["green"], vert["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    PlyData([PlyElement.describe(vert, "vertex")]).write(str(path))


# ------------------------------------------------------------------------------------------
# poses and datasets
# ------------------------------------------------------------------------------------------


def T_o2b_of(x_m: float, y_m: float, yaw_deg: float) -> F64:
    """An upright pose: rotation yaw about base z, origin at (x, y, 0)."""
    a = math.radians(yaw_deg)
    T = np.eye(4)
    T[:2, :2] = [[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]]
    T[0, 3], T[1, 3] = x_m, y_m
    return T


def _in_view(scan: Scan, T_o2b: F64, cam: Camera, margin_px: int = 8) -> bool:
    lo, hi = scan.vertices.min(0), scan.vertices.max(0)
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    Pc = (np.linalg.inv(cam.T()) @ T_o2b @ corners.T).T[:, :3]
    if np.any(Pc[:, 2] < cam.min_range_m + 0.02) or np.any(Pc[:, 2] > cam.max_range_m - 0.03):
        return False
    u = Pc[:, 0] / Pc[:, 2] * cam.fx + cam.cx
    v = Pc[:, 1] / Pc[:, 2] * cam.fy + cam.cy
    return bool(np.all((u >= margin_px) & (u < cam.width - margin_px) & (v >= margin_px)
                       & (v < cam.height - margin_px)))


def sample_pose(scan: Scan, cam: Camera, rng: np.random.Generator,
                area_m: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.5),
                table: Table | None = None) -> tuple[float, float, float]:
    """(x_m, y_m, yaw_deg) on the table: uniform yaw, x, y uniform over ``area_m`` = (x0, x1,
    y0, y1) of the table's frame with the mesh's horizontal radius kept inside, rejecting poses
    the camera does not fully see."""
    r = scan.radius_m
    T_table = np.eye(4) if table is None else table.T_table2b()
    for _ in range(10_000):
        yaw = float(rng.uniform(0.0, 360.0))
        x = float(rng.uniform(area_m[0] + r, area_m[1] - r))
        y = float(rng.uniform(area_m[2] + r, area_m[3] - r))
        if _in_view(scan, T_table @ T_o2b_of(x, y, yaw), cam):
            return x, y, yaw
    raise RuntimeError("no pose of the object is fully in view of the camera over the area")


def load_clutter(folder: str | Path, *, exclude: str | Path | None = None) -> list[Scan]:
    """Every ``*.ply`` scan of a folder (sorted), recentred, without ``exclude`` (the object)."""
    skip = None if exclude is None else Path(exclude).resolve()
    paths = sorted(p for p in Path(folder).glob("*.ply") if p.resolve() != skip)
    if not paths:
        raise FileNotFoundError(f"{folder}: no .ply scans to use as clutter")
    return [load_scan(p) for p in paths]


def _place_clutter(scans: list[Scan], n: int, keep_out: list[tuple[float, float, float]],
                   area_m: tuple[float, float, float, float], T_table: F64,
                   rng: np.random.Generator) -> list[tuple[Scan, F64]]:
    """Up to ``n`` scans (no repeats while there are enough) standing on the table, clear of
    the circles in ``keep_out`` and of each other (1 cm apart)."""
    if n <= 0 or not scans:
        return []
    pick = rng.choice(len(scans), size=n, replace=n > len(scans))
    placed = list(keep_out)
    out = []
    for k in pick:
        sc = scans[int(k)]
        r = sc.radius_m
        if 2 * r > min(area_m[1] - area_m[0], area_m[3] - area_m[2]):
            continue
        for _ in range(50):
            x = float(rng.uniform(area_m[0] + r, area_m[1] - r))
            y = float(rng.uniform(area_m[2] + r, area_m[3] - r))
            if all(math.hypot(x - px, y - py) >= r + pr + 0.01 for px, py, pr in placed):
                placed.append((x, y, r))
                out.append((sc, T_table @ T_o2b_of(x, y, float(rng.uniform(0, 360)))))
                break
    return out


def paper_split(n: int, seed: int = 0) -> list[str]:
    """60/20/20 train/val/test, written into the split column (this tool's own shuffle)."""
    n_val = n_test = math.floor(0.2 * n + 0.5)
    perm = np.random.default_rng(seed + 12345).permutation(n)
    out = ["train"] * n
    for k in perm[:n_val]:
        out[int(k)] = "val"
    for k in perm[n_val : n_val + n_test]:
        out[int(k)] = "test"
    return out


def write_dataset(
    root: str | Path,
    scan: Scan,
    cam: Camera,
    n: int,
    *,
    seed: int = 0,
    split: str = "paper",
    noise: Noise | StructuredLight | None = None,
    area_m: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.5),
    keep_every: int = 1,
    progress: bool = False,
    table: Table | None = None,
    clutter: list[Scan] | None = None,
    n_clutter: int = 0,
    negatives: float = 0.0,
    workspace: dict[str, list[float]] | None = None,
    min_object_px: int = 50,
) -> Path:
    """Write ``n`` rendered samples as a posevox-dataset/1 folder of PLY clouds (camera frame).

    Args:
        root: the folder (created; must not hold a labels.csv).
        scan, cam: object and camera.
        split: "paper" (a 60/20/20 split column), "train", "val", "test" (every row), or "none".
        noise: sensor noise (:class:`Noise` or :class:`StructuredLight`); default Noise().
        area_m: where the object's origin may go (table frame x0, x1, y0, y1).
        keep_every: keep every k-th valid point (a sparser cloud).
        table: the real table (height and tilt against the calibrated z = 0 plane); the labels
            are the object's true pose on it; dataset.json keeps ``cam``'s T_c2b.
        clutter, n_clutter: scans to stand around the object, ``n_clutter`` per sample.
        negatives: the share of samples without the object (``present`` 0, no label).
        workspace: dataset.json's workspace (default the paper's, its floor 5 cm up).
        min_object_px: a placement whose object shows fewer pixels (hidden by clutter) is drawn
            again.
    """
    root = Path(root)
    if (root / "labels.csv").exists():
        raise FileExistsError(f"{root}: holds a dataset already")
    (root / "clouds").mkdir(parents=True, exist_ok=True)
    noise = Noise() if noise is None else noise
    table = table or Table()
    T_table = table.T_table2b()
    info = {
        "format": "posevox-dataset/1",
        "object": scan.name,
        "T_c2b": cam.T().tolist(),
        "intrinsics": cam.intrinsics_json(),
        "workspace": workspace or {"min_m": [0.0, 0.0, 0.05], "max_m": [1.0, 0.5, 0.45]},
        "sensor": {"model": cam.model, "min_range_m": cam.min_range_m,
                   "max_range_m": cam.max_range_m, "noise": noise.to_json()},
        "generator": {"tool": "bench/other_renderer.py (surface splatting z-buffer)",
                      "seed": seed, "n": n, "area_m": list(area_m), "keep_every": keep_every,
                      "table": {"height_m": table.height_m, "tilt_deg": table.tilt_deg,
                                "tilt_axis_deg": table.tilt_axis_deg,
                                "pivot_m": list(table.pivot_m)},
                      "clutter": [c.name for c in clutter or []], "n_clutter": n_clutter,
                      "negatives": negatives},
    }
    splits = paper_split(n, seed) if split == "paper" else [split] * n
    k_neg = math.floor(negatives * n + 0.5)
    neg = {int(i) for i in np.random.default_rng(seed + 54321).permutation(n)[:k_neg]}
    cols = ["cloud", "x_m", "y_m", "yaw_deg"] + (["split"] if split != "none" else []) + (
        ["present"] if neg else [])
    with open(root / "labels.csv", "w", newline="") as f:
        rows = csv.writer(f)
        rows.writerow(cols)
        for i in range(n):
            rng = np.random.default_rng([seed, 7, i])
            if i in neg:
                things = _place_clutter(clutter or [], n_clutter, [], area_m, T_table, rng)
                depth, rgb, _ = render(None, None, cam, rng, noise=noise, table=table,
                                       clutter=things)
                label = ["", "", ""]
            else:
                for _ in range(100):
                    x, y, yaw = sample_pose(scan, cam, rng, area_m, table)
                    T = T_table @ T_o2b_of(x, y, yaw)
                    things = _place_clutter(clutter or [], n_clutter, [(x, y, scan.radius_m)],
                                            area_m, T_table, rng)
                    depth, rgb, mask = render(scan, T, cam, rng, noise=noise, table=table,
                                              clutter=things)
                    if mask.sum() >= min_object_px:
                        break
                else:
                    raise RuntimeError(f"{root}: sample {i}: the object stays hidden")
                yaw_b = math.degrees(math.atan2(T[1, 0], T[0, 0])) % 360.0
                label = [f"{T[0, 3]:.6f}", f"{T[1, 3]:.6f}", f"{yaw_b:.4f}"]
            xyz, col = cloud_from_depth(depth, rgb, cam)
            if keep_every > 1:
                xyz, col = xyz[::keep_every], col[::keep_every]
            name = f"clouds/{i:06d}.ply"
            write_cloud_ply(root / name, xyz, col)
            rows.writerow([name, *label] + ([splits[i]] if split != "none" else [])
                          + (["0" if i in neg else "1"] if neg else []))
            f.flush()
            if progress and (i + 1) % 50 == 0:
                print(f"  {root.name}: {i + 1}/{n}", flush=True)
    (root / "dataset.json").write_text(json.dumps(info, indent=2))
    return root


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mesh", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--camera", choices=("d435", "kinect", "xtion"), default="d435")
    ap.add_argument("--noise", choices=("stereo", "structured_light", "none"), default=None,
                    help="default: structured_light for xtion, stereo otherwise")
    ap.add_argument("--table-height-m", type=float, default=0.0,
                    help="the real table's height above the calibrated z = 0 plane")
    ap.add_argument("--table-tilt-deg", type=float, default=0.0,
                    help="its tilt against that plane (degrees)")
    ap.add_argument("--table-tilt-axis-deg", type=float, default=0.0,
                    help="the horizontal axis it is tilted about, from base +x (degrees)")
    ap.add_argument("--clutter", default=None, metavar="DIR",
                    help="a folder of .ply scans to stand around the object")
    ap.add_argument("--n-clutter", type=int, default=3)
    ap.add_argument("--negatives", type=float, default=0.0,
                    help="share of scenes without the object")
    args = ap.parse_args()
    scan = load_scan(args.mesh)
    if args.camera == "d435":
        # From the short side of the bench (x < 0), 0.75 m up, looking at the bench centre.
        cam = D435(look_at_T_c2b([-0.35, 0.25, 0.75], [0.5, 0.25, 0.0]))
    elif args.camera == "xtion":
        cam = XTION(look_at_T_c2b([0.5, -0.457, 0.707], [0.5, 0.25, 0.0]))
    else:
        cam = Camera(512, 424, 365.456, 365.456, 254.878, 205.395,
                     tuple(tuple(float(v) for v in r) for r in look_at_T_c2b(
                         [0.5, -0.457, 0.707], [0.5, 0.25, 0.0])), 0.5, 4.5, "Kinect-like")
    kind = args.noise or ("structured_light" if args.camera == "xtion" else "stereo")
    noise: Noise | StructuredLight = (StructuredLight() if kind == "structured_light"
                                      else Noise.off() if kind == "none" else Noise())
    table = Table(height_m=args.table_height_m, tilt_deg=args.table_tilt_deg,
                  tilt_axis_deg=args.table_tilt_axis_deg)
    clutter = load_clutter(args.clutter, exclude=args.mesh) if args.clutter else None
    write_dataset(args.out, scan, cam, args.n, seed=args.seed, noise=noise, table=table,
                  clutter=clutter, n_clutter=args.n_clutter if clutter else 0,
                  negatives=args.negatives, progress=True)
    print(args.out)


if __name__ == "__main__":
    main()
