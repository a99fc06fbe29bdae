"""Collision shapes of objects for the physics cell: approximate convex decomposition, cached.

A physics engine collides convex shapes; the convex hull of a mug closes its handle, so the
gripper could never reach into it. The mesh is decomposed into convex parts with CoACD
(X. Wei et al., "Approximate Convex Decomposition for 3D Meshes with Collision-Aware Concavity
and Tree Search", SIGGRAPH 2022; the ``coacd`` package of the ``grasp`` extra), which keeps
holes open, and the parts are cached per mesh: decomposing a 16k-triangle scan takes seconds to
minutes, loading the cached parts milliseconds.

The cache lives outside the repository: ``$POSEVOX_CACHE/collision`` where that variable is set,
else ``~/.cache/posevox/collision``; a file is named by a hash of the mesh's vertices and faces
and of the decomposition settings, so an edited mesh or other settings decompose afresh.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from numpy.typing import NDArray

from posevox._io import atomic_path
from posevox.errors import ConfigError, InputError
from posevox.extras import require

__all__ = ["DecompositionConfig", "cache_root", "collision_obj", "convex_parts", "read_parts"]


@dataclass(frozen=True)
class DecompositionConfig:
    """Settings of the convex decomposition (CoACD's own names).

    Attributes:
        threshold: CoACD's concavity threshold in [0.01, 1]: lower keeps more detail (more
            parts, slower). 0.05 keeps the handles of the built-in objects and the YCB scans.
        max_convex_hull: an upper bound on the parts (-1: no bound).
        resolution: CoACD's sampling resolution of the mesh surface.
        max_vertices_per_part: each part's hull is reduced to at most this many vertices
            (physics engines slow down with large hulls).
        mcts_iterations, mcts_max_depth: CoACD's tree search (fewer: faster, coarser cuts).
        max_faces: a mesh with more triangles is first reduced to this many (quadric
            decimation, Open3D): a 16k-triangle scan decomposes several times faster and its
            collision shape moves by about a millimetre.
        seed: CoACD's random seed, so a decomposition is reproducible.
    """

    threshold: float = 0.05
    max_convex_hull: int = -1
    resolution: int = 2000
    max_vertices_per_part: int = 64
    mcts_iterations: int = 100
    mcts_max_depth: int = 3
    max_faces: int = 3000
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.01 <= self.threshold <= 1.0:
            raise ConfigError(f"decomposition.threshold must be in [0.01, 1], got {self.threshold}")
        if self.max_convex_hull == 0 or self.max_convex_hull < -1:
            raise ConfigError("decomposition.max_convex_hull must be -1 (no bound) or >= 1")
        if self.resolution < 100 or self.max_vertices_per_part < 8:
            raise ConfigError("decomposition.resolution >= 100 and max_vertices_per_part >= 8")
        if self.max_faces < 100:
            raise ConfigError(f"decomposition.max_faces must be >= 100, got {self.max_faces}")
        if self.mcts_iterations < 1 or self.mcts_max_depth < 1:
            raise ConfigError("decomposition.mcts_iterations and mcts_max_depth must be >= 1")


def cache_root() -> Path:
    """The posevox cache folder: ``$POSEVOX_CACHE``, else ``~/.cache/posevox``."""
    env = os.environ.get("POSEVOX_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "posevox"


def _key(V: NDArray[np.float64], F: NDArray[np.int64], cfg: DecompositionConfig) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(V, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(F, dtype=np.int64).tobytes())
    h.update(repr(cfg).encode())
    h.update(b"coacd-2")  # 2: no part reaches below the mesh's lowest point
    return h.hexdigest()[:20]


def _reduce(points: NDArray[np.float64], n_max: int) -> NDArray[np.float64]:
    """The hull vertices of ``points``, farthest-point subsampled to at most ``n_max``."""
    hull = trimesh.convex.convex_hull(points)
    V = np.asarray(hull.vertices, dtype=np.float64)
    if len(V) <= n_max:
        return V
    keep = [int(np.argmax(np.linalg.norm(V - V.mean(axis=0), axis=1)))]
    d = np.linalg.norm(V - V[keep[0]], axis=1)
    while len(keep) < n_max:
        k = int(np.argmax(d))
        keep.append(k)
        d = np.minimum(d, np.linalg.norm(V - V[k], axis=1))
    return V[keep]


def _decimate(mesh: trimesh.Trimesh, n_faces: int) -> trimesh.Trimesh:
    """The mesh reduced to about ``n_faces`` triangles (Open3D's quadric decimation)."""
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices)),
                                  o3d.utility.Vector3iVector(np.asarray(mesh.faces)))
    m = m.simplify_quadric_decimation(target_number_of_triangles=n_faces)
    return trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=True)


