"""The upright ICP refinement: recovers a pose started 1 cm and 8 degrees off, refuses a start
30 degrees off on a symmetric shape, leaves an unconstrained yaw alone, is not pulled towards
the camera by the two faces of a thin wall, and its nearest-point table agrees with a
KD-tree."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from posevox.errors import ConfigError
from posevox.frames import angle_diff_deg
from posevox.geometry import fuse_views
from posevox.runtime.refine import NearestGrid, RefineConfig, Refiner

CAMERA_B = np.array([0.5, -0.55, 0.75])


def _handled_box() -> trimesh.Trimesh:
    body = trimesh.creation.box((0.08, 0.05, 0.18))
    body.apply_translation((0.0, 0.0, 0.09))
    handle = trimesh.creation.box((0.04, 0.015, 0.08))
    handle.apply_translation((0.06, 0.0, 0.12))
    mesh = trimesh.util.concatenate([body, handle])
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


def _slab() -> trimesh.Trimesh:
    """A 12 x 5 x 16 cm box: the same after a half turn, like a mustard bottle's body."""
    m = trimesh.creation.box((0.12, 0.05, 0.16))
    m.apply_translation((0.0, 0.0, 0.08))
    return m


def _cylinder() -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=0.04, height=0.15, sections=64)
    m.apply_translation((0.0, 0.0, 0.075))
    return m


def _view(mesh: trimesh.Trimesh, pose: tuple[float, float, float], seed: int,
          noise_m: float = 0.001) -> np.ndarray:
    """(N, 3) base-frame points of the faces turned towards the camera, with depth-like noise."""
    rng = np.random.default_rng(seed)
    p, f = trimesh.sample.sample_surface(mesh, 12000, seed=seed)
    a = math.radians(pose[2])
    R = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    pb = p @ R.T + [pose[0], pose[1], 0.0]
    nb = mesh.face_normals[f] @ R.T
    pb = pb[np.einsum("ij,ij->i", nb, CAMERA_B - pb) > 0.05]
    return pb + rng.normal(0.0, noise_m, pb.shape)


def _cup() -> trimesh.Trimesh:
    """An open cup: a 3 mm wall of radius 4 cm, 8 cm tall, on a base."""
    wall = trimesh.creation.annulus(r_min=0.037, r_max=0.040, height=0.08, sections=64)
    wall.apply_translation((0.0, 0.0, 0.04))
    base = trimesh.creation.cylinder(radius=0.040, height=0.004, sections=64)
    base.apply_translation((0.0, 0.0, 0.002))
    mesh = trimesh.util.concatenate([wall, base])
    assert isinstance(mesh, trimesh.Trimesh)
    return mesh


def _refiner(mesh: trimesh.Trimesh, n_views: int = 36, camera: bool = True) -> Refiner:
    rng = np.random.default_rng(7)
    poses = [(float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.15, 0.35)), 10.0 * k)
             for k in range(n_views)]
    views = [_view(mesh, ps, 100 + k) for k, ps in enumerate(poses)]
    ref = fuse_views(views, [p[:2] for p in poses], [p[2] for p in poses], camera_b=CAMERA_B)
    return Refiner(ref, camera_b=CAMERA_B if camera else None)


@pytest.fixture(scope="module")
def handled() -> Refiner:
    return _refiner(_handled_box())


@pytest.mark.parametrize("yaw", [35.0, 125.0, 215.0, 300.0])
def test_recovers_a_pose_started_1cm_and_8deg_off(handled: Refiner, yaw: float) -> None:
    truth = (0.52, 0.27, yaw)
    P = _view(_handled_box(), truth, seed=int(yaw))
    start = (truth[0] + 0.01 * math.cos(1.0), truth[1] + 0.01 * math.sin(1.0), yaw + 8.0)
    r = handled.refine(P, *start)
    assert r.refined, r.note
    assert math.hypot(r.x_m - truth[0], r.y_m - truth[1]) < 0.0015, r
    assert abs(angle_diff_deg(r.yaw_deg, yaw)) < 2.0, r  # from 8 degrees off
    assert r.icp is not None and r.icp.cost_end_m < r.icp.cost_start_m
    assert "moved" in r.note and "fit" in r.note


def test_refuses_a_start_30deg_off_on_a_symmetric_shape() -> None:
    ref = _refiner(_slab())
    truth = (0.45, 0.25, 60.0)
    P = _view(_slab(), truth, seed=3)
    start = (truth[0], truth[1], truth[2] + 30.0)
    r = ref.refine(P, *start)
    assert not r.refined
    assert (r.x_m, r.y_m, r.yaw_deg) == start
    assert r.note.startswith("not refined:") and "turned" in r.note, r.note
    # the same shape from a start the networks could give: refined to the truth
    near = ref.refine(P, truth[0], truth[1], truth[2] + 4.0)
    assert near.refined and abs(angle_diff_deg(near.yaw_deg, truth[2])) < 1.0, near


