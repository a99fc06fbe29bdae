"""A user's robot as a test makes it: a small six-joint arm URDF with a two-finger gripper, and
its robot file beside it (the README's `--robot ROBOT.yaml`)."""

from __future__ import annotations

from pathlib import Path

import yaml

# (name, parent, child, xyz, rpy, axis, lower, upper): a root "world" fixed to the base link
# off its origin and turned, so that the robot frame is not the URDF's root frame
JOINTS = [
    ("mount", "fixed", "world", "base_link", "0.1 -0.05 0.02", "0 0 0.3", None, None, None),
    ("j1", "revolute", "base_link", "l1", "0 0 0.1", "0 0 0", "0 0 1", -3.0, 3.0),
    ("j2", "revolute", "l1", "l2", "0 0 0.1", "0 0 0", "0 1 0", -2.0, 2.0),
    ("j3", "revolute", "l2", "l3", "0 0 0.3", "0 0 0", "0 1 0", -2.6, 2.6),
    ("j4", "revolute", "l3", "l4", "0 0 0.25", "0 0 0", "0 0 1", -3.0, 3.0),
    ("j5", "revolute", "l4", "l5", "0 0 0.05", "0 0 0", "0 1 0", -2.0, 2.0),
    ("j6", "revolute", "l5", "tool0", "0 0 0.06", "0 0 0", "0 0 1", -3.0, 3.0),
    ("finger_a_joint", "prismatic", "tool0", "finger_a", "0 0 0.02", "0 0 0", "0 1 0", 0.0, 0.03),
    ("finger_b_joint", "prismatic", "tool0", "finger_b", "0 0 0.02", "0 0 0", "0 -1 0", 0.0,
     0.03),
]
HOME = [0.0, 0.4, 1.2, 0.0, 1.5, 0.0]


def _link(name: str) -> str:
    if name == "world":
        return '<link name="world"/>'
    return (f'<link name="{name}"><inertial><origin xyz="0 0 0.02"/><mass value="0.5"/>'
            f'<inertia ixx="1e-3" ixy="0" ixz="0" iyy="1e-3" iyz="0" izz="1e-3"/></inertial>'
            f'<collision><origin xyz="0 0 0.02"/><geometry><box size="0.03 0.03 0.03"/>'
            f'</geometry></collision></link>')


def write_arm(folder: Path) -> Path:
    """The URDF of a six-joint arm with a mimicking gripper in ``folder``."""
    links = ["world", "base_link", "l1", "l2", "l3", "l4", "l5", "tool0", "finger_a", "finger_b"]
    parts = [_link(k) for k in links]
    for name, jtype, parent, child, xyz, rpy, axis, lo, hi in JOINTS:
        body = f'<parent link="{parent}"/><child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/>'
        if axis is not None:
            body += f'<axis xyz="{axis}"/><limit lower="{lo}" upper="{hi}" effort="50" ' \
                    f'velocity="1"/>'
        if name == "finger_b_joint":
            body += '<mimic joint="finger_a_joint" multiplier="1" offset="0"/>'
        parts.append(f'<joint name="{name}" type="{jtype}">{body}</joint>')
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "arm.urdf"
    path.write_text('<?xml version="1.0"?>\n<robot name="test_arm">' + "".join(parts)
                    + "</robot>\n")
    return path


def robot_doc() -> dict:
    """The robot file's content (a fresh dict each call)."""
    return {
        "format": "posevox-robot/1",
        "name": "test_arm",
        "urdf": "arm.urdf",
        "base_link": "base_link",
        "tool_link": "tool0",
        "tcp": {"xyz_m": [0.0, 0.0, 0.08], "rpy_deg": [0.0, 0.0, 90.0]},
        "home_q_rad": list(HOME),
        "gripper": {"name": "test_gripper_tcp", "joints": ["finger_a_joint", "finger_b_joint"],
                    "open": [0.03, 0.03], "closed": [0.0, 0.0],
                    "finger_links": ["finger_a", "finger_b"], "force": 20.0},
        "cell": {"xyz_b_m": [0.5, 0.6, -0.02], "yaw_deg": -90.0},
    }


def write_robot(folder: Path, doc: dict | None = None) -> Path:
    """A robot file (``doc``, default :func:`robot_doc`) beside the arm's URDF in ``folder``."""
    write_arm(folder)
    path = folder / "test_arm.yaml"
    path.write_text(yaml.safe_dump(robot_doc() if doc is None else doc, sort_keys=False))
    return path
