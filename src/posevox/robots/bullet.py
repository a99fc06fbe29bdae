"""A robot file's URDF loaded into PyBullet (the ``grasp`` extra): its joints and links by name.

Both the planner's kinematics (:class:`posevox.grasp.ik.RobotKinematics`) and the simulated cell
(:class:`posevox.lab.physics.RobotCell`) load a :class:`~posevox.robots.model.RobotModel` through
:class:`RobotBody`, so that they agree on the joint order, the tool frame and the robot frame.
The URDF is placed so that its ``base_link`` frame is at the given pose (PyBullet's
``loadURDF`` places the root link's frame; ``resetBasePositionAndOrientation`` would place its
centre of mass instead, which differs for a base whose inertial origin is off its frame).
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from posevox.errors import InputError
from posevox.extras import require
from posevox.frames import T_from_Rt, check_T, invert
from posevox.robots.model import RobotModel

__all__ = ["RobotBody", "T_from_pq", "connect_pybullet", "pq_from_T", "quiet_stdout"]


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Send what C code prints to stdout to /dev/null meanwhile.

    PyBullet prints its build time on import and ``argv[0]=`` on connecting, on the C
    stdout, which would corrupt a command's JSON output.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def connect_pybullet() -> tuple[Any, Any]:
    """A new headless PyBullet client (``bullet_client.BulletClient``) and the module.

    Raises:
        MissingExtraError: pybullet is not installed (the ``grasp`` extra).
    """
    with quiet_stdout():
        pb = require("pybullet")
        bullet_client = require("pybullet_utils.bullet_client")
        return bullet_client.BulletClient(connection_mode=pb.DIRECT), pb


def T_from_pq(pos: ArrayLike, quat_xyzw: ArrayLike) -> NDArray[np.float64]:
    """(4, 4) from PyBullet's position (3,) and quaternion (x, y, z, w)."""
    return T_from_Rt(Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64)).as_matrix(),
                     pos)


def pq_from_T(T: NDArray[np.float64]) -> tuple[list[float], list[float]]:
    """PyBullet's position and quaternion (x, y, z, w) of a (4, 4) pose."""
    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()


class RobotBody:
    """A robot in a PyBullet client, fixed at ``T_r2w`` (its robot frame in the world).

    Attributes:
        id: the PyBullet body.
        arm: the arm joints' indices, in the robot file's order.
        arm_dof: where each arm joint sits in PyBullet's IK answer (one value per movable
            joint, in joint-index order).
        tool: the tool link's index.
        fingers, finger_links: the gripper's joint and finger-link indices (empty without one).
        moving_links: the links that may touch the cell (below the first arm joint).
        lower, upper: (n,) the arm's joint limits; max_force: (n,) their force limits.

    Raises:
        InputError: the URDF PyBullet loaded lacks a joint or link the robot file names.
    """

    def __init__(self, sim: Any, robot: RobotModel, T_r2w: ArrayLike | None = None) -> None:
        self.sim = sim
        self.robot = robot
        T = np.eye(4) if T_r2w is None else check_T(T_r2w, "T_r2w")
        pos, quat = pq_from_T(T @ invert(robot.T_base2root))
        with robot.urdf_file() as path, quiet_stdout():
            self.id = sim.loadURDF(str(path), pos, quat, useFixedBase=True)
        info = [sim.getJointInfo(self.id, j) for j in range(sim.getNumJoints(self.id))]
        joints = {i[1].decode(): i[0] for i in info}
        links = {i[12].decode(): i[0] for i in info}
        links[sim.getBodyInfo(self.id)[0].decode()] = -1

        def index(table: dict[str, int], name: str, what: str) -> int:
            if name not in table:
                raise InputError(f"{robot.source}: PyBullet's load of {robot.urdf.name} has no "
                                 f"{what} {name!r}")
            return table[name]

        self.arm = [index(joints, n, "joint") for n in robot.arm_joints]
        movable = [i[0] for i in info if i[2] != sim.JOINT_FIXED]
        self.arm_dof = [movable.index(j) for j in self.arm]
        self.tool = index(links, robot.tool_link, "link")
        g = robot.gripper
        self.fingers = [index(joints, n, "joint") for n in g.joints] if g else []
        self.finger_links = [index(links, n, "link") for n in g.finger_links] if g else []
        self.moving_links = [links[n] for n in robot.moving_links if n in links]
        self.lower = np.asarray(robot.lower_rad, dtype=np.float64)
        self.upper = np.asarray(robot.upper_rad, dtype=np.float64)
        self.max_force = np.asarray([info[j][10] for j in self.arm], dtype=np.float64)
        self.T_g2tool = robot.T_g2tool

    def set_q(self, q: ArrayLike, *, gripper_open: bool = True) -> None:
        """Put the arm at ``q`` (n,) and the gripper open (or closed), at rest."""
        for j, v in zip(self.arm, np.asarray(q, dtype=np.float64)):
            self.sim.resetJointState(self.id, j, float(v), 0.0)
        g = self.robot.gripper
        if g is not None:
            for j, v in zip(self.fingers, g.open_pos if gripper_open else g.closed_pos):
                self.sim.resetJointState(self.id, j, float(v), 0.0)

    def arm_q(self) -> NDArray[np.float64]:
        """(n,) the arm's joint positions now."""
        return np.array([s[0] for s in self.sim.getJointStates(self.id, self.arm)])

    def T_tool2w(self) -> NDArray[np.float64]:
        """(4, 4) the gripper frame ``g`` in the world now (forward kinematics)."""
        s = self.sim.getLinkState(self.id, self.tool, computeForwardKinematics=True)
        return T_from_pq(s[4], s[5]) @ self.T_g2tool

    def link_name(self, link: int) -> str:
        """A link's name (its joint's child)."""
        return str(self.sim.getJointInfo(self.id, link)[12].decode())