def test_an_unconstrained_yaw_is_left_where_it_was() -> None:
    ref = _refiner(_cylinder(), n_views=12)
    truth = (0.5, 0.25, 0.0)
    P = _view(_cylinder(), truth, seed=5)
    r = ref.refine(P, truth[0] + 0.006, truth[1] - 0.004, 20.0)
    assert r.refined, r.note
    assert math.hypot(r.x_m - truth[0], r.y_m - truth[1]) < 0.0015
    assert abs(angle_diff_deg(r.yaw_deg, 20.0)) < 0.5  # no yaw cue: not moved
    assert "unconstrained" in r.note


def test_the_faces_of_a_thin_wall_do_not_pull_towards_the_camera() -> None:
    # the camera sees the near wall's outside and the far wall's inside, 3 mm from the other
    # face of each: matched to the face that looks at the camera, the cup is not pulled
    ref = _refiner(_cup(), n_views=24)
    rng = np.random.default_rng(1)
    for k in range(4):
        truth = (float(rng.uniform(0.35, 0.65)), float(rng.uniform(0.18, 0.32)), 0.0)
        P = _view(_cup(), truth, seed=40 + k)
        r = ref.refine(P, truth[0] + 0.004, truth[1] - 0.004, 0.0)
        assert r.refined, r.note
        assert math.hypot(r.x_m - truth[0], r.y_m - truth[1]) < 0.0006, (r, truth)


def test_too_few_points_are_not_refined(handled: Refiner) -> None:
    r = handled.refine(np.tile([0.5, 0.25, 0.1], (5, 1)), 0.5, 0.25, 0.0)
    assert not r.refined and "points near the estimate" in r.note and r.icp is None
    far = handled.refine(_view(_handled_box(), (0.2, 0.1, 0.0), 1), 0.7, 0.4, 0.0)
    assert not far.refined


def test_nearest_grid_agrees_with_a_kd_tree() -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-0.05, 0.05, (3000, 3))
    grid = NearestGrid(pts, cell_m=0.002, margin_m=0.02)
    q = rng.uniform(-0.06, 0.06, (2000, 3))
    d_grid, j_grid = grid.query(q, distance_upper_bound=0.01)
    d_tree, _ = cKDTree(pts).query(q)
    # never nearer than the true nearest point, within about a cell of it (2 mm cells: the
    # point nearest the query's cell is at most a cell diagonal farther), none beyond the bound
    hit = np.isfinite(d_grid)
    assert np.all(d_grid[hit] >= d_tree[hit] - 1e-12) and np.all(d_grid[hit] <= 0.01)
    assert np.all(d_grid[hit] - d_tree[hit] < 0.0035)
    assert hit[d_tree < 0.0065].all() and not hit[d_tree > 0.01].any()
    assert np.all(j_grid[~hit] == len(pts))
    assert not np.isfinite(grid.query(np.array([[1.0, 1.0, 1.0]]))[0][0])


def test_the_held_out_gate_refuses_a_worse_pose(handled: Refiner) -> None:
    """The gate judges on points the fit did not use: a pose 3 mm and 2 degrees off the truth
    is worse on them than the truth, and the truth better than it."""
    truth = (0.5, 0.25, 70.0)
    P = _view(_handled_box(), truth, seed=11)
    fit, held = handled._split(P)
    assert held is not None and len(fit) == len(held) == handled.cfg.max_points
    assert not set(map(tuple, fit)) & set(map(tuple, held))  # no point in both
    off = (truth[0] + 0.003, truth[1], truth[2] + 2.0)
    worse, h0, h1, z = handled._held_out(held, truth, off, CAMERA_B)
    assert not worse and h1 > h0 and z > 0
    better, h0, h1, z = handled._held_out(held, off, truth, CAMERA_B)
    assert better and h1 < h0 and z < 0
    r = handled.refine(P, *off)
    assert r.refined and r.holdout_end_m < r.holdout_start_m and "held out" in r.note, r.note
    # started at the truth, ICP follows the fit's noise; a strict held-out test keeps it
    strict = Refiner(handled.reference, RefineConfig(holdout_z=3.0), CAMERA_B)
    s = strict.refine(P, *truth)
    assert not s.refined and s.note.startswith("not refined: no better on held-out"), s.note
    assert (s.x_m, s.y_m, s.yaw_deg) == truth
    # without the held-out set, the fit's own points: the gate as before issue 18
    same = Refiner(handled.reference, RefineConfig(holdout=False), CAMERA_B).refine(P, *off)
    assert same.refined and math.isnan(same.holdout_start_m)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ConfigError, match="refine"):
        RefineConfig(end_corr_m=0.05, start_corr_m=0.01)
    with pytest.raises(ConfigError, match="refine"):
        RefineConfig(max_turn_deg=0.0)
    with pytest.raises(ConfigError, match="refine"):
        RefineConfig(holdout_z=-1.0)


