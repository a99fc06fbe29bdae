"""The workspace: the box of the base frame that posevox looks at."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from posevox.errors import ConfigError

__all__ = ["BENCH_SIZE_M", "DEFAULT_WORKSPACE", "Workspace"]

# The paper's workbench: a 1.0 m x 0.5 m white board, base origin at a corner, x along 1 m.
BENCH_SIZE_M = (1.0, 0.5)


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box in the base frame.

    Attributes:
        min_m: the lower corner (x, y, z) in metres, base frame.
        max_m: the upper corner (x, y, z) in metres, base frame.
    """

    min_m: tuple[float, float, float] = (0.0, 0.0, 0.05)
    max_m: tuple[float, float, float] = (1.0, 0.5, 0.45)

    def __post_init__(self) -> None:
        if len(self.min_m) != 3 or len(self.max_m) != 3:
            raise ConfigError(f"workspace: min_m and max_m need 3 values, got {self}")
        if not all(np.isfinite(self.min_m)) or not all(np.isfinite(self.max_m)):
            raise ConfigError(f"workspace: bounds must be finite, got {self}")
        if any(hi <= lo for lo, hi in zip(self.min_m, self.max_m)):
            raise ConfigError(f"workspace: max_m must exceed min_m on every axis, got {self}")

    @property
    def size_m(self) -> tuple[float, float, float]:
        """The box size (x, y, z) in metres."""
        return (
            self.max_m[0] - self.min_m[0],
            self.max_m[1] - self.min_m[1],
            self.max_m[2] - self.min_m[2],
        )

    def contains(self, points_b: NDArray[np.floating]) -> NDArray[np.bool_]:
        """A mask of the (N, 3) base-frame points inside the box (NaN points are outside)."""
        lo = np.asarray(self.min_m)
        hi = np.asarray(self.max_m)
        with np.errstate(invalid="ignore"):
            return np.all((points_b >= lo) & (points_b < hi), axis=1)

    def to_json(self) -> dict[str, list[float]]:
        """The ``workspace`` entry of dataset.json."""
        return {"min_m": list(self.min_m), "max_m": list(self.max_m)}


# The paper's workspace: 100 x 50 x 40 cm above the bench, its bottom 5 cm above the surface.
DEFAULT_WORKSPACE = Workspace()
