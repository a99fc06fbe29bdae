"""The occupied-cell voxeliser: both of its ways (sorting few points, a table over the grid for
many) give the dense voxeliser's grid to the bit, whatever the clutter around the grid."""

from __future__ import annotations

import numpy as np
import pytest

from posevox.voxels import COUNT_MODES, crop_grid, voxelise, workspace_grid
from posevox.voxels.sparse import TABLE_CELLS_PER_POINT, voxelise_sparse
from posevox.workspace import DEFAULT_WORKSPACE


def _cloud(n: int, seed: int) -> np.ndarray:
    """``n`` points over and around the workspace (a third outside it, some NaN), clustered so
    that cells hold many points each (as a real table's do), with random colours."""
    rng = np.random.default_rng(seed)
    centres = rng.uniform([-0.1, -0.1, 0.0], [1.1, 0.6, 0.5], (40, 3))
    P = centres[rng.integers(0, 40, n)] + rng.normal(0, 0.01, (n, 3))
    P[rng.random(n) < 0.02] = np.nan
    return np.c_[P, rng.random((n, 3))].astype(np.float32)


@pytest.mark.parametrize("n", [50, 3000, 40_000])
@pytest.mark.parametrize("mode", COUNT_MODES)
def test_sparse_cells_are_the_dense_grid_to_the_bit(n: int, mode: str) -> None:
    P = _cloud(n, seed=n)
    for spec in (workspace_grid(DEFAULT_WORKSPACE),
                 crop_grid((0.5, 0.2), (0.3, 0.3, 0.2), 0.05, (60, 60, 40))):
        g = voxelise_sparse(P, spec, mode)
        dense, n_in = voxelise(P, spec, mode)
        assert g.n_in == n_in
        assert np.array_equal(g.dense(), dense)
        assert np.all(np.diff(g.cells) > 0)  # column by column, each from the bottom up
        assert len(g.cells) == int((dense[0] > 0).sum())


def test_both_ways_are_taken_and_agree() -> None:
    spec = workspace_grid(DEFAULT_WORKSPACE)
    n_cells = int(np.prod(spec.shape_xyz))
    few = _cloud(n_cells // TABLE_CELLS_PER_POINT - 10, seed=1)  # sorted
    many = _cloud(n_cells // TABLE_CELLS_PER_POINT + 10, seed=1)  # the table
    for P in (few, many):
        g = voxelise_sparse(P, spec, "rel_count")
        assert np.array_equal(g.dense(), voxelise(P, spec, "rel_count")[0])


def test_a_cloud_outside_the_grid_gives_no_cell() -> None:
    P = _cloud(5000, seed=2)
    P[:, 2] = 2.0  # all above the workspace
    g = voxelise_sparse(P, workspace_grid(DEFAULT_WORKSPACE), "log_count")
    assert g.n_in == 0 and len(g.cells) == 0 and g.feats.shape == (0, 4)
