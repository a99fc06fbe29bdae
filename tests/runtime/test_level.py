"""Re-levelling (posevox.runtime.level): a known bench plane is recovered and undone, clutter
does not fool it, a frame without enough bench is refused with the reason."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from posevox.errors import CloudError, ConfigError
from posevox.frames import T_plane_to_xy, invert
from posevox.runs.config import LevelConfig
from posevox.runtime.level import bench_correction, level_box, level_frame
from posevox.voxels import select_in_box
from posevox.workspace import Workspace

WS = Workspace((0.0, 0.0, 0.02), (1.0, 0.5, 0.42))


def _scene(rng: np.random.Generator, n_bench: int = 40_000, noise_m: float = 0.002) -> np.ndarray:
    """(N, 6) base-frame points: a bench at z = 0 over the footprint (white), a 10 x 6 x 12 cm
    box at (0.4, 0.3) (red) and a flat 20 x 15 x 3 cm tray at (0.75, 0.2) (blue), which is
    a plane inside the search band: clutter the fit must not take for the bench."""
    bench = np.c_[rng.uniform([0, 0, 0], [1.0, 0.5, 0.0], (n_bench, 3)), np.full((n_bench, 3), 0.9)]
    bench[:, 2] = rng.normal(0.0, noise_m, n_bench)
    box = np.c_[rng.uniform([0.35, 0.27, 0.0], [0.45, 0.33, 0.12], (3000, 3)),
                np.tile([0.8, 0.1, 0.1], (3000, 1))]
    tray = np.c_[rng.uniform([0.65, 0.125, 0.03], [0.85, 0.275, 0.03], (4000, 3)),
                 np.tile([0.1, 0.1, 0.8], (4000, 1))]
    return np.vstack([bench, box, tray]).astype(np.float32)


def _tilted(P: np.ndarray, tilt_deg: float, azimuth_deg: float, pivot: tuple[float, float],
            dz_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The scene seen through a base frame whose bench is raised by dz_m and tilted by tilt_deg
    (normal leaning towards azimuth_deg) about ``pivot``; returns the points and the transform."""
    t, a = math.radians(tilt_deg), math.radians(azimuth_deg)
    n = (math.sin(t) * math.cos(a), math.sin(t) * math.sin(a), math.cos(t))
    T = invert(T_plane_to_xy(n, (pivot[0], pivot[1], dz_m)))
    Q = P.copy()
    Q[:, :3] = P[:, :3] @ T[:3, :3].T + T[:3, 3]
    return Q, T


@pytest.mark.parametrize(("tilt", "az", "dz"), [(3.0, 30.0, 0.012), (4.0, 200.0, -0.015),
                                                (0.0, 0.0, 0.008), (1.0, 95.0, 0.0)])
def test_a_known_plane_is_recovered_and_undone(tilt: float, az: float, dz: float) -> None:
    P = _scene(np.random.default_rng(0))
    Q, T = _tilted(P, tilt, az, (0.5, 0.25), dz)
    cfg = LevelConfig()
    lo, hi = level_box(WS, cfg)
    Qb = select_in_box(Q, lo, hi)
    out, corr = level_frame(Qb, WS, cfg)
    assert corr.applied and corr.reason == ""
    assert corr.dz_m == pytest.approx(dz, abs=3e-4)
    assert corr.tilt_deg == pytest.approx(tilt, abs=0.05)
    # the plane rises against the normal's lean: slope along x is -atan(tan(tilt) cos(az))
    sx = -math.degrees(math.atan(math.tan(math.radians(tilt)) * math.cos(math.radians(az))))
    assert corr.slope_x_deg == pytest.approx(sx, abs=0.05)
    assert corr.residual_mm == pytest.approx(2.0, rel=0.25)  # the bench's noise, not the tray
    # the levelled frame is the original one: the box's points are back where they were
    red = out[:, 3] > 0.7
    box = P[(P[:, 3] > 0.7) & (P[:, 2] >= WS.min_m[2])]
    assert red.sum() == pytest.approx(len(box), rel=0.01)
    assert np.abs(out[red, :3].mean(0) - box[:, :3].mean(0)).max() < 1e-3
    assert out[:, 2].min() >= WS.min_m[2]  # cut to the workspace after the correction
    # a pose found in the levelled frame goes back to where the tilted frame has it
    x, y, yaw = corr.to_base(0.4, 0.3, 30.0)
    p = T[:3, :3] @ [0.4, 0.3, 0.0] + T[:3, 3]
    assert (x, y) == pytest.approx((p[0], p[1]), abs=2e-4)
    u = T[:3, :3] @ [math.cos(math.radians(30)), math.sin(math.radians(30)), 0.0]
    assert yaw == pytest.approx(math.degrees(math.atan2(u[1], u[0])) % 360, abs=0.05)
    assert corr.from_base(x, y, yaw) == pytest.approx((0.4, 0.3, 30.0), abs=1e-6)
    js = corr.to_json()
    assert js["applied"] and len(js["T_fix"]) == 4


