"""The grasp as a ROS user takes it: ``posevox run --grasp --out-bag`` writes each planned grasp
beside the pose (PoseStamped of T_g2r in the robot frame, JointState of the joint solution),
read back here from the bag and checked against the plan and the robot; ``posevox ros-node
--grasp`` publishes the same on a real roscore (skipped where ROS 1 is not installed)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

pytest.importorskip("pybullet", reason="the grasp extra (pybullet) is not installed")
pytest.importorskip("rosbags", reason="the ros extra (rosbags) is not installed")

from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "training"))
from synthetic_scenes import camera_T_c2b, scene_points_c, write_dataset

from posevox.cli.main import main
from posevox.frames import T_from_Rt, invert, transform_error
from posevox.grasp.ik import RobotKinematics
from posevox.grasp.strategies import (
    RUN_STRATEGIES,
    GraspStrategy,
    StrategySet,
    YawDependence,
    save_strategies,
)
from posevox.lab.physics import cell_placement
from posevox.robots import load_robot
from posevox.sensing.bags import write_bag_clouds
from posevox.sensing.cloud import PointCloud

T0 = 1_700_000_000_000_000_000
TOPIC = "/camera/points"
DOWN = np.diag([1.0, -1.0, -1.0])  # the gripper's z down onto the object


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A tiny trained run with a top-down strategy of the xArm6's gripper (any yaw about the
    object's origin), which reaches the whole bench."""
    base = tmp_path_factory.mktemp("live")
    data = write_dataset(base / "data", 20, seed=5)
    assert main(["train", str(data), "--out", str(base / "run"), "--epochs", "1",
                 "--no-int8"]) == 0
    xarm = load_robot("xarm6")
    top = GraspStrategy("top", T_from_Rt(DOWN, [0.0, 0.0, 0.06]),
                        T_from_Rt(DOWN, [0.0, 0.0, 0.16]), yaw=YawDependence(0))
    save_strategies(base / "run" / RUN_STRATEGIES,
                    StrategySet("box", (top,), xarm.tool_name, robot=xarm.name))
    return base / "run"


def _messages(bag: Path) -> dict[str, list[tuple[Any, int]]]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple[Any, int]]] = {}
    with AnyReader([bag]) as reader:
        for conn, t_ns, raw in reader.messages():
            out.setdefault(conn.topic, []).append((reader.deserialize(raw, conn.msgtype), t_ns))
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types.get("/posevox/box/grasp_pose") == "geometry_msgs/msg/PoseStamped"
    assert types.get("/posevox/box/grasp_joints") == "sensor_msgs/msg/JointState"
    return out


@pytest.mark.parametrize("fmt", ["ros1", "mcap"])
def test_run_grasp_writes_the_plan_to_the_bag(run_dir: Path, tmp_path: Path, fmt: str) -> None:
    xarm = load_robot("xarm6")
    src, calib, T_b2r = _bag_and_calib(tmp_path, fmt)
    out_bag = tmp_path / ("out.bag" if fmt == "ros1" else "out")
    lines = tmp_path / "lines.jsonl"
    assert main(["run", f"box={run_dir}", "--source", str(src), "--calib", str(calib),
                 "--grasp", "--robot", "xarm6", "--min-confidence", "0", "--out", str(lines),
                 "--out-bag", str(out_bag), "--quiet"]) == 0
    rows = [json.loads(s) for s in lines.read_text().splitlines()]
    plans = [r["grasp"] for r in rows]
    assert len(plans) == 2 and all("T_g2r" in g for g in plans), plans
    msgs = _messages(out_bag)
    poses, joints = msgs["/posevox/box/grasp_pose"], msgs["/posevox/box/grasp_joints"]
    assert len(poses) == len(joints) == 2
    kin = RobotKinematics(xarm)
    for r, g, (pose, _), (js, _) in zip(rows, plans, poses, joints):
        # T_g2r round trip: the PoseStamped is the plan's pose, in the robot's base frame
        p, o = pose.pose.position, pose.pose.orientation
        T_msg = T_from_Rt(Rotation.from_quat([o.x, o.y, o.z, o.w]).as_matrix(), [p.x, p.y, p.z])
        np.testing.assert_allclose(T_msg, g["T_g2r"], atol=1e-6)
        assert pose.header.frame_id == js.header.frame_id == "link_base" == g["frame_id"]
        assert pose.header.stamp.sec * 10**9 + pose.header.stamp.nanosec == r["stamp_ns"]
        # the joints: the URDF's arm joints by name, the plan's solution at the grasp
        assert list(js.name) == list(xarm.arm_joints) == g["joint_names"]
        np.testing.assert_allclose(js.position, g["q_grasp"], atol=1e-9)
        e_m, e_deg = transform_error(kin.forward(js.position), T_msg)
        assert e_m < 0.002 and e_deg < 1.0  # those joints put the gripper there
        # the grasp is the strategy's over the estimate: 6 cm above it, pointing down
        T_g2b = invert(T_b2r) @ T_msg
        np.testing.assert_allclose(T_g2b[:3, 3], [r["x_m"], r["y_m"], 0.06], atol=1e-5)
        assert T_g2b[2, 2] == pytest.approx(-1.0, abs=1e-6)
    kin.close()
    # the Panda's own strategies are not these: the same command for it is refused
    assert main(["run", f"box={run_dir}", "--source", str(src), "--calib", str(calib),
                 "--grasp", "--quiet"]) == 2


