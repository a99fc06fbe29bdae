"""Point clouds from ROS recordings: ROS 1 ``.bag``, ROS 2 bags (sqlite3 or MCAP), ``.mcap`` files.

Reading goes through the ``rosbags`` library (the ``ros`` extra), so no ROS installation is needed.
A ``sensor_msgs/PointCloud2`` message is decoded without copying its payload: the data buffer is
viewed with a NumPy structured dtype built from the message's fields, offsets, ``point_step``,
``row_step`` and endianness, and only x, y, z and the colour are gathered into the (N, 6) array of
:class:`~posevox.sensing.cloud.PointCloud`.

Layouts:
    * iai_kinect2's ``/kinect2/sd/points`` (depth_image_proc): x, y, z float32 at offsets 0, 4, 8,
      rgb packed into a float32 at offset 16, ``point_step`` 32, organised 512 x 424,
      ``is_dense`` false (NaN where there is no return);
    * any other layout with x, y, z (any numeric type) and optionally ``rgb`` or ``rgba`` (packed
      0x00RRGGBB / 0xAARRGGBB in a 4-byte field, as PCL writes it) or separate ``r``, ``g``, ``b``.

Clouds come in the camera (sensor) frame with ``stamp_ns`` from the message header. Errors name
the recording, the topic and the 0-based index of the message on that topic.

Writing (:func:`write_bag_clouds`) produces the iai_kinect2 layout; the simulated lab and the tests
use it to make recordings as real hardware would.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

from posevox.errors import CloudError, InputError, PoseVoxError
from posevox.extras import require
from posevox.sensing.cloud import PointCloud

__all__ = [
    "BAG_FORMATS",
    "POINTCLOUD2",
    "TopicInfo",
    "bag_topics",
    "cloud_from_pointcloud2",
    "iter_bag_clouds",
    "read_bag_clouds",
    "write_bag_clouds",
]

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
# "ros1": a .bag file; "sqlite3" / "mcap": a ROS 2 bag folder with metadata.yaml.
BAG_FORMATS = ("ros1", "sqlite3", "mcap")

# sensor_msgs/PointField datatypes -> NumPy type codes (without byte order).
_POINTFIELD_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a recording: its message type (e.g. ``sensor_msgs/msg/PointCloud2``) and count."""

    msgtype: str | None
    count: int


def _rosbags(module: str) -> Any:
    return require(module)


def _open_reader(path: Path) -> Any:
    if not path.exists():
        raise InputError(f"{path}: no such recording")
    highlevel = _rosbags("rosbags.highlevel")
    try:
        reader = highlevel.AnyReader([path])
        reader.open()
    except PoseVoxError:
        raise
    except Exception as err:  # a corrupt file can fail anywhere inside the third-party parser
        raise InputError(
            f"{path}: not a readable ROS 1 bag, ROS 2 bag or MCAP file ({_why(err)})"
        ) from err
    return reader


def _why(err: BaseException) -> str:
    text = " ".join(str(err).split())
    if len(text) > 160:
        text = text[:157] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def bag_topics(path: str | os.PathLike[str]) -> dict[str, TopicInfo]:
    """The topics of a recording with their message type and message count.

    Args:
        path: a ROS 1 ``.bag`` file, a ROS 2 bag folder (sqlite3 or MCAP) or an ``.mcap`` file.
    """
    p = Path(path)
    reader = _open_reader(p)
    try:
        return {
            name: TopicInfo(info.msgtype, int(info.msgcount))
            for name, info in reader.topics.items()
        }
    except Exception as err:
        raise InputError(f"{p}: cannot list topics ({_why(err)})") from err
    finally:
        _close(reader)


def _close(reader: Any) -> None:
    try:
        reader.close()
    except Exception:  # closing a reader of a corrupt file must not hide the first error
        return