@pytest.mark.parametrize(("tilt", "az", "dz", "pivot", "leaves"), [
    (6.0, 0.0, 0.0, (0.5, 0.25), False), (8.0, 180.0, 0.02, (0.5, 0.25), True),
    (6.0, 0.0, 0.0, (0.1, 0.25), True), (7.0, 0.0, -0.02, (0.5, 0.25), True)])
def test_a_steep_or_high_bench_is_fitted_over_the_whole_footprint(
        tilt: float, az: float, dz: float, pivot: tuple[float, float], leaves: bool) -> None:
    """Issue 16: a bench whose far end leaves the band around z = 0 (a hand-measured mount 6-8
    degrees off, or 2 cm low as well) is fitted again around the plane found, so the far end
    counts; without ``widen`` the band alone sees part of it."""
    P = _scene(np.random.default_rng(2))
    Q, _ = _tilted(P, tilt, az, pivot, dz)
    cfg = LevelConfig()
    lo, hi = level_box(WS, cfg)
    assert lo[2] < -0.15  # the box reaches the lowest corner of a correctable bench
    corr = bench_correction(select_in_box(Q, lo, hi), WS, cfg)
    assert corr.applied, corr.reason
    assert corr.tilt_deg == pytest.approx(tilt, abs=0.05)
    # every bench point within the footprint took part (40k, less the box's and tray's feet)
    assert corr.n_band > 0.9 * 40_000
    narrow = replace(cfg, widen=False)
    lo_n, hi_n = level_box(WS, narrow)
    assert lo_n[2] == -cfg.band_m
    corr_n = bench_correction(select_in_box(Q, lo_n, hi_n), WS, narrow)
    # where the bench stays in the band, nothing changes; where it leaves, the band alone
    # holds only part of it
    assert (corr_n.n_band < 0.9 * corr.n_band) if leaves else (corr_n == corr)


def test_the_bound_itself_is_corrected() -> None:
    """8 degrees, the tilt issue 16 asks for, is inside the default bound (10)."""
    Q, _ = _tilted(_scene(np.random.default_rng(3)), 8.0, 45.0, (0.5, 0.25), 0.0)
    cfg = LevelConfig()
    corr = bench_correction(select_in_box(Q, *level_box(WS, cfg)), WS, cfg)
    assert corr.applied and corr.tilt_deg == pytest.approx(8.0, abs=0.05)


def test_frames_without_enough_bench_are_refused() -> None:
    rng = np.random.default_rng(1)
    P = _scene(rng)
    cfg = LevelConfig()
    box = P[(P[:, 2] > 0.01) & (P[:, 3] > 0.7)]  # the box alone: its sides are no bench
    out, corr = level_frame(box, WS, cfg)
    assert not corr.applied and corr.reason
    assert len(out) == len(select_in_box(box, WS.min_m, WS.max_m))  # passed on as it is
    corr = bench_correction(P[P[:, 2] > 0.07], WS, cfg)
    assert not corr.applied and "no bench" in corr.reason and corr.n_band == 0
    strip = P[(np.abs(P[:, 2]) < 0.01) & (np.abs(P[:, 1] - 0.25) < 0.01)]  # a 2 cm strip
    corr = bench_correction(strip, WS, cfg)
    assert not corr.applied and "narrow" in corr.reason
    steep, _ = _tilted(P, 12.0, 0.0, (0.5, 0.25), 0.0)
    corr = bench_correction(steep, WS, cfg)
    assert not corr.applied and corr.reason
    raised, _ = _tilted(P, 0.0, 0.0, (0.5, 0.25), 0.045)  # in the band, beyond max_dz_m
    corr = bench_correction(raised, WS, LevelConfig(max_dz_m=0.03))
    assert not corr.applied and "correctable range" in corr.reason
    assert corr.to_base(0.4, 0.3, 10.0) == (0.4, 0.3, 10.0)  # nothing applied: identity


