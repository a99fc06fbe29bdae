"""The ray-cast renderer: exact depth, moving bodies, per-face and per-vertex colour."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from posevox.errors import ConfigError
from posevox.frames import T_from_xyz_yaw, apply_T, invert
from posevox.lab import CameraConfig, LightConfig, camera_pose, render_meshes
from posevox.lab.camera import pixel_directions_c
from posevox.lab.objects import make_object
from posevox.lab.render import STATIC, Body, Renderer
from posevox.lab.scene import bench_mesh
from posevox.sensing.camera import points_from_depth

FLAT = LightConfig(ambient=1.0, diffuse=0.0)  # colour = albedo exactly


def test_default_camera_stands_before_the_bench_looking_down_45_degrees() -> None:
    T = camera_pose(CameraConfig())
    assert T[1, 3] < 0 and 0.6 < T[2, 3] < 0.8  # on the y < 0 side, about 0.7 m up
    z_axis = T[:3, 2]
    assert np.degrees(np.arcsin(-z_axis[2])) == pytest.approx(45.0)
    assert z_axis[1] > 0 and abs(z_axis[0]) < 1e-12  # looking towards +y
    assert T[0, 0] == pytest.approx(1.0)  # image x along base +x
    target = np.array([0.5, 0.25, 0.0])
    assert np.linalg.norm(target - T[:3, 3]) == pytest.approx(1.0)


def test_bench_depth_equals_the_exact_plane_intersection() -> None:
    cam = CameraConfig()
    frame = render_meshes([], cam)
    T = frame.T_c2b
    d_b = pixel_directions_c(cam.intrinsics).reshape(-1, 3) @ T[:3, :3].T
    t_plane = -T[2, 3] / d_b[:, 2]  # ray parameter where z_b = 0; depth because d_c.z = 1
    p_b = T[:3, 3] + t_plane[:, None] * d_b
    on_top = (p_b[:, 0] > 0.01) & (p_b[:, 0] < 0.99) & (p_b[:, 1] > 0.01) & (p_b[:, 1] < 0.49)
    depth = frame.depth_m.reshape(-1)
    assert on_top.sum() > 20000
    np.testing.assert_allclose(depth[on_top], t_plane[on_top], atol=2e-5)
    assert np.all(frame.body_index.reshape(-1)[on_top] == STATIC)
    # Back-projected and moved to the base frame, the bench top lies on z = 0.
    pts_b = apply_T(T, points_from_depth(frame.depth_m, cam.intrinsics)[:, :3][on_top])
    assert np.abs(pts_b[:, 2]).max() < 1e-4


def test_moving_rays_equals_moving_the_mesh() -> None:
    cam = CameraConfig()
    mesh = make_object("watering_pot")
    T_o2b = T_from_xyz_yaw(0.4, 0.3, 0.0, np.radians(65.0))
    r = Renderer(cam, FLAT, [Body(bench_mesh())])
    by_rays = r.render([(Body(mesh), T_o2b)])
    moved = mesh.copy()
    moved.apply_transform(T_o2b)
    by_mesh = r.render([(Body(moved), np.eye(4))])
    mask = by_rays.body_index == 0
    assert mask.sum() > 1000
    assert np.mean(mask == (by_mesh.body_index == 0)) > 0.9995
    both = mask & (by_mesh.body_index == 0)
    np.testing.assert_allclose(by_rays.depth_m[both], by_mesh.depth_m[both], atol=1e-4)


def _chessboard(n: int = 4, square_m: float = 0.05) -> trimesh.Trimesh:
    V: list[list[float]] = []
    F: list[list[int]] = []
    C: list[list[int]] = []
    for i in range(n):
        for j in range(n):
            x0, y0 = i * square_m, j * square_m
            k = len(V)
            V += [[x0, y0, 0], [x0 + square_m, y0, 0], [x0 + square_m, y0 + square_m, 0],
                  [x0, y0 + square_m, 0]]
            F += [[k, k + 1, k + 2], [k, k + 2, k + 3]]
            c = [20, 20, 20, 255] if (i + j) % 2 else [230, 230, 230, 255]
            C += [c, c]
    return trimesh.Trimesh(np.array(V, float), np.array(F), face_colors=np.array(C, np.uint8),
                           process=False)


def test_per_face_colour_gives_sharp_edges_and_supersampling_smooths_them() -> None:
    board = _chessboard()
    T = T_from_xyz_yaw(0.4, 0.15, 0.01, 0.3)
    sharp = render_meshes([(board, T)], light=FLAT, scenery=False)
    on = sharp.body_index == 0
    assert on.sum() > 2000
    colours = {tuple(c) for c in sharp.rgb[on]}
    assert colours == {(20, 20, 20), (230, 230, 230)}  # no blended pixel anywhere
    smooth = render_meshes([(board, T)], light=FLAT, scenery=False, supersample=3)
    assert len({tuple(c) for c in smooth.rgb[on]}) > 2  # edges are anti-aliased
    np.testing.assert_array_equal(smooth.body_index, sharp.body_index)  # centre ray's depth
    np.testing.assert_allclose(smooth.depth_m, sharp.depth_m, atol=1e-6, equal_nan=True)
    with pytest.raises(ConfigError, match="supersample"):
        render_meshes([(board, T)], supersample=2)


def test_vertex_colours_are_interpolated() -> None:
    # A large triangle facing the camera, red, green and blue at its corners.
    cam = CameraConfig()
    T_c2b = camera_pose(cam)
    corners_c = np.array([[-0.3, -0.3, 0.8], [0.3, -0.3, 0.8], [0.0, 0.3, 0.8]])
    tri = trimesh.Trimesh(apply_T(T_c2b, corners_c), [[0, 1, 2]], process=False,
                          vertex_colors=[[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255]])
    frame = render_meshes([(tri, np.eye(4))], cam, FLAT, scenery=False)
    centroid_c = corners_c.mean(axis=0)
    K = cam.intrinsics
    u = round(K.fx * centroid_c[0] / centroid_c[2] + K.cx)
    v = round(K.fy * centroid_c[1] / centroid_c[2] + K.cy)
    np.testing.assert_allclose(frame.rgb[v, u], [85, 85, 85], atol=3)
    assert frame.depth_m[v, u] == pytest.approx(0.8, abs=1e-5)
    # The camera sits at the origin of its own frame: nothing is hit behind the triangle.
    assert np.isnan(frame.depth_m[0, 0])
    assert np.allclose(invert(frame.T_c2b) @ T_c2b, np.eye(4))
