"""The simulated robot cell: the bench, a robot arm with its gripper, and the object, in PyBullet
(the ``grasp`` extra).

World frame = the lab's base frame ``b`` (the bench top is z = 0, see :mod:`posevox.lab.scene`);
the robot is a robot file's (:class:`~posevox.robots.RobotModel`: the Franka Panda by default,
the KUKA iiwa, the xArm6 or a user's URDF) and stands at its true placement
:class:`~posevox.lab.robot_cell.RobotCellConfig` (the robot file's ``cell`` placement where it
gives one; the Panda's is the one :func:`~posevox.lab.robot_cell.simulate_robot_session`
calibrates), the camera is the lab's (:class:`~posevox.lab.lab.Lab` renders it; this cell only
simulates contact and motion).

The object collides through its convex decomposition (:mod:`posevox.lab.collision`, so handles
stay open), with a mass from its surface (a hollow shell, :func:`shell_mass_kg`) unless given,
its centre of mass at the shell's centroid, and plastic-on-rubber friction.

The gripper frame ``g`` is the robot file's tool centre point (the Panda's ``panda_grasptarget``):
origin between the fingertips, z out of the hand (the approach direction), y the direction the
fingers close along. Every gripper pose in posevox (strategies, plans, the controller readout) is
of that frame. The gripper's coupled joints (the URDF's ``<mimic>`` tags: the Panda's rack, the
generated gripper's fingers) are held together by gear constraints.

The cell is a robot a program drives like a real one: joint positions in, joint positions and
the tool pose (robot frame, as a controller reports it) out; it plans nothing itself.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np
import trimesh
from numpy.typing import ArrayLike, NDArray

from posevox.errors import ConfigError, InputError
from posevox.frames import T_from_Rt, check_T, invert
from posevox.lab.collision import DecompositionConfig, collision_obj
from posevox.lab.objects import make_object
from posevox.lab.robot_cell import RobotCellConfig
from posevox.robots import DEFAULT_ROBOT, RobotModel, load_robot
from posevox.robots.bullet import RobotBody, T_from_pq, connect_pybullet, pq_from_T, quiet_stdout
from posevox.workspace import BENCH_SIZE_M

__all__ = [
    "CellConfig",
    "RobotCell",
    "cell_placement",
    "connect_pybullet",
    "quiet_stdout",
    "shell_mass_kg",
]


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
        robot_model: the robot: a packaged robot's name (``posevox.robots.robot_names``) or a
            robot file.
        robot: the robot's true placement (the base frame pose of the robot's base); None: the
            robot file's ``cell`` placement, else :class:`RobotCellConfig`'s default.
        mass_kg: the object's mass; None = :func:`shell_mass_kg`.
        object_friction: lateral friction coefficient of the object (PyBullet multiplies the
            two bodies' coefficients: the finger pads have 1.0, the bench 0.5).
        bench_friction: the bench's lateral friction.
        grip_force_n: force (or torque) of each gripper joint; None: the robot file's (the
            Panda hand's 35 N a finger: 70 N continuous for both).
        time_step_s: the physics step (PyBullet's default 1/240 s).
        decomposition: the convex decomposition of the object's collision shape.
        cache_dir: where decompositions are cached (None: ``posevox.lab.collision.cache_root``).
    """

    object: str = "detergent"
    robot_model: str = DEFAULT_ROBOT
    robot: RobotCellConfig | None = None
    mass_kg: float | None = None
    object_friction: float = 0.8
    bench_friction: float = 0.5
    grip_force_n: float | None = None
    time_step_s: float = 1.0 / 240.0
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        if self.mass_kg is not None and not 0.005 <= self.mass_kg <= 10.0:
            raise ConfigError(f"cell.mass_kg must be 0.005-10 kg, got {self.mass_kg}")
        if not 0.05 <= self.object_friction <= 3.0 or not 0.05 <= self.bench_friction <= 3.0:
            raise ConfigError("cell friction coefficients must be in [0.05, 3]")
        if self.grip_force_n is not None and not 1.0 <= self.grip_force_n <= 200.0:
            raise ConfigError(f"cell.grip_force_n must be 1-200 N, got {self.grip_force_n}")
        if not 1e-4 <= self.time_step_s <= 0.02:
            raise ConfigError(f"cell.time_step_s must be 0.1-20 ms, got {self.time_step_s}")


def cell_placement(robot: RobotModel, given: RobotCellConfig | None = None) -> RobotCellConfig:
    """Where ``robot`` stands in the cell: ``given``, else its robot file's ``cell`` placement,
    else :class:`RobotCellConfig`'s default (the Panda's)."""
    if given is not None:
        return given
    if robot.cell_xyz_b_m is None or robot.cell_yaw_deg is None:
        return RobotCellConfig()
    return RobotCellConfig(robot_xyz_b=robot.cell_xyz_b_m, robot_yaw_deg=robot.cell_yaw_deg)


