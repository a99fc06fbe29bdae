"""The simulated robot cell: the bench, a Franka Panda arm with its hand, and the object, in
PyBullet (the ``grasp`` extra).

World frame = the lab's base frame ``b`` (the bench top is z = 0, see :mod:`posevox.lab.scene`);
the robot stands at its true placement :class:`~posevox.lab.robot_cell.RobotCellConfig` (the
same one :func:`~posevox.lab.robot_cell.simulate_robot_session` calibrates), the camera is the
lab's (:class:`~posevox.lab.lab.Lab` renders it; this cell only simulates contact and motion).

The object collides through its convex decomposition (:mod:`posevox.lab.collision`, so handles
stay open), with a mass from its surface (a hollow shell, :func:`shell_mass_kg`) unless given,
its centre of mass at the shell's centroid, and plastic-on-rubber friction.

The gripper frame ``g`` is the Panda's tool centre point ``panda_grasptarget``: origin between
the fingertips, z out of the hand (the approach direction), y the direction the fingers close
along. Every gripper pose in posevox (strategies, plans, the controller readout) is of that frame.

The cell is a robot a program drives like a real one: joint positions in, joint positions and
the tool pose (robot frame, as a controller reports it) out; it plans nothing itself.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError
from posevox.extras import require
from posevox.frames import T_from_Rt, check_T, invert
from posevox.lab.collision import DecompositionConfig, collision_obj
from posevox.lab.objects import make_object
from posevox.lab.robot_cell import RobotCellConfig
from posevox.workspace import BENCH_SIZE_M

__all__ = [
    "ARM_JOINTS",
    "FINGER_JOINTS",
    "HOME_Q",
    "TCP_LINK",
    "CellConfig",
    "PandaCell",
    "connect_pybullet",
    "panda_urdf",
    "quiet_stdout",
    "shell_mass_kg",
]

# Link / joint indices of pybullet_data's franka_panda/panda.urdf.
ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
TCP_LINK = 11  # panda_grasptarget, 0.105 m beyond the hand flange
FINGER_OPEN_M = 0.04  # each finger's travel: an 8 cm opening
# The Panda's "ready" pose (Franka's documentation): arm raised, hand pointing down.
HOME_Q = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)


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


def panda_urdf() -> Path:
    """The Franka Panda URDF shipped with ``pybullet_data`` (arm, hand and meshes)."""
    data = require("pybullet_data")
    return Path(data.getDataPath()) / "franka_panda" / "panda.urdf"


def shell_mass_kg(mesh: trimesh.Trimesh, wall_m: float = 0.0025, density: float = 1000.0) -> float:
    """A plausible mass for a household object: a hollow plastic shell of its surface.

    ``area x wall x density`` (2.5 mm of 1000 kg/m^3 plastic by default), clipped to
    0.05-1.5 kg: an empty bottle, can or mug rather than a solid block of its volume.
    """
    return float(np.clip(mesh.area * wall_m * density, 0.05, 1.5))


@dataclass(frozen=True)
class CellConfig:
    """Everything that defines a simulated cell.

    Attributes:
        object: a built-in object name or a mesh file (the lab's convention: z up, on z = 0).
        robot: the robot's true placement (the base frame pose of the robot's base).
        mass_kg: the object's mass; None = :func:`shell_mass_kg`.
        object_friction: lateral friction coefficient of the object (PyBullet multiplies the
            two bodies' coefficients: the Panda's finger pads have 1.0, the bench 0.5).
        bench_friction: the bench's lateral friction.
        grip_force_n: force of each finger (the Panda hand: 70 N continuous for both).
        time_step_s: the physics step (PyBullet's default 1/240 s).
        decomposition: the convex decomposition of the object's collision shape.
        cache_dir: where decompositions are cached (None: ``posevox.lab.collision.cache_root``).
    """

    object: str = "detergent"
    robot: RobotCellConfig = field(default_factory=RobotCellConfig)
    mass_kg: float | None = None
    object_friction: float = 0.8
    bench_friction: float = 0.5
    grip_force_n: float = 35.0
    time_step_s: float = 1.0 / 240.0
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        if self.mass_kg is not None and not 0.005 <= self.mass_kg <= 10.0:
            raise ConfigError(f"cell.mass_kg must be 0.005-10 kg, got {self.mass_kg}")
        if not 0.05 <= self.object_friction <= 3.0 or not 0.05 <= self.bench_friction <= 3.0:
            raise ConfigError("cell friction coefficients must be in [0.05, 3]")
        if not 1.0 <= self.grip_force_n <= 200.0:
            raise ConfigError(f"cell.grip_force_n must be 1-200 N, got {self.grip_force_n}")
        if not 1e-4 <= self.time_step_s <= 0.02:
            raise ConfigError(f"cell.time_step_s must be 0.1-20 ms, got {self.time_step_s}")


def _T_from_pq(pos: Sequence[float], quat_xyzw: Sequence[float]) -> NDArray[np.float64]:
    from scipy.spatial.transform import Rotation

    return T_from_Rt(Rotation.from_quat(quat_xyzw).as_matrix(), pos)


def _pq_from_T(T: NDArray[np.float64]) -> tuple[list[float], list[float]]:
    from scipy.spatial.transform import Rotation

    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()


class PandaCell:
    """A PyBullet world (headless) with the bench, the Panda and one object.

    Args:
        cfg: the cell.

    Raises:
        MissingExtraError: ``pybullet`` or ``coacd`` is missing (the ``grasp`` extra).
        InputError: an unknown object or a bad mesh file (named).
    """

    def __init__(self, cfg: CellConfig) -> None:
        self.sim, pb = connect_pybullet()
        self.cfg = cfg
        self.pb = pb
        sim = self.sim
        sim.setTimeStep(cfg.time_step_s)
        sim.setGravity(0.0, 0.0, -9.81)
        sx, sy = BENCH_SIZE_M
        half = [sx / 2, sy / 2, 0.01]
        self.bench = sim.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=sim.createCollisionShape(pb.GEOM_BOX, halfExtents=half),
            baseVisualShapeIndex=sim.createVisualShape(
                pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.92, 0.92, 0.9, 1.0]),
            basePosition=[sx / 2, sy / 2, -0.01],
        )
        sim.changeDynamics(self.bench, -1, lateralFriction=cfg.bench_friction)
        self.T_r2b = cfg.robot.T_r2b
        pos, quat = _pq_from_T(self.T_r2b)
        self.robot = sim.loadURDF(str(panda_urdf()), pos, quat, useFixedBase=True)
        info = [sim.getJointInfo(self.robot, j) for j in ARM_JOINTS]
        self.lower = np.array([i[8] for i in info])
        self.upper = np.array([i[9] for i in info])
        self.max_force = np.array([i[10] for i in info])
        # The Panda's fingers are coupled by a rack: a gear constraint keeps them symmetric.
        gear = sim.createConstraint(self.robot, FINGER_JOINTS[0], self.robot, FINGER_JOINTS[1],
                                    jointType=pb.JOINT_GEAR, jointAxis=[1, 0, 0],
                                    parentFramePosition=[0, 0, 0], childFramePosition=[0, 0, 0])
        sim.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50)
        for j in FINGER_JOINTS:
            sim.changeDynamics(self.robot, j, lateralFriction=1.0, spinningFriction=0.01)

        self.object_mesh = make_object(cfg.object)
        obj_file = collision_obj(self.object_mesh, cfg.decomposition, cache_dir=cfg.cache_dir,
                                 name=cfg.object)
        self.mass_kg = cfg.mass_kg if cfg.mass_kg is not None else shell_mass_kg(self.object_mesh)
        # The centre of mass of a hollow shell: the area-weighted centroid of its surface.
        tri = np.asarray(self.object_mesh.triangles)
        w = np.asarray(self.object_mesh.area_faces)
        self.com_o = (tri.mean(axis=1) * w[:, None]).sum(axis=0) / max(w.sum(), 1e-12)
        rgb = self._mean_colour()
        col = sim.createCollisionShape(pb.GEOM_MESH, fileName=str(obj_file))
        vis = sim.createVisualShape(
            pb.GEOM_MESH,
            vertices=np.asarray(self.object_mesh.vertices).tolist(),
            indices=np.asarray(self.object_mesh.faces).reshape(-1).tolist(),
            rgbaColor=[*rgb, 1.0],
        )
        self.object = sim.createMultiBody(
            baseMass=self.mass_kg, baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
            basePosition=[0.5, 0.25, 0.5], baseInertialFramePosition=self.com_o.tolist(),
        )
        sim.changeDynamics(self.object, -1, lateralFriction=cfg.object_friction,
                           spinningFriction=0.005, rollingFriction=0.0005, restitution=0.0)
        self.T_com2o = T_from_Rt(np.eye(3), self.com_o)
        self.reset_robot()

    # ---------------------------------------------------------------------------------------
    # the world
    # ---------------------------------------------------------------------------------------

    def _mean_colour(self) -> list[float]:
        from posevox.lab.objects import corner_colours

        c = corner_colours(self.object_mesh).reshape(-1, 3)
        return [float(v) for v in c.mean(axis=0)]

    @property
    def T_b2r(self) -> NDArray[np.float64]:
        """(4, 4) the true base pose in the robot frame."""
        return invert(self.T_r2b)

    def close(self) -> None:
        """Disconnect the physics server (idempotent)."""
        if getattr(self, "sim", None) is not None:
            with contextlib.suppress(Exception):  # already disconnected
                self.sim.disconnect()
            self.sim = None

    def __enter__(self) -> PandaCell:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def step(self, n: int = 1) -> None:
        """Advance the simulation ``n`` steps of ``cfg.time_step_s``."""
        for _ in range(n):
            self.sim.stepSimulation()

    def steps(self, seconds: float) -> int:
        """Physics steps in ``seconds`` (at least 1)."""
        return max(1, round(seconds / self.cfg.time_step_s))

    # ---------------------------------------------------------------------------------------
    # the object
    # ---------------------------------------------------------------------------------------

    def place_object(self, T_o2b: ArrayLike, settle_s: float = 0.3) -> NDArray[np.float64]:
        """Put the object at ``T_o2b`` (base frame), at rest, and let it settle.

        Returns:
            (4, 4) the object pose after settling (on the bench it barely moves).
        """
        T = check_T(T_o2b, "T_o2b") @ self.T_com2o
        pos, quat = _pq_from_T(T)
        self.sim.resetBasePositionAndOrientation(self.object, pos, quat)
        self.sim.resetBaseVelocity(self.object, [0, 0, 0], [0, 0, 0])
        self.step(self.steps(settle_s))
        return self.object_pose()

    def object_pose(self) -> NDArray[np.float64]:
        """(4, 4) the object frame's pose in the base frame now."""
        pos, quat = self.sim.getBasePositionAndOrientation(self.object)
        return _T_from_pq(pos, quat) @ invert(self.T_com2o)

    def finger_contacts(self) -> int:
        """Contact points between the object and the two fingers now."""
        return sum(len(self.sim.getContactPoints(bodyA=self.object, bodyB=self.robot,
                                                 linkIndexB=j)) for j in FINGER_JOINTS)

    def robot_touches_object(self) -> bool:
        """Whether any robot link other than the fingers touches the object now."""
        pts = self.sim.getContactPoints(bodyA=self.object, bodyB=self.robot)
        return any(p[4] not in FINGER_JOINTS for p in pts)

    # ---------------------------------------------------------------------------------------
    # the robot, as a controller sees it
    # ---------------------------------------------------------------------------------------

    def reset_robot(self, q: ArrayLike | None = None, opening_m: float = FINGER_OPEN_M) -> None:
        """Put the arm at joint positions ``q`` (default :data:`HOME_Q`) at rest, hand open."""
        qq = np.asarray(HOME_Q if q is None else q, dtype=np.float64)
        for j, v in zip(ARM_JOINTS, qq):
            self.sim.resetJointState(self.robot, j, float(v), 0.0)
        for j in FINGER_JOINTS:
            self.sim.resetJointState(self.robot, j, opening_m, 0.0)
        self._hold_arm(qq)
        self._finger_target(opening_m)

    def joint_positions(self) -> NDArray[np.float64]:
        """(7,) the arm's joint positions now, radians."""
        return np.array([s[0] for s in self.sim.getJointStates(self.robot, list(ARM_JOINTS))])

    def finger_opening_m(self) -> float:
        """The distance between the fingers now, metres."""
        return float(sum(s[0] for s in self.sim.getJointStates(self.robot, list(FINGER_JOINTS))))

    def tcp_pose_r(self) -> NDArray[np.float64]:
        """(4, 4) the gripper (TCP) pose in the robot frame, as the controller reports it."""
        s = self.sim.getLinkState(self.robot, TCP_LINK, computeForwardKinematics=True)
        return self.T_b2r @ _T_from_pq(s[4], s[5])

    def _hold_arm(self, q: NDArray[np.float64]) -> None:
        self.sim.setJointMotorControlArray(
            self.robot, list(ARM_JOINTS), self.pb.POSITION_CONTROL,
            targetPositions=q.tolist(), forces=self.max_force.tolist(),
            positionGains=[0.3] * 7, velocityGains=[1.0] * 7,
        )

    def _finger_target(self, opening_m: float, force_n: float | None = None) -> None:
        f = self.cfg.grip_force_n if force_n is None else force_n
        self.sim.setJointMotorControlArray(
            self.robot, list(FINGER_JOINTS), self.pb.POSITION_CONTROL,
            targetPositions=[opening_m, opening_m], forces=[f, f],
        )

    def follow(self, path_q: ArrayLike, duration_s: float) -> None:
        """Drive the arm through joint waypoints (K, 7), linearly in time over ``duration_s``.

        The first waypoint is reached from where the arm is; the arm's motors (the URDF's
        torque limits) track a target moved every step, as a controller's trajectory does.
        """
        Q = np.atleast_2d(np.asarray(path_q, dtype=np.float64))
        Q = np.concatenate([self.joint_positions()[None], Q])
        n = self.steps(duration_s)
        s = np.linspace(0.0, len(Q) - 1, n + 1)[1:]
        for t in s:
            k = min(int(t), len(Q) - 2)
            a = t - k
            self._hold_arm((1 - a) * Q[k] + a * Q[k + 1])
            self.sim.stepSimulation()

    def move_to(self, q: ArrayLike, duration_s: float) -> None:
        """Drive the arm to joint positions ``q`` (7,) in ``duration_s`` (a joint-space line)."""
        self.follow(np.asarray(q, dtype=np.float64)[None], duration_s)

    def grip(self, duration_s: float = 0.4) -> float:
        """Close the fingers with the grip force for ``duration_s``; returns the opening, m."""
        self._finger_target(0.0)
        self.step(self.steps(duration_s))
        return self.finger_opening_m()

    def release(self, duration_s: float = 0.3) -> None:
        """Open the fingers fully."""
        self._finger_target(FINGER_OPEN_M)
        self.step(self.steps(duration_s))

    def hold(self, seconds: float, *, still_window_s: float = 0.0, still_m: float = 2e-4,
             still_deg: float = 0.2) -> float:
        """Keep every target and let ``seconds`` pass; returns the simulated seconds held.

        With ``still_window_s`` > 0 the hold ends early once the object has moved less than
        ``still_m`` and ``still_deg`` against the tool frame over a whole window of that
        length: the arm holds still, so the object is at rest in the hand and the rest of the
        hold would change nothing; an object that slips, creeps or turns in the fingers keeps
        moving against them and is held the whole time.
        """
        n = self.steps(seconds)
        if still_window_s <= 0.0:
            self.step(n)
            return n * self.cfg.time_step_s
        w = self.steps(still_window_s)
        last = self._object_in_tool()
        done = 0
        while done < n:
            k = min(w, n - done)
            self.step(k)
            done += k
            now = self._object_in_tool()
            D = invert(last) @ now
            moved_deg = np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1.0) / 2.0, -1, 1)))
            if k == w and np.linalg.norm(D[:3, 3]) < still_m and moved_deg < still_deg:
                break
            last = now
        return done * self.cfg.time_step_s

    def _object_in_tool(self) -> NDArray[np.float64]:
        s = self.sim.getLinkState(self.robot, TCP_LINK, computeForwardKinematics=True)
        return invert(_T_from_pq(s[4], s[5])) @ self.object_pose()

    # ---------------------------------------------------------------------------------------
    # pictures
    # ---------------------------------------------------------------------------------------

    def snapshot(
        self,
        target_b: ArrayLike | None = None,
        *,
        width: int = 320,
        height: int = 240,
        distance_m: float = 0.9,
        yaw_deg: float = 35.0,
        pitch_deg: float = -30.0,
    ) -> NDArray[np.uint8]:
        """(H, W, 3) a picture of the cell (PyBullet's software renderer), looking at
        ``target_b`` (default: the object) from the camera's side of the bench."""
        tgt = (self.object_pose()[:3, 3] + [0, 0, 0.12]) if target_b is None else target_b
        view = self.sim.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=np.asarray(tgt, dtype=float).tolist(), distance=distance_m,
            yaw=yaw_deg, pitch=pitch_deg, roll=0.0, upAxisIndex=2)
        proj = self.sim.computeProjectionMatrixFOV(fov=50.0, aspect=width / height,
                                                   nearVal=0.05, farVal=5.0)
        img = self.sim.getCameraImage(width, height, view, proj,
                                      renderer=self.pb.ER_TINY_RENDERER)
        rgba = np.asarray(img[2], dtype=np.uint8).reshape(height, width, 4)
        return np.ascontiguousarray(rgba[:, :, :3])