def iter_bag_clouds(
    path: str | os.PathLike[str],
    topic: str,
    *,
    frame: str = "camera",
) -> Iterator[PointCloud]:
    """Yield the ``sensor_msgs/PointCloud2`` messages of ``topic`` as point clouds, in bag order.

    Args:
        path: a ROS 1 ``.bag`` file, a ROS 2 bag folder (sqlite3 or MCAP) or an ``.mcap`` file.
        topic: the cloud topic, e.g. ``/kinect2/sd/points``.
        frame: the frame name given to the clouds (they are in the sensor's frame).

    Yields:
        :class:`PointCloud` with ``points`` (N, 6) float32 (x, y, z metres, NaN = no return; r, g,
        b in [0, 1]), ``shape`` (height, width) for organised clouds (height > 1), ``stamp_ns`` from
        the header.

    Raises:
        InputError: the recording is unreadable, has no such topic, or the topic is not PointCloud2.
            This reader is strict: it reads through rosbags' index and stops at the first damage
            (a bag cut short, a corrupt chunk); :class:`posevox.sensing.sources.BagSource`, what
            ``posevox run``, ``predict`` and ``label`` read with, reads every cloud left.
        CloudError: a message lacks x/y/z fields or its data is shorter than its layout says; the
            message names the 0-based index of the message on the topic.
    """
    p = Path(path)
    reader = _open_reader(p)
    try:
        try:
            connections = [c for c in reader.connections if c.topic == topic]
        except Exception as err:
            raise InputError(f"{p}: cannot list topics ({_why(err)})") from err
        if not connections:
            names = sorted({c.topic for c in reader.connections})
            raise InputError(f"{p}: no topic {topic!r} (topics: {', '.join(names) or 'none'})")
        bad = [c.msgtype for c in connections if c.msgtype != POINTCLOUD2]
        if bad:
            raise InputError(f"{p}: topic {topic!r} holds {bad[0]}, expected {POINTCLOUD2}")
        index = 0
        messages = reader.messages(connections=connections)
        while True:
            where = f"{p}: {topic} message {index}"
            try:
                item = next(messages, None)
                if item is None:
                    break
                connection, _, rawdata = item
                msg = reader.deserialize(rawdata, connection.msgtype)
            except PoseVoxError:
                raise
            except Exception as err:  # corrupt chunk, record or CDR payload
                raise InputError(f"{where}: unreadable ({_why(err)})") from err
            yield cloud_from_pointcloud2(msg, where=where, frame=frame)
            index += 1
    finally:
        _close(reader)


def read_bag_clouds(
    path: str | os.PathLike[str], topic: str, *, frame: str = "camera"
) -> list[PointCloud]:
    """All clouds of ``topic`` (see :func:`iter_bag_clouds`) as a list."""
    return list(iter_bag_clouds(path, topic, frame=frame))


def _stamp_ns(msg: Any) -> int:
    stamp = msg.header.stamp
    if hasattr(stamp, "secs"):  # rospy's genpy Time (a live ROS 1 message)
        return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _words(raw: NDArray[np.uint8], fields: dict[str, tuple[int, int, int]],
           colour_field: str | None, point_step: int, row_step: int) -> NDArray[np.uint32] | None:
    """The payload as aligned little-endian 4-byte words where x, y, z are single float32
    fields and the colour (if any) a packed 4-byte one, all on word boundaries (iai_kinect2's
    and PCL's layouts); else None (the structured-dtype path decodes the rest)."""
    need = [fields[c] for c in ("x", "y", "z")]
    if any(d != 7 or max(k, 1) != 1 for _, d, k in need):
        return None
    if colour_field is not None:
        need.append(fields[colour_field])
        if fields[colour_field][1] not in (5, 6, 7) or max(fields[colour_field][2], 1) != 1:
            return None
    elif all(c in fields for c in ("r", "g", "b")):
        return None
    if point_step % 4 or row_step % 4 or any(o % 4 for o, _, _ in need):
        return None
    w = raw[: len(raw) - len(raw) % 4].view(np.uint32)
    return w if w.flags.aligned and w.flags.c_contiguous else None