def _write_obj(path: Path, parts: list[NDArray[np.float64]]) -> None:
    lines = ["# convex parts (posevox.lab.collision): one object per part, metres"]
    base = 1
    for k, P in enumerate(parts):
        hull = trimesh.convex.convex_hull(P)
        lines.append(f"o part_{k}")
        lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in hull.vertices]
        lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in hull.faces]
        base += len(hull.vertices)
    with atomic_path(path) as tmp:
        tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")


def read_parts(path: str | os.PathLike[str]) -> list[NDArray[np.float64]]:
    """The (V_i, 3) vertices of each object (``o`` group) of an OBJ file of convex parts."""
    parts: list[list[list[float]]] = []
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as err:
        raise InputError(f"{path}: unreadable ({err})") from err
    for line in text.splitlines():
        if line.startswith("o "):
            parts.append([])
        elif line.startswith("v ") and parts:
            parts[-1].append([float(v) for v in line.split()[1:4]])
    return [np.asarray(p, dtype=np.float64) for p in parts if len(p) >= 4]


def collision_obj(
    mesh: trimesh.Trimesh,
    cfg: DecompositionConfig | None = None,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    name: str = "mesh",
) -> Path:
    """The OBJ file of a mesh's convex parts (one ``o`` group each), from the cache or made now.

    PyBullet loads such a file as one compound collision shape of convex hulls.

    Args:
        mesh: the object in its own frame, metres (colours are ignored).
        cfg: the decomposition settings.
        cache_dir: where decompositions are cached (default ``cache_root() / "collision"``).
        name: names the mesh in error messages.

    Returns:
        The path of the cached OBJ file (object frame, metres).

    Raises:
        MissingExtraError: ``coacd`` is not installed (the ``grasp`` extra).
        InputError: the mesh has no triangles or the decomposition gives no part.
    """
    cfg = cfg or DecompositionConfig()
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    if len(F) == 0:
        raise InputError(f"{name}: the mesh has no triangles to decompose")
    folder = Path(cache_dir) if cache_dir is not None else cache_root() / "collision"
    path = folder / f"{_key(V, F, cfg)}.obj"
    if path.exists() and read_parts(path):
        return path
    # coacd must be imported after open3d (posevox.lab imports it first): the other order
    # breaks open3d's import (std::bad_cast, measured with coacd 1.0.14, open3d-cpu 0.20).
    coacd = require("coacd")
    coacd.set_log_level("error")
    # CoACD wants a clean manifold; merging duplicate vertices (per-face colours split them)
    # is enough for the built-in objects and the scans.
    clean = trimesh.Trimesh(V, F, process=True)
    if len(clean.faces) > cfg.max_faces:
        clean = _decimate(clean, cfg.max_faces)
    result = coacd.run_coacd(
        coacd.Mesh(np.asarray(clean.vertices), np.asarray(clean.faces)),
        threshold=cfg.threshold,
        max_convex_hull=cfg.max_convex_hull,
        resolution=cfg.resolution,
        mcts_iterations=cfg.mcts_iterations,
        mcts_max_depth=cfg.mcts_max_depth,
        seed=cfg.seed,
    )
    parts = [_reduce(np.asarray(v, dtype=np.float64), cfg.max_vertices_per_part)
             for v, _ in result if len(v) >= 4]
    # CoACD's hulls reach up to a millimetre or so below the mesh, unevenly: a bottle with a
    # flat base then stood on one hull's corner, leaning 0.57 deg and 2 mm up (the built-in
    # detergent), where the lab, and a real bench, stand it on its base. No part goes below
    # the mesh's lowest point.
    z_min = float(V[:, 2].min())
    for p in parts:
        p[:, 2] = np.maximum(p[:, 2], z_min)
    if not parts:
        raise InputError(f"{name}: the convex decomposition gave no part")
    _write_obj(path, parts)
    return path


def convex_parts(
    mesh: trimesh.Trimesh,
    cfg: DecompositionConfig | None = None,
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    name: str = "mesh",
) -> list[NDArray[np.float64]]:
    """The (V_i, 3) hull vertices of each convex part of a mesh (see :func:`collision_obj`)."""
    return read_parts(collision_obj(mesh, cfg, cache_dir=cache_dir, name=name))