def _bag_and_calib(tmp_path: Path, fmt: str) -> tuple[Path, Path, np.ndarray]:
    """A recording of two clouds of the box and a calibration with the xArm6's T_b2r."""
    T_c2b = camera_T_c2b()
    T_b2r = invert(cell_placement(load_robot("xarm6")).T_r2b)
    rng = np.random.default_rng(1)
    clouds = [PointCloud(scene_points_c(rng, x, y, yaw, T_c2b), stamp_ns=T0 + k * 10**8)
              for k, (x, y, yaw) in enumerate([(0.45, 0.2, 30.0), (0.6, 0.3, 200.0)])]
    src = tmp_path / ("in.bag" if fmt == "ros1" else "in")
    write_bag_clouds(src, TOPIC, clouds, fmt=fmt)
    calib = tmp_path / "calib.yaml"
    calib.write_text(yaml.safe_dump({"T_c2b": T_c2b.tolist(), "T_b2r": T_b2r.tolist()}))
    return src, calib, T_b2r


def test_ros_node_publishes_the_plan(run_dir: Path, tmp_path: Path) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime"))
    from test_ros1_node import _free_port, _ros_or_skip, _wait_master

    _ros_or_skip()

    src, calib, _ = _bag_and_calib(tmp_path, "ros1")
    lines = tmp_path / "lines.jsonl"  # what the chain plans offline on the same clouds
    assert main(["run", f"box={run_dir}", "--source", str(src), "--calib", str(calib),
                 "--grasp", "--robot", "xarm6", "--min-confidence", "0", "--out", str(lines),
                 "--quiet"]) == 0
    want = {r["stamp_ns"]: r["grasp"] for r in map(json.loads, lines.read_text().splitlines())}
    port = _free_port()
    uri = f"http://127.0.0.1:{port}"
    env = {**os.environ, "ROS_MASTER_URI": uri, "ROS_IP": "127.0.0.1",
           "ROS_HOME": str(tmp_path / "ros"), "PYTHONPATH": os.pathsep.join(sys.path),
           "PYTHONUNBUFFERED": "1"}
    env.pop("ROS_HOSTNAME", None)
    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(subprocess.Popen(["roscore", "-p", str(port)], env=env,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait_master(uri)
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "posevox", "ros-node", f"box={run_dir}", "--topic", "/cloud",
             "--calib", str(calib), "--min-confidence", "0", "--grasp", "--robot", "xarm6"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        out = tmp_path / "got.json"
        listener = subprocess.run(
            [sys.executable, str(Path(__file__).with_name("ros1_grasp_listener.py")), str(src),
             TOPIC, str(out), "box"], env=env, capture_output=True, text=True, timeout=3600)
        assert listener.returncode == 0, listener.stderr[-3000:]
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=600)
            except subprocess.TimeoutExpired:
                p.kill()
    got = json.loads(out.read_text())
    xarm = load_robot("xarm6")
    assert set(map(int, got["poses"])) == set(want)
    for stamp, g in want.items():
        pose, js = got["poses"][str(stamp)], got["joints"][str(stamp)]
        T_msg = T_from_Rt(Rotation.from_quat(pose["q_xyzw"]).as_matrix(), pose["xyz"])
        np.testing.assert_allclose(T_msg, g["T_g2r"], atol=1e-6)
        assert pose["frame_id"] == js["frame_id"] == "link_base"
        assert js["name"] == list(xarm.arm_joints)
        np.testing.assert_allclose(js["position"], g["q_grasp"], atol=1e-12)