@numba.njit(cache=True, nogil=True)
def _decode_words_nb(words: NDArray[np.uint32], height: int, width: int, row_w: int,
                     step_w: int, ox: int, oy: int, oz: int, oc: int,
                     out: NDArray[np.float32]) -> None:
    # what the structured-dtype path computes, in one pass: x, y, z (all NaN where one is not
    # finite), the packed 0x00RRGGBB colour over 255 in float32 (grey without one)
    xyz = words.view(np.float32)
    for r in range(height):
        for c in range(width):
            b = r * row_w + c * step_w
            i = r * width + c
            x, y, z = xyz[b + ox], xyz[b + oy], xyz[b + oz]
            if np.isfinite(x) and np.isfinite(y) and np.isfinite(z):
                out[i, 0], out[i, 1], out[i, 2] = x, y, z
            else:
                out[i, 0] = out[i, 1] = out[i, 2] = np.nan
            if oc < 0:
                out[i, 3] = out[i, 4] = out[i, 5] = np.float32(0.5)
            else:
                p = words[b + oc]
                out[i, 3] = np.float32((p >> 16) & 0xFF) / np.float32(255.0)
                out[i, 4] = np.float32((p >> 8) & 0xFF) / np.float32(255.0)
                out[i, 5] = np.float32(p & 0xFF) / np.float32(255.0)


