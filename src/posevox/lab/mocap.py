"""MoCap-style labels: markers on the object, their noisy positions, and the fitted rigid pose.

The paper labels each sample with an OptiTrack rigid body (markers of "0.2 mm error per marker")
whose pivot is the object frame. Here a few markers sit on the object's outward surface, each
measured position gets Gaussian noise, and the pose is the least-squares rigid fit (Kabsch /
Umeyama without scale) of the marker model to the measurements; the label is the x, y and yaw of
that fit. The same spheres are drawn into the depth image as voids, because retro-reflective
markers return no depth to the Kinect ("the markers cannot be detected by the Kinect sensor so it
appears to be a void in space").
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError, InputError
from posevox.frames import apply_T, fit_rigid
from posevox.lab.render import o3d_tensor

__all__ = ["MARKER_LAYOUTS", "marker_mesh", "mocap_pose", "place_markers"]

MARKER_LAYOUTS = ("spread", "back")


def place_markers(
    mesh: trimesh.Trimesh,
    n: int,
    radius_m: float,
    *,
    layout: str = "spread",
    seed: int = 0,
) -> NDArray[np.float64]:
    """Marker sphere centres on the object's outward surface, object frame.

    Candidates are surface points in the upper 65 % of the object whose normal faces outwards
    (away from the vertical axis, so not inside a cup) and whose normal ray leaves the object
    without hitting it again (visible to the MoCap cameras around the bench). ``n`` of them are
    picked by farthest-point sampling from the highest one, which spreads them for a
    well-conditioned fit. Layout ``"back"`` keeps only the side opposite the +x feature, as the
    paper did with the detergent bottle ("four markers on the opposite side of the handle").

    Args:
        mesh: the object, object frame, metres.
        n: number of markers (3 or more).
        radius_m: marker radius; a centre sits ``radius_m`` out along the surface normal.
        layout: "spread" or "back".
        seed: seeds the surface sampling.

    Returns:
        (n, 3) float64 marker centres in the object frame, metres.
    """
    if n < 3:
        raise ConfigError(f"mocap: need at least 3 markers for a rigid pose, got {n}")
    if layout not in MARKER_LAYOUTS:
        raise ConfigError(f"mocap: marker layout must be one of {MARKER_LAYOUTS}, got {layout!r}")
    pts, face = trimesh.sample.sample_surface(mesh, 6000, seed=seed)
    normals = np.asarray(mesh.face_normals)[face]
    z_lo, z_hi = mesh.bounds[0, 2], mesh.bounds[1, 2]
    radial = pts[:, :2] / np.maximum(np.linalg.norm(pts[:, :2], axis=1, keepdims=True), 1e-9)
    outward = np.einsum("nc,nc->n", normals[:, :2], radial)
    keep = (pts[:, 2] > z_lo + 0.35 * (z_hi - z_lo)) & (outward > 0.3)
    if layout == "back":
        keep &= pts[:, 0] < 0.0
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d_tensor(np.asarray(mesh.vertices, dtype=np.float32)),
        o3d_tensor(np.asarray(mesh.faces, dtype=np.uint32)),
    )
    rays = np.concatenate([pts + normals * 1e-4, normals], axis=1).astype(np.float32)
    escapes = np.isinf(scene.cast_rays(o3d_tensor(rays))["t_hit"].numpy())
    keep &= escapes
    cand_p, cand_n = pts[keep], normals[keep]
    if len(cand_p) < n:
        raise InputError(f"mocap: only {len(cand_p)} places for {n} markers on this object")
    chosen = [int(np.argmax(cand_p[:, 2]))]
    dist = np.linalg.norm(cand_p - cand_p[chosen[0]], axis=1)
    for _ in range(n - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(cand_p - cand_p[chosen[-1]], axis=1))
    return cand_p[chosen] + radius_m * cand_n[chosen]


def marker_mesh(centres_o: ArrayLike, radius_m: float) -> trimesh.Trimesh:
    """One mesh of spheres of ``radius_m`` at the (n, 3) centres (object frame, metres)."""
    spheres = []
    for c in np.asarray(centres_o, dtype=np.float64):
        s = trimesh.creation.icosphere(subdivisions=2, radius=radius_m)
        s.apply_translation(c)
        spheres.append(s)
    V = np.concatenate([s.vertices for s in spheres])
    F = np.concatenate([s.faces + i * len(s.vertices) for i, s in enumerate(spheres)])
    return trimesh.Trimesh(V, F, face_colors=[200, 200, 200, 255], process=False)


def mocap_pose(
    markers_o: ArrayLike,
    T_o2b: ArrayLike,
    noise_m: float,
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """The object pose a MoCap reports: markers measured with noise, then a rigid fit.

    Args:
        markers_o: (n, 3) marker centres in the object frame, metres.
        T_o2b: (4, 4) the true object pose.
        noise_m: standard deviation of each measured marker coordinate, metres.
        rng: draws the noise.

    Returns:
        The fitted ``T_o2b`` (4, 4); equals ``T_o2b`` when ``noise_m`` is 0.
    """
    M = np.asarray(markers_o, dtype=np.float64)
    measured = apply_T(T_o2b, M) + rng.normal(0.0, noise_m, size=M.shape)
    return fit_rigid(M, measured)
