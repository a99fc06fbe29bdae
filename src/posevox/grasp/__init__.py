"""Grasping: taught strategies, teaching, planning with inverse kinematics, simulated trials.

The paper's application (section "Application to Object Grasping", Table II): no object model,
only taught grasp strategies ``T_g2o`` (:mod:`~posevox.grasp.strategies`, taught with
:func:`~posevox.grasp.teach.teach_strategy`), planned from a pose estimate with
``T_g2r = T_b2r T_o2b T_g2o`` and inverse kinematics behind the small
:class:`~posevox.grasp.ik.IKSolver` interface (:mod:`~posevox.grasp.planning`), and tried in the
simulated robot cell (:mod:`posevox.lab.physics`) by :func:`~posevox.grasp.trials.run_trials`.
See docs/grasping.md.
"""

from posevox.grasp.ik import IKSolver, RobotKinematics
from posevox.grasp.planning import (
    GraspPlan,
    PlanConfig,
    PlanResult,
    plan_grasp_motion,
    upright_pose,
)
from posevox.grasp.strategies import (
    STRATEGIES_FORMAT,
    GraspStrategy,
    StrategySet,
    find_strategies,
    load_strategies,
    save_strategies,
)
from posevox.grasp.teach import add_strategy, teach_strategy
from posevox.grasp.trials import TrialsConfig, format_table2, run_trials

__all__ = [
    "STRATEGIES_FORMAT",
    "GraspPlan",
    "GraspStrategy",
    "IKSolver",
    "PlanConfig",
    "PlanResult",
    "RobotKinematics",
    "StrategySet",
    "TrialsConfig",
    "add_strategy",
    "find_strategies",
    "format_table2",
    "load_strategies",
    "plan_grasp_motion",
    "run_trials",
    "save_strategies",
    "teach_strategy",
    "upright_pose",
]