def test_level_off_and_bad_input() -> None:
    P = _scene(np.random.default_rng(2))
    out, corr = level_frame(P, WS, LevelConfig(enabled=False))
    assert not corr.applied and corr.reason == "off"
    assert np.array_equal(out, select_in_box(P, WS.min_m, WS.max_m))
    assert level_box(WS, LevelConfig(enabled=False)) == (WS.min_m, WS.max_m)
    assert level_box(WS, LevelConfig(band_m=0.05, widen=False))[0][2] == -0.05
    with pytest.raises(CloudError, match="XYZRGB"):
        level_frame(P[:, :4], WS, LevelConfig())
    with pytest.raises(ConfigError, match="inlier_m"):
        LevelConfig(inlier_m=0.1, band_m=0.05)


def test_the_same_frame_gives_the_same_correction() -> None:
    P, _ = _tilted(_scene(np.random.default_rng(3)), 2.0, 45.0, (0.3, 0.2), 0.005)
    a = bench_correction(P, WS, LevelConfig())
    b = bench_correction(P.copy(), WS, LevelConfig())
    assert a == b


@pytest.mark.parametrize(("axis_az", "deg"), [(0.0, 6.0), (180.0, 8.0), (90.0, 8.0),
                                              (270.0, 8.0)])
def test_a_calibration_turned_at_the_base_origin_is_corrected(axis_az: float, deg: float
                                                              ) -> None:
    """Issue 29: ``T_c2b`` turned 6-8 degrees about the base frame's x or y axis at its origin
    (the workspace's corner): under the workspace centre the bench lies 0.5 tan(8 deg) = 7 cm
    off (y) or 3.5 cm (x), beyond the old 5 cm bound; it is found and undone."""
    Q, T = _tilted(_scene(np.random.default_rng(4)), deg, axis_az, (0.0, 0.0), 0.0)
    cfg = LevelConfig()
    corr = bench_correction(select_in_box(Q, *level_box(WS, cfg)), WS, cfg)
    assert corr.applied and not corr.calibration_off, corr.reason
    assert corr.tilt_deg == pytest.approx(deg, abs=0.05)
    reach = 0.5 if axis_az in (0.0, 180.0) else 0.25  # the centre's distance from the axis
    assert abs(corr.dz_m) == pytest.approx(reach * math.tan(math.radians(deg)), abs=5e-4)
    # the levelled frame is the true one moved sideways (the correction turns about the
    # point under the workspace centre, the error about the origin): no tilt is left
    M = corr.T @ T
    assert np.abs(M[:3, :3] - np.eye(3)).max() < 1e-3 and abs(M[2, 3]) < 5e-4
    # an object on the bench, found in the levelled frame, goes back where the turned
    # calibration has it (the truth re-expressed in that frame)
    q = T[:3, :3] @ [0.6, 0.3, 0.0] + T[:3, 3]
    lv = corr.T[:3, :3] @ q + corr.T[:3, 3]
    x, y, _ = corr.to_base(float(lv[0]), float(lv[1]), 0.0)
    assert (x, y) == pytest.approx((q[0], q[1]), abs=3e-4)


def test_a_plainly_wrong_calibration_is_refused_with_the_tilt_named() -> None:
    Q, _ = _tilted(_scene(np.random.default_rng(5)), 12.0, 0.0, (0.0, 0.0), 0.0)
    cfg = LevelConfig()
    corr = bench_correction(select_in_box(Q, *level_box(WS, cfg)), WS, cfg)
    assert not corr.applied and corr.calibration_off
    assert corr.tilt_deg == pytest.approx(12.0, abs=0.1)
    why = corr.refusal()
    assert "T_c2b looks wrong" in why and "tilted 12.0 deg" in why and "calibrate" in why
    assert corr.to_json()["calibration_off"] is True
    # a frame refused for too little bench says nothing of the calibration
    thin = bench_correction(Q[Q[:, 2] > 0.2], WS, cfg)
    assert not thin.calibration_off and thin.refusal() == ""


def test_a_run_of_the_old_bound_corrects_what_a_new_run_corrects() -> None:
    from posevox.runtime.level import runtime_level

    old = LevelConfig(max_dz_m=0.05, max_tilt_deg=8.0)
    now = runtime_level(old)
    assert now.max_dz_m == LevelConfig().max_dz_m and now.max_tilt_deg == 10.0
    assert runtime_level(LevelConfig(max_dz_m=0.2)).max_dz_m == 0.2  # a wider one stays
    off = LevelConfig(enabled=False)
    assert runtime_level(off) is off
