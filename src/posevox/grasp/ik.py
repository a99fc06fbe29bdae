"""Inverse kinematics behind one small interface, and PyBullet's solver on a robot's URDF.

The planner (:mod:`posevox.grasp.planning`) needs three things of a robot, and only these: its
joint limits, an IK solve of a gripper pose from a seed, and a collision test of a joint
configuration against the cell (the bench). :class:`IKSolver` is that interface; a real robot's
own solver (the vendor's, TRAC-IK, MoveIt's) replaces :class:`RobotKinematics` by implementing
the same three methods, with gripper poses of its tool centre point in its robot frame.

:class:`RobotKinematics` runs PyBullet's damped least squares IK on the URDF of a robot file
(:class:`~posevox.robots.RobotModel`: the Franka Panda by default, the KUKA iiwa, the xArm6 or a
user's arm), in a physics client of its own (no dynamics: the robot's model only), and keeps
the bench there as a box at its calibrated place for the collision test. Every solution is
checked by forward kinematics (position and orientation tolerance) and against the joint
limits, so a solution it returns reaches the pose.
"""

from __future__ import annotations

import contextlib
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from posevox.frames import T_from_Rt, check_T, invert
from posevox.robots import RobotModel, load_robot
from posevox.workspace import BENCH_SIZE_M

__all__ = ["IKSolver", "RobotKinematics"]


@runtime_checkable
class IKSolver(Protocol):
    """What the planner asks of a robot (angles in radians, poses (4, 4) in metres).

    ``solve(T_g2r, q_seed)``: a joint configuration (n,) within the limits whose tool pose is
    ``T_g2r`` (the gripper frame in the robot frame), searched from ``q_seed``, or None where
    none was found (out of reach, or only beyond the limits).

    ``forward(q)``: the (4, 4) tool pose ``T_g2r`` of a configuration.

    ``collides(q)``: a one-line reason where the robot at ``q`` touches the cell's obstacles
    (the bench), else an empty string.
    """

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]

    def solve(self, T_g2r: ArrayLike, q_seed: ArrayLike) -> NDArray[np.float64] | None: ...

    def forward(self, q: ArrayLike) -> NDArray[np.float64]: ...

    def collides(self, q: ArrayLike) -> str: ...


class RobotKinematics:
    """A robot's kinematics (its robot file's URDF) and the bench as an obstacle.

    Args:
        robot: the robot (None: the Franka Panda).
        T_b2r: (4, 4) the base pose in the robot frame (the calibration), to place the bench;
            None = no obstacle.
        bench_thickness_m: the bench board's thickness below z = 0.
        clearance_m: a configuration closer than this to the bench collides.
        pos_tol_m, rot_tol_deg: how close forward kinematics must come to the asked pose.
    """

    def __init__(
        self,
        robot: RobotModel | None = None,
        T_b2r: ArrayLike | None = None,
        *,
        bench_thickness_m: float = 0.02,
        clearance_m: float = 0.003,
        pos_tol_m: float = 0.002,
        rot_tol_deg: float = 1.0,
    ) -> None:
        from posevox.robots.bullet import RobotBody, connect_pybullet

        self.robot_model = robot if robot is not None else load_robot()
        self._sim, pb = connect_pybullet()
        self.body = RobotBody(self._sim, self.robot_model)
        self.robot = self.body.id
        self.lower = self.body.lower
        self.upper = self.body.upper
        self._T_tool2g = invert(self.body.T_g2tool)
        self.clearance_m = clearance_m
        self.pos_tol_m = pos_tol_m
        self.rot_tol_deg = rot_tol_deg
        self.bench: int | None = None
        if T_b2r is not None:
            T = check_T(T_b2r, "T_b2r")
            sx, sy = BENCH_SIZE_M
            T_bench2r = T @ T_from_Rt(np.eye(3), [sx / 2, sy / 2, -bench_thickness_m / 2])
            shape = self._sim.createCollisionShape(
                pb.GEOM_BOX, halfExtents=[sx / 2, sy / 2, bench_thickness_m / 2])
            self.bench = self._sim.createMultiBody(
                baseMass=0.0, baseCollisionShapeIndex=shape,
                basePosition=T_bench2r[:3, 3].tolist(),
                baseOrientation=Rotation.from_matrix(T_bench2r[:3, :3]).as_quat().tolist(),
            )
        self._set(np.zeros(len(self.lower)))

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The arm joints' names, in the order of every configuration (the URDF's)."""
        return self.robot_model.arm_joints

    def close(self) -> None:
        """Disconnect the kinematics client (idempotent)."""
        if getattr(self, "_sim", None) is not None:
            with contextlib.suppress(Exception):  # already disconnected
                self._sim.disconnect()
            self._sim = None

    def _set(self, q: NDArray[np.float64]) -> None:
        self.body.set_q(q, gripper_open=True)

    def forward(self, q: ArrayLike) -> NDArray[np.float64]:
        """(4, 4) the gripper frame's pose in the robot frame at ``q`` (n,)."""
        self._set(np.asarray(q, dtype=np.float64))
        return self.body.T_tool2w()

    def solve(self, T_g2r: ArrayLike, q_seed: ArrayLike) -> NDArray[np.float64] | None:
        """A configuration (n,) reaching ``T_g2r`` from ``q_seed`` (n,), or None.

        Damped least squares from the seed (PyBullet's solver, without its null space: limits
        and rest poses are not passed, as the Panda's solve always ran), then checked: within
        the joint limits, and forward kinematics within ``pos_tol_m`` and ``rot_tol_deg`` of
        the pose.
        """
        T = check_T(T_g2r, "T_g2r")
        T_tool = T @ self._T_tool2g  # the tool link's pose that puts g at T
        seed = np.clip(np.asarray(q_seed, dtype=np.float64), self.lower, self.upper)
        quat = Rotation.from_matrix(T_tool[:3, :3]).as_quat().tolist()
        q = seed
        for _ in range(3):  # PyBullet's solve restarts from the current state: iterate it
            self._set(q)
            sol = self._sim.calculateInverseKinematics(
                self.robot, self.body.tool, T_tool[:3, 3].tolist(), quat,
                maxNumIterations=100, residualThreshold=1e-7,
            )
            q = np.asarray(sol, dtype=np.float64)[self.body.arm_dof]
            if np.any(q < self.lower - 1e-6) or np.any(q > self.upper + 1e-6):
                return None
            e_pos, e_rot = self._error(q, T)
            if e_pos < self.pos_tol_m and e_rot < self.rot_tol_deg:
                return np.clip(q, self.lower, self.upper)
        return None

    def _error(self, q: NDArray[np.float64], T: NDArray[np.float64]) -> tuple[float, float]:
        D = invert(T) @ self.forward(q)
        cos = np.clip((np.trace(D[:3, :3]) - 1.0) / 2.0, -1.0, 1.0)
        return float(np.linalg.norm(D[:3, 3])), float(np.degrees(np.arccos(cos)))

    def collides(self, q: ArrayLike) -> str:
        """The link that comes within ``clearance_m`` of the bench at ``q``, or ``""``."""
        if self.bench is None:
            return ""
        self._set(np.asarray(q, dtype=np.float64))
        self._sim.performCollisionDetection()
        for link in self.body.moving_links:
            if self._sim.getClosestPoints(self.robot, self.bench, self.clearance_m,
                                          linkIndexA=link):
                return f"{self.body.link_name(link)} touches the bench"
        return ""
