"""Planning a grasp from a pose estimate, as in the paper's trajectory planning node.

From an estimate (x, y, yaw): ``T_o2b`` (upright: z, roll and pitch from the object's rest pose,
:func:`upright_pose`), then for every strategy ``T_g2r = T_b2r T_o2b T_g2o`` and the same for its
intermediate pose (:func:`posevox.frames.plan_grasp`); inverse kinematics for the intermediate
pose, a straight approach to the grasp and a straight lift; strategies with no solution (out of
reach, beyond the joint limits, touching the bench) are dropped, and of the rest the solution
closest to the robot's current joint configuration is taken (:func:`plan_grasp_motion`).

A parallel two-finger gripper grasps the same way turned half a turn about its approach axis;
with ``PlanConfig.symmetric_gripper`` each strategy is also tried that way (``T_g2o Rz(180)``),
which often turns an unreachable wrist angle into a reachable one. A strategy that declares a
yaw symmetry (:class:`~posevox.grasp.strategies.YawDependence`) is also tried at each turn about
its axis under which it is the same grasp (order n: every 360/n degrees; ``any``: every
``PlanConfig.free_turn_step_deg``), so a rim grasp is taken where the arm reaches the rim best.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from posevox.errors import ConfigError
from posevox.frames import T_from_Rt, T_from_xyz_yaw, check_T, compose, plan_grasp, rot_z
from posevox.grasp.ik import IKSolver
from posevox.grasp.strategies import GraspStrategy, StrategySet

__all__ = ["GraspPlan", "PlanConfig", "PlanResult", "plan_grasp_motion", "upright_pose"]

_FLIP = T_from_Rt(rot_z(np.pi), [0.0, 0.0, 0.0])


def upright_pose(x_m: float, y_m: float, yaw_deg: float, z_m: float = 0.0) -> NDArray[np.float64]:
    """(4, 4) ``T_o2b`` of an upright object at an estimate: base frame, metres, degrees.

    ``z_m`` is the object frame's height at rest (0 for an object frame on its resting face,
    the lab's convention); roll and pitch are those of the rest pose, zero.
    """
    return T_from_xyz_yaw(x_m, y_m, z_m, np.radians(yaw_deg))


@dataclass(frozen=True)
class PlanConfig:
    """How grasps are planned.

    Attributes:
        approach_steps: IK waypoints on the straight line from the intermediate pose to the
            grasp.
        lift_m: the lift after the grasp, straight up in the base frame, metres (the issue's
            protocol: 15 cm).
        lift_steps: IK waypoints on the lift.
        symmetric_gripper: also try each strategy turned 180 degrees about the approach axis.
        max_joint_step_rad: a larger joint change between two waypoints is refused (the IK
            switched branch: the arm would swing between them).
        free_turn_step_deg: a strategy that holds at any yaw about its axis is tried turned
            about it in steps of this (degrees).
    """

    approach_steps: int = 5
    lift_m: float = 0.15
    lift_steps: int = 5
    symmetric_gripper: bool = True
    max_joint_step_rad: float = 0.6
    free_turn_step_deg: float = 90.0

    def __post_init__(self) -> None:
        if self.approach_steps < 1 or self.lift_steps < 1:
            raise ConfigError("plan: approach_steps and lift_steps must be >= 1")
        if not 0.0 <= self.lift_m <= 0.5:
            raise ConfigError(f"plan: lift_m must be in [0, 0.5], got {self.lift_m}")
        if not self.max_joint_step_rad > 0:
            raise ConfigError("plan: max_joint_step_rad must be > 0")
        if not 1.0 <= self.free_turn_step_deg <= 360.0:
            raise ConfigError(f"plan: free_turn_step_deg must be in [1, 360], got "
                              f"{self.free_turn_step_deg}")


@dataclass(frozen=True)
class GraspPlan:
    """A grasp ready to execute (joint angles in radians, poses in the robot frame).

    Attributes:
        strategy: the strategy's name; ``flipped``: turned 180 degrees about the approach axis.
        T_pre2r, T_g2r: (4, 4) the intermediate and grasp gripper poses.
        turn_deg: the strategy turned this far about its yaw axis (its declared symmetry).
        q_pre: (7,) the configuration at the intermediate pose.
        approach: (K, 7) waypoints from the intermediate pose to the grasp (last = grasp).
        lift: (L, 7) waypoints of the lift (last = lifted).
        cost: joint-space distance (radians, Euclidean) from the current configuration to
            ``q_pre``.
    """

    strategy: str
    flipped: bool
    T_pre2r: NDArray[np.float64]
    T_g2r: NDArray[np.float64]
    q_pre: NDArray[np.float64]
    approach: NDArray[np.float64]
    lift: NDArray[np.float64]
    cost: float
    turn_deg: float = 0.0

    @property
    def label(self) -> str:
        """The strategy's name, with " (turned 120)" and " (flipped)" where so."""
        return _label(self.strategy, self.turn_deg, self.flipped)


