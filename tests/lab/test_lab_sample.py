"""Lab samples: points sit at their label, yaw turns with the object, markers are voids, seeds."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

from posevox.frames import angle_diff_deg, apply_T, invert
from posevox.lab import Lab, LabConfig, LabSample, NoiseConfig, object_names
from posevox.lab.scene import footprint_xy, sample_upright_pose
from posevox.sensing.camera import points_from_depth
from posevox.workspace import BENCH_SIZE_M

EXACT = NoiseConfig.off()


def _object_points_b(lab: Lab, s: LabSample) -> np.ndarray:
    pts_c = points_from_depth(s.depth_m, s.intrinsics)[:, :3]
    keep = s.object_mask.reshape(-1) & np.isfinite(pts_c[:, 0])
    return apply_T(s.T_c2b, pts_c[keep])


@pytest.fixture(scope="module")
def exact_labs() -> dict[str, Lab]:
    return {n: Lab(LabConfig(object=n, noise=EXACT, markers=False)) for n in object_names()}


@pytest.mark.parametrize("name", object_names())
def test_object_points_sit_at_the_label(name: str, exact_labs: dict[str, Lab]) -> None:
    lab = exact_labs[name]
    mesh = lab.object_mesh
    r_max = float(np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1]).max())
    height = float(mesh.vertices[:, 2].max())
    for i in range(3):
        s = lab.sample(np.random.default_rng([7, i]))
        P = _object_points_b(lab, s)
        assert len(P) > 300
        d_xy = np.hypot(P[:, 0] - s.x_m, P[:, 1] - s.y_m)
        assert d_xy.max() < r_max + 0.003  # every point within the object's reach of the label
        assert P[:, 2].min() > -0.002 and P[:, 2].max() < height + 0.002
        centroid = P[:, :2].mean(axis=0)
        assert np.hypot(*(centroid - [s.x_m, s.y_m])) < 0.05


def _feature_angle_deg(P: np.ndarray, x: float, y: float, body_radius_m: float) -> float:
    """The mean direction (degrees) of the points beyond the body: the handle / spout side."""
    d = P[:, :2] - [x, y]
    far = np.hypot(d[:, 0], d[:, 1]) > body_radius_m
    assert far.sum() > 20
    v = d[far] / np.linalg.norm(d[far], axis=1, keepdims=True)
    return float(np.degrees(np.arctan2(v[:, 1].mean(), v[:, 0].mean())))


@pytest.mark.parametrize(
    ("name", "body_radius_m"),
    [("detergent", 0.075), ("watering_pot", 0.11), ("mug", 0.05), ("ladle", 0.07)],
)
def test_turning_the_object_90_degrees_turns_its_points(
    name: str, body_radius_m: float, exact_labs: dict[str, Lab]
) -> None:
    lab = exact_labs[name]
    x, y = 0.45, 0.28
    angles = []
    for yaw in (-60.0, 30.0):  # feature towards the camera's right, then away-right: both seen
        s = lab.sample(np.random.default_rng(0), pose=(x, y, yaw))
        angle = _feature_angle_deg(_object_points_b(lab, s), x, y, body_radius_m)
        assert abs(angle_diff_deg(angle, yaw)) < 15.0
        angles.append(angle)
    assert abs(angle_diff_deg(angles[1] - angles[0], 90.0)) < 10.0


def test_markers_are_voids() -> None:
    cfg = LabConfig(object="detergent", noise=EXACT, markers=True, n_markers=5)
    marked, unmarked = Lab(cfg), Lab(dataclasses.replace(cfg, markers=False))
    np.testing.assert_array_equal(marked.markers_o, unmarked.markers_o)
    pose = (0.5, 0.3, 200.0)  # markers spread all round: some face the camera
    sm = marked.sample(np.random.default_rng(1), pose=pose)
    su = unmarked.sample(np.random.default_rng(1), pose=pose)
    assert sm.marker_mask.sum() >= 5
    assert not su.marker_mask.any()
    assert np.all(np.isnan(sm.depth_m[sm.marker_mask]))
    assert np.all(np.isfinite(su.depth_m[sm.marker_mask]))  # the surface behind the marker
    # Away from the markers the two renders agree.
    rest = ~sm.marker_mask
    np.testing.assert_array_equal(sm.depth_m[rest], su.depth_m[rest])
    # Each marker pixel's ray passes through a marker sphere.
    centres_c = apply_T(invert(sm.T_c2b), apply_T(sm.T_o2b_true, marked.markers_o))
    v, u = np.nonzero(sm.marker_mask)
    K = sm.intrinsics
    rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones(len(u))], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    along = rays @ centres_c.T  # (pixels, markers)
    miss = np.linalg.norm(centres_c[None] - along[..., None] * rays[:, None], axis=2)
    assert np.all(miss.min(axis=1) < cfg.marker_radius_m + 1e-4)


def test_all_noise_off_gives_exact_depth_and_noise_on_changes_it() -> None:
    exact = Lab(LabConfig(object="mug", noise=EXACT))
    noisy = Lab(LabConfig(object="mug"))
    se = exact.sample(np.random.default_rng([3, 3]))
    sn = noisy.sample(np.random.default_rng([3, 3]))
    np.testing.assert_array_equal(se.depth_m, se.depth_exact_m)
    np.testing.assert_array_equal(sn.depth_exact_m, se.depth_exact_m)
    assert sn.label == se.label  # sensor noise does not touch the pose or the MoCap label
    both = np.isfinite(sn.depth_m) & np.isfinite(se.depth_m)
    diff = sn.depth_m[both] - se.depth_m[both]
    assert 0.0005 < np.median(np.abs(diff)) < 0.005  # millimetres of noise, not centimetres
    assert np.isnan(sn.depth_m).sum() > np.isnan(se.depth_m).sum()  # dropouts
    assert not np.array_equal(sn.rgb, se.rgb)


def test_same_seed_same_sample_other_seed_other_sample() -> None:
    cfg = LabConfig(object="ladle", n_distractors=2)
    a = Lab(cfg, seed=5).sample(np.random.default_rng([5, 11]))
    b = Lab(cfg, seed=5).sample(np.random.default_rng([5, 11]))
    c = Lab(cfg, seed=5).sample(np.random.default_rng([5, 12]))
    np.testing.assert_array_equal(a.rgb, b.rgb)
    np.testing.assert_array_equal(a.depth_m, b.depth_m)
    assert a.label == b.label
    assert a.label != c.label
    assert not np.array_equal(a.depth_m, c.depth_m, equal_nan=True)


def test_mocap_label_is_close_to_the_truth() -> None:
    lab = Lab(LabConfig(object="watering_pot", noise=EXACT))
    for i in range(5):
        s = lab.sample(np.random.default_rng([1, i]))
        assert abs(s.x_m - s.T_o2b_true[0, 3]) < 0.001
        assert abs(s.y_m - s.T_o2b_true[1, 3]) < 0.001
        true_yaw = np.degrees(np.arctan2(s.T_o2b_true[1, 0], s.T_o2b_true[0, 0]))
        assert 0 < abs(angle_diff_deg(s.yaw_deg, true_yaw)) < 0.5
    perfect = Lab(LabConfig(object="watering_pot", noise=EXACT, mocap_noise_m=0.0))
    s = perfect.sample(np.random.default_rng(0), pose=(0.3, 0.2, 123.0))
    assert s.label == pytest.approx((0.3, 0.2, 123.0), abs=1e-9)


def test_random_poses_keep_the_footprint_on_the_bench() -> None:
    fp = footprint_xy(Lab(LabConfig(object="watering_pot")).object_mesh)
    rng = np.random.default_rng(0)
    yaws = []
    for _ in range(200):
        x, y, yaw = sample_upright_pose(fp, rng)
        a = np.radians(yaw)
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        pts = fp @ R.T + [x, y]
        assert pts.min() >= -1e-12
        assert np.all(pts.max(axis=0) <= np.asarray(BENCH_SIZE_M) + 1e-12)
        yaws.append(yaw)
    assert min(yaws) < 20 and max(yaws) > 340


def test_distractors_stand_clear_of_the_object() -> None:
    lab = Lab(LabConfig(object="mug", n_distractors=4, noise=EXACT))
    for i in range(3):
        s = lab.sample(np.random.default_rng([2, i]))
        assert 1 <= len(s.distractors_T) <= 4
        for T in s.distractors_T:
            assert np.hypot(T[0, 3] - s.x_m, T[1, 3] - s.y_m) > lab.object_radius_m
        assert s.object_mask.sum() > 100


def test_distractors_near_stand_against_the_object() -> None:
    """Issue 16: ``distractors_near`` puts that many distractors right beside the object (their
    footprint circles within -1..+2 cm of its own), the others anywhere; none overlap each
    other; 0 leaves the placement as it was, draw for draw."""
    from posevox.lab.scene import place_distractors

    obj = (0.5, 0.25, 0.06)
    for k in range(20):
        out = place_distractors([0.04, 0.05, 0.03, 0.04], [obj], np.random.default_rng(k),
                                area_m=(0.0, 0.0, 1.0, 0.5), near=2)
        near = [(x, y) for j, x, y, _ in out if j < 2]
        radii = {j: r for j, r in enumerate([0.04, 0.05, 0.03, 0.04])}
        for j, x, y, _ in out:
            d = np.hypot(x - obj[0], y - obj[1]) - obj[2] - radii[j]
            assert (-0.0101 <= d <= 0.0201) if j < 2 else d >= 0.01
        assert len(near) == 2
        for a in range(len(out)):
            for b in range(a + 1, len(out)):
                ja, xa, ya, _ = out[a]
                jb, xb, yb, _ = out[b]
                assert np.hypot(xa - xb, ya - yb) >= radii[ja] + radii[jb] + 0.01 - 1e-9
    same = place_distractors([0.04, 0.05], [obj], np.random.default_rng(3))
    assert same == place_distractors([0.04, 0.05], [obj], np.random.default_rng(3), near=0)
    # in the lab: the bodies themselves stand against the object (footprint outlines)
    from posevox.frames import T_from_xyz_yaw
    from posevox.lab.scene import distractor_meshes, footprint_xy

    def outline(hull: np.ndarray, T: np.ndarray) -> np.ndarray:
        ring = np.vstack([hull, hull[:1]])
        pts = np.vstack([np.linspace(a, b, 40) for a, b in itertools.pairwise(ring)])
        return pts @ T[:2, :2].T + T[:2, 3]

    lab = Lab(LabConfig(object="watering_pot", n_distractors=3, distractors_near=2, noise=EXACT))
    shapes = distractor_meshes(np.random.default_rng([0, 1]), len(lab._distractors))
    x, y, yaw = 0.5, 0.25, 30.0
    body = outline(footprint_xy(lab.object_mesh), T_from_xyz_yaw(x, y, 0.0, np.radians(yaw)))
    for k in range(5):
        layout = lab.place_distractors(np.random.default_rng(k), object_pose=(x, y, yaw),
                                       keep_out=[(x, y, lab.object_radius_m)])
        gaps = sorted(
            float(np.min(np.linalg.norm(
                body[:, None] - outline(footprint_xy(shapes[int(b.name.split()[-1])]), T)[None],
                axis=2)))
            for b, T in zip(layout.bodies, layout.T_d2b))
        assert len(gaps) == 3
        assert gaps[0] > -0.002 and gaps[1] < 0.05  # two against the body, none inside it
    with pytest.raises(Exception, match="distractors_near"):
        LabConfig(object="mug", n_distractors=1, distractors_near=2)