class RobotCell:
    """A PyBullet world (headless) with the bench, the robot and one object.

    Args:
        cfg: the cell.
        robot: the robot, already loaded (else ``cfg.robot_model`` is loaded); its name must
            be ``cfg.robot_model``'s where both are given.

    Raises:
        MissingExtraError: ``pybullet`` or ``coacd`` is missing (the ``grasp`` extra).
        InputError: an unknown object or a bad mesh file (named); a bad robot file, or one
            without a gripper.
    """

    def __init__(self, cfg: CellConfig, robot: RobotModel | None = None) -> None:
        self.model = robot if robot is not None else load_robot(cfg.robot_model)
        if self.model.gripper is None:
            raise InputError(f"{self.model.source}: the robot has no gripper; the cell needs "
                             f"one (the robot file's gripper field)")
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
        self.placement = cell_placement(self.model, cfg.robot)
        self.T_r2b = self.placement.T_r2b
        self.body = RobotBody(sim, self.model, self.T_r2b)
        self.robot = self.body.id
        self.lower, self.upper, self.max_force = (self.body.lower, self.body.upper,
                                                  self.body.max_force)
        self.home = np.asarray(self.model.home_q_rad, dtype=np.float64)
        g = self.model.gripper
        self.grip_force = cfg.grip_force_n if cfg.grip_force_n is not None else g.force
        self._open = list(g.open_pos)
        self._closed = list(g.closed_pos)
        # Coupled fingers (a rack, a linkage: the URDF's <mimic>): a gear constraint each keeps
        # them together, as the mechanism does.
        index = dict(zip(g.joints, self.body.fingers))
        for joint, master, mult, _offset in g.mimic:
            gear = sim.createConstraint(self.robot, index[master], self.robot, index[joint],
                                        jointType=pb.JOINT_GEAR, jointAxis=[1, 0, 0],
                                        parentFramePosition=[0, 0, 0],
                                        childFramePosition=[0, 0, 0])
            sim.changeConstraint(gear, gearRatio=-mult, erp=0.1, maxForce=50)
        for link in self.body.finger_links:
            sim.changeDynamics(self.robot, link, lateralFriction=1.0, spinningFriction=0.01)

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

    def __enter__(self) -> RobotCell:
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
        pos, quat = pq_from_T(T)
        self.sim.resetBasePositionAndOrientation(self.object, pos, quat)
        self.sim.resetBaseVelocity(self.object, [0, 0, 0], [0, 0, 0])
        self.step(self.steps(settle_s))
        return self.object_pose()

    def object_pose(self) -> NDArray[np.float64]:
        """(4, 4) the object frame's pose in the base frame now."""
        pos, quat = self.sim.getBasePositionAndOrientation(self.object)
        return T_from_pq(pos, quat) @ invert(self.T_com2o)

    def finger_contacts(self) -> int:
        """Contact points between the object and the fingers (the finger links) now."""
        return sum(len(self.sim.getContactPoints(bodyA=self.object, bodyB=self.robot,
                                                 linkIndexB=j)) for j in self.body.finger_links)

    def robot_touches_object(self) -> bool:
        """Whether any robot link other than the fingers touches the object now."""
        pts = self.sim.getContactPoints(bodyA=self.object, bodyB=self.robot)
        return any(p[4] not in self.body.finger_links for p in pts)

    # ---------------------------------------------------------------------------------------
    # the robot, as a controller sees it
    # ---------------------------------------------------------------------------------------

    def reset_robot(self, q: ArrayLike | None = None) -> None:
        """Put the arm at joint positions ``q`` (default: the robot file's home) at rest,
        gripper open."""
        qq = self.home if q is None else np.asarray(q, dtype=np.float64)
        self.body.set_q(qq, gripper_open=True)
        self._hold_arm(qq)
        self._finger_target(self._open)

    def joint_positions(self) -> NDArray[np.float64]:
        """(n,) the arm's joint positions now, radians (the robot file's joint order)."""
        return self.body.arm_q()

    def finger_opening_m(self) -> float:
        """The gripper joints' travel from closed, summed: for two prismatic fingers that meet
        when closed (the Panda's, the generated gripper's), the distance between them, metres."""
        q = [s[0] for s in self.sim.getJointStates(self.robot, self.body.fingers)]
        return float(sum(abs(a - c) for a, c in zip(q, self._closed)))

    def tcp_pose_r(self) -> NDArray[np.float64]:
        """(4, 4) the gripper (TCP) pose in the robot frame, as the controller reports it."""
        return self.T_b2r @ self.body.T_tool2w()

    def _hold_arm(self, q: NDArray[np.float64]) -> None:
        n = len(self.body.arm)
        self.sim.setJointMotorControlArray(
            self.robot, self.body.arm, self.pb.POSITION_CONTROL,
            targetPositions=q.tolist(), forces=self.max_force.tolist(),
            positionGains=[0.3] * n, velocityGains=[1.0] * n,
        )

    def _finger_target(self, targets: list[float]) -> None:
        f = self.grip_force
        self.sim.setJointMotorControlArray(
            self.robot, self.body.fingers, self.pb.POSITION_CONTROL,
            targetPositions=targets, forces=[f] * len(targets),
        )

    def follow(self, path_q: ArrayLike, duration_s: float) -> None:
        """Drive the arm through joint waypoints (K, n), linearly in time over ``duration_s``.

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
        """Drive the arm to joint positions ``q`` (n,) in ``duration_s`` (a joint-space line)."""
        self.follow(np.asarray(q, dtype=np.float64)[None], duration_s)

    def grip(self, duration_s: float = 0.4) -> float:
        """Close the fingers with the grip force for ``duration_s``; returns
        :meth:`finger_opening_m`."""
        self._finger_target(self._closed)
        self.step(self.steps(duration_s))
        return self.finger_opening_m()

    def release(self, duration_s: float = 0.3) -> None:
        """Open the fingers fully."""
        self._finger_target(self._open)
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
        return invert(self.body.T_tool2w()) @ self.object_pose()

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
