"""The paper's seeded random split: sizes, determinism, disjointness."""

from __future__ import annotations

import numpy as np
import pytest

from posevox.data import random_split, split_sizes
from posevox.errors import InputError


def test_paper_sizes() -> None:
    assert split_sizes(1000) == (600, 200, 200)
    assert split_sizes(100) == (60, 20, 20)
    assert split_sizes(10) == (6, 2, 2)
    assert split_sizes(7) == (5, 1, 1)  # 0.2 * 7 = 1.4 rounds to 1
    assert split_sizes(3) == (1, 1, 1) and split_sizes(2) == (2, 0, 0)
    assert split_sizes(12) == (8, 2, 2)
    assert split_sizes(13) == (7, 3, 3)  # 2.6 rounds to 3


@pytest.mark.parametrize("n", range(0, 60))
def test_every_split_non_empty_from_three(n: int) -> None:
    sizes = split_sizes(n)
    assert sum(sizes) == n and min(sizes) >= 0
    if n >= 3:
        assert min(sizes) >= 1
    assert abs(sizes[1] - 0.2 * n) <= 1 and abs(sizes[2] - 0.2 * n) <= 1


def test_split_is_a_seeded_partition() -> None:
    a = random_split(1000, seed=0)
    b = random_split(1000, seed=0)
    c = random_split(1000, seed=1)
    assert [len(a[k]) for k in ("train", "val", "test")] == [600, 200, 200]
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
        assert np.all(np.diff(a[k]) > 0)
    assert not np.array_equal(a["test"], c["test"])
    np.testing.assert_array_equal(np.sort(np.concatenate(list(a.values()))), np.arange(1000))
    # Pinned: the documented recipe (PCG64 permutation, train first) must not drift silently.
    assert a["test"][:5].tolist() == [1, 3, 7, 11, 16]
    small = random_split(10, seed=0)
    assert small["val"].tolist() == [0, 9] and small["test"].tolist() == [1, 8]
    with pytest.raises(InputError):
        split_sizes(-1)
