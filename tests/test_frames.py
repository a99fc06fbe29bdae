"""Geometry round trips and the sector convention of posevox.frames."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from posevox import frames
from posevox.errors import InputError


def random_T(rng: np.random.Generator) -> np.ndarray:
    R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
    return frames.T_from_Rt(R, rng.normal(size=3))


def test_invert_is_exact_inverse() -> None:
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = random_T(rng)
        np.testing.assert_allclose(frames.invert(T) @ T, np.eye(4), atol=1e-12)
        np.testing.assert_allclose(frames.invert(frames.invert(T)), T, atol=1e-12)


def test_compose_follows_the_a2b_convention() -> None:
    rng = np.random.default_rng(1)
    T_a2b, T_b2c = random_T(rng), random_T(rng)
    p_a = rng.normal(size=(5, 3))
    p_c_two_steps = frames.apply_T(T_b2c, frames.apply_T(T_a2b, p_a))
    p_c_direct = frames.apply_T(frames.compose(T_b2c, T_a2b), p_a)
    np.testing.assert_allclose(p_c_two_steps, p_c_direct, atol=1e-12)


def test_apply_keeps_nan_and_float32() -> None:
    T = frames.T_from_xyz_yaw(0.1, 0.2, 0.3, 0.5)
    pts = np.array([[0.0, 0.0, 0.0], [np.nan, np.nan, np.nan]], dtype=np.float32)
    out = frames.apply_T(T, pts)
    assert out.dtype == np.float32
    np.testing.assert_allclose(out[0], [0.1, 0.2, 0.3], atol=1e-6)
    assert np.isnan(out[1]).all()


def test_xyz_yaw_round_trip() -> None:
    for yaw_deg in (0.0, 45.0, 179.0, 270.0, 359.5):
        T = frames.T_from_xyz_yaw(0.3, 0.2, 0.0, np.radians(yaw_deg))
        assert frames.yaw_deg_from_T(T) == pytest.approx(yaw_deg, abs=1e-9)
        # The object's +x axis points along the yaw direction in the base frame.
        x_axis_b = frames.apply_T(T, np.array([[1.0, 0.0, 0.0]])) - T[:3, 3]
        np.testing.assert_allclose(
            x_axis_b[0], [np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg)), 0], atol=1e-12
        )


def test_teaching_and_planning_are_inverse() -> None:
    rng = np.random.default_rng(2)
    T_b2r, T_o2b, T_g2r = random_T(rng), random_T(rng), random_T(rng)
    T_g2o = frames.grasp_from_teaching(T_g2r, T_b2r, T_o2b)
    np.testing.assert_allclose(frames.plan_grasp(T_b2r, T_o2b, T_g2o), T_g2r, atol=1e-12)


def test_sector_wrap_around() -> None:
    assert frames.yaw_to_sector(355.0) == 71
    assert frames.yaw_to_sector(2.0) == 0
    assert frames.sector_distance(frames.yaw_to_sector(355.0), frames.yaw_to_sector(2.0)) == 1
    assert frames.yaw_to_sector(-5.0) == 71
    assert frames.yaw_to_sector(357.6) == 0
    assert frames.yaw_to_sector(720.0 + 10.0) == 2
    assert frames.sector_distance(0, 36) == 36
    assert frames.sector_distance(0, 37) == 35


@settings(max_examples=200, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False), st.integers(0, 71))
def test_sector_centre_round_trip(offset_deg: float, k: int) -> None:
    centre = float(frames.sector_to_yaw_deg(k))
    assert frames.yaw_to_sector(centre) == k
    # Anything within half a sector of the centre (any turn added) maps back to the sector.
    jitter = (offset_deg % 5.0) - 2.5 if abs((offset_deg % 5.0) - 2.5) < 2.49 else 0.0
    assert frames.yaw_to_sector(centre + jitter + 360.0 * round(offset_deg / 360.0)) == k


def test_angle_diff_is_circular() -> None:
    assert frames.angle_diff_deg(355.0, 5.0) == pytest.approx(-10.0)
    assert frames.angle_diff_deg(5.0, 355.0) == pytest.approx(10.0)
    assert frames.angle_diff_deg(180.0, 0.0) == pytest.approx(-180.0)
    # modulo a symmetry: a box turned half way is the same box
    assert frames.angle_diff_deg(178.0, 0.0, period_deg=180.0) == pytest.approx(-2.0)
    assert frames.angle_diff_deg(10.0, 265.0, period_deg=90.0) == pytest.approx(15.0)
    np.testing.assert_allclose(frames.wrap_deg([-10.0, 370.0]), [350.0, 10.0])


def test_check_T_refuses_bad_matrices() -> None:
    with pytest.raises(InputError, match="4x4"):
        frames.check_T(np.eye(3), "T_c2b")
    bad = np.eye(4)
    bad[0, 0] = 2.0
    with pytest.raises(InputError, match="rotation"):
        frames.check_T(bad, "T_c2b")
    nan = np.eye(4)
    nan[0, 3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        frames.check_T(nan, "T_c2b")
    with pytest.raises(InputError, match="points"):
        frames.apply_T(np.eye(4), np.zeros((3, 4)))


def test_fit_rigid_recovers_a_transform_and_is_least_squares() -> None:
    rng = np.random.default_rng(5)
    for n in (3, 4, 30):
        T = random_T(rng)
        A = rng.normal(size=(n, 3))
        np.testing.assert_allclose(frames.fit_rigid(A, frames.apply_T(T, A)), T, atol=1e-10)
    # With noise: the same optimum as scipy's independent solver, and no rotation does better.
    T = random_T(rng)
    A = rng.normal(size=(12, 3))
    B = frames.apply_T(T, A) + rng.normal(0.0, 0.05, A.shape)
    fit = frames.fit_rigid(A, B)
    ref, _ = Rotation.align_vectors(B - B.mean(axis=0), A - A.mean(axis=0))
    np.testing.assert_allclose(fit[:3, :3], ref.as_matrix(), atol=1e-9)
    cost = float(np.sum((frames.apply_T(fit, A) - B) ** 2))
    for _ in range(20):
        nudged = fit.copy()
        nudged[:3, :3] = Rotation.from_rotvec(rng.normal(0, 0.01, 3)).as_matrix() @ fit[:3, :3]
        nudged[:3, 3] = B.mean(axis=0) - nudged[:3, :3] @ A.mean(axis=0)  # best t for that R
        assert float(np.sum((frames.apply_T(nudged, A) - B) ** 2)) > cost


def test_fit_rigid_never_returns_a_reflection() -> None:
    rng = np.random.default_rng(6)
    A = rng.normal(size=(10, 3))
    B = A * np.array([1.0, 1.0, -1.0])  # a mirror image: the best proper rotation, not the mirror
    R = frames.fit_rigid(A, B)[:3, :3]
    assert np.linalg.det(R) == pytest.approx(1.0)
    frames.check_T(frames.fit_rigid(A, B))


def test_fit_rigid_refuses_bad_and_degenerate_sets() -> None:
    A = np.random.default_rng(7).normal(size=(5, 3))
    with pytest.raises(InputError, match=r"markers: expected two \(N, 3\) point sets"):
        frames.fit_rigid(A, A[:4], where="markers")
    with pytest.raises(InputError, match="expected two"):
        frames.fit_rigid(A[:, :2], A[:, :2])
    with pytest.raises(InputError, match="2 point pairs; expected at least 3"):
        frames.fit_rigid(A[:2], A[:2])
    bad = A.copy()
    bad[1, 2] = np.nan
    with pytest.raises(InputError, match="NaN or infinite"):
        frames.fit_rigid(bad, A)
    line = np.outer(np.arange(5.0), [0.3, -0.2, 1.0])
    with pytest.raises(InputError, match="lie on one line or at one point"):
        frames.fit_rigid(line, line)
    with pytest.raises(InputError, match="lie on one line or at one point"):
        frames.fit_rigid(np.ones((4, 3)), np.ones((4, 3)))


def test_tilt_of_upright_leaning_and_stacked_poses() -> None:
    assert float(frames.tilt_deg_from_T(frames.T_from_xyz_yaw(0.3, 0.2, 0.0, 2.0))) == 0.0
    R = Rotation.from_euler("xz", [12.0, 70.0], degrees=True).as_matrix()
    lean = frames.T_from_Rt(R, [0.0, 0.0, 0.0])
    assert float(frames.tilt_deg_from_T(lean)) == pytest.approx(12.0)
    stack = np.stack([lean, np.eye(4), np.full((4, 4), np.nan)])
    got = frames.tilt_deg_from_T(stack)
    assert got.shape == (3,) and got[:2] == pytest.approx([12.0, 0.0]) and np.isnan(got[2])
    with pytest.raises(InputError, match=r"expected shape \(\.\.\., 4, 4\)"):
        frames.tilt_deg_from_T(np.eye(3))


def test_transform_error_measures_the_residual() -> None:
    T_true = frames.T_from_xyz_yaw(0.4, 0.2, 0.1, np.radians(30.0))
    assert frames.transform_error(T_true, T_true) == pytest.approx((0.0, 0.0), abs=1e-7)
    # 3 mm off along the true frame's x and turned 2 degrees about its z.
    T_est = T_true @ frames.T_from_xyz_yaw(0.003, 0.0, 0.0, np.radians(2.0))
    t_m, r_deg = frames.transform_error(T_est, T_true)
    assert t_m == pytest.approx(0.003, abs=1e-12)
    assert r_deg == pytest.approx(2.0, abs=1e-9)
    # A half turn is 180 degrees, not NaN from rounding past -1.
    assert frames.transform_error(frames.T_from_xyz_yaw(0, 0, 0, np.pi), np.eye(4))[1] == (
        pytest.approx(180.0)
    )
