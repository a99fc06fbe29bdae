"""Robot descriptions: a small robot file beside a URDF (:mod:`posevox.robots.model`), the
URDF's kinematic tree (:mod:`posevox.robots.urdf`), a parallel gripper posevox writes onto a
bare arm (:mod:`posevox.robots.gripper`), and the URDF loaded into PyBullet
(:mod:`posevox.robots.bullet`, the ``grasp`` extra).

The planner (:mod:`posevox.grasp`) and the simulated cell (:mod:`posevox.lab.physics`) both take
a :class:`RobotModel`; the Franka Panda, the KUKA iiwa and the xArm6 ship as robot files
(:func:`robot_names`), the Panda the default. See docs/grasping.md.
"""

from posevox.robots.model import (
    DEFAULT_ROBOT,
    ROBOT_FORMAT,
    GripperModel,
    RobotModel,
    load_robot,
    robot_names,
)

__all__ = ["DEFAULT_ROBOT", "ROBOT_FORMAT", "GripperModel", "RobotModel", "load_robot",
           "robot_names"]
