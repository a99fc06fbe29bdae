"""``posevox ros-node``: the chain as a ROS 1 node, a thin layer over
:class:`~posevox.runtime.chain.Chain`.

Subscribes to a ``sensor_msgs/PointCloud2`` topic; for every cloud it gets to, publishes per
object a ``geometry_msgs/PoseStamped`` on ``/posevox/OBJECT/pose`` (frame ``base``, the cloud's
stamp) and one ``tf2_msgs/TFMessage`` on ``/tf`` (``base`` -> ``posevox/OBJECT``), and with
``grasp`` the planned grasp as :class:`~posevox.runtime.sinks.BagSink` writes it
(``/posevox/OBJECT/grasp_pose``: ``T_g2r`` as a ``geometry_msgs/PoseStamped`` in the robot's base
frame; ``/posevox/OBJECT/grasp_joints``: the joint solution as a ``sensor_msgs/JointState``);
skipped answers are not published (their reason goes to the log at debug level). When clouds
come faster than the chain, only the newest waits: a cloud that arrives while another waits
replaces it (no growing queue), and the count of dropped clouds is logged with the rate every
few seconds, and once more, with the counts of clouds received and processed and poses
published, when the node stops.

ROS 1 is not on PyPI: rospy comes from the system (Debian ``python3-rospy``,
``python3-sensor-msgs``, ``python3-geometry-msgs``, ``python3-tf2-msgs``, ``ros-core`` for
``roscore``). :func:`import_rospy` imports it, appending the system's ``dist-packages`` after the
environment's own site-packages when needed (so the environment's numpy and torch stay first);
that works where the system Python has the environment's minor version (Debian 12: 3.11).
A ROS 2 node would be a second file like this one over the same chain (see docs/live.md).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from pathlib import Path
from types import ModuleType
from typing import Any

from posevox.errors import MissingExtraError
from posevox.runtime.chain import Answer, Chain
from posevox.runtime.sinks import (
    BASE_FRAME,
    grasp_joints_topic,
    grasp_of,
    grasp_pose_topic,
    object_frame,
    pose_topic,
    yaw_quaternion_xyzw,
)
from posevox.sensing.bags import cloud_from_pointcloud2
from posevox.sensing.sources import SourceFrame

__all__ = ["SYSTEM_DIST_PACKAGES", "Ros1Node", "import_rospy"]

SYSTEM_DIST_PACKAGES = "/usr/lib/python3/dist-packages"


def import_rospy() -> dict[str, ModuleType]:
    """rospy and the message modules the node needs, from the environment or the system.

    Returns:
        ``{"rospy", "sensor_msgs", "geometry_msgs", "tf2_msgs"}`` (their ``.msg`` modules for
        the message packages).

    Raises:
        MissingExtraError: ROS 1 is not installed where this Python can import it; the message
            says what to install.
    """
    import importlib

    names = ("rospy", "sensor_msgs.msg", "geometry_msgs.msg", "tf2_msgs.msg")

    def load() -> dict[str, ModuleType]:
        return {n.split(".")[0]: importlib.import_module(n) for n in names}

    try:
        return load()
    except ImportError:
        pass
    py = f"{sys.version_info.major}.{sys.version_info.minor}"
    if Path(SYSTEM_DIST_PACKAGES).is_dir() and SYSTEM_DIST_PACKAGES not in sys.path:
        sys.path.append(SYSTEM_DIST_PACKAGES)  # after the environment's site-packages
    try:
        return load()
    except ImportError as err:
        raise MissingExtraError(
            f"ROS 1 (rospy) cannot be imported by this Python {py} ({err}): install Debian's "
            "ros-core python3-rospy python3-sensor-msgs python3-geometry-msgs python3-tf2-msgs "
            f"(their modules in {SYSTEM_DIST_PACKAGES} serve a Python {py} only where the "
            "system Python is that version too)"
        ) from err


class Ros1Node:
    """The chain on a live ROS 1 topic.

    Args:
        chain: the runs and the camera pose.
        topic: the PointCloud2 topic.
        node_name: the ROS node's name.
        rate_log_s: how often the rate is logged.
        grasp: publish the grasps the chain plans (its answers' ``extra["grasp"]``).
    """

    def __init__(
        self, chain: Chain, topic: str, *, node_name: str = "posevox", rate_log_s: float = 5.0,
        grasp: bool = False,
    ) -> None:
        self.chain = chain
        self.grasp = grasp
        self.grasps_published = 0
        self.topic = topic
        self.node_name = node_name
        self.rate_log_s = rate_log_s
        self.m = import_rospy()
        self._cond = threading.Condition()
        self._latest: Any = None
        self.received = 0
        self.dropped = 0
        self.processed = 0
        self.published = 0

    def on_cloud(self, msg: Any) -> None:
        """What the subscriber calls with each cloud message: it waits for the chain, in place
        of any older one still waiting."""
        with self._cond:
            if self._latest is not None:
                self.dropped += 1  # the waiting cloud is older than this one: newest wins
            self._latest = msg
            self.received += 1
            self._cond.notify()

    def take(self, timeout_s: float) -> Any:
        """The newest cloud message waiting (it is no longer waiting then), or None where none
        came within ``timeout_s`` seconds. Older ones it replaced count in :attr:`dropped`."""
        with self._cond:
            if self._latest is None:
                self._cond.wait(timeout_s)
            msg, self._latest = self._latest, None
        return msg

    def _publish(self, answers: list[Answer], stamp: Any) -> None:
        gm = self.m["geometry_msgs"]
        transforms = []
        for a in answers:
            p = a.prediction
            if a.skipped is not None or p is None:
                self.m["rospy"].logdebug(f"posevox: {a.object} skipped: {a.skipped}")
                continue
            q = yaw_quaternion_xyzw(p.yaw_deg)
            pose = gm.PoseStamped()
            pose.header.stamp = stamp
            pose.header.frame_id = BASE_FRAME
            pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = p.x_m, p.y_m, 0.0
            o = pose.pose.orientation
            o.x, o.y, o.z, o.w = q
            self._pose_pubs[a.object].publish(pose)
            t = gm.TransformStamped()
            t.header.stamp = stamp
            t.header.frame_id = BASE_FRAME
            t.child_frame_id = object_frame(a.object)
            t.transform.translation.x, t.transform.translation.y = p.x_m, p.y_m
            r = t.transform.rotation
            r.x, r.y, r.z, r.w = q
            transforms.append(t)
            self.published += 1
            if self.grasp:
                self._publish_grasp(a, stamp)
        if transforms:
            self._tf_pub.publish(self.m["tf2_msgs"].TFMessage(transforms=transforms))

    def _publish_grasp(self, a: Answer, stamp: Any) -> None:
        g = grasp_of(a)
        if g is None:
            return
        gm = self.m["geometry_msgs"]
        pose = gm.PoseStamped()
        pose.header.stamp = stamp
        pose.header.frame_id = g.frame_id
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = g.xyz_m
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = g.q_xyzw
        joints = self.m["sensor_msgs"].JointState()
        joints.header.stamp = stamp
        joints.header.frame_id = g.frame_id
        joints.name = list(g.joint_names)
        joints.position = list(g.positions_rad)
        pose_pub, joints_pub = self._grasp_pubs[a.object]
        pose_pub.publish(pose)
        joints_pub.publish(joints)
        self.grasps_published += 1

    def spin(self, max_clouds: int | None = None) -> None:
        """Run until ROS shuts down (Ctrl-C) or ``max_clouds`` clouds were processed."""
        rospy = self.m["rospy"]
        rospy.init_node(self.node_name)
        gm = self.m["geometry_msgs"]
        self._pose_pubs = {
            o: rospy.Publisher(pose_topic(o), gm.PoseStamped, queue_size=10)
            for o in self.chain.names
        }
        self._tf_pub = rospy.Publisher("/tf", self.m["tf2_msgs"].TFMessage, queue_size=10)
        sm = self.m["sensor_msgs"]
        self._grasp_pubs = {
            o: (rospy.Publisher(grasp_pose_topic(o), gm.PoseStamped, queue_size=10),
                rospy.Publisher(grasp_joints_topic(o), sm.JointState, queue_size=10))
            for o in self.chain.names
        } if self.grasp else {}
        # buff_size beyond a full Kinect cloud (7 MB): a smaller one makes rospy lag behind
        rospy.Subscriber(self.topic, self.m["sensor_msgs"].PointCloud2, self.on_cloud,
                         queue_size=1, buff_size=1 << 26, tcp_nodelay=True)
        rospy.loginfo(f"posevox: {', '.join(self.chain.names)} on {self.topic}")
        t_log = time.perf_counter()
        n_log = 0
        chain_ms: list[float] = []
        while not rospy.is_shutdown():
            msg = self.take(0.1)
            now = time.perf_counter()
            if now - t_log >= self.rate_log_s:
                rate = (self.processed - n_log) / (now - t_log)
                med = sorted(chain_ms)[len(chain_ms) // 2] if chain_ms else math.nan
                rospy.loginfo(
                    f"posevox: {rate:.1f} clouds/s processed, {self.received} received, "
                    f"{self.dropped} dropped (newest kept), chain median {med:.1f} ms"
                )
                t_log, n_log, chain_ms = now, self.processed, []
            if msg is None:
                continue
            where = f"{self.topic} #{self.received}"
            try:
                cloud = cloud_from_pointcloud2(msg, where=where)
                frame = SourceFrame(self.processed, where, cloud.stamp_ns, cloud=cloud)
            except Exception as err:  # a malformed cloud is skipped, never fatal
                frame = SourceFrame(self.processed, where, None, error=str(err))
            answers = self.chain.process(frame)
            if answers:
                chain_ms.append(answers[0].ms.get("total", math.nan))
            self._publish(answers, msg.header.stamp)
            self.processed += 1
            if max_clouds is not None and self.processed >= max_clouds:
                break
        rospy.loginfo(
            f"posevox: stopped: {self.received} received, {self.processed} processed, "
            f"{self.dropped} dropped (newest kept), {self.published} poses published"
            + (f", {self.grasps_published} grasps" if self.grasp else "")
        )
