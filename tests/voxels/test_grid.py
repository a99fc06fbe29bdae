"""Voxeliser exactness: cells, mean colour, NaN and out-of-box points, numba == numpy."""

from __future__ import annotations

import numpy as np
import pytest

from posevox.errors import CloudError, ConfigError
from posevox.frames import T_from_xyz_yaw
from posevox.voxels import (
    crop_grid,
    points_to_base,
    points_to_base_in_box,
    select_in_box,
    voxelise,
    voxelise_numpy,
    workspace_grid,
)
from posevox.workspace import DEFAULT_WORKSPACE


def test_point_lands_in_expected_cell_with_mean_colour() -> None:
    spec = workspace_grid(DEFAULT_WORKSPACE)  # 1 cm cells from (0, 0, 0.05)
    P = np.array(
        [
            [0.123, 0.456, 0.2001, 1.0, 0.0, 0.0],  # cell ix 12, iy 45, iz 15
            [0.1299, 0.4501, 0.209, 0.0, 1.0, 0.5],  # same cell
            [0.999, 0.499, 0.449, 0.2, 0.2, 0.2],  # last cell
            [np.nan, 0.1, 0.1, 1, 1, 1],
            [0.5, 0.2, 0.03, 1, 1, 1],  # below the workspace bottom: the bench, dropped
            [1.0, 0.2, 0.2, 1, 1, 1],  # on the upper face: outside
        ],
        np.float32,
    )
    for fn in (voxelise, voxelise_numpy):
        g, n = fn(P, spec)
        assert g.shape == (4, 40, 50, 100)
        assert n == 3
        assert g[0].sum() == 2  # two occupied cells
        assert g[0, 15, 45, 12] == 1.0
        np.testing.assert_allclose(g[1:, 15, 45, 12], [0.5, 0.5, 0.25], atol=1e-6)
        assert g[0, 39, 49, 99] == 1.0
        np.testing.assert_allclose(g[1:, 39, 49, 99], [0.2, 0.2, 0.2], atol=1e-6)


def test_log_count_and_numba_matches_numpy_on_random_cloud() -> None:
    rng = np.random.default_rng(1)
    P = rng.uniform(-0.1, 1.1, (20000, 6)).astype(np.float32)
    P[:, 2] = rng.uniform(0.0, 0.5, 20000)
    P[::7, 1] = np.nan
    spec = crop_grid((0.5, 0.25), (0.3, 0.3, 0.4), 0.05, (60, 60, 80))
    for mode in ("occupancy", "log_count", "rel_count"):
        a, na = voxelise(P, spec, mode)
        b, nb = voxelise_numpy(P, spec, mode)
        assert na == nb > 0
        np.testing.assert_allclose(a, b, atol=1e-5)
    same_cell = np.tile(np.array([[0.5, 0.25, 0.1, 1, 1, 1]], np.float32), (32, 1))
    g, _ = voxelise(same_cell, spec, "log_count")
    assert g[0].max() == pytest.approx(1.0)  # 32 points saturate log_count


def test_rel_count_does_not_change_with_density() -> None:
    spec = crop_grid((0.5, 0.25), (0.3, 0.3, 0.4), 0.05, (60, 60, 80))
    cells = np.array([[0.41, 0.21, 0.11], [0.45, 0.25, 0.15], [0.52, 0.30, 0.20]], np.float32)
    counts = (8, 16, 64)  # points per cell: the median non-empty count is 16

    def cloud(scale: int) -> np.ndarray:
        rows = [np.tile(np.r_[c, 0.5, 0.5, 0.5], (n // scale, 1)) for c, n in zip(cells, counts)]
        return np.vstack(rows).astype(np.float32)

    full, _ = voxelise(cloud(1), spec, "rel_count")
    quarter, _ = voxelise(cloud(4), spec, "rel_count")
    np.testing.assert_allclose(full[0], quarter[0], atol=1e-6)  # n / median is the same
    assert sorted(full[0][full[0] > 0].round(4)) == pytest.approx(
        np.round(np.minimum(np.log1p(np.array([0.5, 1.0, 4.0])) / np.log1p(8.0), 1.0), 4)
    )
    log_full, _ = voxelise(cloud(1), spec, "log_count")
    log_quarter, _ = voxelise(cloud(4), spec, "log_count")
    assert not np.allclose(log_full[0], log_quarter[0])  # the absolute count does change


def test_crop_grid_cells_are_finer_for_smaller_boxes() -> None:
    big = crop_grid((0.5, 0.2), (0.3, 0.3, 0.4), 0.05, (60, 60, 80))
    small = crop_grid((0.5, 0.2), (0.15, 0.15, 0.2), 0.05, (60, 60, 80))
    assert big.cell_m == pytest.approx((0.005, 0.005, 0.005))
    assert small.cell_m == pytest.approx((0.0025, 0.0025, 0.0025))
    assert big.tensor_shape == small.tensor_shape == (4, 80, 60, 60)
    # the box is centred on the estimate: its centre point is in the middle cells
    c = big.cell_of(np.array([[0.5 + 1e-4, 0.2 + 1e-4, 0.0612]]))[0]
    assert tuple(c) == (30, 30, 2)


def test_points_to_base_and_select() -> None:
    T = T_from_xyz_yaw(0.1, 0.2, 0.3, np.pi / 2)
    P = np.array([[1.0, 0.0, 0.0, 0.1, 0.2, 0.3], [np.nan, 0, 0, 0, 0, 0]], np.float32)
    Pb = points_to_base(P, T)
    np.testing.assert_allclose(Pb[0], [0.1, 1.2, 0.3, 0.1, 0.2, 0.3], atol=1e-6)
    assert np.isnan(Pb[1, 0])
    assert len(select_in_box(Pb, (0, 0, 0), (1, 2, 1))) == 1


def test_bad_input_is_refused() -> None:
    spec = workspace_grid(DEFAULT_WORKSPACE)
    with pytest.raises(CloudError, match="expected an"):
        voxelise(np.zeros((5, 4), np.float32), spec)
    with pytest.raises(ConfigError, match="count_mode"):
        voxelise(np.zeros((5, 6), np.float32), spec, "density")
    with pytest.raises(CloudError):
        points_to_base(np.zeros((3,)), np.eye(4))


def test_points_to_base_in_box_matches_the_two_step_version() -> None:
    rng = np.random.default_rng(4)
    P = rng.uniform(-1, 1, (5000, 6)).astype(np.float32)
    P[::9, 0] = np.nan
    T = T_from_xyz_yaw(0.4, 0.1, 0.2, 0.7)
    a = points_to_base_in_box(P, T, (0, 0, 0.05), (1, 0.5, 0.45))
    b = select_in_box(points_to_base(P, T), (0, 0, 0.05), (1, 0.5, 0.45))
    assert len(a) == len(b) > 0
    np.testing.assert_allclose(a, b, atol=1e-6)