def _label(name: str, turn_deg: float, flipped: bool) -> str:
    notes = ([f"turned {turn_deg:g}"] if turn_deg else []) + (["flipped"] if flipped else [])
    return name + (f" ({', '.join(notes)})" if notes else "")


@dataclass
class PlanResult:
    """The chosen plan (None when no strategy has a solution) and why the others were dropped.

    Attributes:
        plan: the solution closest to the current configuration, or None.
        rejected: (strategy label, one-line reason) for each variant without a solution.
        n_solutions: collision-free IK solutions of the intermediate poses, over all
            strategies and seeds (the approach and lift are solved for the closest first).
    """

    plan: GraspPlan | None
    rejected: list[tuple[str, str]] = field(default_factory=list)
    n_solutions: int = 0

    @property
    def reason(self) -> str:
        """Why there is no plan (one line), or ``""``."""
        if self.plan is not None:
            return ""
        return "no IK solution: " + "; ".join(f"{s}: {r}" for s, r in self.rejected)


def _line(T_a: NDArray[np.float64], T_b: NDArray[np.float64], n: int) -> list[NDArray]:
    """``n`` poses from just after ``T_a`` to ``T_b``: positions linear, rotations slerped."""
    rots = Rotation.from_matrix(np.stack([T_a[:3, :3], T_b[:3, :3]]))
    slerp = Slerp([0.0, 1.0], rots)
    out = []
    for s in np.linspace(0.0, 1.0, n + 1)[1:]:
        out.append(T_from_Rt(slerp([s]).as_matrix()[0], (1 - s) * T_a[:3, 3] + s * T_b[:3, 3]))
    return out


def _seeds(solver: IKSolver, q_current: NDArray[np.float64],
           T_target_r: NDArray[np.float64]) -> list[NDArray[np.float64]]:
    """IK seeds: the current configuration, and it turned towards the target about joint 1
    with the wrist in its four quarter turns (the solver's null space then finds other
    branches)."""
    toward = float(np.arctan2(T_target_r[1, 3], T_target_r[0, 3]))
    seeds = [q_current]
    for wrist in (0.0, np.pi / 2, -np.pi / 2, np.pi):
        q = q_current.copy()
        q[0] = toward
        q[-1] = q_current[-1] + wrist
        seeds.append(np.clip(q, solver.lower, solver.upper))
    return seeds


def _chain(solver: IKSolver, poses: list[NDArray], q0: NDArray[np.float64],
           max_step: float) -> tuple[NDArray[np.float64] | None, str]:
    qs, q = [], q0
    for T in poses:
        nxt = solver.solve(T, q)
        if nxt is None:
            return None, "out of reach or beyond the joint limits on the way"
        if np.max(np.abs(nxt - q)) > max_step:
            return None, "the arm would swing between two waypoints (IK branch switch)"
        why = solver.collides(nxt)
        if why:
            return None, why
        qs.append(nxt)
        q = nxt
    return np.stack(qs), ""


@dataclass
class _Candidate:
    label: str
    strategy: str
    flipped: bool
    turn_deg: float
    T_pre2r: NDArray[np.float64]
    T_g2r: NDArray[np.float64]
    T_lift2r: NDArray[np.float64]
    q_pre: NDArray[np.float64]
    cost: float


