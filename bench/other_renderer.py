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
simple stereo-camera noise (axial sigma growing with z^2, 1 mm quantisation, invalid pixels at
depth edges, random dropout, a depth cut-off, a per-frame colour gain and per-pixel colour
noise). The labels are exact: (x_m, y_m) of the mesh origin and yaw_deg about base z.

    .venv/bin/python bench/other_renderer.py --mesh ../shared/assets/ycb/006_mustard_bottle.ply \
        --out /tmp/other_mustard --n 20 [--camera d435|kinect] [--seed 0]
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
    "Camera",
    "Noise",
    "Scan",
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
class Table:
    """The table top: the plane z = 0 of the base frame over [x0, x1] x [y0, y1] (metres)."""

    x_m: tuple[float, float] = (-0.3, 1.3)
    y_m: tuple[float, float] = (-0.3, 0.8)
    rgb: tuple[float, float, float] = field(default=(0.45, 0.31, 0.20))


# ------------------------------------------------------------------------------------------
# rendering
# ------------------------------------------------------------------------------------------

_LIGHT_B = np.array([-0.25, 0.35, 1.0]) / np.linalg.norm([-0.25, 0.35, 1.0])


def _rays_c(cam: Camera) -> F64:
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64),
                       np.arange(cam.height, dtype=np.float64))
    return np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1)


