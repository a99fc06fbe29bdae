"""The sim-to-real augmentations, each against its stated effect: a raised and tilted bench moves
the points as drawn and the label with them; depth noise runs along the camera rays and grows
with the square of the depth; quantisation puts depths on disparity steps; the bench band lifted
into the workspace keeps its density; the cache keeps the bench band and re-levels samples."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from synthetic_scenes import camera_T_c2b, write_dataset

from posevox.data import Dataset
from posevox.frames import T_plane_to_xy, invert
from posevox.runs.config import AugmentConfig, LevelConfig
from posevox.training.samples import (
    augment_points,
    load_point_set,
    move_label,
    object_radius,
    occlude,
    plane_error_T,
    remove_object,
)
from posevox.workspace import Workspace

WS = Workspace((0.0, 0.0, 0.02), (1.0, 0.5, 0.42))
OFF = AugmentConfig(colour_gain=0, colour_offset=0, dropout_max=0, xyz_noise_m=0, shift_m=0)


def _object(rng: np.random.Generator, x: float, y: float, n: int = 3000) -> np.ndarray:
    """A 6 x 6 x 10 cm box standing at (x, y) on z = 0, base frame, its base a 1 mm grid."""
    body = rng.uniform([x - 0.03, y - 0.03, 0.001], [x + 0.03, y + 0.03, 0.1], (n, 3))
    g = np.linspace(-0.03, 0.03, 61)
    base = np.c_[np.stack(np.meshgrid(g + x, g + y), -1).reshape(-1, 2), np.zeros(61 * 61)]
    return np.c_[np.vstack([body, base]), np.full((n + 61 * 61, 3), 0.5)].astype(np.float32)


def test_plane_errors_stay_within_their_bounds() -> None:
    aug = AugmentConfig(plane_dz_m=0.02, plane_tilt_deg=5.0, plane_prob=1.0)
    rng = np.random.default_rng(0)
    tilts, heights = [], []
    for _ in range(300):
        T = plane_error_T(rng, aug, WS)
        assert T is not None
        n = T[:3, :3] @ [0.0, 0.0, 1.0]  # the bench's normal after the error
        tilts.append(math.degrees(math.acos(n[2])))
        heights.append(float(T[2, 3] + T[2, 0] * 0.5 + T[2, 1] * 0.25))  # bench centre's z
    assert max(tilts) <= 5.0 + 1e-9 and max(tilts) > 4.0
    # the pivot lies in the middle half: at most 28 cm from the centre
    assert max(np.abs(heights)) <= 0.02 + math.hypot(0.25, 0.125) * math.tan(math.radians(5))
    assert np.std(heights) > 0.008  # really spread over +-2 cm
    assert plane_error_T(rng, AugmentConfig(), WS) is None  # off by default
    never = AugmentConfig(plane_dz_m=0.02, plane_prob=0.0)
    assert all(plane_error_T(rng, never, WS) is None for _ in range(20))


def test_a_raised_tilted_bench_moves_points_and_label_together() -> None:
    rng = np.random.default_rng(1)
    P = _object(rng, 0.6, 0.3)
    # the bench 1.2 cm higher and tilted 4 degrees (rising towards -x) about (0.5, 0.25)
    t = math.radians(4.0)
    T = invert(T_plane_to_xy((math.sin(t), 0.0, math.cos(t)), (0.5, 0.25, 0.012)))
    Q = augment_points(P, rng, OFF, np.array([0.6, 0.3]), plane_T=T)
    xy, yaw = move_label(T, np.array([0.6, 0.3]), 30.0)
    # the points moved as drawn ...
    assert np.allclose(Q[:, :3], P[:, :3] @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    # ... the box stands on the tilted bench: its base at the plane's height under the label
    base = Q[P[:, 2] == 0.0]
    plane_z = 0.012 - math.tan(t) * (0.6 - 0.5)
    assert np.abs(base[:, 2] - plane_z).max() < 0.004
    # ... and the label is its base centre, moved with it (sideways by only d (1 - cos t))
    assert xy == pytest.approx(base[:, :2].mean(0), abs=2e-3)
    assert xy == pytest.approx((0.6, 0.3), abs=1e-3) and yaw == pytest.approx(30.0, abs=0.1)
    assert move_label(None, np.array([0.6, 0.3]), 30.0)[1] == 30.0


def test_depth_noise_runs_along_rays_and_grows_with_depth_squared() -> None:
    rng = np.random.default_rng(2)
    cam = np.array([0.5, 0.25, 1.0])
    axis = np.array([0.0, 0.0, -1.0])  # looking straight down
    near = np.c_[rng.uniform([0.4, 0.2, 0.49], [0.6, 0.3, 0.51], (20000, 3)),
                 np.full((20000, 3), 0.5)]
    far = near.copy()
    far[:, 2] -= 1.0  # twice as deep (0.5 m -> 1.5 m below the camera ... depth 1.5 m)
    aug = AugmentConfig(**{**OFF.__dict__, "ray_noise_m": 0.004})
    out = []
    for P in (near.astype(np.float32), far.astype(np.float32)):
        Q = augment_points(P, np.random.default_rng(7), aug, np.zeros(2), camera_b=cam,
                           axis_b=axis)
        d = (Q[:, :3] - P[:, :3]).astype(np.float64)
        ray = P[:, :3] - cam
        ray /= np.linalg.norm(ray, axis=1, keepdims=True)
        side = np.linalg.norm(np.cross(d, ray), axis=1)
        assert side.max() < 1e-5  # along the ray only
        out.append(np.std(d @ axis))
    assert out[1] / out[0] == pytest.approx((1.5 / 0.5) ** 2, rel=0.05)


def test_quantisation_puts_depths_on_disparity_steps() -> None:
    rng = np.random.default_rng(3)
    cam = np.array([0.5, 0.25, 1.2])
    axis = np.array([0.0, 0.0, -1.0])
    P = np.c_[rng.uniform([0.3, 0.1, 0.0], [0.7, 0.4, 0.3], (5000, 3)), np.full((5000, 3), .5)]
    aug = AugmentConfig(**{**OFF.__dict__, "ray_quant_m": 0.003, "ray_quant_prob": 1.0})
    Q = augment_points(P.astype(np.float32), rng, aug, np.zeros(2), camera_b=cam, axis_b=axis)
    depth = (Q[:, :3].astype(np.float64) - cam) @ axis
    steps = 1.0 / depth / 0.003
    frac = steps - np.floor(steps)
    assert np.ptp(frac) < 1e-2 or np.ptp((frac + 0.5) % 1.0) < 1e-2  # one phase: a lattice
    assert len(np.unique(np.round(depth, 4))) < 120  # a staircase, not 5000 depths
    orig = (P[:, :3] - cam) @ axis
    assert np.abs(depth - orig).max() <= 0.5 * 0.003 * 1.2**2 + 1e-4  # within half a step


def test_lifted_bench_band_keeps_its_density() -> None:
    rng = np.random.default_rng(4)
    n = 4000
    band = np.c_[rng.uniform([0.4, 0.2, -0.003], [0.6, 0.3, 0.003], (n, 3)), np.full((n, 3), .9)]
    P = band.astype(np.float32)  # a bench patch cached every 3rd point (band_stride 3)
    T = np.eye(4)
    T[2, 3] = 0.025  # raised 2.5 cm: above the 2 cm floor
    Q = augment_points(P, rng, OFF, np.zeros(2), plane_T=T, floor_m=0.02, band_stride=3)
    assert len(Q) == 3 * n and Q[:, 2].min() > 0.02
    # the copies stand in for the left-out neighbours: beside the patch's points (3 mm)
    assert Q[:, 0].min() > 0.4 - 0.0031 and Q[:, 0].max() < 0.6 + 0.0031
    assert np.allclose(Q[:n, :2], P[:, :2])
    assert np.abs(Q[n:, 2] - np.repeat(Q[:n, 2], 2)).max() < 1e-6
    low = augment_points(P, rng, OFF, np.zeros(2), plane_T=np.eye(4), floor_m=0.02, band_stride=3)
    assert len(low) == n  # not lifted: not copied (the voxeliser drops it)


def test_remove_object_and_its_radius() -> None:
    rng = np.random.default_rng(5)
    obj = _object(rng, 0.5, 0.25)
    bench = np.c_[rng.uniform([0, 0, -0.002], [1, 0.5, 0.002], (3000, 3)), np.full((3000, 3), .9)]
    other = _object(rng, 0.8, 0.25)
    P = np.vstack([obj, bench, other]).astype(np.float32)
    Q = remove_object(P, np.array([0.5, 0.25]), 0.06)
    assert len(Q) == len(P) - len(obj) + (obj[:, 2] <= 0.008).sum()
    assert np.hypot(Q[:, 0] - 0.5, Q[:, 1] - 0.25)[Q[:, 2] > 0.008].min() > 0.06
    assert (np.hypot(Q[:, 0] - 0.8, Q[:, 1] - 0.25) < 0.05).sum() >= len(other)  # kept
    from posevox.training.samples import PointSet

    ps = PointSet(np.arange(1), P, np.array([0, len(P)]), np.array([[0.5, 0.25]]), np.zeros(1))
    r = object_radius(ps, 0.02)  # the box's corner is 4.2 cm out, plus 1 cm
    assert 0.045 < r < 0.06


def test_cache_keeps_the_bench_band_and_relevels(tmp_path: Path) -> None:
    # the synthetic camera's bench is at z = 0 of the true frame; the dataset's T_c2b is off by
    # a 1.5 cm raise and a 3 degree tilt, as a slightly wrong calibration would be
    t = math.radians(3.0)
    err = invert(T_plane_to_xy((0.0, math.sin(t), math.cos(t)), (0.5, 0.25, 0.015)))
    T_true = camera_T_c2b()
    data = write_dataset(tmp_path / "d", 6, seed=1)
    ds_true = Dataset.open(data)
    # the same clouds, declared with the wrong calibration
    info = (data / "dataset.json").read_text()
    import json

    j = json.loads(info)
    j["T_c2b"] = (err @ T_true).tolist()
    (data / "dataset.json").write_text(json.dumps(j))
    ds = Dataset.open(data)
    idx = np.arange(6)
    ws = Workspace((0.0, 0.0, 0.05), (1.0, 0.5, 0.45))
    plain = load_point_set(ds, idx, ws, tmp_path / "c", bench_band_m=0.03)
    assert plain.level_dz_m is None
    z_bench = np.concatenate([plain.cloud(i)[:, 2] for i in range(6)])
    assert (z_bench < ws.min_m[2]).sum() > 1000  # the bench band is cached
    lev = load_point_set(ds, idx, ws, tmp_path / "c", bench_band_m=0.03, level=LevelConfig())
    assert lev.level_dz_m is not None and lev.level_tilt_deg is not None
    assert lev.camera_b is not None
    assert np.allclose(lev.level_dz_m, 0.015, atol=5e-4)
    assert np.allclose(lev.level_tilt_deg, 3.0, atol=0.05)
    for i in range(6):
        P = lev.cloud(i)
        bench = P[P[:, 5] > 0.85]  # the bench is grey-white, the object red and blue
        assert np.abs(bench[:, 2]).max() < 1e-3  # laid flat again
        # the labels moved to the levelled frame = the true frame (the labels were written in)
        s = ds_true.samples[i]
        assert lev.xy_m[i] == pytest.approx((s.x_m, s.y_m), abs=1e-3)
        assert lev.camera_b[i] == pytest.approx(T_true[:3, 3], abs=1e-3)
    again = load_point_set(ds, idx, ws, tmp_path / "c", bench_band_m=0.03, level=LevelConfig())
    assert np.array_equal(again.points, lev.points) and np.array_equal(again.xy_m, lev.xy_m)


def test_occluder_hides_what_stands_behind_it_and_shows_its_face() -> None:
    rng = np.random.default_rng(0)
    # a 6 cm cylinder of points at (0.5, 0.25), 12 cm high, camera 1 m in front of it, 0.8 m up
    a = rng.uniform(0, 2 * np.pi, 4000)
    h = rng.uniform(0, 0.12, 4000)
    obj = np.stack([0.5 + 0.03 * np.cos(a), 0.25 + 0.03 * np.sin(a), h], 1)
    P = np.hstack([obj, np.full((4000, 3), 0.5)]).astype(np.float32)
    cam = np.array([-0.5, 0.25, 0.8])
    hidden_share, added = [], []
    for k in range(40):
        Q = occlude(P, np.random.default_rng(k), np.array([0.5, 0.25]), cam, 0.04)
        kept = np.isin(Q[:, 0], P[:, 0]) & np.isin(Q[:, 2], P[:, 2])
        hidden_share.append(1.0 - kept.sum() / len(P))
        face = Q[~kept]
        added.append(len(face))
        # the board stands between the object and the camera, on the bench, one colour
        assert np.all(face[:, 0] < 0.5 - 0.03) and np.all(face[:, 2] >= 0.0)
        assert len(np.unique(face[:, 3:], axis=0)) == 1
    hs = np.array(hidden_share)
    assert hs.min() == 0.0 and hs.max() > 0.3  # from standing beside it to hiding much of it
    assert min(added) > 0
    # no camera in front of the object (straight above): nothing to do
    same = occlude(P, rng, np.array([0.5, 0.25]), np.array([0.5, 0.25, 1.0]), 0.04)
    assert same is P


def test_occluder_prob_zero_draws_nothing() -> None:
    P = np.zeros((50, 6), np.float32)
    P[:, 2] = np.linspace(0.0, 0.1, 50)
    aug = AugmentConfig(colour_gain=0, colour_offset=0, dropout_max=0, xyz_noise_m=0)
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    augment_points(P, r1, aug, np.zeros(2), camera_b=np.array([-1.0, 0.0, 1.0]),
                   object_radius_m=0.05)
    assert r1.random() == r2.random()  # off by default: the draws (and old runs) unchanged
    with pytest.raises(Exception, match="occluder_prob"):
        AugmentConfig(occluder_prob=1.5)


def test_the_object_changes_size_and_height_and_the_rest_stays() -> None:
    """Issue 16: the object's points (within its radius, above the bench) are scaled about the
    label and lifted; the bench and a neighbour beyond the radius stay where they were."""
    rng = np.random.default_rng(0)
    box = _object(rng, 0.5, 0.25)
    other = _object(rng, 0.8, 0.25, n=500)
    P = np.vstack([box, other])
    aug = AugmentConfig(colour_gain=0, colour_offset=0, dropout_max=0, xyz_noise_m=0,
                        object_scale=0.1, object_lift_m=0.01)
    tops, widths = [], []
    for k in range(30):
        Q = augment_points(P, np.random.default_rng(k), aug, np.array([0.5, 0.25]),
                           object_radius_m=0.06)
        body = Q[: len(box)]
        up = box[:, 2] > 0.008  # the object (the change selects it before moving it)
        tops.append(float(body[up, 2].max()))
        widths.append(float(np.ptp(body[up, 0])))
        assert np.array_equal(Q[len(box):], other)  # beyond the radius: untouched
        assert np.array_equal(body[~up], box[~up])  # the base on the bench: untouched
        lift_and_scale = body[up, 2] - box[up, 2]
        assert np.abs(lift_and_scale).max() <= 0.1 * 0.1 + 0.01 + 1e-6
    assert 0.089 - 0.011 < min(tops) < 0.095 and 0.105 < max(tops) < 0.1 + 0.01 + 0.011
    assert min(widths) < 0.06 * 0.95 and max(widths) > 0.06 * 1.05
    # off by default: nothing drawn
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    augment_points(P, r1, OFF, np.array([0.5, 0.25]), object_radius_m=0.06)
    assert r1.random() == r2.random()
    with pytest.raises(Exception, match="object_scale"):
        AugmentConfig(object_scale=0.6)


def test_the_object_leans_about_its_foot() -> None:
    """object_tilt_deg: the object's top moves sideways by about height x tan(tilt), its foot
    at the label stays on the bench."""
    P = _object(np.random.default_rng(1), 0.5, 0.25)
    aug = AugmentConfig(colour_gain=0, colour_offset=0, dropout_max=0, xyz_noise_m=0,
                        object_tilt_deg=5.0)
    up = P[:, 2] > 0.008
    top = up & (P[:, 2] > 0.095)
    moves = []
    for k in range(40):
        Q = augment_points(P, np.random.default_rng(k), aug, np.array([0.5, 0.25]),
                           object_radius_m=0.06)
        d = np.hypot(*(Q[top, :2].mean(0) - P[top, :2].mean(0)))
        moves.append(d)
        # rigid: distances to the foot are kept
        foot = np.array([0.5, 0.25, 0.0])
        assert np.allclose(np.linalg.norm(Q[up, :3] - foot, axis=1),
                           np.linalg.norm(P[up, :3] - foot, axis=1), atol=1e-5)
    assert max(moves) <= 0.1 * math.tan(math.radians(5.0)) + 1e-3
    assert max(moves) > 0.1 * math.tan(math.radians(3.0))


def test_saturation_moves_colours_from_their_grey() -> None:
    """colour_saturation: a yellow point becomes more or less yellow, its grey (the channel
    mean) kept; a grey point stays grey; off by default (no draw)."""
    P = np.zeros((2, 6), np.float32)
    P[0, 3:] = [0.63, 0.51, 0.18]
    P[1, 3:] = [0.4, 0.4, 0.4]
    aug = replace(OFF, colour_saturation=0.5)
    seen = []
    for k in range(30):
        Q = augment_points(P, np.random.default_rng(k), aug, np.zeros(2))
        assert np.allclose(Q[1, 3:], 0.4)
        spread = float(np.ptp(Q[0, 3:]))
        seen.append(spread / float(np.ptp(P[0, 3:])))
        if Q[0, 3:].min() > 0 and Q[0, 3:].max() < 1:
            assert Q[0, 3:].mean() == pytest.approx(P[0, 3:].mean(), abs=1e-5)
    assert min(seen) < 0.7 and max(seen) > 1.3
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    augment_points(P, r1, OFF, np.zeros(2))
    assert r1.random() == r2.random()
