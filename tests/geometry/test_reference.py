"""The reference fused from labelled views: on the object's surface in its own frame, free of a
distractor that moves with the scene, normals outwards, written and read back exactly."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from posevox.errors import InputError, RunError
from posevox.geometry import fuse_views, read_reference, write_reference
from posevox.sensing.files import write_ply

CAMERA_B = np.array([0.5, -0.55, 0.75])


def _box() -> trimesh.Trimesh:
    m = trimesh.creation.box((0.10, 0.06, 0.14))
    m.apply_translation((0.01, 0.0, 0.07))  # the object frame's origin is off the box centre
    return m


def _views(n: int, distractor: bool) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    mesh = _box()
    clouds, xy, yaw = [], [], []
    for k in range(n):
        x, y, a = rng.uniform(0.3, 0.7), rng.uniform(0.15, 0.35), 360.0 * k / n
        p, f = trimesh.sample.sample_surface(mesh, 6000, seed=k)
        r = math.radians(a)
        R = np.array([[math.cos(r), -math.sin(r), 0], [math.sin(r), math.cos(r), 0], [0, 0, 1]])
        pb = p @ R.T + [x, y, 0.0]
        nb = mesh.face_normals[f] @ R.T
        pb = pb[np.einsum("ij,ij->i", nb, CAMERA_B - pb) > 0.05]
        pb = pb + rng.normal(0.0, 0.0005, pb.shape)
        if distractor:  # a small cube 8-12 cm away in a random direction, not tied to the object
            d, r = rng.uniform(0, 2 * math.pi), rng.uniform(0.08, 0.12)
            centre = np.array([x + r * math.cos(d), y + r * math.sin(d), 0.06])
            cube = rng.uniform(-0.015, 0.015, (300, 3)) + centre
            pb = np.vstack([pb, cube])
        rgb = np.full((len(pb), 3), 0.3)
        clouds.append(np.hstack([pb, rgb]))
        xy.append((x, y))
        yaw.append(a)
    return clouds, np.array(xy), np.array(yaw)


def test_fused_points_lie_on_the_surface_and_the_distractor_is_voted_out() -> None:
    clouds, xy, yaw = _views(40, distractor=True)
    ref = fuse_views(clouds, xy, yaw, camera_b=CAMERA_B, radius_m=0.13)
    assert int(ref.info["n_views"]) == 40 and len(ref) > 500
    q = ref.points_o - [0.01, 0.0, 0.07]
    d = np.abs(q) - [0.05, 0.03, 0.07]  # per axis, beyond (> 0) or inside (< 0) the faces
    dist = np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.abs(np.minimum(d.max(axis=1), 0.0))
    assert np.percentile(dist, 99) < 0.003
    # outward normals: along the normal of the nearest face
    k = np.argmax(d, axis=1)
    face_n = np.zeros_like(q)
    face_n[np.arange(len(q)), k] = np.sign(q[np.arange(len(q)), k])
    dots = np.einsum("ij,ij->i", ref.normals_o, face_n)
    assert np.median(dots) > 0.95 and (dots > 0.5).mean() > 0.9
    assert np.allclose(ref.rgb, 0.3, atol=1e-3)


def test_the_reference_round_trips_through_ply(tmp_path: Path) -> None:
    clouds, xy, yaw = _views(12, distractor=False)
    ref = fuse_views(clouds, xy, yaw, camera_b=CAMERA_B)
    write_reference(tmp_path / "ref.ply", ref)
    back = read_reference(tmp_path / "ref.ply")
    assert np.array_equal(back.points_o, ref.points_o)
    assert np.allclose(back.normals_o, ref.normals_o, atol=1e-6)
    assert np.allclose(back.rgb, ref.rgb, atol=1 / 255)
    assert back.info["n_views"] == "12" and back.info["voxel_m"] == "0.004"


def test_bad_input_is_refused(tmp_path: Path) -> None:
    clouds, xy, yaw = _views(3, distractor=False)
    with pytest.raises(InputError, match="one label per view"):
        fuse_views(clouds, xy[:2], yaw)
    with pytest.raises(InputError, match="no point within"):
        fuse_views(clouds, xy + 1.0, yaw, radius_m=0.1)
    with pytest.raises(RunError, match="no reference cloud"):
        read_reference(tmp_path / "missing.ply")
    write_ply(tmp_path / "plain.ply", clouds[0])
    with pytest.raises(RunError, match=r"plain\.ply: a reference needs"):
        read_reference(tmp_path / "plain.ply")
