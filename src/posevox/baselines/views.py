"""What every baseline shares: the :class:`PoseMethod` interface, the scene segmentation of a
camera-frame cloud, and the labelled training views they are fitted on."""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm import tqdm

from posevox.errors import DatasetError
from posevox.frames import check_T
from posevox.geometry.bench import Segment, SegmentConfig, segment_object
from posevox.runtime import Prediction
from posevox.sensing.cloud import check_xyzrgb
from posevox.voxels import points_to_base_in_box
from posevox.workspace import DEFAULT_WORKSPACE, Workspace

__all__ = ["PoseMethod", "TrainingViews", "segment_cloud", "training_views"]


class PoseMethod(Protocol):
    """Anything that gives the pose of the object in one cloud, as
    :meth:`posevox.runtime.Estimator.predict` does: the baselines and posevox itself."""

    def predict(self, points_xyzrgb_c: ArrayLike, T_c2b: ArrayLike) -> Prediction:
        """The pose (base frame) of the object in a camera-frame (N, 3|6) cloud."""
        ...


def segment_cloud(
    points_xyzrgb_c: ArrayLike,
    T_c2b: ArrayLike,
    workspace: Workspace,
    cfg: SegmentConfig,
) -> Segment:
    """The object's points in a camera-frame cloud, as the classical pipeline finds them: to
    the base frame, bench plane, largest cluster above it (:func:`posevox.geometry.segment_object`).

    Args:
        points_xyzrgb_c: (N, 3|6) or (H, W, 3|6) camera-frame points (metres; NaN = no return).
        T_c2b: (4, 4) camera pose in the base frame.
        workspace: its x, y and top bound the search.
        cfg: the segmentation's settings.

    Raises:
        CloudError, InputError: a malformed cloud or transform.
    """
    P = check_xyzrgb(np.asarray(points_xyzrgb_c), "cloud")
    T = check_T(T_c2b, "T_c2b")
    lo = (workspace.min_m[0], workspace.min_m[1], -cfg.plane_band_m)
    Pb = points_to_base_in_box(P, T, lo, workspace.max_m)
    return segment_object(Pb, workspace, cfg)


def empty_prediction(reason: str, n: int, t0: float) -> Prediction:
    """A prediction without a pose (NaN), confidence 0, timed from ``t0`` (perf_counter)."""
    return Prediction(
        np.nan, np.nan, np.nan, 0.0, reason, n, ms={"total": (time.perf_counter() - t0) * 1e3}
    )


@dataclass
class TrainingViews:
    """Labelled views of the object as the classical pipeline segments them.

    Attributes:
        points_b: per view, the (K_i, 6) points of the largest cluster above the bench (base
            frame, metres).
        xy_m: (n, 2) labels' positions; yaw_deg: (n,) labels' yaws (base frame).
        camera_b: (n, 3) each view's camera position (base frame).
        workspace: the datasets' workspace.
        segment: the segmentation's settings (the baselines segment their input alike).
    """

    points_b: list[NDArray[np.float32]]
    xy_m: NDArray[np.float64]
    yaw_deg: NDArray[np.float64]
    camera_b: NDArray[np.float64]
    workspace: Workspace
    segment: SegmentConfig

    def __len__(self) -> int:
        return len(self.points_b)


def training_views(
    data_dirs: str | Path | Sequence[str | Path],
    split: str = "train",
    *,
    segment: SegmentConfig | None = None,
    max_views: int | None = None,
    progress: bool = True,
) -> TrainingViews:
    """Read and segment the labelled samples of a split of one or several datasets.

    Args:
        data_dirs: posevox-dataset/1 folder(s) of one object.
        split: the split to read (seeded as training splits it).
        segment: the segmentation's settings (default :class:`SegmentConfig`).
        max_views: at most this many samples per dataset, evenly spread over the split.
        progress: a progress bar.

    Raises:
        DatasetError: a dataset is unreadable, the split is empty, or the workspaces differ.
    """
    from posevox.data import Dataset

    dirs = [Path(data_dirs)] if isinstance(data_dirs, (str, Path)) else [Path(d) for d in data_dirs]
    seg = segment or SegmentConfig()
    pts: list[NDArray[np.float32]] = []
    xy, yaw, cams = [], [], []
    ws: Workspace | None = None
    for d in dirs:
        ds = Dataset.open(d)
        w = ds.info.workspace or DEFAULT_WORKSPACE
        if ws is not None and w != ws:
            raise DatasetError(f"{d / 'dataset.json'}: workspace {w.to_json()} differs from "
                               f"{ws.to_json()} of the other datasets")
        ws = w
        idx = np.asarray(ds.split_indices(split, seed=0), np.int64)
        if max_views is not None and len(idx) > max_views:
            idx = idx[np.linspace(0, len(idx) - 1, max_views).astype(np.int64)]
        if len(idx) == 0:
            raise DatasetError(f"{d}: split {split!r} has no samples")
        T = np.asarray(ds.info.T_c2b, np.float64)
        for i in tqdm(idx, desc=f"segmenting {split} views", leave=False, disable=not progress):
            s = ds.samples[int(i)]
            if not s.present:
                continue
            seg_i = segment_cloud(ds.load_cloud(int(i)).points, T, w, seg)
            if len(seg_i.points_b) < 10:
                continue
            pts.append(seg_i.points_b)
            xy.append((s.x_m, s.y_m))
            yaw.append(s.yaw_deg)
            cams.append(T[:3, 3])
    if not pts or ws is None:
        raise DatasetError(f"{dirs[0]}: no usable {split} view (nothing above the bench)")
    return TrainingViews(pts, np.asarray(xy), np.asarray(yaw), np.asarray(cams), ws, seg)
