"""What ``posevox predict`` answers: every frame of every input a user names, each with its own
error where it cannot be read, so that one bad file does not end the batch.

An input is anything :func:`open_input` opens: what :func:`posevox.sensing.sources.open_source`
opens (a PLY / PCD / .npz file, a depth PNG with its colour image, a folder of them, a ROS bag
or MCAP with ``topic``) and ``sim:OBJECT``, the simulated lab's camera; or a sample of a posevox
dataset (:func:`dataset_frames`, with its label).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import InputError, PoseVoxError
from posevox.sensing.camera import Intrinsics
from posevox.sensing.sources import Source, SourceFrame, open_source

__all__ = ["NO_CAMERA_POSE", "InputFrame", "camera_T_c2b", "dataset_frames", "open_input",
           "parse_samples", "source_frames"]


def open_input(
    spec: str | os.PathLike[str],
    *,
    topic: str | None = None,
    intrinsics: Intrinsics | None = None,
    depth_scale_m: float | None = None,
    sim_frames: int = 100,
    seed: int = 0,
) -> Source:
    """Open what ``posevox run --source`` or an input of ``posevox predict`` names.

    ``sim:OBJECT`` is the simulated lab's camera (:class:`posevox.lab.stream.LabSource`, the
    lab moving a built-in object or a mesh file now and then); anything else is a recording, a
    capture or a folder (:func:`posevox.sensing.sources.open_source`). The lab is opened here,
    above both layers, so that sensing never imports it.

    Args:
        spec: a path, or ``sim:OBJECT``.
        topic: the cloud topic of a recording (None: its only PointCloud2 topic).
        intrinsics, depth_scale_m: for a folder of RGB-D pairs (else read from the folder).
        sim_frames: frames the lab gives (``sim:``).
        seed: the lab's seed (``sim:``).

    Raises:
        InputError: the source cannot be opened at all (one line naming it).
    """
    text = os.fspath(spec)
    if not text.startswith("sim:"):
        return open_source(text, topic=topic, intrinsics=intrinsics, depth_scale_m=depth_scale_m)
    obj = text[4:]
    if not obj:
        raise InputError("sim: name an object, e.g. sim:mug or sim:path/to/mesh.ply")
    from posevox.lab.stream import LabSource  # here: Open3D, which the lab needs, is slow to load

    return LabSource(obj, n_frames=sim_frames, seed=seed)


@dataclass
class InputFrame(SourceFrame):
    """One frame a user named (:class:`~posevox.sensing.sources.SourceFrame`: ``name``, the
    ``index`` in its input, ``stamp_ns``, the camera-frame ``cloud`` or why not, ``error``) with
    what its input knows of it.

    Attributes:
        source: the input as given.
        T_c2b: the camera pose the input itself knows (its source's: a dataset's), else None.
        label: (x_m, y_m, yaw_deg) where known (a dataset sample with its object).
        present: False for a dataset sample known to hold no object, else None / True.
    """

    source: str = ""
    T_c2b: NDArray[np.float64] | None = None
    label: tuple[float, float, float] | None = None
    present: bool | None = None


def camera_T_c2b(calibration: NDArray[np.float64] | None = None,
                 dataset: NDArray[np.float64] | None = None,
                 source: NDArray[np.float64] | None = None) -> NDArray[np.float64] | None:
    """The camera pose a frame is answered in, the first one known of: the user's calibration
    (``--calib``), the dataset the user named (``predict --dataset``), the frame's own source's
    (a dataset folder's ``dataset.json``, the lab's camera); None where none is."""
    for T in (calibration, dataset, source):
        if T is not None:
            return T
    return None


NO_CAMERA_POSE = ("no camera pose (T_c2b) for this frame: give --calib FILE (predict: or "
                  "--dataset DIR)")


def parse_samples(text: str, n: int, where: str = "--sample") -> list[int]:
    """Sample indices from ``"3"``, ``"0,4,7"``, ``"10-19"`` (inclusive), ``"-1"`` (from the
    end) or ``"all"``, for a dataset of ``n`` samples.

    Raises:
        InputError: not indices, or out of ``range(n)``.
    """
    if text.strip() == "all":
        return list(range(n))
    out: list[int] = []
    for part in text.split(","):
        one = re.fullmatch(r"\s*(-?\d+)\s*", part)
        span = re.fullmatch(r"\s*(\d+)\s*-\s*(\d+)\s*", part)
        if one:
            out.append(int(one.group(1)))
        elif span and int(span.group(2)) >= int(span.group(1)):
            out += range(int(span.group(1)), int(span.group(2)) + 1)
        else:
            raise InputError(f"{where} {text!r}: expected indices like 3, 0,4,7, 10-19 or all")
    bad = [i for i in out if not -n <= i < n]
    if bad:
        raise InputError(f"{where} {bad[0]}: out of range (the dataset has {n} samples)")
    return [i % n for i in out]


def dataset_frames(ds: Any, indices: Iterable[int]) -> Iterator[InputFrame]:
    """The samples ``indices`` of a :class:`posevox.data.Dataset`, with their labels and the
    dataset's ``T_c2b``; a damaged sample file gives its frame an ``error``."""
    for i in indices:
        s = ds.samples[i]
        name = f"{ds.root} sample {i}"
        label = (s.x_m, s.y_m, s.yaw_deg) if s.present else None
        try:
            cloud = ds.load_cloud(i)
        except PoseVoxError as err:
            yield InputFrame(i, name, s.stamp_ns, error=str(err), source=str(ds.root),
                             T_c2b=ds.info.T_c2b, label=label, present=s.present)
            continue
        yield InputFrame(i, name, s.stamp_ns, cloud=cloud, source=str(ds.root),
                         T_c2b=ds.info.T_c2b, label=label, present=s.present)


