"""The ROS 1 node against a real roscore on 127.0.0.1: a recorded cloud stream in, the poses it
publishes equal to the chain's on the same clouds and on the bench where the clouds' objects are;
a burst is answered for its newest cloud, never for an older one after a newer, and the node's
books (received, processed, dropped) balance. Only the newest cloud waits for the chain.

Nothing is timed: the player waits for each answer (see ros1_player.py), so a loaded machine
takes longer and passes alike. Skips, with the reason, where roscore or rospy (Debian's
ros-core, python3-rospy, ...) cannot serve this Python."""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))
from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

from posevox.cli.main import main
from posevox.errors import MissingExtraError
from posevox.runtime import InferenceConfig
from posevox.runtime.chain import Chain
from posevox.runtime.ros1_node import Ros1Node
from posevox.sensing.bags import write_bag_clouds
from posevox.sensing.cloud import PointCloud
from posevox.sensing.sources import open_source

TOPIC = "/kinect2/sd/points"
T0 = 1_700_000_000_000_000_000


def _ros_or_skip() -> None:
    if shutil.which("roscore") is None:
        pytest.skip("roscore is not installed (Debian: apt-get install ros-core)")
    from posevox.runtime.ros1_node import import_rospy

    try:
        import_rospy()
    except MissingExtraError as err:
        pytest.skip(str(err))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _wait_master(uri: str, timeout_s: float = 600.0) -> None:
    t0 = time.time()
    while time.time() - t0 < timeout_s:
        try:
            reply: Any = xmlrpc.client.ServerProxy(uri).getSystemState("/posevox_test")
            if reply[0] == 1:
                return
        except OSError:
            pass
        time.sleep(0.2)
    raise AssertionError(f"roscore at {uri} did not come up in {timeout_s} s")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    _ros_or_skip()
    root = tmp_path_factory.mktemp("ros1")
    data = write_dataset(root / "data", 20, seed=5)
    assert main(["train", str(data), "--out", str(root / "run"), "--epochs", "1", "--no-int8"]) == 0
    return root / "run"


def test_only_the_newest_cloud_waits_for_the_chain(run_dir: Path) -> None:
    node = Ros1Node(Chain.load([str(run_dir)], camera_T_c2b()), "/cloud")
    assert node.take(0.0) is None
    for k in range(3):  # three clouds while the chain is busy
        node.on_cloud(f"cloud {k}")
    assert node.take(0.0) == "cloud 2" and node.take(0.0) is None
    assert (node.received, node.dropped) == (3, 2)
    node.on_cloud("cloud 3")
    assert node.take(0.0) == "cloud 3" and (node.received, node.dropped) == (4, 2)


def test_node_publishes_the_chains_poses(run_dir: Path, tmp_path: Path) -> None:
    run = run_dir
    T = camera_T_c2b()
    rng = np.random.default_rng(2)
    truth = [(float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.15, 0.35)),
              float(rng.uniform(0, 360))) for _ in range(8)]
    clouds = [PointCloud(scene_points_c(rng, x, y, yaw, T), stamp_ns=T0 + k * 100_000_000)
              for k, (x, y, yaw) in enumerate(truth)]
    bag = tmp_path / "rec.bag"
    write_bag_clouds(bag, TOPIC, clouds)
    calib = tmp_path / "calib.yaml"
    calib.write_text(yaml.safe_dump({"T_c2b": T.tolist()}))
    # what the chain answers offline on the same clouds
    chain = Chain.load([str(run)], T, InferenceConfig(min_confidence=0.0))
    expected: dict[int, tuple[float, float, float]] = {}
    with open_source(bag) as src:
        for f in src:
            (a,) = chain.process(f)
            assert a.prediction is not None and f.stamp_ns is not None
            expected[f.stamp_ns] = (a.prediction.x_m, a.prediction.y_m, a.prediction.yaw_deg)

    port = _free_port()
    uri = f"http://127.0.0.1:{port}"
    env = {**os.environ, "ROS_MASTER_URI": uri, "ROS_IP": "127.0.0.1",
           "ROS_HOME": str(tmp_path / "ros"), "PYTHONPATH": os.pathsep.join(sys.path),
           "PYTHONUNBUFFERED": "1"}
    env.pop("ROS_HOSTNAME", None)
    procs: list[subprocess.Popen[bytes]] = []
    node_log = open(tmp_path / "node.log", "wb")  # noqa: SIM115 - closed below
    try:
        procs.append(subprocess.Popen(["roscore", "-p", str(port)], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait_master(uri)
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "posevox", "ros-node", str(run), "--topic", "/cloud",
             "--calib", str(calib), "--min-confidence", "0"],
            env=env, stdout=node_log, stderr=subprocess.STDOUT,
        ))
        out = tmp_path / "got.json"
        # the player's own limits fail it first; this one only keeps a hung player from
        # hanging the suite
        player = subprocess.run(
            [sys.executable, str(Path(__file__).with_name("ros1_player.py")), str(bag), TOPIC,
             str(out), "25", "synthetic"],
            env=env, capture_output=True, text=True, timeout=3600,
        )
        assert player.returncode == 0, player.stderr[-3000:]
        got = json.loads(out.read_text())
    finally:
        for p in reversed(procs):
            p.terminate()  # rospy shuts the node down: its last log line has the counts
        for p in reversed(procs):
            try:  # a limit only against a hang: a node killed here loses its books' line
                p.wait(timeout=600)
            except subprocess.TimeoutExpired:
                p.kill()
        node_log.close()
    log = (tmp_path / "node.log").read_text(errors="replace")
    poses = got["poses"]
    stamps = [p["stamp_ns"] for p in poses]
    # newest wins: never an older cloud answered after a newer one (no queue), the burst's
    # newest answered, the last cloud's answer the last
    assert stamps == sorted(set(stamps)), log[-3000:]
    assert got["burst"][-1] in stamps and stamps[-1] == got["last"]
    # every steady cloud was answered (the player waited for each), with the chain's pose
    assert set(got["steady"]) == set(expected) and set(got["steady"]) <= set(stamps)
    first = got["steady"][0]
    source = {**dict.fromkeys(got["warm"], first), **{s: s for s in got["steady"]},
              **{int(b): s for b, s in got["repeats"].items()}, got["last"]: first}
    for p in poses:
        x, y, yaw = expected[source[p["stamp_ns"]]]
        assert p["frame_id"] == "base"
        assert abs(p["x_m"] - x) < 1e-6 and abs(p["y_m"] - y) < 1e-6
        yaw_got = math.degrees(2 * math.atan2(p["qz"], p["qw"])) % 360
        assert abs((yaw_got - yaw + 180) % 360 - 180) < 1e-3
        assert 0.0 <= p["x_m"] <= 1.0 and 0.0 <= p["y_m"] <= 0.5  # on the bench
    # one TF frame per pose, for the object, at the pose's stamp
    assert [(t["child"], t["stamp_ns"]) for t in got["tf"]] == [
        ("posevox/synthetic", s) for s in stamps]
    # the node's own books: what it received it answered or dropped for a newer cloud
    books = re.search(r"posevox: stopped: (\d+) received, (\d+) processed, (\d+) dropped "
                      r"\(newest kept\), (\d+) poses published", log)
    assert books is not None, log[-3000:]
    received, processed, dropped, published = map(int, books.groups())
    sent = len(got["warm"]) + len(got["steady"]) + len(got["burst"]) + 1
    assert received == processed + dropped and received <= sent
    assert processed == published == len(poses)
