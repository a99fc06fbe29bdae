"""The test's side of the ROS 1 grasp test, run as its own process (rospy allows one node per
process): publish a bag's clouds one at a time, record the grasps the node publishes.

    python ros1_grasp_listener.py BAG TOPIC OUT.json OBJECT

Each cloud is sent once the node answered the one before (its grasp pose and its joints both
arrived: two topics); every wait is for an answer, with a limit only against a hang. Writes
OUT.json: per cloud stamp, the PoseStamped and the JointState as they arrived.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from posevox.runtime.ros1_node import import_rospy
from posevox.runtime.sinks import grasp_joints_topic, grasp_pose_topic

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime"))
from ros1_player import WAIT_S, wait_for  # the ROS 1 node test's own wait


def main() -> None:
    bag, topic, out, obj = sys.argv[1:5]
    m = import_rospy()
    rospy, sm, gm = m["rospy"], m["sensor_msgs"], m["geometry_msgs"]
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        raws = [bytes(raw) for _, _, raw in reader.messages(connections=conns)]
    rospy.init_node("posevox_test_grasp_listener", disable_signals=True)
    poses: dict[int, dict[str, Any]] = {}
    joints: dict[int, dict[str, Any]] = {}

    def on_pose(msg: Any) -> None:
        p, o = msg.pose.position, msg.pose.orientation
        poses[msg.header.stamp.to_nsec()] = {
            "frame_id": msg.header.frame_id, "xyz": [p.x, p.y, p.z],
            "q_xyzw": [o.x, o.y, o.z, o.w]}

    def on_joints(msg: Any) -> None:
        joints[msg.header.stamp.to_nsec()] = {
            "frame_id": msg.header.frame_id, "name": list(msg.name),
            "position": list(msg.position)}

    subs = [rospy.Subscriber(grasp_pose_topic(obj), gm.PoseStamped, on_pose),
            rospy.Subscriber(grasp_joints_topic(obj), sm.JointState, on_joints)]
    pub = rospy.Publisher("/cloud", sm.PointCloud2, queue_size=10)

    if not wait_for(lambda: pub.get_num_connections() >= 1
                    and all(s.get_num_connections() >= 1 for s in subs)):
        raise SystemExit("the node never connected")
    sent = []
    for k, raw in enumerate(raws):
        msg = sm.PointCloud2()
        msg.deserialize(raw)
        stamp = int(msg.header.stamp.to_nsec())
        t0 = time.monotonic()
        # a cloud sent before the link is up is lost: sent again until it is answered
        while True:
            pub.publish(msg)
            sent.append(stamp)
            if wait_for(lambda s=stamp: s in poses and s in joints, 20.0):
                break
            if time.monotonic() - t0 > WAIT_S:
                raise SystemExit(f"cloud {k} was not answered in {WAIT_S:.0f} s")
    Path(out).write_text(json.dumps({"sent": sent, "poses": {str(k): v for k, v in poses.items()},
                                     "joints": {str(k): v for k, v in joints.items()}}))


if __name__ == "__main__":
    main()
