"""Per-sample base-frame points (cached), augmentations and the training batches of both stages."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox._io import atomic_path
from posevox.config import config_to_dict
from posevox.errors import DatasetError
from posevox.frames import T_plane_to_xy, invert
from posevox.progress import tqdm
from posevox.training.config import AugmentConfig, LevelConfig
from posevox.voxels import points_to_base_in_box
from posevox.workspace import Workspace

__all__ = [
    "PointSet",
    "augment_points",
    "auto_crop_box",
    "change_object",
    "concat_point_sets",
    "load_point_set",
    "move_label",
    "object_radius",
    "plane_error_T",
    "remove_object",
]


@dataclass
class PointSet:
    """Base-frame points of a list of dataset samples: the workspace and, below its floor, the
    bench band (see ``AugmentConfig.bench_band_m``).

    Attributes:
        indices: (n,) dataset sample indices.
        points: (M, 6) float32 base-frame XYZRGB, the samples' points one after the other.
        offsets: (n + 1,) sample i's points are ``points[offsets[i]:offsets[i + 1]]``.
        xy_m: (n, 2) true x, y (metres, base frame); yaw_deg: (n,) true yaw (degrees); NaN for
            a scene without the object.
        present: (n,) whether the object is in the scene (None: all).
        camera_b: (n, 3) the camera's optical centre, base frame (None: unknown).
        axis_b: (n, 3) its optical axis (unit), base frame (None: unknown).
        band_stride: (n,) the points below the workspace floor were kept every k-th (None: 1).
        level_dz_m, level_tilt_deg: (n,) the re-levelling applied to each sample (NaN where
            none was; None: not levelled).
    """

    indices: NDArray[np.int64]
    points: NDArray[np.float32]
    offsets: NDArray[np.int64]
    xy_m: NDArray[np.float64]
    yaw_deg: NDArray[np.float64]
    present: NDArray[np.bool_] | None = None
    camera_b: NDArray[np.float64] | None = None
    axis_b: NDArray[np.float64] | None = None
    band_stride: NDArray[np.int64] | None = None
    level_dz_m: NDArray[np.float64] | None = None
    level_tilt_deg: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        n = len(self.indices)
        if self.present is None:
            self.present = np.asarray(np.isfinite(self.xy_m).all(axis=-1), bool)
        if self.band_stride is None:
            self.band_stride = np.ones(n, np.int64)

    def __len__(self) -> int:
        return len(self.indices)

    def cloud(self, i: int) -> NDArray[np.float32]:
        """(N_i, 6) points of the i-th sample of the set."""
        return self.points[self.offsets[i] : self.offsets[i + 1]]

    @property
    def positives(self) -> NDArray[np.int64]:
        """Positions (into the set) of the samples with the object."""
        assert self.present is not None
        return np.flatnonzero(self.present).astype(np.int64)

    def subset(self, rows: NDArray[np.int64]) -> PointSet:
        """The samples at positions ``rows``, in that order (their points copied)."""
        rows = np.asarray(rows, np.int64)
        sizes = self.offsets[rows + 1] - self.offsets[rows]
        offs = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        pts = (
            np.concatenate([self.cloud(int(r)) for r in rows])
            if len(rows)
            else self.points[:0]
        )

        def take(a: Any) -> Any:
            return None if a is None else a[rows]

        return PointSet(
            self.indices[rows], pts, offs, self.xy_m[rows], self.yaw_deg[rows],
            take(self.present), take(self.camera_b), take(self.axis_b), take(self.band_stride),
            take(self.level_dz_m), take(self.level_tilt_deg),
        )


    def above(self, z_m: float) -> PointSet:
        """The same samples with only their points at or above ``z_m`` (base frame, metres):
        the workspace without the cached bench band below its floor."""
        keep = self.points[:, 2] >= z_m
        c = np.concatenate([[0], np.cumsum(keep)])
        offs = (c[self.offsets] - c[self.offsets[0]]).astype(np.int64)
        return replace(self, points=self.points[keep], offsets=offs)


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

    def cat(name: str, fill: float) -> Any:
        parts = [getattr(s, name) for s in sets]
        if all(p is None for p in parts):
            return None
        shape = {"camera_b": (3,), "axis_b": (3,)}.get(name, ())
        return np.concatenate(
            [p if p is not None else np.full((len(s), *shape), fill) for p, s in zip(parts, sets)]
        )

    return PointSet(
        np.concatenate([s.indices for s in sets]),
        np.concatenate([s.points for s in sets]).astype(np.float32, copy=False),
        offsets,
        np.concatenate([s.xy_m for s in sets]),
        np.concatenate([s.yaw_deg for s in sets]),
        np.concatenate([s.present for s in sets if s.present is not None]),
        cat("camera_b", np.nan),
        cat("axis_b", np.nan),
        np.concatenate([s.band_stride for s in sets if s.band_stride is not None]),
        cat("level_dz_m", np.nan),
        cat("level_tilt_deg", np.nan),
    )


def _cache_key(
    ds: Any, indices: NDArray[np.int64], workspace: Workspace, extra: dict[str, Any]
) -> str:
    labels = Path(ds.root) / "labels.csv"
    st = labels.stat()
    blob = json.dumps(
        {
            "root": str(Path(ds.root).resolve()),
            "labels": [st.st_size, st.st_mtime_ns],
            "T_c2b": np.asarray(ds.info.T_c2b).round(9).tolist(),
            "workspace": workspace.to_json(),
            "indices": indices.tolist(),
            # 2: the bench band below the floor, re-levelling, labels and camera cached
            "version": 2,
            **extra,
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
    bench_band_m: float = 0.0,
    bench_max_points: int = 6000,
    level: LevelConfig | None = None,
) -> PointSet:
    """Read the samples ``indices`` of a :class:`posevox.data.Dataset`, move them to the base
    frame, re-level them and keep the points of the workspace and of the bench band below it.

    Args:
        ds: the dataset.
        indices: its samples to read.
        workspace: the workspace (base frame).
        cache_dir: where the result is cached as one npz (keyed by the dataset path, labels.csv
            size and time, T_c2b, workspace, indices and the options below), so that epochs
            and reruns do not decode images again; None: no cache. The cache is never the only
            copy: it is rebuilt at will.
        desc: the progress bar's label.
        bench_band_m: also keep the points from this far below z = 0 up to the workspace
            floor (the bench), at most ``bench_max_points`` of them per sample (every k-th;
            ``band_stride`` records k).
        level: re-level each sample (:func:`posevox.runtime.level.level_frame`'s fit) before
            cutting: its points, labels (the object on the fitted plane) and camera pose move
            with the correction; None or disabled: as ``T_c2b`` puts them.

    Returns:
        The :class:`PointSet`, labels in the (levelled) base frame, NaN for scenes without the
        object.
    """
    indices = np.asarray(indices, np.int64)
    lv = level if level is not None and level.enabled else None
    extra = {
        "bench_band_m": bench_band_m,
        "bench_max_points": bench_max_points,
        "level": None if lv is None else config_to_dict(lv),
    }
    key = _cache_key(ds, indices, workspace, extra)
    path = None if cache_dir is None else Path(cache_dir) / f"points_{key}.npz"
    present = np.array([ds.samples[i].present for i in indices], bool)
    names = ("points", "offsets", "xy_m", "yaw_deg", "camera_b", "axis_b", "band_stride",
             "level_dz_m", "level_tilt_deg")
    if path is not None and path.exists():
        try:
            with np.load(path) as z:
                arr = {k: z[k] for k in names}
            return PointSet(indices, arr["points"], arr["offsets"], arr["xy_m"], arr["yaw_deg"],
                            present, arr["camera_b"], arr["axis_b"], arr["band_stride"],
                            arr["level_dz_m"] if lv else None,
                            arr["level_tilt_deg"] if lv else None)
        except (OSError, ValueError, KeyError):
            pass  # a damaged or older cache is rebuilt below
    from posevox.runtime.level import bench_correction

    T0 = np.asarray(ds.info.T_c2b, np.float64)
    floor = workspace.min_m[2]
    z_lo = min(floor, -bench_band_m) if bench_band_m > 0 else floor
    fit_lo = z_lo if lv is None else min(z_lo, -lv.band_m)
    lo = (workspace.min_m[0], workspace.min_m[1], fit_lo)
    hi = tuple(workspace.max_m)
    n = len(indices)
    xy = np.full((n, 2), np.nan)
    yaw = np.full(n, np.nan)
    cam = np.zeros((n, 3))
    axis = np.zeros((n, 3))
    stride = np.ones(n, np.int64)
    ldz = np.full(n, np.nan)
    ltilt = np.full(n, np.nan)
    chunks = []
    offsets = [0]
    for j, i in enumerate(tqdm(indices, desc=desc, leave=False, disable=n < 50)):
        cloud = ds.load_cloud(int(i))
        P = points_to_base_in_box(cloud.points, T0, lo, hi)
        s = ds.samples[int(i)]
        T = T0
        x, y, a = s.x_m, s.y_m, s.yaw_deg
        if lv is not None:
            corr = bench_correction(P, workspace, lv)
            if corr.applied:
                P = points_to_base_in_box(P, corr.T, lo, hi)
                T = corr.T @ T0
                x, y, a = corr.from_base(x, y, a)
                ldz[j], ltilt[j] = corr.dz_m, corr.tilt_deg
        keep = P[:, 2] >= z_lo
        below = np.flatnonzero(keep & (P[:, 2] < floor))
        if len(below) > bench_max_points:
            k = -(-len(below) // bench_max_points)
            keep[below] = False
            keep[below[::k]] = True
            stride[j] = k
        chunks.append(P[keep])
        offsets.append(offsets[-1] + int(keep.sum()))
        xy[j], yaw[j] = (x, y), a
        cam[j], axis[j] = T[:3, 3], T[:3, 2]
    if not chunks:
        raise DatasetError(f"{ds.root}: no samples for {desc}")
    points = np.concatenate(chunks).astype(np.float32)
    offs = np.asarray(offsets, np.int64)
    if path is not None:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, points=points, offsets=offs, xy_m=xy, yaw_deg=yaw, camera_b=cam,
                     axis_b=axis, band_stride=stride, level_dz_m=ldz, level_tilt_deg=ltilt)
    return PointSet(indices, points, offs, xy, yaw, present, cam, axis, stride,
                    ldz if lv else None, ltilt if lv else None)


def plane_error_T(
    rng: np.random.Generator, aug: AugmentConfig, workspace: Workspace
) -> NDArray[np.float64] | None:
    """A random bench-plane error (:attr:`AugmentConfig.plane_dz_m`, ``plane_tilt_deg``): the
    (4, 4) base-frame transform that lays the bench (z = 0) on a plane raised by up to
    +-plane_dz_m and tilted by up to plane_tilt_deg about a horizontal axis of random direction
    through a point of the workspace's middle half; None when the sample keeps the calibrated
    plane (``plane_prob``) or the augmentation is off."""
    if aug.plane_dz_m <= 0 and aug.plane_tilt_deg <= 0:
        return None
    if rng.random() >= aug.plane_prob:
        return None
    lo, hi = np.asarray(workspace.min_m[:2]), np.asarray(workspace.max_m[:2])
    pivot = lo + (hi - lo) * rng.uniform(0.25, 0.75, 2)
    dz = float(rng.uniform(-aug.plane_dz_m, aug.plane_dz_m))
    tilt = np.radians(rng.uniform(0.0, aug.plane_tilt_deg))
    az = rng.uniform(0.0, 2 * np.pi)
    normal = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    return invert(T_plane_to_xy(normal, (pivot[0], pivot[1], dz)))


def move_label(
    T: NDArray[np.float64] | None, xy_m: NDArray[np.float64], yaw_deg: float
) -> tuple[NDArray[np.float64], float]:
    """A label (x, y on the bench, yaw) moved by a base-frame transform ``T`` (the object's
    origin at z = 0 and its x axis, the axis projected back on the xy plane)."""
    if T is None or not np.isfinite(xy_m).all():
        return xy_m, yaw_deg
    p = T[:3, :3] @ np.array([xy_m[0], xy_m[1], 0.0]) + T[:3, 3]
    a = np.radians(yaw_deg)
    u = T[:3, :3] @ np.array([np.cos(a), np.sin(a), 0.0])
    return p[:2].copy(), float(np.degrees(np.arctan2(u[1], u[0])) % 360.0)


def _sensor_depth(
    Q: NDArray[np.float32],
    rng: np.random.Generator,
    aug: AugmentConfig,
    camera_b: NDArray[np.float64],
    axis_b: NDArray[np.float64],
) -> None:
    """Depth noise and quantisation along each point's ray (in place)."""
    d = Q[:, :3].astype(np.float64) - camera_b
    z = d @ axis_b  # depth along the optical axis
    ok = z > 0.05
    if not ok.any():
        return
    z_new = z.copy()
    if aug.ray_noise_m > 0:
        s = rng.uniform(0.0, aug.ray_noise_m)
        z_new[ok] += rng.normal(0.0, 1.0, int(ok.sum())) * s * z[ok] ** 2
    if aug.ray_quant_m > 0 and rng.random() < aug.ray_quant_prob:
        # the step in disparity (1 / depth) is constant: ray_quant_m x depth^2 in depth
        phase = rng.random()
        inv = 1.0 / np.maximum(z_new[ok], 0.05)
        inv = (np.round(inv / aug.ray_quant_m + phase) - phase) * aug.ray_quant_m
        z_new[ok] = 1.0 / np.maximum(inv, 1e-3)
    scale = np.where(ok, z_new / np.where(ok, z, 1.0), 1.0)
    Q[:, :3] = (camera_b + d * scale[:, None]).astype(np.float32)


def augment_points(
    P: NDArray[np.float32],
    rng: np.random.Generator,
    aug: AugmentConfig,
    centre_xy_m: NDArray[np.float64],
    *,
    rotate_deg: float = 0.0,
    shift_xy_m: NDArray[np.float64] | None = None,
    plane_T: NDArray[np.float64] | None = None,
    camera_b: NDArray[np.float64] | None = None,
    axis_b: NDArray[np.float64] | None = None,
    floor_m: float | None = None,
    band_stride: int = 1,
    object_radius_m: float | None = None,
) -> NDArray[np.float32]:
    """An augmented copy of (N, 6) base-frame points.

    In order: depth noise and quantisation along the camera rays (``ray_noise_m``,
    ``ray_quant_m``; where ``camera_b`` and ``axis_b``, the camera's centre and optical axis,
    are known), the rotation by ``rotate_deg`` about the vertical axis through
    ``centre_xy_m``, the shift by ``shift_xy_m``, the object's change (``object_scale``,
    ``object_lift_m``, :func:`change_object`; where ``object_radius_m`` is given), the
    bench-plane error ``plane_T`` (see :func:`plane_error_T`); the bench band's points (below
    ``floor_m``, kept every ``band_stride``-th) that this lifts above ``floor_m`` are copied
    ``band_stride`` times; then
    a synthetic occluder (``occluder_prob``, :func:`occlude`; with ``camera_b`` and the
    object's ``object_radius_m``); then point dropout, xyz noise, the colour jitter and the
    saturation change (``colour_saturation``).
    """
    Q = P.copy()
    if camera_b is not None and axis_b is not None and np.isfinite(camera_b).all() and (
        aug.ray_noise_m > 0 or aug.ray_quant_m > 0
    ):
        _sensor_depth(Q, rng, aug, camera_b, axis_b)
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
    if object_radius_m is not None and (
        aug.object_scale > 0 or aug.object_lift_m > 0 or aug.object_tilt_deg > 0
    ) and rng.random() < aug.object_prob:
        at = np.asarray(centre_xy_m, np.float64) + (0.0 if shift_xy_m is None else shift_xy_m)
        change_object(Q, rng, aug, at, object_radius_m)
    if plane_T is not None:
        band = P[:, 2] < floor_m if floor_m is not None else None
        Q[:, :3] = (Q[:, :3] @ plane_T[:3, :3].T.astype(np.float32)
                    + plane_T[:3, 3].astype(np.float32))
        if band is not None and floor_m is not None and band_stride > 1:
            lifted = np.flatnonzero(band & (Q[:, 2] >= floor_m))
            if len(lifted):
                extra = np.repeat(Q[lifted], band_stride - 1, axis=0)
                extra[:, :2] += rng.uniform(-0.003, 0.003, (len(extra), 2)).astype(np.float32)
                Q = np.concatenate([Q, extra])
    if (aug.occluder_prob > 0 and camera_b is not None and object_radius_m is not None
            and np.isfinite(camera_b).all() and rng.random() < aug.occluder_prob):
        at = np.asarray(centre_xy_m, np.float64) + (0.0 if shift_xy_m is None else shift_xy_m)
        Q = occlude(Q, rng, at, np.asarray(camera_b, np.float64), object_radius_m)
    if aug.dropout_max > 0 and len(Q):
        keep = rng.random(len(Q)) >= rng.uniform(0.0, aug.dropout_max)
        Q = Q[keep]
    if aug.xyz_noise_m > 0 and len(Q):
        Q[:, :3] += rng.normal(0.0, aug.xyz_noise_m, (len(Q), 3)).astype(np.float32)
    if (aug.colour_gain > 0 or aug.colour_offset > 0) and len(Q):
        gain = 1.0 + rng.uniform(-aug.colour_gain, aug.colour_gain, 3)
        off = rng.uniform(-aug.colour_offset, aug.colour_offset)
        Q[:, 3:] = np.clip(Q[:, 3:] * gain.astype(np.float32) + np.float32(off), 0.0, 1.0)
    if aug.colour_saturation > 0 and len(Q):
        sat = np.float32(rng.uniform(1.0 - aug.colour_saturation, 1.0 + aug.colour_saturation))
        grey = Q[:, 3:].mean(axis=1, keepdims=True)
        Q[:, 3:] = np.clip(grey + sat * (Q[:, 3:] - grey), 0.0, 1.0)
    return Q


def change_object(
    Q: NDArray[np.float32],
    rng: np.random.Generator,
    aug: AugmentConfig,
    object_xy_m: NDArray[np.float64],
    radius_m: float,
    bench_m: float = 0.008,
) -> None:
    """The object made to differ from its scan, in place (:attr:`AugmentConfig.object_scale`,
    ``object_lift_m``, ``object_tilt_deg``): the points within ``radius_m`` of ``object_xy_m``
    (base frame) above ``bench_m`` scaled about the label (horizontally by one factor,
    vertically by another, each from 1 +- object_scale), tilted by U(0, object_tilt_deg) about
    a horizontal axis of random direction through the label on the bench, and raised by
    U(-object_lift_m, object_lift_m)."""
    d2 = (Q[:, 0] - object_xy_m[0]) ** 2 + (Q[:, 1] - object_xy_m[1]) ** 2
    sel = (d2 <= radius_m**2) & (Q[:, 2] > bench_m)
    if not sel.any():
        return
    a = aug.object_scale
    s_xy, s_z = (rng.uniform(1.0 - a, 1.0 + a, 2) if a > 0 else (1.0, 1.0))
    lift = rng.uniform(-aug.object_lift_m, aug.object_lift_m) if aug.object_lift_m > 0 else 0.0
    obj = Q[sel]
    obj[:, 0] = object_xy_m[0] + s_xy * (obj[:, 0] - object_xy_m[0])
    obj[:, 1] = object_xy_m[1] + s_xy * (obj[:, 1] - object_xy_m[1])
    obj[:, 2] = obj[:, 2] * s_z
    if aug.object_tilt_deg > 0:
        t = np.radians(rng.uniform(0.0, aug.object_tilt_deg))
        az = rng.uniform(0.0, 2 * np.pi)
        axis = np.array([np.cos(az), np.sin(az), 0.0])
        K = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]],
                      [-axis[1], axis[0], 0.0]])
        R = (np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K).astype(np.float32)
        c = np.array([object_xy_m[0], object_xy_m[1], 0.0], np.float32)
        obj[:, :3] = (obj[:, :3] - c) @ R.T + c
    obj[:, 2] += lift
    Q[sel] = obj


