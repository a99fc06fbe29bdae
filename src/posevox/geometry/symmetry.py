"""Whether an object is a body of revolution about a vertical axis, and where that axis stands.

A tin can, a bowl without a handle, a cylindrical bottle: turned about their axis they look the
same, so no camera can see their yaw (a print on the label at most). Their frame's origin need
not lie on that axis (the YCB soup can's scan has it 8.5 cm off), and then the origin moves with
a yaw nobody can see: a network asked for the origin must guess. The axis does not move, so a
run learns the axis instead (``TrainConfig.position``) and reports the yaw as free.

The test works on points of the object in its own frame (a run's reference cloud, fused from
its training views, or a mesh's surface samples), z up: the axis is the least-squares circle
centre shared by every horizontal slice (one radius per slice, Kasa's algebraic fit); then, in
each slice and each of ``sectors`` directions round that axis, the outer radius (the 95th
percentile of the points' distances). A body of revolution has the same outer radius in every
direction of a slice: the 90th percentile of the deviations from the slice's median is under
``tol_m``. A handle, a spout, a flat side or corners give centimetres (the YCB mug 12 mm, the
mustard bottle 11, the cracker box 26; the soup can 0.8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from posevox.errors import InputError

__all__ = ["RevolutionFit", "revolution_axis"]

MIN_POINTS = 200


@dataclass(frozen=True)
class RevolutionFit:
    """The axis fit of :func:`revolution_axis`.

    Attributes:
        axis_xy_o: (x, y) of the vertical axis in the object frame (metres).
        deviation_p90_m: the 90th percentile of the outer radius's deviation round the axis
            (metres): about the sensor noise for a body of revolution.
        deviation_max_m: the largest such deviation.
        coverage: the share of (slice, direction) cells that held enough points to judge.
        symmetric: ``deviation_p90_m <= tol_m`` and ``coverage >= min_coverage``.
        tol_m: the tolerance it was judged with.
    """

    axis_xy_o: tuple[float, float]
    deviation_p90_m: float
    deviation_max_m: float
    coverage: float
    symmetric: bool
    tol_m: float

    def to_json(self) -> dict[str, object]:
        return {"axis_xy_o_m": [round(v, 6) for v in self.axis_xy_o],
                "deviation_p90_mm": round(1000 * self.deviation_p90_m, 2),
                "deviation_max_mm": round(1000 * self.deviation_max_m, 2),
                "coverage": round(self.coverage, 3), "symmetric": self.symmetric,
                "tol_mm": round(1000 * self.tol_m, 2)}

    def describe(self) -> str:
        what = "a body of revolution" if self.symmetric else "not a body of revolution"
        return (f"{what}: axis at ({100 * self.axis_xy_o[0]:.1f}, {100 * self.axis_xy_o[1]:.1f})"
                f" cm in the object frame, outer radius varies {1000 * self.deviation_p90_m:.1f}"
                f" mm round it (90th percentile; tolerance {1000 * self.tol_m:.1f} mm)")


def revolution_axis(
    points_o: ArrayLike,
    *,
    slice_m: float = 0.01,
    sectors: int = 12,
    tol_m: float = 0.003,
    min_coverage: float = 0.8,
    floor_m: float = 0.01,
) -> RevolutionFit:
    """Fit a vertical axis to an object's points and judge whether it is a body of revolution.

    Args:
        points_o: (N, 3+) points of the object in its own frame, metres, z up (z = 0 on the
            bench).
        slice_m: the height of the horizontal slices.
        sectors: directions round the axis in which the outer radius is compared.
        tol_m: the largest 90th percentile of the outer radius's deviation for a body of
            revolution (the sensor's noise and the fusion's blur stay under it).
        min_coverage: the share of (slice, direction) cells with points needed to judge.
        floor_m: points below this height are left out (the bench's band, a foot's shadow).

    Raises:
        InputError: fewer than :data:`MIN_POINTS` finite points above ``floor_m``.
    """
    P = np.asarray(points_o, np.float64)
    if P.ndim != 2 or P.shape[1] < 3:
        raise InputError(f"revolution_axis: points must be (N, 3+), got {P.shape}")
    P = P[np.all(np.isfinite(P[:, :3]), axis=1) & (P[:, 2] >= floor_m), :3]
    if len(P) < MIN_POINTS:
        raise InputError(f"revolution_axis: {len(P)} points above {floor_m} m "
                         f"(< {MIN_POINTS}): too few to judge a shape")
    k = np.floor((P[:, 2] - P[:, 2].min()) / slice_m).astype(np.int64)
    slices, idx = np.unique(k, return_inverse=True)
    # x^2 + y^2 = 2 cx x + 2 cy y + c_k: one centre, one radius per slice, linear in the unknowns
    A = np.zeros((len(P), 2 + len(slices)))
    A[:, 0], A[:, 1] = 2 * P[:, 0], 2 * P[:, 1]
    A[np.arange(len(P)), 2 + idx] = 1.0
    sol = np.linalg.lstsq(A, (P[:, :2] ** 2).sum(axis=1), rcond=None)[0]
    cx, cy = float(sol[0]), float(sol[1])
    r = np.hypot(P[:, 0] - cx, P[:, 1] - cy)
    turn = (np.arctan2(P[:, 1] - cy, P[:, 0] - cx) + math.pi) / (2 * math.pi)
    s = (turn * sectors).astype(np.int64) % sectors
    outer = np.full((len(slices), sectors), np.nan)
    cell = idx * sectors + s
    order = np.argsort(cell, kind="stable")
    bounds = np.searchsorted(cell[order], np.arange(len(slices) * sectors + 1))
    for c in range(len(slices) * sectors):
        sel = order[bounds[c]:bounds[c + 1]]
        if len(sel) >= 5:
            outer.flat[c] = np.percentile(r[sel], 95)
    coverage = float(np.isfinite(outer).mean())
    full = np.isfinite(outer).sum(axis=1) >= max(3, sectors // 2)
    if not full.any():
        return RevolutionFit((cx, cy), math.inf, math.inf, coverage, False, tol_m)
    rows = outer[full]
    dev = np.abs(rows - np.nanmedian(rows, axis=1, keepdims=True))
    dev = dev[np.isfinite(dev)]
    p90, top = float(np.percentile(dev, 90)), float(dev.max())
    return RevolutionFit((cx, cy), p90, top, coverage,
                         bool(p90 <= tol_m and coverage >= min_coverage), tol_m)
