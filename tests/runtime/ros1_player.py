"""The test's side of the ROS 1 node test, run as its own process (rospy allows one node per
process): publish a recorded cloud stream, record the poses and TF frames the node publishes.

    python ros1_player.py BAG TOPIC OUT.json BURST OBJECT [OBJECT ...]

Nothing here depends on how fast the machine is: every wait is for an answer, with a limit
only to fail instead of hanging (WAIT_S, generous for a loaded machine).

1. warm-up: the first cloud of BAG's TOPIC, under stamps of its own, until the node answers
   one (its first cloud pays for compiling);
2. steady: every cloud of the bag on /cloud, each sent once the node answered the one before;
3. burst: BURST more clouds (the bag's again, fresh stamps) as fast as they can be sent, then
   a wait for the newest one's answer;
4. last: one more cloud, sent after that answer; its answer closes the record, so that any
   answer of an older cloud the node still held would have come before it.

A cloud counts as answered once its pose and its TF frame (two topics) both arrived. Writes
OUT.json: the stamps sent in each phase, the bag stamp each burst cloud repeats, every pose and
every TF frame in the order they arrived.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from posevox.runtime.ros1_node import import_rospy
from posevox.runtime.sinks import pose_topic

WAIT_S = 1200.0


def wait_for(done: Any, limit_s: float = WAIT_S) -> bool:
    """Poll ``done`` until it is true (True) or ``limit_s`` pass (False: a hang)."""
    t0 = time.monotonic()
    while not done():
        if time.monotonic() - t0 > limit_s:
            return False
        time.sleep(0.02)
    return True


def main() -> None:
    bag, topic, out, burst = sys.argv[1:5]
    objects = sys.argv[5:]
    m = import_rospy()
    rospy, sm, gm, tf2 = m["rospy"], m["sensor_msgs"], m["geometry_msgs"], m["tf2_msgs"]
    from rosbags.highlevel import AnyReader

    with AnyReader([Path(bag)]) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        raws = [bytes(raw) for _, _, raw in reader.messages(connections=conns)]
    rospy.init_node("posevox_test_player", disable_signals=True)
    poses: list[dict[str, float | str | int]] = []
    tfs: list[dict[str, str | int]] = []

    def on_pose(obj: str):  # type: ignore[no-untyped-def]
        def cb(msg) -> None:  # type: ignore[no-untyped-def]
            q = msg.pose.orientation
            poses.append({"object": obj, "stamp_ns": msg.header.stamp.to_nsec(),
                          "x_m": msg.pose.position.x, "y_m": msg.pose.position.y,
                          "qz": q.z, "qw": q.w, "frame_id": msg.header.frame_id})
        return cb

    subs = [rospy.Subscriber(pose_topic(o), gm.PoseStamped, on_pose(o)) for o in objects]
    rospy.Subscriber("/tf", tf2.TFMessage, lambda msg: tfs.extend(
        {"child": t.child_frame_id, "stamp_ns": t.header.stamp.to_nsec()}
        for t in msg.transforms))
    pub = rospy.Publisher("/cloud", sm.PointCloud2, queue_size=100)

    def send(raw: bytes, shift_s: float = 0.0) -> int:
        msg = sm.PointCloud2()
        msg.deserialize(raw)
        if shift_s:
            msg.header.stamp = rospy.Time.from_sec(msg.header.stamp.to_sec() + shift_s)
        pub.publish(msg)
        return int(msg.header.stamp.to_nsec())

    def answered(stamp: int) -> bool:  # its pose and its TF frame, for every object
        return ({str(p["object"]) for p in poses if p["stamp_ns"] == stamp} >= set(objects)
                and sum(t["stamp_ns"] == stamp for t in tfs) >= len(objects))

    if not wait_for(lambda: pub.get_num_connections() >= 1
                    and all(s.get_num_connections() >= 1 for s in subs)):
        raise SystemExit("the node never connected")
    warm: list[int] = []
    t0 = time.monotonic()
    while not any(answered(s) for s in warm):  # a cloud sent before the link is up is lost
        if time.monotonic() - t0 > WAIT_S:
            raise SystemExit("the node never answered a warm-up cloud")
        warm.append(send(raws[0], -1000.0 + len(warm)))
        wait_for(lambda: any(answered(s) for s in warm), 20.0)
    steady = []
    for k, raw in enumerate(raws):
        steady.append(send(raw))
        if not wait_for(lambda: answered(steady[-1])):
            raise SystemExit(f"steady cloud {k} was not answered in {WAIT_S:.0f} s")
    sent_burst, repeats = [], {}
    for k in range(int(burst)):
        raw = raws[k % len(raws)]
        stamp = send(raw, 1000.0 + k)
        sent_burst.append(stamp)
        repeats[stamp] = steady[k % len(raws)]
    if not wait_for(lambda: answered(sent_burst[-1])):
        raise SystemExit(f"the burst's newest cloud was not answered in {WAIT_S:.0f} s")
    last = send(raws[0], 2000.0)
    if not wait_for(lambda: answered(last)):
        raise SystemExit(f"the last cloud was not answered in {WAIT_S:.0f} s")
    Path(out).write_text(json.dumps({
        "warm": warm, "steady": steady, "burst": sent_burst, "last": last,
        "repeats": {str(k): v for k, v in repeats.items()}, "poses": poses,
        "tf": tfs,
    }))


if __name__ == "__main__":
    main()
