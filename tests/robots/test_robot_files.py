"""Robot files (posevox-robot/1): a user's arm beside its URDF, the packaged robots, bad files
refused in one line naming the file and the field, and the generated parallel gripper."""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
from user_robot import HOME, robot_doc, write_arm, write_robot

from posevox.errors import InputError
from posevox.robots import load_robot, robot_names
from posevox.robots.gripper import FINGER_JOINTS, ParallelGripper, attach_gripper
from posevox.robots.urdf import read_urdf, urdf_origin


def test_a_user_robot_file_beside_its_urdf(tmp_path: Path) -> None:
    r = load_robot(write_robot(tmp_path / "robot"))
    assert r.name == "test_arm" and r.urdf == (tmp_path / "robot" / "arm.urdf").resolve()
    # the arm joints: the movable joints from the base link to the tool link, in order
    assert r.arm_joints == ("j1", "j2", "j3", "j4", "j5", "j6")
    assert r.home_q_rad == tuple(HOME)
    assert r.lower_rad[2] == -2.6 and r.upper_rad[1] == 2.0
    # the gripper's mimic tag read from the URDF; the gripper frame named for strategies
    assert r.gripper is not None and r.gripper.mimic == (("finger_b_joint", "finger_a_joint",
                                                          1.0, 0.0),)
    assert r.tool_name == "test_gripper_tcp"
    # the robot frame is the base link, fixed 10 cm off the URDF's root and turned 0.3 rad
    np.testing.assert_allclose(r.T_base2root, urdf_origin((0.1, -0.05, 0.02), (0, 0, 0.3)))
    np.testing.assert_allclose(r.T_g2tool[:3, 3], [0, 0, 0.08])
    np.testing.assert_allclose(r.T_g2tool[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert r.cell_xyz_b_m == (0.5, 0.6, -0.02) and r.cell_yaw_deg == -90.0
    # what may touch the bench: every link from the first arm joint on, not the base
    assert "base_link" not in r.moving_links and "world" not in r.moving_links
    assert {"l1", "tool0", "finger_a"} <= set(r.moving_links)


@pytest.mark.parametrize(("change", "needle"), [
    ({"format": "robot/2"}, "format: 'robot/2'"),
    ({"colour": "red"}, "unknown field colour"),
    ({"urdf": "missing.urdf"}, "urdf: "),
    ({"urdf_root": "ros"}, "urdf_root: 'ros'"),
    ({"base_link": "base"}, "base_link: 'base' is not a link of arm.urdf"),
    ({"tool_link": "hand"}, "tool_link: 'hand' is not a link of arm.urdf"),
    ({"tool_link": "world"}, "tool_link: 'world' does not hang below 'base_link'"),
    ({"base_link": "l2"}, "base_link: 'l2' moves against the URDF's root"),
    ({"home_q_rad": [0.0, 0.1]}, "home_q_rad: expected 6 numbers, got 2"),
    ({"home_q_rad": [0, 0, 3.0, 0, 0, 0]}, "home_q_rad: 3 for j3 is beyond its limits"),
    ({"home_q_rad": "up"}, "home_q_rad: expected a list of numbers"),
    ({"tcp": {"xyz_m": [0, 0]}}, "tcp: xyz_m: expected 3 numbers, got 2"),
    ({"cell": {"xyz_b_m": [0.5, 0.6]}}, "cell: xyz_b_m: expected 3 numbers"),
])
def test_a_bad_robot_file_is_refused_in_one_line_naming_the_field(
    tmp_path: Path, change: dict, needle: str
) -> None:
    doc = {**robot_doc(), **change}
    path = write_robot(tmp_path / "robot", doc)
    with pytest.raises(InputError) as err:
        load_robot(path)
    msg = str(err.value)
    assert msg.startswith(str(path)) and needle in msg and "\n" not in msg, msg


@pytest.mark.parametrize(("change", "needle"), [
    ({"joints": ["j1", "nope"]}, "gripper: joints: 'nope' is not a movable joint"),
    ({"open": [0.03]}, "gripper: open: expected 2 numbers, got 1"),
    ({"closed": [0.0, 0.05]}, "gripper: closed: 0.05 for finger_b_joint is beyond its limits"),
    ({"finger_links": ["pad"]}, "gripper: finger_links: 'pad' is not a link"),
    ({"force": -1}, "gripper: force must be in (0, 1000]"),
    ({"generate": {"mount_link": "tool0"}}, "gripper: closed, finger_links, joints, open: not "
                                            "with generate"),
    ({"grip": 1}, "gripper: unknown field grip"),
])
def test_a_bad_gripper_is_refused_naming_the_field(tmp_path: Path, change: dict,
                                                    needle: str) -> None:
    doc = robot_doc()
    doc["gripper"] = {**doc["gripper"], **change}
    path = write_robot(tmp_path / "robot", doc)
    with pytest.raises(InputError) as err:
        load_robot(path)
    assert str(err.value).startswith(str(path)) and needle in str(err.value), str(err.value)


def test_no_such_robot_names_the_packaged_ones(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="packaged: franka_panda, kuka_iiwa, xarm6"):
        load_robot("ur5e")
    with pytest.raises(InputError, match="not valid YAML"):
        bad = tmp_path / "bad.yaml"
        bad.write_text("format: [posevox-robot/1\n")
        load_robot(bad)


def test_a_generated_gripper_on_a_bare_arm(tmp_path: Path) -> None:
    arm = write_arm(tmp_path / "robot")
    doc = robot_doc()
    doc["urdf"] = "arm.urdf"
    doc.pop("tool_link")
    doc["home_q_rad"] = HOME[:5]  # the gripper on l5: j6 is left out
    doc["gripper"] = {"name": "two_finger_tcp", "force": 30.0,
                      "generate": {"mount_link": "l5", "opening_m": 0.1,
                                   "finger_length_m": 0.05, "palm_height_m": 0.04,
                                   "mount": {"xyz_m": [0, 0, 0.06]}}}
    r = load_robot(write_robot(tmp_path / "robot", doc))
    assert r.tool_link == "posevox_tcp" and r.arm_joints == ("j1", "j2", "j3", "j4", "j5")
    assert r.gripper is not None and r.gripper.joints == FINGER_JOINTS
    assert r.gripper.open_pos == (0.05, 0.05) and r.gripper.closed_pos == (0.0, 0.0)
    g = r.gripper.generate
    assert g is not None and g.tcp_z_m == pytest.approx(0.04 + 0.05 - 0.007)
    # the generated text: the arm's links kept, the gripper's added, the fingers coupled
    root = ET.fromstring(attach_gripper(arm, g))
    names = [el.get("name") for el in root.findall("link")]
    assert names[:3] == ["world", "base_link", "l1"] and "posevox_tcp" in names
    mimic = [j for j in root.findall("joint") if j.find("mimic") is not None]
    assert [j.get("name") for j in mimic] == ["finger_b_joint", "posevox_finger_right_joint"]
    tree = read_urdf(arm)
    assert "posevox_tcp" not in tree.links  # the arm's own file is never changed
    with pytest.raises(InputError, match="gripper generate: opening_m must be in"):
        ParallelGripper("l5", opening_m=0.0)
    bad = {**doc, "gripper": {**doc["gripper"], "generate": {"mount_link": "flange"}}}
    with pytest.raises(InputError, match="no link 'flange' to mount the gripper on"):
        load_robot(write_robot(tmp_path / "robot", bad))


def test_mesh_paths_are_made_absolute(tmp_path: Path) -> None:
    folder = tmp_path / "r"
    (folder / "meshes").mkdir(parents=True)
    (folder / "meshes" / "l1.stl").write_text("solid x\nendsolid x\n")
    text = ('<robot name="m"><link name="a"/><link name="b"><visual><geometry>'
            '<mesh filename="package://meshes/l1.stl"/></geometry></visual><collision>'
            '<geometry><mesh filename="meshes/l1.stl"/></geometry></collision></link>'
            '<joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
            '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>')
    (folder / "m.urdf").write_text(text)
    root = ET.fromstring(attach_gripper(folder / "m.urdf", ParallelGripper("b")))
    files = [el.get("filename") for el in root.iter("mesh")]
    assert files == [str((folder / "meshes" / "l1.stl").resolve())] * 2


def test_a_bad_urdf_is_named(tmp_path: Path) -> None:
    p = tmp_path / "x.urdf"
    p.write_text("<robot name='x'><link name='a'/><joint name='j' type='fixed'>"
                 "<parent link='a'/><child link='b'/></joint></robot>")
    with pytest.raises(InputError, match="names the link 'b'"):
        read_urdf(p)
    p.write_text("<robot name='x'><link name='a'/><link name='b'/><joint name='j' "
                 "type='revolute'><parent link='a'/><child link='b'/></joint></robot>")
    with pytest.raises(InputError, match="joint 'j': a revolute joint needs <limit"):
        read_urdf(p)
    p.write_text("<robot")
    with pytest.raises(InputError, match="not valid XML"):
        read_urdf(p)


def test_the_packaged_robots() -> None:
    pytest.importorskip("pybullet_data", reason="the grasp extra (pybullet) is not installed")
    from posevox.grasp.strategies import DEFAULT_GRIPPER

    assert robot_names() == ["franka_panda", "kuka_iiwa", "xarm6"]
    panda, iiwa, xarm = (load_robot(n) for n in robot_names())
    assert load_robot() == panda and panda.tool_name == DEFAULT_GRIPPER
    assert len(panda.arm_joints) == 7 and len(iiwa.arm_joints) == 7
    assert len(xarm.arm_joints) == 6 and xarm.arm_joints[0] == "joint1"
    # the URDFs are pybullet_data's, never copied into the package
    for r in (panda, iiwa, xarm):
        assert "pybullet_data" in str(r.urdf) and r.gripper is not None
        assert r.cell_xyz_b_m is not None
    assert iiwa.gripper is not None and iiwa.gripper.generate is not None
    assert panda.gripper is not None and panda.gripper.generate is None
    # the tool frames are distinct: a strategy of one gripper is not another's
    assert len({r.tool_name for r in (panda, iiwa, xarm)}) == 3
    yaml.safe_load(Path(panda.source).read_text())  # a plain YAML file a user can copy
