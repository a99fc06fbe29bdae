"""One sample of a dataset as a point cloud file that any viewer (and ``posevox predict``) reads."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from posevox.data.reader import Dataset
from posevox.errors import InputError
from posevox.frames import apply_T
from posevox.sensing.files import write_cloud

__all__ = ["FRAMES", "export_cloud"]

FRAMES = ("camera", "base")


def export_cloud(
    root: str | os.PathLike[str],
    index: int,
    out: str | os.PathLike[str],
    *,
    frame: str = "camera",
) -> Path:
    """Write sample ``index`` of a dataset as a binary PLY or PCD (by the suffix of ``out``).

    Args:
        root: a ``posevox-dataset/1`` folder.
        index: the sample (negative counts from the end).
        out: ``CLOUD.ply`` or ``CLOUD.pcd`` (written atomically; an image pair's cloud keeps
            its organised width x height, NaN where there was no return).
        frame: ``"camera"`` (the dataset's frame, what ``posevox predict ... --dataset ROOT``
            takes) or ``"base"`` (moved with the dataset's ``T_c2b``, for a viewer).

    Returns:
        ``out``.

    Raises:
        DatasetError, CloudError: the dataset or the sample's file is malformed (named).
        InputError: ``index`` out of range, an unknown ``frame`` or suffix.
    """
    if frame not in FRAMES:
        raise InputError(f"export-cloud: frame must be one of {FRAMES}, got {frame!r}")
    target = Path(out)
    if target.suffix.lower() not in (".ply", ".pcd"):
        raise InputError(f"{target}: unknown point cloud file type {target.suffix!r} "
                         "(expected .ply or .pcd)")
    ds = Dataset.open(root)
    if not -len(ds) <= index < len(ds):
        raise InputError(f"{ds.root}: sample {index} out of range (the dataset has {len(ds)})")
    cloud = ds.load_cloud(index)
    P = np.array(cloud.points, np.float32, copy=True)
    if frame == "base":
        P[:, :3] = apply_T(ds.info.T_c2b, P[:, :3])
    write_cloud(target, P, shape=cloud.shape)
    return target