def cloud_from_pointcloud2(
    msg: Any, *, where: str = "PointCloud2", frame: str = "camera"
) -> PointCloud:
    """Decode one ``sensor_msgs/PointCloud2`` message (as rosbags deserialises it).

    Args:
        msg: an object with ``header.stamp.{sec,nanosec}`` (rospy's ``{secs,nsecs}`` too),
            ``height``, ``width``, ``fields`` (``name``, ``offset``, ``datatype``, ``count``),
            ``is_bigendian``, ``point_step``, ``row_step`` and ``data`` (a uint8 array or
            bytes).
        where: the input's name for error messages (file, topic and message index).
        frame: the frame name given to the cloud.

    Returns:
        A :class:`PointCloud`: ``points`` (height * width, 6) float32 in row-major order.
    """
    try:
        height, width = int(msg.height), int(msg.width)
        point_step, row_step = int(msg.point_step), int(msg.row_step)
        fields = {str(f.name): (int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields}
        data = msg.data
        big = bool(msg.is_bigendian)
        stamp_ns = _stamp_ns(msg)
    except (AttributeError, TypeError, ValueError) as err:
        raise CloudError(f"{where}: not a PointCloud2 message ({_why(err)})") from err
    missing = [n for n in ("x", "y", "z") if n not in fields]
    if missing:
        raise CloudError(
            f"{where}: the cloud has no {'/'.join(missing)} field "
            f"(fields: {', '.join(fields) or 'none'}); expected x, y, z"
        )
    n = height * width
    if n <= 0:
        raise CloudError(f"{where}: the cloud has no points (height {height}, width {width})")
    order = ">" if big else "<"
    names: list[str] = []
    formats: list[str] = []
    offsets: list[int] = []
    for name, (offset, datatype, count) in fields.items():
        code = _POINTFIELD_TYPES.get(datatype)
        if code is None:
            if name in ("x", "y", "z", "rgb", "rgba", "r", "g", "b"):
                raise CloudError(f"{where}: field {name!r} has unknown datatype {datatype}")
            continue
        if name in ("rgb", "rgba"):
            if code not in ("f4", "u4", "i4"):
                raise CloudError(
                    f"{where}: field {name!r} must be a packed 4-byte colour, got {code}"
                )
            code = "u4"  # the float32 bit pattern holds 0x00RRGGBB; reinterpret, do not convert
        size = int(code[1]) * max(count, 1)
        if offset < 0 or offset + size > point_step:
            raise CloudError(
                f"{where}: field {name!r} (offset {offset}, {size} bytes) "
                f"exceeds point_step {point_step}"
            )
        names.append(name)
        formats.append(order + code)
        offsets.append(offset)
    dtype = np.dtype(
        {"names": names, "formats": formats, "offsets": offsets, "itemsize": point_step}
    )
    if row_step < width * point_step:
        raise CloudError(f"{where}: row_step {row_step} < width {width} x point_step {point_step}")
    buf = (
        data
        if isinstance(data, (bytes, bytearray, memoryview))
        else np.asarray(data, dtype=np.uint8)
    )
    nbytes = len(buf) if not isinstance(buf, np.ndarray) else int(buf.nbytes)
    need = (height - 1) * row_step + width * point_step
    if nbytes < need:
        raise CloudError(
            f"{where}: data has {nbytes} bytes, expected at least {need} for {height}x{width}"
        )
    raw = np.frombuffer(buf, dtype=np.uint8, count=nbytes)
    colour_field = "rgb" if "rgb" in names else "rgba" if "rgba" in names else None
    words = None if big else _words(raw, fields, colour_field, point_step, row_step)
    if words is not None:  # float32 x, y, z and a packed colour on 4-byte words: one pass
        points = np.empty((n, 6), dtype=np.float32)
        at = [fields[c][0] // 4 for c in ("x", "y", "z")]
        _decode_words_nb(words, height, width, row_step // 4, point_step // 4, at[0], at[1],
                         at[2], -1 if colour_field is None else fields[colour_field][0] // 4,
                         points)
        return PointCloud(points=points, frame=frame,
                          shape=(height, width) if height > 1 else None, stamp_ns=stamp_ns,
                          has_colour=colour_field is not None)
    if row_step == width * point_step:
        view = np.frombuffer(raw, dtype=dtype, count=n)
    else:  # padded rows: a strided view, still without copying the payload
        view = np.ndarray((height, width), dtype=dtype, buffer=raw, strides=(row_step, point_step))
        view = view.reshape(-1)
    points = np.empty((n, 6), dtype=np.float32)
    points[:, 0] = view["x"]
    points[:, 1] = view["y"]
    points[:, 2] = view["z"]
    has_colour = True
    if colour_field is not None:
        packed = view[colour_field].astype(np.uint32)
        points[:, 3] = ((packed >> 16) & 0xFF).astype(np.float32) / 255.0
        points[:, 4] = ((packed >> 8) & 0xFF).astype(np.float32) / 255.0
        points[:, 5] = (packed & 0xFF).astype(np.float32) / 255.0
    elif all(c in names for c in ("r", "g", "b")):
        for k, c in enumerate(("r", "g", "b")):
            channel = view[c].astype(np.float32)
            scale = 255.0 if np.issubdtype(view.dtype[c].base, np.integer) else 1.0
            points[:, 3 + k] = np.clip(channel / scale, 0.0, 1.0)
    else:
        points[:, 3:] = 0.5
        has_colour = False
    with np.errstate(invalid="ignore"):
        points[~np.isfinite(points[:, :3]).all(axis=1), :3] = np.nan
    shape = (height, width) if height > 1 else None
    return PointCloud(
        points=points, frame=frame, shape=shape, stamp_ns=stamp_ns, has_colour=has_colour
    )


def _pack_rgb(rgb01: NDArray[np.floating]) -> NDArray[np.float32]:
    c = np.clip(np.nan_to_num(np.asarray(rgb01, dtype=np.float64), nan=0.5) * 255.0 + 0.5, 0, 255)
    c8 = c.astype(np.uint32)
    packed = (c8[:, 0] << 16) | (c8[:, 1] << 8) | c8[:, 2]
    return packed.view(np.float32)


def _pointcloud2(typestore: Any, cloud: PointCloud, frame_id: str, seq: int, ros1: bool) -> Any:
    P = np.asarray(cloud.points, dtype=np.float32)
    if P.ndim != 2 or P.shape[1] != 6:
        raise CloudError(f"cloud {seq}: expected (N, 6) XYZRGB points, got {P.shape}")
    if cloud.stamp_ns is None:
        raise CloudError(f"cloud {seq}: a stamp_ns is needed to write it to a recording")
    height, width = cloud.shape if cloud.shape is not None else (1, P.shape[0])
    if height * width != P.shape[0]:
        raise CloudError(f"cloud {seq}: shape {cloud.shape} does not match {P.shape[0]} points")
    # depth_image_proc's layout (iai_kinect2): xyz padded to 16 bytes, rgb at 16, 32-byte points.
    rec = np.zeros(
        P.shape[0],
        dtype=np.dtype(
            {
                "names": ["x", "y", "z", "rgb"],
                "formats": ["<f4", "<f4", "<f4", "<f4"],
                "offsets": [0, 4, 8, 16],
                "itemsize": 32,
            }
        ),
    )
    rec["x"], rec["y"], rec["z"] = P[:, 0], P[:, 1], P[:, 2]
    rec["rgb"] = _pack_rgb(P[:, 3:6])
    types = typestore.types
    Time = types["builtin_interfaces/msg/Time"]
    Header = types["std_msgs/msg/Header"]
    PointField = types["sensor_msgs/msg/PointField"]
    PointCloud2 = types["sensor_msgs/msg/PointCloud2"]
    stamp = Time(
        sec=int(cloud.stamp_ns // 1_000_000_000), nanosec=int(cloud.stamp_ns % 1_000_000_000)
    )
    header = (
        Header(seq=seq, stamp=stamp, frame_id=frame_id)
        if ros1
        else Header(stamp=stamp, frame_id=frame_id)
    )
    fields = [
        PointField(name=name, offset=off, datatype=7, count=1)
        for name, off in (("x", 0), ("y", 4), ("z", 8), ("rgb", 16))
    ]
    return PointCloud2(
        header=header,
        height=height,
        width=width,
        fields=fields,
        is_bigendian=False,
        point_step=32,
        row_step=32 * width,
        data=rec.view(np.uint8).reshape(-1),
        is_dense=bool(np.isfinite(P[:, :3]).all()),
    )


def write_bag_clouds(
    path: str | os.PathLike[str],
    topic: str,
    clouds: Iterable[PointCloud],
    *,
    fmt: str = "ros1",
    frame_id: str = "kinect2_ir_optical_frame",
) -> int:
    """Write clouds as ``sensor_msgs/PointCloud2`` messages in iai_kinect2's layout.

    Args:
        path: the recording to create (a ``.bag`` file for ``fmt="ros1"``, a folder otherwise);
            it must not exist.
        topic: the topic name, e.g. ``/kinect2/sd/points``.
        clouds: point clouds in the sensor frame, each with ``stamp_ns`` (used for the header and
            the bag time) and, for organised clouds, ``shape`` (height, width).
        fmt: ``"ros1"``, ``"sqlite3"`` or ``"mcap"`` (ROS 2 storage plugins).
        frame_id: the header's frame id.

    Returns:
        The number of messages written.
    """
    if fmt not in BAG_FORMATS:
        raise InputError(f"bag format {fmt!r}: expected one of {', '.join(BAG_FORMATS)}")
    p = Path(path)
    if p.exists():
        raise InputError(f"{p}: exists already; a recording is never overwritten")
    stores = _rosbags("rosbags.typesys")
    ros1 = fmt == "ros1"
    typestore = stores.get_typestore(
        stores.Stores.ROS1_NOETIC if ros1 else stores.Stores.ROS2_HUMBLE
    )
    if ros1:
        writer = _rosbags("rosbags.rosbag1").Writer(p)
    else:
        rosbag2 = _rosbags("rosbags.rosbag2")
        plugin = rosbag2.StoragePlugin.MCAP if fmt == "mcap" else rosbag2.StoragePlugin.SQLITE3
        writer = rosbag2.Writer(p, version=9, storage_plugin=plugin)
    count = 0
    with writer:
        connection = writer.add_connection(topic, POINTCLOUD2, typestore=typestore)
        for cloud in clouds:
            msg = _pointcloud2(typestore, cloud, frame_id, count, ros1)
            raw = (
                typestore.serialize_ros1(msg, POINTCLOUD2)
                if ros1
                else typestore.serialize_cdr(msg, POINTCLOUD2)
            )
            assert cloud.stamp_ns is not None
            writer.write(connection, int(cloud.stamp_ns), raw)
            count += 1
    return count
