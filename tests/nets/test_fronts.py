"""The nets' first layers from the occupied cells (posevox.voxels.sparse, posevox.nets.fronts):
the cells are the dense grid's to the bit, and the nets read from them what they read from the
dense grid, to float rounding."""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import pytest
import torch

from posevox.errors import CloudError, ConfigError
from posevox.nets import FastRotationNet, FastTranslationNet
from posevox.nets.inference import for_inference
from posevox.voxels import COUNT_MODES, GridSpec, voxelise
from posevox.voxels.sparse import voxelise_sparse


def _cloud(rng: np.random.Generator, n: int, lo: tuple[float, ...], hi: tuple[float, ...]
           ) -> np.ndarray:
    """(n, 6) points in and around a box, clustered (an object) with a few strays and NaNs."""
    lo_, hi_ = np.asarray(lo), np.asarray(hi)
    centre = lo_ + (hi_ - lo_) * rng.uniform(0.3, 0.7, 3)
    P = np.empty((n, 6), np.float32)
    P[:, :3] = centre + rng.normal(0.0, 0.15, (n, 3)) * (hi_ - lo_)
    P[:, 3:] = rng.uniform(0, 1, (n, 3))
    P[rng.uniform(size=n) < 0.05, :3] = np.nan
    return P


@pytest.mark.parametrize("mode", COUNT_MODES)
def test_the_cells_are_the_dense_grid_to_the_bit(mode: str) -> None:
    rng = np.random.default_rng(0)
    spec = GridSpec((0.1, -0.2, 0.05), (0.5, 0.3, 0.2), (25, 15, 8))
    for n in (0, 1, 500, 5000):
        P = _cloud(rng, n, spec.min_m, tuple(a + b for a, b in zip(spec.min_m, spec.size_m)))
        dense, n_in = voxelise(P, spec, mode)
        sg = voxelise_sparse(P, spec, mode)
        assert sg.n_in == n_in and np.array_equal(sg.dense(), dense)
        assert np.all(np.diff(sg.cells) > 0)  # column by column, bottom up, each cell once
        assert len(sg.cells) == int((dense[0] > 0).sum())
    with pytest.raises(ConfigError, match="count_mode"):
        voxelise_sparse(P, spec, "nope")
    with pytest.raises(CloudError, match="XYZRGB"):
        voxelise_sparse(P[:, :4], spec, mode)


N = TypeVar("N", bound=torch.nn.Module)


def _perturbed(net: N, seed: int) -> N:
    """Weights and BatchNorm statistics far from their initial values (biases that are not
    zero, so that an empty patch gives a vector of its own)."""
    g = torch.Generator().manual_seed(seed)
    for m in net.modules():
        if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d, torch.nn.BatchNorm3d)):
            assert m.running_mean is not None and m.running_var is not None
            m.running_mean.uniform_(-0.5, 0.5, generator=g)
            m.running_var.uniform_(0.5, 2.0, generator=g)
            m.weight.data.uniform_(0.5, 1.5, generator=g)
            m.bias.data.uniform_(-0.3, 0.3, generator=g)
        elif isinstance(m, (torch.nn.Conv3d, torch.nn.Conv2d)) and m.bias is not None:
            m.bias.data.uniform_(-0.3, 0.3, generator=g)
    return net.eval()


def test_the_translation_net_reads_the_cells_as_the_grid() -> None:
    spec = GridSpec((0.0, 0.0, 0.05), (0.48, 0.32, 0.16), (24, 16, 8))
    fused = for_inference(_perturbed(FastTranslationNet(spec, width=8, null=True), 1))
    rng = np.random.default_rng(1)
    hi = tuple(a + b for a, b in zip(spec.min_m, spec.size_m))
    clouds = [_cloud(rng, n, spec.min_m, hi) for n in (300, 2000, 0)]
    dense = np.stack([voxelise(P, spec, "log_count")[0] for P in clouds])
    cells = [voxelise_sparse(P, spec, "log_count") for P in clouds]
    with torch.no_grad():
        a, b = fused(torch.from_numpy(dense)), fused.forward_cells(cells)
    assert a.keys() == b.keys() == {"heat", "offset", "null"}
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-5)
    # the front alone: an empty grid's map is the same vector in every column, and not zero
    front = fused.front_cells(cells)
    assert front.shape == (3, 8, 16, 24)
    assert np.ptp(front[2].reshape(8, -1), axis=1).max() == 0 and front[2].any()


def test_the_rotation_net_reads_the_cells_as_the_crop() -> None:
    spec = GridSpec((0.2, 0.1, 0.05), (0.12, 0.12, 0.16), (12, 12, 16))
    fused = for_inference(_perturbed(FastRotationNet((12, 12, 16), width=8, fc=32), 2))
    rng = np.random.default_rng(2)
    hi = tuple(a + b for a, b in zip(spec.min_m, spec.size_m))
    clouds = [_cloud(rng, n, spec.min_m, hi) for n in (150, 1500, 0)]
    dense = np.stack([voxelise(P, spec, "log_count")[0] for P in clouds])
    cells = [voxelise_sparse(P, spec, "log_count") for P in clouds]
    with torch.no_grad():
        a, b = fused(torch.from_numpy(dense)), fused.forward_cells(cells)
    assert a.keys() == b.keys() == {"logits", "offset", "dxy_cm"}
    for k in a:
        torch.testing.assert_close(b[k], a[k], rtol=1e-5, atol=1e-5)
    y, top = fused.front_cells(cells)
    assert y.shape == (3, 4 * 4, 6, 6)  # 4 depth blocks of C1 = 4 and top.shape == (3, 1, 6, 6)
    occupied = (dense[:, 0].max(axis=1) > 0).reshape(3, 6, 2, 6, 2).max(axis=(2, 4))
    assert np.array_equal(top[:, 0] > 0, occupied)
