"""Opening a ``posevox-dataset/1`` folder: validated metadata and per-sample clouds."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from posevox.data.format import (
    FORMAT,
    INFO_FILE,
    LABELS_FILE,
    SPLITS,
    DatasetInfo,
    SampleRecord,
    read_info,
    read_labels,
)
from posevox.data.splits import random_split
from posevox.errors import DatasetError
from posevox.sensing.cloud import PointCloud
from posevox.sensing.files import read_cloud
from posevox.sensing.images import read_depth_png, read_rgb_png, read_rgbd_pair

__all__ = ["Dataset"]


@dataclass
class Dataset:
    """A validated dataset folder.

    Attributes:
        root: the folder.
        info: the parsed dataset.json.
        samples: the labels.csv rows, in order (``samples[i].index == i``).
    """

    root: Path
    info: DatasetInfo
    samples: list[SampleRecord]

    @classmethod
    def open(cls, root: str | os.PathLike[str]) -> Dataset:
        """Open and validate a dataset folder.

        Checks dataset.json (format, T_c2b rigid, intrinsics, depth scale, workspace), every
        labels.csv row (numbers, split values, paths) and that every file a row names exists.
        Files are not decoded here; :meth:`load_cloud` reports a damaged one by name.

        Raises:
            DatasetError: naming the file and line of the first fault.
        """
        r = Path(root)
        if not r.is_dir():
            raise DatasetError(f"{r}: no such dataset folder")
        info = read_info(r)
        _, samples = read_labels(r)
        if info.intrinsics is None:
            pair = next((s for s in samples if s.is_image_pair), None)
            if pair is not None:
                raise DatasetError(
                    f"{r / INFO_FILE}:1: no \"intrinsics\", but {r / LABELS_FILE}:{pair.line} is "
                    "an rgb + depth image pair (intrinsics are needed to back-project it)"
                )
        return cls(root=r, info=info, samples=samples)

    def __len__(self) -> int:
        return len(self.samples)

    def _sample(self, i: int) -> SampleRecord:
        if not -len(self.samples) <= i < len(self.samples):
            raise IndexError(f"{self.root}: sample {i} out of range (the dataset has {len(self)})")
        return self.samples[i]

    def load_cloud(self, i: int) -> PointCloud:
        """The cloud of sample ``i`` in the camera frame.

        Returns:
            A :class:`PointCloud` (points (N, 6) float32, metres and [0, 1] colour, NaN = no
            return) with ``stamp_ns`` from labels.csv; image pairs give an organised cloud of
            shape (height, width) of the intrinsics.

        Raises:
            CloudError: the sample's file is damaged, empty or all NaN (the message names it).
        """
        s = self._sample(i)
        if s.cloud is not None:
            cloud = read_cloud(self.root / s.cloud)
            cloud.stamp_ns = s.stamp_ns
            return cloud
        assert s.rgb is not None and s.depth is not None and self.info.intrinsics is not None
        return read_rgbd_pair(
            self.root / s.rgb,
            self.root / s.depth,
            self.info.intrinsics,
            self.info.depth_scale_m,
            stamp_ns=s.stamp_ns,
        )

    def load_image_pair(self, i: int) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """The (H, W, 3) uint8 colour and (H, W) float32 depth in metres (NaN = no return)."""
        s = self._sample(i)
        if s.rgb is None or s.depth is None:
            raise DatasetError(f"{self.root / LABELS_FILE}:{s.line}: sample {i} is a cloud file, "
                               "not an image pair")
        return (
            read_rgb_png(self.root / s.rgb),
            read_depth_png(self.root / s.depth, self.info.depth_scale_m),
        )

    def labels(self) -> NDArray[np.float64]:
        """(N, 3) float64 labels: x_m, y_m (base frame, metres) and yaw_deg in [0, 360); a row
        of NaN for a scene without the object (see :meth:`present`)."""
        return np.array([[s.x_m, s.y_m, s.yaw_deg] for s in self.samples], dtype=np.float64)

    def present(self) -> NDArray[np.bool_]:
        """(N,) bool: whether the object is in each sample's scene (labels.csv's ``present``
        column; all True for a dataset without it)."""
        return np.array([s.present for s in self.samples], dtype=bool)

    def n_negatives(self) -> int:
        """How many samples are scenes without the object."""
        return sum(not s.present for s in self.samples)

    def has_split_column(self) -> bool:
        """True where labels.csv gives every sample's split (else the seeded random split)."""
        return bool(self.samples) and self.samples[0].split is not None

    def split_indices(self, split: str, seed: int = 0) -> NDArray[np.int64]:
        """The sorted sample indices of ``split`` (``"train"``, ``"val"`` or ``"test"``).

        From labels.csv's ``split`` column where it is given (``seed`` is then unused), else the
        paper's seeded random 60 / 20 / 20 split (:func:`posevox.data.splits.random_split`).
        """
        if split not in SPLITS:
            raise DatasetError(f"{self.root}: split must be one of {SPLITS}, got {split!r}")
        if self.has_split_column():
            return np.array([s.index for s in self.samples if s.split == split], dtype=np.int64)
        return random_split(len(self.samples), seed)[split]

    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, {FORMAT}, object={self.info.object!r}, n={len(self)})"
