"""The paper's seeded random train / validation / test split.

The paper splits 1000 samples into 600 training, 200 validation and 200 test samples. For ``n``
samples posevox keeps the 60 / 20 / 20 proportions: ``n_val = n_test = floor(0.2 n + 0.5)`` (round
half up), ``n_train = n - n_val - n_test``; where ``n >= 3`` each split gets at least one sample
(taken from train). The samples are shuffled by ``numpy.random.default_rng(seed).permutation(n)``;
the first ``n_train`` of the permutation are train, the next ``n_val`` val, the rest test. The same
``n`` and ``seed`` give the same split on every machine (NumPy's PCG64 stream is fixed).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from posevox.errors import InputError

__all__ = ["random_split", "split_sizes"]


def split_sizes(n: int) -> tuple[int, int, int]:
    """The (train, val, test) sizes of the paper's split for ``n`` samples (1000: 600/200/200)."""
    if n < 0:
        raise InputError(f"split: the number of samples must be >= 0, got {n}")
    n_val = n_test = math.floor(0.2 * n + 0.5)
    if n >= 3:
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    return n - n_val - n_test, n_val, n_test


def random_split(n: int, seed: int = 0) -> dict[str, NDArray[np.int64]]:
    """The seeded random split of ``range(n)``: sorted int64 indices for train, val and test."""
    n_train, n_val, _ = split_sizes(n)
    perm = np.random.default_rng(seed).permutation(n).astype(np.int64)
    return {
        "train": np.sort(perm[:n_train]),
        "val": np.sort(perm[n_train : n_train + n_val]),
        "test": np.sort(perm[n_train + n_val :]),
    }
