"""Where the chain's answers go: JSON lines, CSV, and a ROS bag with the poses beside the input.

Every sink writes whole lines (records) and flushes after each frame, so that a run ended by
Ctrl-C, or killed, leaves every line written before intact.

:class:`BagSink` (``--out-bag``) writes a recording of the input's kind (ROS 1 bag, ROS 2 sqlite3
or MCAP bag) holding every input message unchanged plus, per object, ``geometry_msgs/PoseStamped``
on ``/posevox/OBJECT/pose`` and ``tf2_msgs/TFMessage`` on ``/tf`` (``base`` -> ``posevox/OBJECT``),
and once on ``/tf_static`` the camera (the cloud's ``frame_id``) in the base frame from
``T_c2b``, so that rviz or Foxglove draw the estimate on the cloud. Only trusted answers (not
skipped) are published, as a robot would act on them.

Where the chain plans grasps (``run --grasp``: an answer stage that puts its plan in the
answer's ``extra["grasp"]``, see :func:`grasp_of`), each planned grasp is written beside the
pose as a robot driver or MoveIt takes it: ``geometry_msgs/PoseStamped`` of ``T_g2r`` on
``/posevox/OBJECT/grasp_pose`` (``frame_id`` the robot's base link, the robot frame) and
``sensor_msgs/JointState`` of the joint solution at the grasp on ``/posevox/OBJECT/grasp_joints``
(the URDF's joint names).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from posevox.errors import InputError
from posevox.extras import require
from posevox.runtime.chain import Answer
from posevox.sensing.sources import BagMessage, SourceFrame

__all__ = [
    "BASE_FRAME",
    "BagSink",
    "CsvSink",
    "GraspMessage",
    "JsonlSink",
    "Sink",
    "grasp_joints_topic",
    "grasp_of",
    "grasp_pose_topic",
    "object_frame",
    "pose_topic",
    "yaw_quaternion_xyzw",
]

TF_MESSAGE_DEF = "geometry_msgs/TransformStamped[] transforms\n"
"""tf2_msgs/TFMessage, which rosbags' stock type stores lack."""

BASE_FRAME = "base"
"""The TF frame of the bench (the base frame of the labels)."""


def pose_topic(obj: str) -> str:
    """The PoseStamped topic of an object: ``/posevox/OBJECT/pose``."""
    return f"/posevox/{_ros_name(obj)}/pose"


def grasp_pose_topic(obj: str) -> str:
    """The PoseStamped topic of an object's planned grasp: ``/posevox/OBJECT/grasp_pose``."""
    return f"/posevox/{_ros_name(obj)}/grasp_pose"


def grasp_joints_topic(obj: str) -> str:
    """The JointState topic of an object's planned grasp: ``/posevox/OBJECT/grasp_joints``."""
    return f"/posevox/{_ros_name(obj)}/grasp_joints"


@dataclass(frozen=True)
class GraspMessage:
    """A planned grasp as the ROS messages carry it.

    Attributes:
        frame_id: the robot frame's name (the robot's base link).
        xyz_m: the gripper frame's position in the robot frame, metres.
        q_xyzw: its orientation as a quaternion (x, y, z, w).
        joint_names: the arm joints, in the order of ``positions_rad``.
        positions_rad: the joint solution at the grasp.
    """

    frame_id: str
    xyz_m: tuple[float, float, float]
    q_xyzw: tuple[float, float, float, float]
    joint_names: tuple[str, ...]
    positions_rad: tuple[float, ...]