def _table(cam: Camera, table: Table, rng: np.random.Generator) -> tuple[F64, F64]:
    """Per-pixel depth (inf = no hit) and colour of the table plane."""
    T = cam.T()
    d_b = _rays_c(cam) @ T[:3, :3].T  # ray directions in the base frame, camera z = 1
    o = T[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d_b[..., 2]
    p = o + t[..., None] * d_b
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


def render(
    scan: Scan,
    T_o2b: F64,
    cam: Camera,
    rng: np.random.Generator,
    *,
    noise: Noise | None = None,
    table: Table | None = None,
    samples_per_pixel: float = 3.0,
) -> tuple[NDArray[np.float32], NDArray[np.uint8], NDArray[np.bool_]]:
    """Render one frame by surface splatting into a z-buffer.

    Args:
        scan: the object mesh (object frame).
        T_o2b: (4, 4) object pose in the base frame.
        cam: the camera (intrinsics and T_c2b).
        rng: random generator for the surface samples and the noise.
        noise: the sensor noise (None = exact).
        table: the table plane (None = the default Table()).

    Returns:
        depth_m (H, W) float32 (camera z, NaN = no return), rgb (H, W, 3) uint8, object_mask.
    """
    table = table or Table()
    H, W = cam.height, cam.width
    T_b2c = np.linalg.inv(cam.T())
    T_o2c = T_b2c @ T_o2b
    z_centre = float((T_o2c @ np.array([0, 0, 0.05, 1.0]))[2])
    pix_m = max(z_centre, 0.05) / cam.fx
    n = int(min(2_000_000, max(50_000, samples_per_pixel * _surface_area(scan) / pix_m**2)))
    P_o, C, N_o = _sample_surface(scan, n, rng)
    P = P_o @ T_o2c[:3, :3].T + T_o2c[:3, 3]
    N_c = N_o @ T_o2c[:3, :3].T
    N_c *= np.where(np.einsum("nd,nd->n", N_c, P) > 0, -1.0, 1.0)[:, None]  # face the camera
    light_c = T_b2c[:3, :3] @ _LIGHT_B
    C = C * (0.45 + 0.55 * np.clip(N_c @ light_c, 0, None))[:, None]
    front = P[:, 2] > 1e-3
    P, C = P[front], C[front]
    u = np.round(P[:, 0] / P[:, 2] * cam.fx + cam.cx).astype(np.int64)
    v = np.round(P[:, 1] / P[:, 2] * cam.fy + cam.cy).astype(np.int64)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    lin, z, C = v[inside] * W + u[inside], P[inside, 2], C[inside]
    order = np.lexsort((z, lin))  # by pixel, then nearest first
    lin, z, C = lin[order], z[order], C[order]
    first = np.ones(len(lin), bool)
    first[1:] = lin[1:] != lin[:-1]
    z_flat = np.full(H * W, np.inf)
    c_flat = np.zeros((H * W, 3))
    z_flat[lin[first]] = z[first]
    c_flat[lin[first]] = C[first]
    zobj, cobj = z_flat.reshape(H, W), c_flat.reshape(H, W, 3)
    # Splatting leaves see-through holes (a far back-face sample, or nothing) where the near
    # surface got no sample; a pixel whose 8 neighbours are mostly (>= 6) nearer by > 1 cm is
    # such a hole: take the neighbours' mean.
    nb = _neighbours(zobj, np.inf)
    nearer = nb < (zobj[None] - 0.01)
    hole = nearer.sum(0) >= 6
    if hole.any():
        cnb = np.stack([_neighbours(cobj[..., k], 0.0) for k in range(3)], -1)
        w = (nearer & np.isfinite(nb)).astype(float)
        zf = (np.where(np.isfinite(nb), nb, 0) * w).sum(0) / np.maximum(w.sum(0), 1)
        cf = (cnb * w[..., None]).sum(0) / np.maximum(w.sum(0), 1)[..., None]
        zobj = np.where(hole, zf, zobj)
        cobj = np.where(hole[..., None], cf, cobj)
    ztab, ctab = _table(cam, table, rng)
    is_obj = zobj <= ztab
    depth = np.where(is_obj, zobj, ztab)
    rgb = np.where(is_obj[..., None], cobj, ctab)
    if noise is not None:
        depth, rgb = _apply_noise(depth, rgb, noise, rng)
    depth = np.where((depth >= cam.min_range_m) & (depth <= cam.max_range_m), depth, np.nan)
    rgb8 = np.clip(np.round(rgb * 255), 0, 255).astype(np.uint8)
    return depth.astype(np.float32), rgb8, is_obj & np.isfinite(depth)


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
    gain = 1.0 + rng.uniform(-nz.gain, nz.gain, 3)
    off = rng.uniform(-nz.offset, nz.offset)
    c = rgb * gain + off + rng.normal(0.0, nz.colour_sigma, rgb.shape)
    return d, np.clip(c, 0.0, 1.0)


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
                ) -> tuple[float, float, float]:
    """(x_m, y_m, yaw_deg): uniform yaw, x, y uniform over ``area_m`` = (x0, x1, y0, y1) with the
    mesh's horizontal radius kept inside, rejecting poses the camera does not fully see."""
    r = scan.radius_m
    for _ in range(10_000):
        yaw = float(rng.uniform(0.0, 360.0))
        x = float(rng.uniform(area_m[0] + r, area_m[1] - r))
        y = float(rng.uniform(area_m[2] + r, area_m[3] - r))
        if _in_view(scan, T_o2b_of(x, y, yaw), cam):
            return x, y, yaw
    raise RuntimeError("no pose of the object is fully in view of the camera over the area")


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
    noise: Noise | None = None,
    area_m: tuple[float, float, float, float] = (0.0, 1.0, 0.0, 0.5),
    keep_every: int = 1,
    progress: bool = False,
) -> Path:
    """Write ``n`` rendered samples as a posevox-dataset/1 folder of PLY clouds (camera frame).

    Args:
        root: the folder (created; must not hold a labels.csv).
        scan, cam: object and camera.
        split: "paper" (a 60/20/20 split column), "train", "val", "test" (every row), or "none".
        noise: sensor noise; default Noise().
        area_m: where the object's origin may go (base frame x0, x1, y0, y1).
        keep_every: keep every k-th valid point (a sparser cloud).
    """
    root = Path(root)
    if (root / "labels.csv").exists():
        raise FileExistsError(f"{root}: holds a dataset already")
    (root / "clouds").mkdir(parents=True, exist_ok=True)
    noise = Noise() if noise is None else noise
    info = {
        "format": "posevox-dataset/1",
        "object": scan.name,
        "T_c2b": cam.T().tolist(),
        "intrinsics": cam.intrinsics_json(),
        "workspace": {"min_m": [0.0, 0.0, 0.05], "max_m": [1.0, 0.5, 0.45]},
        "sensor": {"model": cam.model, "min_range_m": cam.min_range_m,
                   "max_range_m": cam.max_range_m, "noise": noise.to_json()},
        "generator": {"tool": "bench/other_renderer.py (surface splatting z-buffer)",
                      "seed": seed, "n": n, "area_m": list(area_m), "keep_every": keep_every},
    }
    splits = paper_split(n, seed) if split == "paper" else [split] * n
    with open(root / "labels.csv", "w", newline="") as f:
        rows = csv.writer(f)
        rows.writerow(["cloud", "x_m", "y_m", "yaw_deg"] + (["split"] if split != "none" else []))
        for i in range(n):
            rng = np.random.default_rng([seed, 7, i])
            x, y, yaw = sample_pose(scan, cam, rng, area_m)
            depth, rgb, _ = render(scan, T_o2b_of(x, y, yaw), cam, rng, noise=noise)
            xyz, col = cloud_from_depth(depth, rgb, cam)
            if keep_every > 1:
                xyz, col = xyz[::keep_every], col[::keep_every]
            name = f"clouds/{i:06d}.ply"
            write_cloud_ply(root / name, xyz, col)
            rows.writerow([name, f"{x:.6f}", f"{y:.6f}", f"{yaw:.4f}"]
                          + ([splits[i]] if split != "none" else []))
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
    ap.add_argument("--camera", choices=("d435", "kinect"), default="d435")
    args = ap.parse_args()
    scan = load_scan(args.mesh)
    if args.camera == "d435":
        # From the short side of the bench (x < 0), 0.75 m up, looking at the bench centre.
        cam = D435(look_at_T_c2b([-0.35, 0.25, 0.75], [0.5, 0.25, 0.0]))
    else:
        cam = Camera(512, 424, 365.456, 365.456, 254.878, 205.395,
                     tuple(tuple(float(v) for v in r) for r in look_at_T_c2b(
                         [0.5, -0.457, 0.707], [0.5, 0.25, 0.0])), 0.5, 4.5, "Kinect-like")
    write_dataset(args.out, scan, cam, args.n, seed=args.seed, progress=True)
    print(args.out)


if __name__ == "__main__":
    main()