def source_frames(
    inputs: Sequence[str | os.PathLike[str]],
    *,
    topic: str | None = None,
    intrinsics: Intrinsics | None = None,
    depth_scale_m: float | None = None,
    notes: list[str] | None = None,
    losses: dict[str, int | None] | None = None,
) -> Iterator[InputFrame]:
    """Every frame of every input, in order, through the readers of ``posevox run``
    (:func:`open_input`).

    An input that cannot be opened gives one frame with its ``error``; a frame that cannot be
    read (a damaged file in a folder, a bad message) its own; neither stops the others.

    Args:
        inputs: files and folders (see the module docstring).
        topic: the PointCloud2 topic of recordings (None: each one's only cloud topic).
        intrinsics, depth_scale_m: for RGB-D PNG pairs (else read beside them; depth 1 mm).
        notes: where given, what the readers had to work around is added to it once each
            input is read (a half-written MCAP: where it was cut), for the user to hear.
        losses: where given, each damaged input (a recording with a chunk that could not be
            read) -> the clouds lost in it (None: how many, it no longer tells).
    """
    for spec in inputs:
        text = os.fspath(spec)
        try:
            source = open_input(text, topic=topic, intrinsics=intrinsics,
                                 depth_scale_m=depth_scale_m)
        except PoseVoxError as err:
            yield InputFrame(0, text, None, error=str(err), source=text)
            continue
        single = Path(text).is_file() and source.kind in ("clouds", "npz", "rgbd")
        try:
            for frame in source:
                if single:
                    name = text
                elif source.kind in ("clouds", "npz", "rgbd"):
                    name = str(Path(text) / frame.name)
                else:
                    name = f"{text} {frame.name}"
                bad = frame.error is not None or frame.cloud is None
                yield InputFrame(frame.index, name, frame.stamp_ns,
                                 cloud=None if bad else frame.cloud,
                                 error=(frame.error or "unreadable frame") if bad else None,
                                 source=text, T_c2b=source.T_c2b)
        except PoseVoxError as err:
            yield InputFrame(0, text, None, error=str(err), source=text)
        finally:
            if notes is not None:
                notes.extend(n for n in source.notes if n not in notes)
            if losses is not None and source.damaged:
                losses[text] = source.lost or None
            source.close()
