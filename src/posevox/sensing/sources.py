"""Where clouds come from, one frame at a time: recordings, folders and captures.

:func:`open_source` turns what a user types after ``--source`` into a :class:`Source`, an
iterable of :class:`SourceFrame` in capture order:

=========================================  ==================================================
``rec.bag``                                a ROS 1 bag (``sensor_msgs/PointCloud2`` on ``topic``)
``rec/`` with ``metadata.yaml``            a ROS 2 bag, sqlite3 or MCAP storage
``rec.mcap``                               a bare MCAP file (ROS 2 CDR messages)
a folder of ``.ply`` / ``.pcd`` files      sorted by name, numbers compared as numbers
a folder with ``rgb/`` and ``depth/``      RGB-D PNG pairs matched by file stem (the dataset
                                           format's layout; ``color/`` or ``colour/`` also do),
                                           or flat ``NAME_depth.png`` / ``NAME-depth.png``
                                           beside ``NAME_rgb.png`` / ``NAME-color.png``
                                           (YCB-Video's layout)
one depth ``.png`` file                    that pair alone (its colour image found as above)
a folder of ``.npz`` captures              RealSense-style ``rgb``, ``depth_m``, ``K``
one ``.ply``, ``.pcd`` or ``.npz`` file    a single frame
=========================================  ==================================================

``sim:OBJECT``, the simulated lab's camera (:mod:`posevox.lab.stream`), is a source too, but the
lab is a layer above sensing: :func:`posevox.runtime.inputs.open_input` opens it, and hands
everything else to :func:`open_source`.

Readers are those of :mod:`posevox.sensing.bags`, :mod:`~posevox.sensing.files` and
:mod:`~posevox.sensing.images`; this module only walks the inputs.

Faults are kept apart by where they lie. A source that cannot be opened at all (no such path, an
unreadable bag, a topic that is not there, a topic of another type) raises :class:`InputError` with
one line naming it. A frame that cannot be read (a corrupt PLY in a folder, a message without
x/y/z fields, a truncated chunk) is yielded as a :class:`SourceFrame` with ``error`` set and no
cloud, so that a live chain answers it as skipped and goes on.

A damaged recording is read for every cloud still in it (:mod:`posevox.sensing.recovery`): a ROS 1
bag without its index (cut short: a killed ``rosbag record``, a full disk) chunk by chunk from its
start, as ``rosbag reindex`` would; a half-written MCAP record by record with the ``mcap``
package (without it the error says how to recover the file); a ROS 2 sqlite3 bag row by row. A
chunk that does not decompress or parse, or a row that does not read, is skipped and reading
goes on. The source's ``notes`` say each such thing once (where a file was cut, the skipped
chunk's bag time span and message count), ``lost`` counts the clouds known lost and
``damaged`` says that some were.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import re
import threading
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import CloudError, InputError, PoseVoxError
from posevox.extras import require
from posevox.frames import check_T
from posevox.sensing.bags import POINTCLOUD2, cloud_from_pointcloud2
from posevox.sensing.camera import Intrinsics, read_intrinsics
from posevox.sensing.cloud import PointCloud
from posevox.sensing.files import CLOUD_SUFFIXES, describe_error, read_cloud
from posevox.sensing.images import read_rgbd_npz, read_rgbd_pair
from posevox.sensing.recovery import BagMessage, RecoveredStream, open_stream

__all__ = [
    "BagMessage",
    "BagSource",
    "CloudFolderSource",
    "NpzSource",
    "RGBDFolderSource",
    "Source",
    "SourceFrame",
    "open_source",
    "prefetch",
]

_RGB_DIRS = ("rgb", "color", "colour")
_IMAGE_SUFFIXES = (".png",)


@dataclass
class SourceFrame:
    """One frame of a source.

    Attributes:
        index: 0-based position in the source (every frame counts, unreadable ones too).
        name: where it came from, for messages and output lines (a file, ``topic #i``).
        stamp_ns: the capture time (header stamp, file name, ``stamp_ns`` array), or None.
        cloud: the cloud in the camera frame, or None when the frame could not be read.
        error: why the frame could not be read (one line), else None.
        truth: where the source knows it (the lab): object name -> (x_m, y_m, yaw_deg) in the
            base frame.
        message: the stored message for a recording (``--out-bag`` copies it), else None.
        frame_id: the sensor frame the message's header names (recordings), else None.
    """

    index: int
    name: str
    stamp_ns: int | None
    cloud: PointCloud | None = None
    error: str | None = None
    truth: dict[str, tuple[float, float, float]] | None = None
    message: BagMessage | None = None
    frame_id: str | None = None


class Source:
    """A stream of frames; iterate it once (``for frame in source``), then :meth:`close`.

    Attributes:
        kind: ``"ros1"``, ``"sqlite3"``, ``"mcap"`` (a ROS 2 bag or a bare MCAP), ``"clouds"``,
            ``"rgbd"``, ``"npz"`` or ``"sim"``.
        name: what was opened (the path, or ``sim:OBJECT``).
        T_c2b: (4, 4) the camera pose in the base frame where the source knows it (the lab; a
            posevox dataset folder's ``dataset.json``), else None.
        passthrough: for recordings, called with every :class:`BagMessage` of the other topics,
            in recording order (``--out-bag`` sets it to copy them).
        notes: what the source had to work around, for the user (a half-written file read up to
            its cut, a damaged chunk skipped), filled while iterating.
        lost, damaged: frames known lost in damaged parts, and whether any part was (see the
            properties).
    """

    kind = "source"

    def __init__(self, name: str) -> None:
        self.name = name
        self.T_c2b: NDArray[np.float64] | None = None
        self.passthrough: Callable[[BagMessage], None] | None = None
        self.notes: list[str] = []

    def __iter__(self) -> Iterator[SourceFrame]:
        raise NotImplementedError

    def __len__(self) -> int:
        """The number of frames where known in advance (0 where not)."""
        return 0

    @property
    def lost(self) -> int:
        """Frames known lost in damaged parts of the source (a recording's skipped chunks)."""
        return 0

    @property
    def damaged(self) -> bool:
        """Whether a part of the source could not be read, its frames lost (counted or not)."""
        return False

    def close(self) -> None:
        """Release files and readers (iterating again is not supported)."""

    def __enter__(self) -> Source:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------- recordings


def _why(err: BaseException) -> str:
    return describe_error(err)


def _recovery_hint(path: Path, err: BaseException) -> str:
    text = str(err)
    if path.suffix == ".active" or "reindex" in text.lower() or "not indexed" in text.lower():
        return f"; an unfinished ROS 1 bag: run `rosbag reindex {path}` first"
    if path.is_dir() and not (path / "metadata.yaml").exists():
        return f"; a ROS 2 bag without metadata.yaml: run `ros2 bag reindex {path}` first"
    return ""


class BagSource(Source):
    """The ``sensor_msgs/PointCloud2`` messages of one topic of a recording, in bag order.

    ``rosbags`` reads the recording through its index. Where it cannot (a ROS 1 bag cut short,
    a half-written MCAP, a ROS 2 bag folder without ``metadata.yaml``) or stops inside it (a
    chunk that does not decompress, a damaged sqlite3 row), the source reads on without the
    index (:mod:`posevox.sensing.recovery`): from the start, skipping what it has yielded
    already, every message that is still there, with ``notes`` on what was cut or skipped and
    ``lost`` / ``damaged`` for the clouds lost.

    Args:
        path: a ROS 1 ``.bag``, a ROS 2 bag folder (sqlite3 or MCAP) or a bare ``.mcap``.
        topic: the cloud topic; None takes the recording's only PointCloud2 topic.

    Raises:
        InputError: unreadable recording, no such topic (the topics there are listed), a topic of
            another type, or several cloud topics and none chosen.
        MissingExtraError: rosbags is not installed (the ``ros`` extra).
    """

    def __init__(self, path: str | os.PathLike[str], topic: str | None = None) -> None:
        p = Path(path)
        super().__init__(str(p))
        self.path = p
        if not p.exists():
            raise InputError(f"{p}: no such recording")
        self._reader: Any = None
        self._stream: RecoveredStream | None = None
        self._failed = False
        highlevel = require("rosbags.highlevel")
        counts: dict[str, int] = {}
        try:
            reader = highlevel.AnyReader([p])
            reader.open()
            self._reader = reader
            topics = {c.topic: c.msgtype for c in reader.connections}
            for c in reader.connections:
                counts[c.topic] = counts.get(c.topic, 0) + int(c.msgcount)
        except PoseVoxError:
            raise
        except Exception as err:  # corrupt files fail anywhere inside the third-party parser
            self._stream = self._recover(err, indexed=False)
            topics, counts = self._stream.topics, self._stream.counts
            self.notes = self._stream.notes
        if self._reader is not None:
            self.kind = "ros1" if not reader.is2 else _storage_of(p)
        else:
            assert self._stream is not None
            self.kind = self._stream.kind
        self.topics = topics
        clouds = sorted(t for t, m in topics.items() if m == POINTCLOUD2)
        if topic is None:
            if len(clouds) != 1:
                self.close()
                listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
                what = "no PointCloud2 topic" if not clouds else "several PointCloud2 topics"
                raise InputError(f"{p}: {what}; choose one with --topic (topics: {listing})")
            topic = clouds[0]
        if topic not in topics:
            self.close()
            listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
            raise InputError(f"{p}: no topic {topic!r} (topics: {listing})")
        if topics[topic] != POINTCLOUD2:
            self.close()
            raise InputError(f"{p}: topic {topic!r} holds {topics[topic]}, expected {POINTCLOUD2}")
        self.topic = topic
        self._count = counts.get(topic, 0)

    def _recover(self, err: BaseException, *, indexed: bool) -> RecoveredStream:
        """The stream that reads on where rosbags failed with ``err``, or the error saying so."""
        p = self.path
        try:
            stream = open_stream(p, err, indexed=indexed)
        except InputError as failed:
            raise InputError(f"{failed}{_recovery_hint(p, err)}") from err
        except Exception as failed:  # a damage the readers without the index did not foresee
            raise InputError(
                f"{p}: not a readable ROS 1 bag, ROS 2 bag or MCAP file ({_why(err)}; read "
                f"without its index: {_why(failed)}){_recovery_hint(p, err)}"
            ) from failed
        if stream is None:
            raise InputError(
                f"{p}: not a readable ROS 1 bag, ROS 2 bag or MCAP file "
                f"({_why(err)}){_recovery_hint(p, err)}"
            ) from err
        return stream

    def __len__(self) -> int:
        return self._count

    @property
    def lost(self) -> int:
        """Clouds of the topic known lost in damaged parts of the recording (so far)."""
        return self._stream.lost.get(self.topic, 0) if self._stream is not None else 0

    @property
    def damaged(self) -> bool:
        """Whether a part of the recording could not be read (clouds lost, counted or not)."""
        return self._failed or (self._stream is not None and self._stream.damaged)

    def _messages(self) -> Iterator[BagMessage]:
        if self._stream is not None:
            yield from self._stream.messages()
            return
        done: Counter[tuple[str, int]] = Counter()
        try:
            for connection, timestamp, rawdata in self._reader.messages():
                done[(connection.topic, int(timestamp))] += 1
                yield BagMessage(connection.topic, connection.msgtype, int(timestamp), rawdata,
                                 connection)
        except Exception as err:  # a chunk or row that does not read: read on without rosbags
            self._stream = self._recover(err, indexed=True)
            self.notes = self._stream.notes
            yield from self._stream.messages(skip=done)

    def _deserialize(self, m: BagMessage) -> Any:
        if self._stream is not None:
            return self._stream.deserialize(m)
        return self._reader.deserialize(m.rawdata, m.msgtype)

    def __iter__(self) -> Iterator[SourceFrame]:
        yielded = 0
        messages = self._messages()
        while True:
            try:
                m = next(messages, None)
            except PoseVoxError as err:
                self._failed = True
                index = yielded + self.lost
                yield SourceFrame(index, f"{self.topic} #{index}", None, error=str(err))
                return
            except Exception as err:  # what even reading without the index could not get past
                self._failed = True
                index = yielded + self.lost
                where = f"{self.path}: {self.topic} message {index}"
                yield SourceFrame(
                    index, f"{self.topic} #{index}", None,
                    error=f"{where}: unreadable, the rest of the recording is lost ({_why(err)})",
                )
                return
            if m is None:
                return
            if m.topic != self.topic:
                if self.passthrough is not None:
                    self.passthrough(m)
                continue
            # the position in the recording: the clouds lost in damaged parts before count too
            index = yielded + self.lost
            where = f"{self.path}: {self.topic} message {index}"
            name = f"{self.topic} #{index}"
            try:
                msg = self._deserialize(m)
                cloud = cloud_from_pointcloud2(msg, where=where)
            except PoseVoxError as err:
                yield SourceFrame(index, name, _header_stamp(m, self), error=str(err), message=m)
            except Exception as err:  # a CDR / ROS 1 payload that does not parse
                yield SourceFrame(index, name, None, error=f"{where}: unreadable ({_why(err)})",
                                  message=m)
            else:
                frame_id = str(getattr(getattr(msg, "header", None), "frame_id", "") or "")
                yield SourceFrame(index, name, cloud.stamp_ns, cloud=cloud, message=m,
                                  frame_id=frame_id or None)
            yielded += 1

    def close(self) -> None:
        if self._reader is not None:
            # closing a reader of a corrupt file must not hide the first error
            with contextlib.suppress(Exception):
                self._reader.close()
            self._reader = None
        if self._stream is not None:
            self._stream.close()


def _header_stamp(m: BagMessage, src: BagSource) -> int | None:
    """The header stamp of a message whose cloud was refused, where it still parses."""
    try:
        stamp = src._deserialize(m).header.stamp
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    except Exception:  # the payload itself is what was wrong
        return None


def _storage_of(p: Path) -> str:
    if p.is_file():
        return "mcap"
    return "mcap" if any(p.glob("*.mcap")) else "sqlite3"


# ---------------------------------------------------------------- folders and files


def _natural_key(p: Path) -> list[Any]:
    return [int(s) if s.isdigit() else s for s in re.split(r"(\d+)", p.name)]


def _stamp_from_stem(stem: str) -> int | None:
    """A stamp in a file name: integer nanoseconds (>= 1e17) or seconds with a fraction, as
    pcl_ros's bag_to_pcd and most recorders name files; else None."""
    if re.fullmatch(r"\d{17,20}", stem):
        return int(stem)
    m = re.fullmatch(r"(\d{9,11})[._](\d{1,9})", stem)
    if m:
        return int(m.group(1)) * 1_000_000_000 + int(m.group(2).ljust(9, "0"))
    return None


class CloudFolderSource(Source):
    """The ``.ply`` / ``.pcd`` files of a folder (or one file), sorted by name.

    ``stamp_ns`` comes from the file name where it is a stamp (``1700000000123456789.pcd``,
    ``1700000000.123456789.pcd``), else None.
    """

    kind = "clouds"

    def __init__(self, path: str | os.PathLike[str]) -> None:
        p = Path(path)
        super().__init__(str(p))
        if p.is_file():
            self.files = [p]
        else:
            self.files = sorted(
                (f for f in p.iterdir() if f.is_file() and f.suffix.lower() in CLOUD_SUFFIXES),
                key=_natural_key,
            )
        if not self.files:
            raise InputError(f"{p}: no .ply or .pcd file")
        self.T_c2b = _dataset_T_c2b(p if p.is_dir() else p.parent)

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self) -> Iterator[SourceFrame]:
        for i, f in enumerate(self.files):
            stamp = _stamp_from_stem(f.stem)
            try:
                cloud = read_cloud(f)
            except CloudError as err:
                yield SourceFrame(i, f.name, stamp, error=str(err))
                continue
            cloud.stamp_ns = stamp
            yield SourceFrame(i, f.name, stamp, cloud=cloud)


def _dataset_json(folder: Path) -> dict[str, Any] | None:
    for d in (folder, folder.parent):
        f = d / "dataset.json"
        if f.is_file():
            try:
                data = json.loads(f.read_text(encoding="utf-8"))
            except (OSError, json.JSONDecodeError) as err:
                raise InputError(f"{f}: unreadable ({err})") from err
            return data if isinstance(data, dict) else None
    return None


def _dataset_T_c2b(folder: Path) -> NDArray[np.float64] | None:
    data = _dataset_json(folder)
    if data is None or "T_c2b" not in data:
        return None
    return check_T(data["T_c2b"], f"{folder}/dataset.json: T_c2b")


def _folder_intrinsics(folder: Path) -> tuple[Intrinsics | None, float | None]:
    for name in ("intrinsics.json", "camera.json"):
        f = folder / name
        if f.is_file():
            return read_intrinsics(f)
    data = _dataset_json(folder)
    if data is not None and data.get("intrinsics") is not None:
        return (
            Intrinsics.from_json(data["intrinsics"], where=f"{folder}/dataset.json: intrinsics"),
            data.get("depth_scale_m"),
        )
    return None, None


class RGBDFolderSource(Source):
    """Colour and depth PNG pairs of a folder: ``rgb/`` (or ``color/``, ``colour/``) and
    ``depth/`` subfolders matched by file stem, or flat ``NAME_rgb.png`` / ``NAME_depth.png``
    (``-`` for ``_`` and ``color`` / ``colour`` for ``rgb`` too: YCB-Video writes
    ``000001-color.png`` / ``000001-depth.png``); or one depth PNG and its colour image.

    Args:
        path: the folder, or one depth PNG.
        intrinsics: the depth camera's intrinsics; None reads ``intrinsics.json`` or
            ``camera.json`` in the folder (an ``intrinsics`` object or the bare keys) or a posevox
            dataset's ``dataset.json``.
        depth_scale_m: metres per depth unit; None takes the folder's (``depth_scale_m``) or 1 mm.

    Raises:
        InputError: no pair, or no intrinsics anywhere.
    """

    kind = "rgbd"

    def __init__(
        self,
        path: str | os.PathLike[str],
        intrinsics: Intrinsics | None = None,
        depth_scale_m: float | None = None,
    ) -> None:
        p = Path(path)
        super().__init__(str(p))
        self.pairs = _rgbd_pairs(p) if p.is_dir() else _pair_of_depth(p)
        if p.is_file() and not self.pairs:
            raise InputError(
                f"{p}: no colour image for this depth PNG (expected NAME_rgb.png, "
                "NAME-color.png or ../rgb/NAME.png beside it)"
            )
        if p.is_file():
            p = p.parent  # the folder's intrinsics.json / dataset.json apply
        if not self.pairs:
            raise InputError(
                f"{p}: no RGB-D pair (expected rgb/ and depth/ PNGs with matching names, or "
                "NAME_rgb.png beside NAME_depth.png)"
            )
        found, scale = _folder_intrinsics(p)
        self.intrinsics = intrinsics or found
        if self.intrinsics is None:
            raise InputError(
                f"{p}: no intrinsics for the depth images: give them in the calibration file "
                "(intrinsics: {width, height, fx, fy, cx, cy}) or in intrinsics.json here"
            )
        self.depth_scale_m = float(depth_scale_m or scale or 0.001)
        self.T_c2b = _dataset_T_c2b(p)

    def __len__(self) -> int:
        return len(self.pairs)

    def __iter__(self) -> Iterator[SourceFrame]:
        assert self.intrinsics is not None
        for i, (rgb, depth) in enumerate(self.pairs):
            stem = depth.stem.removesuffix("_depth")
            stamp = _stamp_from_stem(stem)
            try:
                cloud = read_rgbd_pair(rgb, depth, self.intrinsics, self.depth_scale_m,
                                       stamp_ns=stamp)
            except CloudError as err:
                yield SourceFrame(i, depth.name, stamp, error=str(err))
                continue
            yield SourceFrame(i, depth.name, stamp, cloud=cloud)


def _rgbd_pairs(p: Path) -> list[tuple[Path, Path]]:
    if not p.is_dir():
        return []
    depth_dir = p / "depth"
    rgb_dir = next((p / d for d in _RGB_DIRS if (p / d).is_dir()), None)
    if depth_dir.is_dir() and rgb_dir is not None:
        rgbs = {f.stem: f for f in rgb_dir.iterdir() if f.suffix.lower() in _IMAGE_SUFFIXES}
        depths = sorted(
            (f for f in depth_dir.iterdir() if f.suffix.lower() in _IMAGE_SUFFIXES),
            key=_natural_key,
        )
        return [(rgbs[d.stem], d) for d in depths if d.stem in rgbs]
    depths = sorted({*p.glob("*_depth.png"), *p.glob("*-depth.png")}, key=_natural_key)
    return [pair for d in depths for pair in _pair_of_depth(d)]


def _pair_of_depth(d: Path) -> list[tuple[Path, Path]]:
    """``[(colour, depth)]`` for one depth PNG (flat ``NAME_depth.png`` / ``NAME-depth.png``
    beside its colour image, or ``depth/NAME.png`` beside ``rgb/NAME.png``), else ``[]``."""
    for sep in ("_", "-"):
        if d.name.endswith(f"{sep}depth.png"):
            stem = d.name.removesuffix(f"{sep}depth.png")
            for tag in _RGB_DIRS:
                c = d.parent / f"{stem}{sep}{tag}.png"
                if c.is_file():
                    return [(c, d)]
            return []
    if d.parent.name == "depth":
        for tag in _RGB_DIRS:
            c = d.parent.parent / tag / d.name
            if c.is_file():
                return [(c, d)]
    return []


class NpzSource(Source):
    """RealSense-style ``.npz`` captures (``rgb``, ``depth_m``, ``K``; optional ``stamp_ns``) of
    a folder sorted by name, or one file."""

    kind = "npz"

    def __init__(self, path: str | os.PathLike[str]) -> None:
        p = Path(path)
        super().__init__(str(p))
        self.files = [p] if p.is_file() else sorted(p.glob("*.npz"), key=_natural_key)
        if not self.files:
            raise InputError(f"{p}: no .npz capture")

    def __len__(self) -> int:
        return len(self.files)

    def __iter__(self) -> Iterator[SourceFrame]:
        for i, f in enumerate(self.files):
            try:
                frame = read_rgbd_npz(f)
                stamp_a = frame.arrays.get("stamp_ns")
                stamp = int(stamp_a) if stamp_a is not None and stamp_a.size == 1 else (
                    _stamp_from_stem(f.stem))
                cloud = frame.cloud()
            except CloudError as err:
                yield SourceFrame(i, f.name, _stamp_from_stem(f.stem),
                                  error=f"{f}: {err}" if str(f) not in str(err) else str(err))
                continue
            cloud.stamp_ns = stamp
            yield SourceFrame(i, f.name, stamp, cloud=cloud)


# ---------------------------------------------------------------- dispatch


def open_source(
    spec: str | os.PathLike[str],
    *,
    topic: str | None = None,
    intrinsics: Intrinsics | None = None,
    depth_scale_m: float | None = None,
) -> Source:
    """Open a recording, a capture or a folder of them (see the module docstring for the kinds).

    Args:
        spec: a path.
        topic: the cloud topic of a recording (None: its only PointCloud2 topic).
        intrinsics, depth_scale_m: for a folder of RGB-D pairs (else read from the folder).

    Raises:
        InputError: the source cannot be opened at all (one line naming it); ``sim:OBJECT``,
            which :func:`posevox.runtime.inputs.open_input` opens.
    """
    text = os.fspath(spec)
    if text.startswith("sim:"):
        raise InputError(f"{text}: the lab's camera is opened by posevox.runtime.inputs."
                         "open_input (posevox run --source), not by the sensing layer")
    p = Path(text)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if p.is_file():
        suffix = p.suffix.lower()
        if suffix in (".bag", ".mcap", ".active") or p.name.endswith(".bag.active"):
            return BagSource(p, topic)
        if suffix in CLOUD_SUFFIXES:
            return CloudFolderSource(p)
        if suffix == ".npz":
            return NpzSource(p)
        if suffix == ".png":
            return RGBDFolderSource(p, intrinsics, depth_scale_m)
        if suffix in (".db3", ".yaml"):
            return BagSource(p.parent, topic)
        raise InputError(
            f"{p}: unknown source file type {p.suffix!r} (a .bag, .mcap, .ply, .pcd, .npz or a "
            "depth .png)"
        )
    if (p / "metadata.yaml").exists() or any(p.glob("*.db3")) or any(p.glob("*.mcap")):
        return BagSource(p, topic)
    kinds = []
    if any(f.suffix.lower() in CLOUD_SUFFIXES for f in p.iterdir()):
        kinds.append("clouds")
    if _rgbd_pairs(p):
        kinds.append("rgbd")
    if any(p.glob("*.npz")):
        kinds.append("npz")
    if len(kinds) > 1:
        raise InputError(f"{p}: holds several kinds of frame ({', '.join(kinds)}); keep one")
    if kinds == ["clouds"]:
        return CloudFolderSource(p)
    if kinds == ["rgbd"]:
        return RGBDFolderSource(p, intrinsics, depth_scale_m)
    if kinds == ["npz"]:
        return NpzSource(p)
    raise InputError(
        f"{p}: no frames here (a ROS bag folder, .ply/.pcd files, rgb/ + depth/ PNGs or .npz "
        "captures)"
    )


def prefetch(frames: Iterable[SourceFrame], depth: int = 2) -> Iterator[SourceFrame]:
    """Read ``frames`` in a background thread, ``depth`` frames ahead, so that reading the next
    frame overlaps processing this one (the readers release the GIL in file I/O and NumPy).

    An exception in the reader is raised here, at the frame where it happened. Stopping early
    (``break``, Ctrl-C) stops the reader after at most ``depth`` more frames.
    """
    q: queue.Queue[tuple[str, Any]] = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()

    def work() -> None:
        try:
            for f in frames:
                while not stop.is_set():
                    try:
                        q.put(("frame", f), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(("end", None))
        except BaseException as err:  # handed to the consumer, raised there
            q.put(("error", err))

    t = threading.Thread(target=work, name="posevox-prefetch", daemon=True)
    t.start()
    try:
        while True:
            kind, item = q.get()
            if kind == "end":
                return
            if kind == "error":
                raise item
            yield item
    finally:
        stop.set()
        while t.is_alive():
            try:
                q.get_nowait()
            except queue.Empty:
                t.join(0.05)