@pytest.mark.parametrize("yaw", [30.0, 200.0])
def test_the_shape_contradicts_a_flip_and_not_the_truth(handled: Refiner, yaw: float) -> None:
    """The handled box answered turned 180 degrees about its body: the turned pose (the truth)
    fits the held-out points better; answered right, the turned pose fits worse."""
    truth = (0.5, 0.25, yaw)
    P = _view(_handled_box(), truth, seed=11)
    centre = handled.reference.centre_xy_o
    right = handled.check_turned(P, *truth, centre, CAMERA_B)
    assert not right.turned_fits_better and right.z > 0, right.note
    a = math.radians(yaw)
    c = (centre[0] * math.cos(a) - centre[1] * math.sin(a),
         centre[0] * math.sin(a) + centre[1] * math.cos(a))
    flipped = (truth[0] + 2 * c[0], truth[1] + 2 * c[1], (yaw + 180.0) % 360.0)
    wrong = handled.check_turned(P, *flipped, centre, CAMERA_B)
    assert wrong.turned_fits_better and wrong.z < -1.0, wrong.note
    assert abs(angle_diff_deg(wrong.turned_yaw_deg, yaw)) < 3.0
    assert "fits the held-out points" in wrong.note


def test_a_shape_the_same_both_ways_round_says_nothing() -> None:
    """A slab is the same after a half turn: neither pose fits clearly better, so the check
    leaves the answer (the network may tell the two apart by colour)."""
    ref = _refiner(_slab())
    truth = (0.45, 0.25, 60.0)
    P = _view(_slab(), truth, seed=5)
    c = ref.reference.centre_xy_o
    for yaw in (60.0, 240.0):
        assert not ref.check_turned(P, truth[0], truth[1], yaw, c, CAMERA_B).turned_fits_better
    few = ref.check_turned(P[:20], *truth, c, CAMERA_B)
    assert not few.turned_fits_better and few.note.startswith("not checked")


def test_the_facing_search_and_the_near_points_are_the_plain_ones() -> None:
    """The nearest facing point found from the nearest point first (the k nearest only where it
    faces away) is the first facing one of the k nearest; the points near an estimate found in
    one pass are those of the plain float64 test."""
    from posevox.runtime.refine import _near, _query_facing

    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.05, 0.05, (4000, 3))
    normals = rng.normal(size=(4000, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    tree = cKDTree(pts)
    q = rng.uniform(-0.06, 0.06, (3000, 3))
    cam = np.array([0.3, -0.2, 0.4])
    d, j = tree.query(q, k=8, distance_upper_bound=0.008)
    ok = np.isfinite(d) & (np.einsum("nkc,nkc->nk", normals[np.where(np.isfinite(d), j, 0)],
                                     cam - q[:, None, :]) > 0)
    first = ok.argmax(axis=1)
    found = ok[np.arange(len(q)), first]
    want_d = np.where(found, d[np.arange(len(q)), first], np.inf)
    want_j = np.where(found, j[np.arange(len(q)), first], len(pts))
    got_d, got_j = _query_facing(tree, q, 0.008, normals, cam)
    assert (~found & np.isfinite(d[:, 0])).any() and found.any()  # both branches taken
    assert np.array_equal(got_d, want_d) and np.array_equal(got_j, want_j)

    cloud = rng.uniform(0, 1, (20000, 6)).astype(np.float32)
    cloud[rng.random(20000) < 0.1, rng.integers(0, 3)] = np.nan
    for x, y, r in ((0.5, 0.5, 0.1), (0.05, 0.9, 0.3), (2.0, 2.0, 0.1)):
        P = cloud[:, :3].astype(np.float64)
        with np.errstate(invalid="ignore"):
            keep = (np.hypot(P[:, 0] - x, P[:, 1] - y) <= r) & np.isfinite(P).all(axis=1)
        assert np.array_equal(_near(cloud, x, y, r), P[keep])
