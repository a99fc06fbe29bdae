"""What a training step sees: a batch of the train set augmented (:mod:`posevox.training.
samples`) and voxelised as the runtime does it, the workspace grid for stage 1
(:func:`stage1_batch`) and crops about the object for stage 2 (:func:`stage2_batch`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.runs.config import TrainConfig
from posevox.runtime.pipeline import crop_batch, workspace_batch
from posevox.training.samples import (
    PointSet,
    augment_points,
    move_label,
    plane_error_T,
    remove_object,
)
from posevox.voxels import workspace_grid

__all__ = ["rows_of", "stage1_batch", "stage2_batch"]


def _sensor(ps: PointSet, i: int) -> dict[str, Any]:
    """The keyword arguments of :func:`augment_points` that describe sample i's capture."""
    assert ps.band_stride is not None
    return {
        "camera_b": None if ps.camera_b is None else ps.camera_b[i],
        "axis_b": None if ps.axis_b is None else ps.axis_b[i],
        "band_stride": int(ps.band_stride[i]),
    }


def stage1_batch(
    ps: PointSet,
    idx: NDArray[np.int64],
    cfg: TrainConfig,
    rng: np.random.Generator,
    radius_m: float,
) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.float64]]:
    """Stage-1 inputs, true x, y (NaN rows for scenes without the object) and presence."""
    assert ps.present is not None
    aug = cfg.augment
    ws = cfg.workspace
    floor = ws.min_m[2]
    clouds = []
    xy = np.full((len(idx), 2), np.nan)
    present = np.zeros(len(idx))
    margin = 0.05
    for j, i in enumerate(idx):
        i = int(i)
        c = ps.xy_m[i]
        P = ps.cloud(i)
        pres = bool(ps.present[i])
        if pres and cfg.negatives.synthetic_share > 0 and rng.random() < (
            cfg.negatives.synthetic_share
        ):
            P, pres = remove_object(P, c, radius_m), False
        if not pres:  # turned about a random point of the bench: an empty scene has no centre
            c = np.asarray(ws.min_m[:2]) + rng.random(2) * np.asarray(ws.size_m[:2])
        rot = float(rng.uniform(-180.0, 180.0)) if aug.rotate_stage1 else 0.0
        shift = None
        if aug.shift_m > 0 and pres:
            lo = np.array(ws.min_m[:2]) + margin - c
            hi = np.array(ws.max_m[:2]) - margin - c
            s = rng.uniform(-aug.shift_m, aug.shift_m, 2)
            shift = np.clip(s, np.minimum(lo, 0.0), np.maximum(hi, 0.0))
        plane = plane_error_T(rng, aug, ws)
        clouds.append(
            augment_points(P, rng, aug, c, rotate_deg=rot, shift_xy_m=shift, plane_T=plane,
                           floor_m=floor, object_radius_m=radius_m if pres else None,
                           **_sensor(ps, i))
        )
        if pres:
            xy[j], _ = move_label(plane, c + (shift if shift is not None else 0.0), 0.0)
            present[j] = 1.0
    spec = workspace_grid(ws, cfg.voxel.workspace_shape_xyz)
    grid, _ = workspace_batch(clouds, spec, cfg.voxel.count_mode)
    return grid, xy, present


def stage2_batch(
    ps: PointSet,
    idx: NDArray[np.int64],
    cfg: TrainConfig,
    rng: np.random.Generator,
    jitter_sigma_m: NDArray[np.float64],
    radius_m: float | None = None,
) -> tuple[NDArray[np.float32], NDArray[np.float64], NDArray[np.float64]]:
    """Stage-2 inputs: crops about the true position moved by a Gaussian jitter of
    ``jitter_sigma_m`` (x, y metres, as stage 1's validation errors), the true yaw (degrees,
    turned with the crop) and the residual x, y from the crop's centre to the truth (metres)."""
    aug = cfg.augment
    floor = cfg.workspace.min_m[2]
    clouds = []
    yaw = np.zeros(len(idx))
    centres = np.zeros((len(idx), 2))
    truth = np.zeros((len(idx), 2))
    for j, i in enumerate(idx):
        i = int(i)
        c = ps.xy_m[i]
        r = aug.rotate_stage2_deg
        rot = float(rng.uniform(-r, r)) if aug.rotate_stage2 else 0.0
        plane = plane_error_T(rng, aug, cfg.workspace)
        clouds.append(augment_points(ps.cloud(i), rng, aug, c, rotate_deg=rot, plane_T=plane,
                                     floor_m=floor, object_radius_m=radius_m,
                                     **_sensor(ps, i)))
        truth[j], yaw[j] = move_label(plane, c, (ps.yaw_deg[i] + rot) % 360.0)
        centres[j] = truth[j] + np.clip(
            rng.normal(0.0, 1.0, 2) * jitter_sigma_m, -aug.jitter_max_m, aug.jitter_max_m
        )
    assert cfg.voxel.crop_box_m is not None
    crops, _ = crop_batch(
        clouds,
        centres,
        cfg.voxel.crop_box_m,
        floor,
        cfg.voxel.crop_shape_xyz,
        cfg.voxel.count_mode,
    )
    return crops, yaw, truth - centres


def rows_of(
    rows: NDArray[np.int64],
    order: Callable[[int], NDArray[np.int64]] | None,
    n_total: int,
) -> tuple[Callable[[NDArray[np.int64]], NDArray[np.int64]], Any]:
    """A stage trained on some rows of the train set (stage 2: the scenes with the object):
    the batch's train-set rows from the indices its epoch order gives, and that order. The
    default shuffle runs over positions in ``rows``; a weighted few-shot order (over every
    train row) keeps only ``rows``."""
    if order is None:
        return (lambda idx: rows[idx]), None
    if len(rows) == n_total:
        return (lambda idx: idx), order
    allowed = np.zeros(n_total, bool)
    allowed[rows] = True

    def kept(epoch: int) -> NDArray[np.int64]:
        o = order(epoch)
        return o[allowed[o]]

    return (lambda idx: idx), kept