def grasp_of(answer: Answer) -> GraspMessage | None:
    """The planned grasp in an answer's ``extra["grasp"]`` (``T_g2r``, ``frame_id``,
    ``joint_names``, ``q_grasp``, as ``posevox.grasp.live`` writes it), or None where the
    answer has none (no plan, skipped, no grasp stage)."""
    g = answer.extra.get("grasp") if answer.skipped is None else None
    if not isinstance(g, dict) or g.get("T_g2r") is None:
        return None
    T = np.asarray(g["T_g2r"], dtype=np.float64)
    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    return GraspMessage(str(g.get("frame_id") or "robot"),
                        (float(T[0, 3]), float(T[1, 3]), float(T[2, 3])),
                        (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
                        tuple(str(n) for n in g.get("joint_names", ())),
                        tuple(float(v) for v in g.get("q_grasp", ())))


def object_frame(obj: str) -> str:
    """The TF child frame of an object: ``posevox/OBJECT``."""
    return f"posevox/{_ros_name(obj)}"


def _ros_name(obj: str) -> str:
    s = "".join(c if c.isalnum() or c == "_" else "_" for c in obj)
    return s if s and not s[0].isdigit() else f"o_{s}"


def yaw_quaternion_xyzw(yaw_deg: float) -> tuple[float, float, float, float]:
    """The rotation about the base z axis by ``yaw_deg`` as a quaternion (x, y, z, w)."""
    h = math.radians(yaw_deg) / 2.0
    return (0.0, 0.0, math.sin(h), math.cos(h))


class Sink:
    """Receives each frame's answers (:meth:`write`), then :meth:`close`."""

    def write(self, frame: SourceFrame, answers: Sequence[Answer]) -> None:
        raise NotImplementedError

    def close(self) -> None:
        """Flush and release the output."""


def _open_text(path: str | os.PathLike[str] | None) -> tuple[IO[str], bool]:
    if path is None or os.fspath(path) == "-":
        return sys.stdout, False
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    try:
        # line-buffered: every line reaches the file whole, as it is written
        return open(p, "w", encoding="utf-8", buffering=1, newline=""), True
    except OSError as err:
        raise InputError(f"{p}: cannot write ({err.strerror or err})") from err


class JsonlSink(Sink):
    """One JSON object per line and answer (:meth:`Answer.to_json`); ``path`` None or ``-`` is
    standard output."""

    def __init__(self, path: str | os.PathLike[str] | None = None) -> None:
        self.stream, self._own = _open_text(path)

    def write(self, frame: SourceFrame, answers: Sequence[Answer]) -> None:
        text = "".join(json.dumps(a.to_json(), allow_nan=False) + "\n" for a in answers)
        self.stream.write(text)
        self.stream.flush()

    def close(self) -> None:
        self.stream.flush()
        if self._own:
            self.stream.close()


class CsvSink(Sink):
    """The JSON line's fields as CSV columns: ``ms`` flattened to ``ms_STAGE`` (the chain's
    :attr:`~posevox.runtime.chain.Chain.stage_names`), ``yaw_candidates_deg`` as JSON text."""

    COLUMNS = (
        "stamp_ns", "object", "x_m", "y_m", "yaw_deg", "confidence", "skipped", "ok",
        "threshold", "reason", "n_points", "yaw_candidates_deg", "frame", "source",
    )

    def __init__(self, path: str | os.PathLike[str] | None, stages: Sequence[str]) -> None:
        self.stream, self._own = _open_text(path)
        self.stages = list(stages)
        self.columns = [*self.COLUMNS, *(f"ms_{s}" for s in self.stages)]
        self._write_row(self.columns)

    def _write_row(self, row: Sequence[Any]) -> None:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(row)
        self.stream.write(buf.getvalue())

    def write(self, frame: SourceFrame, answers: Sequence[Answer]) -> None:
        for a in answers:
            j = a.to_json()
            row = []
            for c in self.COLUMNS:
                v = j.get(c)
                if c == "yaw_candidates_deg":
                    v = json.dumps(v)
                row.append("" if v is None else v)
            row += [j["ms"].get(s, "") for s in self.stages]
            self._write_row(row)
        self.stream.flush()

    def close(self) -> None:
        self.stream.flush()
        if self._own:
            self.stream.close()


class BagSink(Sink):
    """A recording of the input's kind with the input and the poses (see the module docstring).

    Args:
        path: the recording to create (a ``.bag`` file for ROS 1, a folder for ROS 2); it must
            not exist.
        kind: ``"ros1"``, ``"sqlite3"`` or ``"mcap"`` (the source's ``kind``).
        objects: the runs' names (one pose topic each).
        T_c2b: (4, 4) the camera pose in the base frame, published once on ``/tf_static``.

    Raises:
        InputError: the path exists, or the kind is not a recording.
        MissingExtraError: rosbags is not installed.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        kind: str,
        objects: Sequence[str],
        T_c2b: NDArray[np.floating] | None,
    ) -> None:
        if kind not in ("ros1", "sqlite3", "mcap"):
            raise InputError(
                f"--out-bag needs a recording as the source (a ROS bag or MCAP), not {kind!r}"
            )
        p = Path(path)
        if p.exists():
            raise InputError(f"{p}: exists already; a recording is never overwritten")
        self.path = p
        self.kind = kind
        self.ros1 = kind == "ros1"
        stores = require("rosbags.typesys")
        self.typestore = stores.get_typestore(
            stores.Stores.ROS1_NOETIC if self.ros1 else stores.Stores.ROS2_HUMBLE
        )
        if "tf2_msgs/msg/TFMessage" not in self.typestore.types:
            self.typestore.register(
                stores.get_types_from_msg(TF_MESSAGE_DEF, "tf2_msgs/msg/TFMessage")
            )
        if self.ros1:
            self.writer = require("rosbags.rosbag1").Writer(p)
        else:
            rosbag2 = require("rosbags.rosbag2")
            plugin = (
                rosbag2.StoragePlugin.MCAP if kind == "mcap" else rosbag2.StoragePlugin.SQLITE3
            )
            self.writer = rosbag2.Writer(p, version=9, storage_plugin=plugin)
        self.writer.open()
        self.T_c2b = None if T_c2b is None else np.asarray(T_c2b, np.float64)
        self._conns: dict[str, Any] = {}
        try:
            self._pose_conns = {
                o: self._conn(pose_topic(o), "geometry_msgs/msg/PoseStamped") for o in objects
            }
            self._tf = self._conn("/tf", "tf2_msgs/msg/TFMessage")
        except BaseException:
            self.writer.close()
            shutil.rmtree(p) if p.is_dir() else p.unlink(missing_ok=True)
            raise
        self._static_done = False
        self.skipped_topics: set[str] = set()
        self.n_poses = 0
        self.n_grasps = 0

    def _conn(self, topic: str, msgtype: str, *, latched: bool = False) -> Any:
        kwargs: dict[str, Any] = {"typestore": self.typestore}
        if latched:
            if self.ros1:
                kwargs["latching"] = 1
            else:
                kwargs["offered_qos_profiles"] = [_latched_qos()]
        conn = self.writer.add_connection(topic, msgtype, **kwargs)
        self._conns[topic] = conn
        return conn

    def _serialize(self, msg: Any, msgtype: str) -> bytes:
        ts = self.typestore
        data = ts.serialize_ros1(msg, msgtype) if self.ros1 else ts.serialize_cdr(msg, msgtype)
        return bytes(data)

    def copy(self, m: BagMessage) -> None:
        """Write an input message unchanged (its topic added on first sight)."""
        conn = self._conns.get(m.topic)
        if conn is None:
            conn = self._copy_connection(m)
            if conn is None:
                return
        self.writer.write(conn, m.timestamp_ns, m.rawdata)

    def _copy_connection(self, m: BagMessage) -> Any:
        c = m.connection
        try:
            if c is not None and c.msgdef.data:
                if self.ros1:
                    conn = self.writer.add_connection(
                        m.topic, m.msgtype, msgdef=c.msgdef.data, md5sum=c.digest,
                        callerid=getattr(c.ext, "callerid", None),
                        latching=getattr(c.ext, "latching", None),
                    )
                else:
                    conn = self.writer.add_connection(
                        m.topic, m.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                        serialization_format=getattr(c.ext, "serialization_format", "cdr"),
                        offered_qos_profiles=getattr(c.ext, "offered_qos_profiles", ()),
                    )
            else:
                conn = self.writer.add_connection(m.topic, m.msgtype, typestore=self.typestore)
        except Exception:  # a type this writer cannot describe: leave the topic out, say so
            self.skipped_topics.add(m.topic)
            self._conns[m.topic] = None
            return None
        self._conns[m.topic] = conn
        return conn

    def _header(self, stamp_ns: int, frame_id: str) -> Any:
        t = self.typestore.types
        stamp = t["builtin_interfaces/msg/Time"](
            sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000)
        )
        if self.ros1:
            return t["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame_id)
        return t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def _transform(
        self, stamp_ns: int, child: str, xyz: Sequence[float], q_xyzw: Sequence[float]
    ) -> Any:
        t = self.typestore.types
        return t["geometry_msgs/msg/TransformStamped"](
            header=self._header(stamp_ns, BASE_FRAME),
            child_frame_id=child,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=xyz[0], y=xyz[1], z=xyz[2]),
                rotation=t["geometry_msgs/msg/Quaternion"](
                    x=q_xyzw[0], y=q_xyzw[1], z=q_xyzw[2], w=q_xyzw[3]
                ),
            ),
        )

    def _static(self, frame: SourceFrame, time_ns: int, stamp_ns: int) -> None:
        self._static_done = True
        if self.T_c2b is None:
            return
        camera = frame.frame_id or "camera"
        q = Rotation.from_matrix(self.T_c2b[:3, :3]).as_quat()
        tf = self._transform(stamp_ns, camera, self.T_c2b[:3, 3].tolist(), q.tolist())
        msgtype = "tf2_msgs/msg/TFMessage"
        conn = self._conn("/tf_static", msgtype, latched=True)
        msg = self.typestore.types[msgtype](transforms=[tf])
        self.writer.write(conn, time_ns, self._serialize(msg, msgtype))

    def write(self, frame: SourceFrame, answers: Sequence[Answer]) -> None:
        m = frame.message
        if m is None:
            return
        stamp = frame.stamp_ns if frame.stamp_ns is not None else m.timestamp_ns
        if not self._static_done:
            self._static(frame, m.timestamp_ns, stamp)
        self.copy(m)
        t = self.typestore.types
        transforms = []
        for a in answers:
            p = a.prediction
            if a.skipped is not None or p is None:
                continue
            q = yaw_quaternion_xyzw(p.yaw_deg)
            pose = t["geometry_msgs/msg/PoseStamped"](
                header=self._header(stamp, BASE_FRAME),
                pose=t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=p.x_m, y=p.y_m, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )
            self.writer.write(
                self._pose_conns[a.object],
                m.timestamp_ns,
                self._serialize(pose, "geometry_msgs/msg/PoseStamped"),
            )
            child = object_frame(a.object)
            transforms.append(self._transform(stamp, child, (p.x_m, p.y_m, 0.0), q))
            self.n_poses += 1
            g = grasp_of(a)
            if g is not None:
                self._write_grasp(a.object, g, stamp, m.timestamp_ns)
        if transforms:
            msgtype = "tf2_msgs/msg/TFMessage"
            msg = t[msgtype](transforms=transforms)
            self.writer.write(self._tf, m.timestamp_ns, self._serialize(msg, msgtype))

    def _write_grasp(self, obj: str, g: GraspMessage, stamp_ns: int, time_ns: int) -> None:
        t = self.typestore.types
        pose = t["geometry_msgs/msg/PoseStamped"](
            header=self._header(stamp_ns, g.frame_id),
            pose=t["geometry_msgs/msg/Pose"](
                position=t["geometry_msgs/msg/Point"](x=g.xyz_m[0], y=g.xyz_m[1], z=g.xyz_m[2]),
                orientation=t["geometry_msgs/msg/Quaternion"](
                    x=g.q_xyzw[0], y=g.q_xyzw[1], z=g.q_xyzw[2], w=g.q_xyzw[3]),
            ),
        )
        joints = t["sensor_msgs/msg/JointState"](
            header=self._header(stamp_ns, g.frame_id), name=list(g.joint_names),
            position=np.asarray(g.positions_rad, dtype=np.float64),
            velocity=np.zeros(0, dtype=np.float64), effort=np.zeros(0, dtype=np.float64))
        for topic, msg, msgtype in (
                (grasp_pose_topic(obj), pose, "geometry_msgs/msg/PoseStamped"),
                (grasp_joints_topic(obj), joints, "sensor_msgs/msg/JointState")):
            conn = self._conns.get(topic) or self._conn(topic, msgtype)
            self.writer.write(conn, time_ns, self._serialize(msg, msgtype))
        self.n_grasps += 1

    def close(self) -> None:
        self.writer.close()


def _latched_qos() -> Any:
    """The QoS of a latched topic in ROS 2 (transient local, keep last 1), as /tf_static has."""
    i = require("rosbags.interfaces")
    zero = i.QosTime(sec=0, nsec=0)
    return i.Qos(
        history=i.QosHistory.KEEP_LAST, depth=1, reliability=i.QosReliability.RELIABLE,
        durability=i.QosDurability.TRANSIENT_LOCAL, deadline=zero, lifespan=zero,
        liveliness=i.QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
        avoid_ros_namespace_conventions=False,
    )
