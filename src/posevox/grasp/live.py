"""The grasp planner as a stage of the live chain (``posevox run --grasp``, ``ros-node --grasp``).

Each trusted answer of the chain (:class:`posevox.runtime.chain.Answer`) is planned with its
run's taught strategies at the estimated upright pose, by the robot's IK from its home
configuration (:func:`~posevox.grasp.planning.plan_grasp_motion`). What the stage returns goes
into the answer's ``extra["grasp"]`` and from there into the JSON line, the bag
(:class:`posevox.runtime.sinks.BagSink`: ``geometry_msgs/PoseStamped`` of ``T_g2r`` in the robot
frame, ``sensor_msgs/JointState`` of the joint solution) and the ROS 1 node; the runtime reads
the dictionary, it never imports this package. Its keys:

``strategy``      the plan's strategy (with its turn and flip, :attr:`GraspPlan.label`)
``T_g2r``         (4, 4) the gripper frame at the grasp, in the robot frame, metres
``frame_id``      the robot frame's name: the robot file's ``base_link``
``robot``         the robot's name
``joint_names``   the arm joints' URDF names, in the order of ``q_grasp`` and ``q_pre``
``q_grasp``       the joint solution at ``T_g2r`` (radians), the approach's last waypoint
``q_pre``         the solution at the intermediate pose, where the approach starts
``cost``          its joint-space distance from the home configuration

or ``{"plan": None, "reason": ...}`` where no strategy has a solution.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from posevox.errors import PoseVoxError
from posevox.frames import check_T
from posevox.grasp.ik import RobotKinematics
from posevox.grasp.planning import PlanConfig, plan_grasp_motion, upright_pose
from posevox.grasp.strategies import StrategySet, find_strategies
from posevox.robots import RobotModel, load_robot

__all__ = ["GraspStage", "grasp_stage"]


def _strategies(name: str, est: Any, robot: RobotModel) -> StrategySet:
    """The strategies of a run answering as ``name``: those of that name (``mug=RUN``), else
    of the object it was trained on; taught with ``robot``'s gripper."""
    try:
        return find_strategies(name, run_dir=est.run_dir, robot=robot)
    except PoseVoxError:
        obj = est.run.object
        if not isinstance(obj, str) or obj == name:
            raise
        return find_strategies(obj, run_dir=est.run_dir, robot=robot)


class GraspStage:
    """The planner for the answers of several runs (see the module docstring).

    Args:
        runs: (name, :class:`~posevox.runtime.Estimator`) of each run, as ``Chain.runs``.
        T_b2r: (4, 4) the base-to-robot calibration.
        robot: the robot (None: the Franka Panda).
        plan_cfg: planning settings.

    Raises:
        InputError: a run without strategies, or with strategies of another gripper (named).
    """

    def __init__(self, runs: Sequence[tuple[str, Any]], T_b2r: ArrayLike,
                 robot: RobotModel | None = None, plan_cfg: PlanConfig | None = None) -> None:
        self.robot = robot if robot is not None else load_robot()
        self.T_b2r = check_T(T_b2r, "T_b2r")
        self.strategies = {name: _strategies(name, est, self.robot) for name, est in runs}
        self.kin = RobotKinematics(self.robot, self.T_b2r)
        self.home = np.asarray(self.robot.home_q_rad, dtype=np.float64)
        self.plan_cfg = plan_cfg or PlanConfig()

    def __call__(self, answer: Any) -> dict[str, Any]:
        """The plan for one answer (its ``object`` and ``prediction``), as a JSON mapping."""
        p = answer.prediction
        res = plan_grasp_motion(self.strategies[answer.object],
                                upright_pose(p.x_m, p.y_m, p.yaw_deg), self.T_b2r, self.kin,
                                self.home, self.plan_cfg)
        if res.plan is None:
            return {"plan": None, "reason": res.reason}
        g = res.plan
        return {
            "strategy": g.label,
            "T_g2r": np.round(g.T_g2r, 6).tolist(),
            "frame_id": self.robot.base_link,
            "robot": self.robot.name,
            "joint_names": list(self.robot.arm_joints),
            "q_grasp": np.round(g.approach[-1], 6).tolist(),
            "q_pre": np.round(g.q_pre, 6).tolist(),
            "cost": round(float(g.cost), 4),
        }

    def close(self) -> None:
        """Release the kinematics' PyBullet client."""
        self.kin.close()


def grasp_stage(runs: Sequence[tuple[str, Any]], T_b2r: ArrayLike,
                robot: RobotModel | None = None) -> GraspStage:
    """The grasp planner as an answer stage (:data:`posevox.runtime.chain.AnswerStage`'s
    function) for the chain's ``runs``; see :class:`GraspStage`."""
    return GraspStage(runs, T_b2r, robot)
