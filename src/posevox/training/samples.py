"""Per-sample base-frame points (cached), augmentations and the training batches of both stages."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_path
from posevox.errors import DatasetError
from posevox.progress import tqdm
from posevox.training.config import AugmentConfig
from posevox.voxels import points_to_base_in_box
from posevox.workspace import Workspace

__all__ = ["PointSet", "augment_points", "auto_crop_box", "concat_point_sets", "load_point_set"]


@dataclass
class PointSet:
    """Base-frame points inside the workspace of a list of dataset samples.

    Attributes:
        indices: (n,) dataset sample indices.
        points: (M, 6) float32 base-frame XYZRGB, the samples' points one after the other.
        offsets: (n + 1,) sample i's points are ``points[offsets[i]:offsets[i + 1]]``.
        xy_m: (n, 2) true x, y (metres, base frame); yaw_deg: (n,) true yaw (degrees).
    """

    indices: NDArray[np.int64]
    points: NDArray[np.float32]
    offsets: NDArray[np.int64]
    xy_m: NDArray[np.float64]
    yaw_deg: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.indices)

    def cloud(self, i: int) -> NDArray[np.float32]:
        """(N_i, 6) points of the i-th sample of the set."""
        return self.points[self.offsets[i] : self.offsets[i + 1]]


def concat_point_sets(sets: list[PointSet]) -> PointSet:
    """One :class:`PointSet` of several (e.g. of datasets from other cameras), in order; one set
    is returned as it is. ``indices`` stay each dataset's own sample indices."""
    if not sets:
        raise DatasetError("no point sets to concatenate")
    if len(sets) == 1:
        return sets[0]
    starts = np.cumsum([0] + [len(s.points) for s in sets[:-1]])
    offsets = np.concatenate(
        [sets[0].offsets[:1]] + [s.offsets[1:] + st for s, st in zip(sets, starts)]
    ).astype(np.int64)
    return PointSet(
        np.concatenate([s.indices for s in sets]),
        np.concatenate([s.points for s in sets]).astype(np.float32, copy=False),
        offsets,
        np.concatenate([s.xy_m for s in sets]),
        np.concatenate([s.yaw_deg for s in sets]),
    )


def _cache_key(ds: Any, indices: NDArray[np.int64], workspace: Workspace) -> str:
    labels = Path(ds.root) / "labels.csv"
    st = labels.stat()
    blob = json.dumps(
        {
            "root": str(Path(ds.root).resolve()),
            "labels": [st.st_size, st.st_mtime_ns],
            "T_c2b": np.asarray(ds.info.T_c2b).round(9).tolist(),
            "workspace": workspace.to_json(),
            "indices": indices.tolist(),
            "version": 1,
        },
        sort_keys=True,
    )
    return hashlib.sha1(blob.encode()).hexdigest()[:16]


def load_point_set(
    ds: Any,
    indices: NDArray[np.int64],
    workspace: Workspace,
    cache_dir: Path | None,
    *,
    desc: str = "cache",
) -> PointSet:
    """Read the samples ``indices`` of a :class:`posevox.data.Dataset`, move them to the base frame
    and keep the points inside ``workspace``; cached as one npz in ``cache_dir`` (keyed by the
    dataset path, labels.csv size and time, T_c2b, workspace and indices), so that epochs and
    reruns do not decode images again. The cache is never the only copy: it is rebuilt at will.
    """
    indices = np.asarray(indices, np.int64)
    key = _cache_key(ds, indices, workspace)
    path = None if cache_dir is None else Path(cache_dir) / f"points_{key}.npz"
    xy = np.array([[ds.samples[i].x_m, ds.samples[i].y_m] for i in indices], np.float64).reshape(
        -1, 2
    )
    yaw = np.array([ds.samples[i].yaw_deg for i in indices], np.float64)
    if path is not None and path.exists():
        try:
            with np.load(path) as z:
                return PointSet(indices, z["points"], z["offsets"], xy, yaw)
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache is rebuilt below
    chunks = []
    offsets = [0]
    for i in tqdm(indices, desc=desc, leave=False, disable=len(indices) < 50):
        cloud = ds.load_cloud(int(i))
        P = points_to_base_in_box(cloud.points, ds.info.T_c2b, workspace.min_m, workspace.max_m)
        chunks.append(P)
        offsets.append(offsets[-1] + len(P))
    if not chunks:
        raise DatasetError(f"{ds.root}: no samples for {desc}")
    points = np.concatenate(chunks).astype(np.float32)
    offs = np.asarray(offsets, np.int64)
    if path is not None:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, points=points, offsets=offs)
    return PointSet(indices, points, offs, xy, yaw)