def occlude(
    P: NDArray[np.float32],
    rng: np.random.Generator,
    object_xy_m: NDArray[np.float64],
    camera_b: NDArray[np.float64],
    radius_m: float,
    spacing_m: float = 0.005,
) -> NDArray[np.float32]:
    """(N, 6) base-frame points with a board standing between the camera and the object.

    The board is vertical, faces the camera, stands 2-6 cm in front of the object's radius,
    is 0.5-1.2 object radii wide on either side of its centre, 0.3-1.2 times the object's top
    high, and is slid sideways by up to its half-width plus the radius (from covering the
    object to standing beside it). Points whose ray to the camera crosses it are removed; its
    face is added as a grid of ``spacing_m`` in one random colour.
    """
    d = camera_b[:2] - object_xy_m
    n = float(np.hypot(d[0], d[1]))
    if n < 1e-6 or len(P) == 0:
        return P
    u = d / n
    v = np.array([-u[1], u[0]])
    near = np.hypot(P[:, 0] - object_xy_m[0], P[:, 1] - object_xy_m[1]) <= radius_m
    top = float(np.percentile(P[near, 2], 99)) if near.sum() >= 10 else 2.0 * radius_m
    gap = radius_m + rng.uniform(0.02, 0.06)
    half_w = rng.uniform(0.5, 1.2) * radius_m
    slide = rng.uniform(-(half_w + radius_m), half_w + radius_m)
    height = rng.uniform(0.3, 1.2) * max(top, 0.02)
    w0 = object_xy_m + u * gap + v * slide
    C = camera_b
    # where each point's ray from the camera crosses the board's plane (x, y: (X - w0) . u = 0)
    den = (P[:, 0] - C[0]) * u[0] + (P[:, 1] - C[1]) * u[1]
    num = (w0[0] - C[0]) * u[0] + (w0[1] - C[1]) * u[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = num / den
    X = C[None, :] + t[:, None] * (P[:, :3].astype(np.float64) - C[None, :])
    along = (X[:, 0] - w0[0]) * v[0] + (X[:, 1] - w0[1]) * v[1]
    hidden = (t > 0) & (t < 1) & (np.abs(along) <= half_w) & (X[:, 2] >= 0) & (X[:, 2] <= height)
    a, z = np.meshgrid(np.arange(-half_w, half_w, spacing_m), np.arange(0.0, height, spacing_m))
    face = np.zeros((a.size, 6), np.float32)
    face[:, 0] = w0[0] + a.ravel() * v[0]
    face[:, 1] = w0[1] + a.ravel() * v[1]
    face[:, 2] = z.ravel()
    face[:, 3:] = rng.uniform(0.1, 0.9, 3).astype(np.float32)
    return np.concatenate([P[~hidden], face])


def remove_object(
    P: NDArray[np.float32], xy_m: NDArray[np.float64], radius_m: float, bench_m: float = 0.008
) -> NDArray[np.float32]:
    """The scene without the object: the points within ``radius_m`` of its position ``xy_m``
    (base frame) above ``bench_m`` removed (a synthetic negative)."""
    d2 = (P[:, 0] - xy_m[0]) ** 2 + (P[:, 1] - xy_m[1]) ** 2
    return P[(d2 > radius_m**2) | (P[:, 2] <= bench_m)]


def object_radius(ps: PointSet, floor_m: float) -> float:
    """The object's horizontal radius in the training samples (metres), for removing it: the
    per-sample 99th percentile of the distance from the label of the points above ``floor_m``
    within 0.25 m, its 25th percentile over samples (clutter standing close inflates some
    samples; a view hiding part of the object shrinks few), plus 1 cm; 0.15 m where no sample
    has enough points. Too large removes some clutter with the object (still a scene without
    it); too small would leave part of the object in a "negative", so it errs large."""
    radii = []
    for i in ps.positives:
        P = ps.cloud(int(i))
        P = P[P[:, 2] >= floor_m]
        d = np.hypot(P[:, 0] - ps.xy_m[i, 0], P[:, 1] - ps.xy_m[i, 1])
        near = d < 0.25
        if near.sum() >= 10:
            radii.append(np.percentile(d[near], 99))
    return float(np.percentile(radii, 25) + 0.01) if radii else 0.15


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
    for i in ps.positives:
        P = ps.cloud(int(i))
        P = P[P[:, 2] >= z_min_m]  # not the bench band below the workspace floor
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