def _candidates(
    s: GraspStrategy,
    flipped: bool,
    turn_deg: float,
    T_b2r: NDArray[np.float64],
    T_o2b: NDArray[np.float64],
    solver: IKSolver,
    q_current: NDArray[np.float64],
    cfg: PlanConfig,
) -> tuple[list[_Candidate], str]:
    """The distinct collision-free IK solutions of a strategy's intermediate pose."""
    s = s.turned(turn_deg)
    T_g2o = s.T_g2o @ _FLIP if flipped else s.T_g2o
    T_pre2o = s.T_pre2o @ _FLIP if flipped else s.T_pre2o
    T_pre2r = plan_grasp(T_b2r, T_o2b, T_pre2o)
    T_g2r = plan_grasp(T_b2r, T_o2b, T_g2o)
    lift_b = T_from_Rt(np.eye(3), [0.0, 0.0, cfg.lift_m])
    T_lift2r = compose(T_b2r, lift_b, T_o2b, T_g2o)
    label = _label(s.name, turn_deg, flipped)
    out: list[_Candidate] = []
    reason = "the intermediate pose is out of reach or beyond the joint limits"
    for seed in _seeds(solver, q_current, T_pre2r):
        q_pre = solver.solve(T_pre2r, seed)
        if q_pre is None or any(np.linalg.norm(q_pre - c.q_pre) < 1e-2 for c in out):
            continue
        why = solver.collides(q_pre)
        if why:
            reason = f"at the intermediate pose {why}"
            continue
        out.append(_Candidate(label, s.name, flipped, turn_deg, T_pre2r, T_g2r, T_lift2r, q_pre,
                              float(np.linalg.norm(q_pre - q_current))))
    return out, reason


def plan_grasp_motion(
    strategies: StrategySet,
    T_o2b: ArrayLike,
    T_b2r: ArrayLike,
    solver: IKSolver,
    q_current: ArrayLike,
    cfg: PlanConfig | None = None,
) -> PlanResult:
    """Plan every strategy at an object pose and keep the solution closest to ``q_current``.

    Each strategy is tried as taught, at each turn of its declared yaw symmetry, and (with
    ``cfg.symmetric_gripper``) each of these flipped about the approach axis.

    Args:
        strategies: the object's strategies.
        T_o2b: (4, 4) the (estimated) object pose in the base frame, metres.
        T_b2r: (4, 4) the base-to-robot calibration.
        solver: the robot's IK (:class:`~posevox.grasp.ik.IKSolver`).
        q_current: the robot's joint configuration now (radians).
        cfg: planning settings.

    Returns:
        A :class:`PlanResult`: the plan (or None) and the reason each variant was dropped.
    """
    cfg = cfg or PlanConfig()
    To = check_T(T_o2b, "T_o2b")
    Tb = check_T(T_b2r, "T_b2r")
    q0 = np.asarray(q_current, dtype=np.float64)
    rejected: list[tuple[str, str]] = []
    candidates: list[_Candidate] = []
    for s in strategies.strategies:
        for turn in s.yaw.turns_deg(cfg.free_turn_step_deg):
            for flipped in (False, True) if cfg.symmetric_gripper else (False,):
                found, reason = _candidates(s, flipped, turn, Tb, To, solver, q0, cfg)
                if not found:
                    rejected.append((_label(s.name, turn, flipped), reason))
                candidates += found
    # Closest first; the approach and lift are solved only until one candidate has both.
    failed: dict[str, str] = {}
    for c in sorted(candidates, key=lambda c: c.cost):
        approach, why = _chain(solver, _line(c.T_pre2r, c.T_g2r, cfg.approach_steps), c.q_pre,
                               cfg.max_joint_step_rad)
        if approach is None:
            failed.setdefault(c.label, f"approach: {why}")
            continue
        lift, why = _chain(solver, _line(c.T_g2r, c.T_lift2r, cfg.lift_steps), approach[-1],
                           cfg.max_joint_step_rad)
        if lift is None:
            failed.setdefault(c.label, f"lift: {why}")
            continue
        plan = GraspPlan(c.strategy, c.flipped, c.T_pre2r, c.T_g2r, c.q_pre, approach, lift,
                         c.cost, c.turn_deg)
        return PlanResult(plan, rejected + list(failed.items()), len(candidates))
    return PlanResult(None, rejected + list(failed.items()), len(candidates))