def augment_points(
    P: NDArray[np.float32],
    rng: np.random.Generator,
    aug: AugmentConfig,
    centre_xy_m: NDArray[np.float64],
    *,
    rotate_deg: float = 0.0,
    shift_xy_m: NDArray[np.float64] | None = None,
) -> NDArray[np.float32]:
    """An augmented copy of (N, 6) base-frame points.

    Rotates by ``rotate_deg`` about the vertical axis through ``centre_xy_m``, shifts by
    ``shift_xy_m``, then drops a random share of points, adds xyz noise and jitters colour.
    """
    Q = P.copy()
    if rotate_deg != 0.0:
        a = np.radians(rotate_deg)
        c, s = np.cos(a), np.sin(a)
        dx = Q[:, 0] - centre_xy_m[0]
        dy = Q[:, 1] - centre_xy_m[1]
        Q[:, 0] = centre_xy_m[0] + c * dx - s * dy
        Q[:, 1] = centre_xy_m[1] + s * dx + c * dy
    if shift_xy_m is not None:
        Q[:, 0] += shift_xy_m[0]
        Q[:, 1] += shift_xy_m[1]
    if aug.dropout_max > 0 and len(Q):
        keep = rng.random(len(Q)) >= rng.uniform(0.0, aug.dropout_max)
        Q = Q[keep]
    if aug.xyz_noise_m > 0 and len(Q):
        Q[:, :3] += rng.normal(0.0, aug.xyz_noise_m, (len(Q), 3)).astype(np.float32)
    if (aug.colour_gain > 0 or aug.colour_offset > 0) and len(Q):
        gain = 1.0 + rng.uniform(-aug.colour_gain, aug.colour_gain, 3)
        off = rng.uniform(-aug.colour_offset, aug.colour_offset)
        Q[:, 3:] = np.clip(Q[:, 3:] * gain.astype(np.float32) + np.float32(off), 0.0, 1.0)
    return Q


def auto_crop_box(
    ps: PointSet, z_min_m: float, margin_m: float = 0.03
) -> tuple[float, float, float]:
    """A crop box (x, y, z metres) sized from the object in the training samples.

    The horizontal radius is the 95th percentile of the points' distance from the true position
    (points within 0.25 m, so that other objects count little), the median over samples, plus
    ``margin_m`` for stage 1's error; the side is clipped to [0.15, 0.30] m (the paper: 0.30 m,
    0.15 m for a small mug). The height is the 99th percentile of z above ``z_min_m`` plus 2 cm,
    clipped to [0.10, 0.40] m.
    """
    radii = []
    tops = []
    for i in range(len(ps)):
        P = ps.cloud(i)
        d = np.hypot(P[:, 0] - ps.xy_m[i, 0], P[:, 1] - ps.xy_m[i, 1])
        near = d < 0.25
        if near.sum() < 10:
            continue
        radii.append(np.percentile(d[near], 95))
        tops.append(np.percentile(P[near, 2], 99) - z_min_m)
    if not radii:
        return (0.30, 0.30, 0.40)
    side = float(np.clip(np.ceil((2 * (np.median(radii) + margin_m)) * 100) / 100, 0.15, 0.30))
    height = float(np.clip(np.ceil((np.median(tops) + 0.02) * 100) / 100, 0.10, 0.40))
    return (round(side, 3), round(side, 3), round(height, 3))  # float32 percentiles: 0.2000000030
