"""The test's side of the ROS 1 node test, run as its own process (rospy allows one node per
process): publish a recorded cloud stream, record the poses and TF frames the node publishes.

    python ros1_player.py BAG TOPIC OUT.json RATE_HZ BURST OBJECT [OBJECT ...]

After a warm-up (the first cloud again until the node answers), publishes every cloud of
BAG's TOPIC on /cloud at RATE_HZ, then BURST more clouds (the last
ones again, fresh stamps) as fast as it can, and writes what came back to OUT.json.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from posevox.runtime.ros1_node import import_rospy
from posevox.runtime.sinks import pose_topic


def main() -> None:
    bag, topic, out, rate_hz, burst = sys.argv[1:6]
    objects = sys.argv[6:]
    m = import_rospy()
    rospy, sm, gm, tf2 = m["rospy"], m["sensor_msgs"], m["geometry_msgs"], m["tf2_msgs"]
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        raws = [bytes(raw) for _, _, raw in reader.messages(connections=conns)]
    rospy.init_node("posevox_test_player", disable_signals=True)
    poses: list[dict[str, float | str | int]] = []
    children: list[str] = []

    def on_pose(obj: str):  # type: ignore[no-untyped-def]
        def cb(msg) -> None:  # type: ignore[no-untyped-def]
            q = msg.pose.orientation
            poses.append({"object": obj, "stamp_ns": msg.header.stamp.to_nsec(),
                          "x_m": msg.pose.position.x, "y_m": msg.pose.position.y,
                          "qz": q.z, "qw": q.w, "frame_id": msg.header.frame_id})
        return cb

    subs = [rospy.Subscriber(pose_topic(o), gm.PoseStamped, on_pose(o)) for o in objects]
    rospy.Subscriber("/tf", tf2.TFMessage,
                     lambda msg: children.extend(t.child_frame_id for t in msg.transforms))
    pub = rospy.Publisher("/cloud", sm.PointCloud2, queue_size=100)
    t0 = time.time()
    while pub.get_num_connections() < 1 or any(s.get_num_connections() < 1 for s in subs):
        if time.time() - t0 > 120:
            raise SystemExit("the node never connected")
        time.sleep(0.1)
    # warm-up: the node's first cloud pays for loading and compiling; send until one is answered
    t0 = time.time()
    k = 0
    while not poses:
        if time.time() - t0 > 120:
            raise SystemExit("the node never answered")
        msg = sm.PointCloud2()
        msg.deserialize(raws[0])
        msg.header.stamp = rospy.Time.from_sec(msg.header.stamp.to_sec() - 1000 + k)
        pub.publish(msg)
        k += 1
        time.sleep(0.5)
    time.sleep(2.0)
    poses.clear()
    sent = []
    for raw in raws:
        msg = sm.PointCloud2()
        msg.deserialize(raw)
        pub.publish(msg)
        sent.append(msg.header.stamp.to_nsec())
        time.sleep(1.0 / float(rate_hz))
    time.sleep(3.0)  # the last steady cloud answered before the burst
    n_steady = len(poses)
    for k in range(int(burst)):
        msg = sm.PointCloud2()
        msg.deserialize(raws[k % len(raws)])
        msg.header.stamp = rospy.Time.from_sec(msg.header.stamp.to_sec() + 1000 + k)
        pub.publish(msg)
        sent.append(msg.header.stamp.to_nsec())
    t1 = time.time()
    while time.time() - t1 < 20 and not any(p["stamp_ns"] == sent[-1] for p in poses):
        time.sleep(0.1)
    time.sleep(0.5)
    Path(out).write_text(json.dumps({"sent": sent, "poses": poses, "n_steady": n_steady,
                                     "tf_children": children}))


if __name__ == "__main__":
    main()
