"""The physics cell, its collision shapes, the Panda's IK and the planner (PyBullet, CoACD)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="the grasp extra (pybullet) is not installed")
pytest.importorskip("coacd", reason="the grasp extra (coacd) is not installed")

from scipy.spatial import Delaunay

from posevox.frames import T_from_Rt, invert, transform_error
from posevox.grasp.ik import IKSolver, RobotKinematics
from posevox.grasp.planning import PlanConfig, plan_grasp_motion, upright_pose
from posevox.grasp.strategies import (
    ANY,
    GraspStrategy,
    StrategySet,
    YawDependence,
    load_strategies,
)
from posevox.lab.collision import DecompositionConfig, collision_obj, convex_parts
from posevox.lab.objects import load_mesh
from posevox.lab.physics import CellConfig, RobotCell
from posevox.lab.robot_cell import RobotCellConfig
from posevox.robots import load_robot

FAST = DecompositionConfig(threshold=0.1, resolution=500, mcts_iterations=10, mcts_max_depth=1)
T_B2R = invert(RobotCellConfig().T_r2b)
HOME_Q = load_robot().home_q_rad  # the Panda's


def _inside(parts: list[np.ndarray], p: list[float]) -> bool:
    return any(Delaunay(P).find_simplex(np.array([p]))[0] >= 0 for P in parts)


def test_decomposition_keeps_the_hole_open_and_is_cached(ring_mesh: Path, cache_dir: Path) -> None:
    mesh = load_mesh(ring_mesh)
    parts = convex_parts(mesh, FAST, cache_dir=cache_dir)
    assert len(parts) >= 4
    assert not _inside(parts, [0.0, 0.0, 0.012])  # the hole's centre is free
    assert _inside(parts, [0.04, 0.0, 0.012])  # the tube's centre is solid
    path = collision_obj(mesh, FAST, cache_dir=cache_dir)
    before = path.stat()
    again = convex_parts(mesh, FAST, cache_dir=cache_dir)
    after = path.stat()  # read, not recomputed: a decomposition writes its file anew
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    assert len(again) == len(parts) and all(np.array_equal(a, b) for a, b in zip(again, parts))
    assert path.parent == cache_dir and path.suffix == ".obj"
    # the convex hull (what a physics engine makes of the mesh as it is) fills the hole
    assert _inside([np.asarray(mesh.convex_hull.vertices)], [0.0, 0.0, 0.012])


def test_panda_ik_reaches_what_it_returns_and_sees_the_bench() -> None:
    kin = RobotKinematics(None, T_B2R)
    assert isinstance(kin, IKSolver)
    home = np.asarray(HOME_Q)
    T = kin.forward(home) @ T_from_Rt(np.eye(3), [0.05, -0.1, 0.08])
    q = kin.solve(T, home)
    assert q is not None and np.all(q >= kin.lower) and np.all(q <= kin.upper)
    e_m, e_deg = transform_error(kin.forward(q), T)
    assert e_m < 0.002 and e_deg < 1.0
    assert kin.solve(T_from_Rt(np.eye(3), [2.0, 0.0, 0.3]), home) is None  # beyond 0.855 m
    assert kin.collides(home) == ""
    # the hand pushed 3 cm into the bench top, pointing down
    down = T_B2R @ T_from_Rt(np.diag([1.0, -1.0, -1.0]), [0.5, 0.3, -0.03])
    q_low = kin.solve(down, home)
    assert q_low is not None and "touches the bench" in kin.collides(q_low)
    kin.close()


def test_planning_drops_strategies_without_solution_and_takes_the_closest(
    ring_strategies: Path,
) -> None:
    kin = RobotKinematics(None, T_B2R)
    tube = load_strategies(ring_strategies).strategies[0]
    under = GraspStrategy("under", tube.T_g2o @ T_from_Rt(np.eye(3), [0, 0, 0.05]),
                          tube.T_pre2o)  # 5 cm below the grasp: under the bench top
    S = StrategySet("ring", (under, tube))
    res = plan_grasp_motion(S, upright_pose(0.5, 0.3, 0.0), T_B2R, kin, np.asarray(HOME_Q))
    assert res.plan is not None and res.plan.strategy == "tube"
    assert any(label.startswith("under") and "bench" in why for label, why in res.rejected)
    # the plan reaches the taught grasp: FK of the last approach waypoint is T_g2r
    e_m, _ = transform_error(kin.forward(res.plan.approach[-1]), res.plan.T_g2r)
    assert e_m < 0.002
    # lifted 15 cm straight up in the base frame
    lift_b = invert(T_B2R) @ kin.forward(res.plan.lift[-1])
    grasp_b = invert(T_B2R) @ res.plan.T_g2r
    np.testing.assert_allclose(lift_b[:3, 3] - grasp_b[:3, 3], [0, 0, 0.15], atol=0.002)
    # of the two variants (as taught, turned half a turn), the one closer to the joints now
    flipped_first = plan_grasp_motion(S, upright_pose(0.5, 0.3, 0.0), T_B2R, kin,
                                      res.plan.q_pre.copy())
    assert flipped_first.plan is not None and flipped_first.plan.cost < 1e-2
    far = plan_grasp_motion(S, upright_pose(2.5, 0.3, 0.0), T_B2R, kin, np.asarray(HOME_Q))
    assert far.plan is None and "no IK solution" in far.reason and "out of reach" in far.reason
    kin.close()


def test_a_yaw_free_strategy_is_planned_at_its_turns_about_its_axis(
    ring_strategies: Path,
) -> None:
    from dataclasses import replace

    kin = RobotKinematics(None, T_B2R)
    home = np.asarray(HOME_Q)
    tube = load_strategies(ring_strategies).strategies[0]
    free = replace(tube, yaw=YawDependence(ANY))  # the ring is round about its origin
    T_o2b = upright_pose(0.45, 0.2, 30.0)
    fixed = plan_grasp_motion(StrategySet("ring", (tube,)), T_o2b, T_B2R, kin, home)
    turned = plan_grasp_motion(StrategySet("ring", (free,)), T_o2b, T_B2R, kin, home,
                               PlanConfig(free_turn_step_deg=90.0))
    assert turned.plan is not None and turned.n_solutions > fixed.n_solutions
    # the turns include the taught one, so the closest solution is at least as close
    assert fixed.plan is None or turned.plan.cost <= fixed.plan.cost + 1e-9
    # the grasp stays on the ring's tube, turned about the axis as the plan says
    T_g2o = invert(T_o2b) @ invert(T_B2R) @ turned.plan.T_g2r
    assert np.hypot(*T_g2o[:2, 3]) == pytest.approx(np.hypot(*tube.T_g2o[:2, 3]), abs=1e-3)
    ang = np.degrees(np.arctan2(T_g2o[1, 3], T_g2o[0, 3]))
    assert (ang - turned.plan.turn_deg + 180.0) % 360.0 - 180.0 == pytest.approx(0.0, abs=0.5)
    assert "turned" in turned.plan.label or turned.plan.turn_deg == 0.0
    kin.close()


def test_cell_places_the_object_and_reports_its_pose(ring_mesh: Path, cache_dir: Path) -> None:
    with RobotCell(CellConfig(object=str(ring_mesh), decomposition=FAST,
                              cache_dir=str(cache_dir))) as cell:
        T = upright_pose(0.3, 0.2, 40.0)
        T_rest = cell.place_object(T)
        e_m, e_deg = transform_error(T_rest, T)
        assert e_m < 0.004 and e_deg < 1.0  # it lies where it was put
        assert 0.05 <= cell.mass_kg <= 1.5
        np.testing.assert_allclose(cell.joint_positions(), HOME_Q, atol=1e-4)
        assert cell.finger_opening_m() == pytest.approx(0.08, abs=1e-4)
        img = cell.snapshot(width=64, height=48)
        assert img.shape == (48, 64, 3) and img.std() > 5
        # a hold ends once nothing moves against the hand; without the window it runs out
        assert cell.hold(1.0) == pytest.approx(1.0, abs=cell.cfg.time_step_s)
        assert cell.hold(1.0, still_window_s=0.25) == pytest.approx(0.25, abs=0.01)
        # the object dropped from 5 cm moves until it lies still: more than one window
        cell.place_object(upright_pose(0.3, 0.2, 40.0) @ T_from_Rt(np.eye(3), [0, 0, 0.05]),
                          settle_s=0.0)
        assert cell.hold(1.0, still_window_s=0.1) > 0.15
