"""Other robots than the Panda: IK on a user's URDF (checked against the URDF's own kinematics),
the packaged KUKA iiwa and xArm6, strategies refused for another gripper, and the xArm6 lifting
the ring in the cell."""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet", reason="the grasp extra (pybullet) is not installed")
pytest.importorskip("coacd", reason="the grasp extra (coacd) is not installed")

from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "robots"))
from user_robot import write_robot

from posevox.errors import InputError
from posevox.frames import T_from_Rt, invert, transform_error
from posevox.grasp.ik import IKSolver, RobotKinematics
from posevox.grasp.planning import plan_grasp_motion, upright_pose
from posevox.grasp.strategies import check_gripper, load_strategies
from posevox.grasp.teach import add_strategy
from posevox.grasp.trials import TrialsConfig, run_trials
from posevox.lab.collision import DecompositionConfig
from posevox.lab.physics import CellConfig, RobotCell, cell_placement
from posevox.robots import RobotModel, load_robot

FAST = DecompositionConfig(threshold=0.1, resolution=500, mcts_iterations=10, mcts_max_depth=1)


def _urdf_fk(robot: RobotModel, q: np.ndarray) -> np.ndarray:
    """The gripper frame in the robot frame from the URDF's joints alone (no PyBullet)."""
    assert robot.tree is not None
    T = np.eye(4)
    values = dict(zip(robot.arm_joints, q))
    for j in robot.tree.path_to(robot.tool_link):
        T = T @ j.T_origin
        if j.name in values:
            T = T @ T_from_Rt(Rotation.from_rotvec(np.asarray(j.axis) * values[j.name])
                              .as_matrix(), [0.0, 0.0, 0.0])
    return invert(robot.T_base2root) @ T @ robot.T_g2tool


def test_ik_on_a_user_urdf_agrees_with_the_urdf(tmp_path: Path) -> None:
    robot = load_robot(write_robot(tmp_path / "robot"))
    kin = RobotKinematics(robot)
    assert isinstance(kin, IKSolver) and kin.joint_names == robot.arm_joints
    home = np.asarray(robot.home_q_rad)
    rng = np.random.default_rng(0)
    for _ in range(3):  # the robot frame is the base link's, the TCP offset applied
        q_any = rng.uniform(kin.lower, kin.upper) * 0.5
        np.testing.assert_allclose(kin.forward(q_any), _urdf_fk(robot, q_any), atol=1e-5)
    T = kin.forward(home) @ T_from_Rt(Rotation.from_euler("x", 10, degrees=True).as_matrix(),
                                      [0.02, -0.03, 0.01])
    q = kin.solve(T, home)
    assert q is not None and np.all(q >= kin.lower) and np.all(q <= kin.upper)
    e_m, e_deg = transform_error(_urdf_fk(robot, q), T)
    assert e_m < 0.002 and e_deg < 1.0
    assert kin.solve(T_from_Rt(np.eye(3), [3.0, 0.0, 0.3]), home) is None  # out of reach
    kin.close()


@pytest.mark.parametrize("name", ["kuka_iiwa", "xarm6"])
def test_the_packaged_arms_plan_and_see_the_bench(name: str) -> None:
    robot = load_robot(name)
    T_b2r = invert(cell_placement(robot).T_r2b)
    kin = RobotKinematics(robot, T_b2r)
    home = np.asarray(robot.home_q_rad)
    assert kin.collides(home) == ""
    # the home hand points down, and a top-down grasp over mid-bench is reached
    assert kin.forward(home)[2, 2] < -0.99
    down_b = T_from_Rt(np.diag([1.0, -1.0, -1.0]), [0.5, 0.25, 0.05])
    q = kin.solve(T_b2r @ down_b, home)
    assert q is not None and kin.collides(q) == ""
    e_m, _ = transform_error(invert(T_b2r) @ kin.forward(q), down_b)
    assert e_m < 0.002
    # pushed 3 cm into the bench it touches it
    q_low = kin.solve(T_b2r @ T_from_Rt(np.diag([1.0, -1.0, -1.0]), [0.5, 0.25, -0.03]), home)
    assert q_low is not None and "touches the bench" in kin.collides(q_low)
    kin.close()


def test_strategies_of_another_gripper_are_refused(ring_strategies: Path, tmp_path: Path) -> None:
    panda_taught = load_strategies(ring_strategies)  # the Panda hand's (no gripper named)
    xarm = load_robot("xarm6")
    assert check_gripper(panda_taught, load_robot()) is panda_taught
    with pytest.raises(InputError, match=r"taught with the gripper 'franka_panda_tcp', not "
                                         r"xarm6's 'xarm6_parallel_tcp'.*--robot xarm6"):
        check_gripper(panda_taught, xarm)
    with pytest.raises(InputError, match="xarm6_parallel_tcp"):
        run_trials(TrialsConfig(object="ring", robot="xarm6", pose_noise=(0, 0)), tmp_path / "t",
                   panda_taught, cell_cfg=CellConfig(object="ring", robot_model="xarm6"))
    # teaching with a robot records its gripper; teaching another robot into it is refused
    s = panda_taught.strategies[0]
    out = add_strategy(tmp_path / "x.yaml", "ring", s, robot=xarm)
    assert out.gripper == "xarm6_parallel_tcp" and out.robot == "xarm6"
    back = load_strategies(tmp_path / "x.yaml")
    assert (back.gripper, back.robot) == ("xarm6_parallel_tcp", "xarm6")
    with pytest.raises(InputError, match="xarm6_parallel_tcp' on xarm6, not franka_panda's"):
        add_strategy(tmp_path / "x.yaml", "ring", replace(s, name="other"))


def test_the_xarm6_lifts_the_ring_in_the_cell(
    ring_mesh: Path, ring_strategies: Path, cache_dir: Path, tmp_path: Path
) -> None:
    xarm = load_robot("xarm6")
    # the ring's strategy taught for the xArm's gripper: the same TCP convention
    S = replace(load_strategies(ring_strategies), gripper=xarm.tool_name, robot=xarm.name)
    cell_cfg = CellConfig(object=str(ring_mesh), robot_model="xarm6", decomposition=FAST,
                          cache_dir=str(cache_dir))
    with RobotCell(cell_cfg) as cell:  # it stands where its robot file says
        assert xarm.cell_xyz_b_m is not None
        np.testing.assert_allclose(cell.T_r2b[:3, 3], np.asarray(xarm.cell_xyz_b_m))
        np.testing.assert_allclose(cell.joint_positions(), xarm.home_q_rad, atol=1e-4)
        assert cell.finger_opening_m() == pytest.approx(0.085, abs=1e-4)
        kin = RobotKinematics(xarm, cell.T_b2r)
        res = plan_grasp_motion(S, upright_pose(0.5, 0.25, 30.0), cell.T_b2r, kin, cell.home)
        assert res.plan is not None and res.plan.q_pre.shape == (6,)
        kin.close()
    cfg = TrialsConfig(object=str(ring_mesh), robot="xarm6", attempts=1, pose_noise=(0.0, 0.0),
                       control=False, pictures=False)
    s = run_trials(cfg, tmp_path / "t", S, cell_cfg=cell_cfg, progress=False)
    assert s["successes"] == 1 and s["robot"] == "xarm6"
    assert s["gripper"] == "xarm6_parallel_tcp"


def test_the_command_line_takes_a_robot(ring_mesh: Path, ring_strategies: Path, tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    from posevox.cli.main import main

    args = ["grasp-trials", str(tmp_path / "run"), "--object", str(ring_mesh), "--strategies",
            str(ring_strategies), "--pose-noise", "0", "0", "--out", str(tmp_path / "g")]
    assert main([*args, "--robot", "xarm6"]) == 2  # the Panda hand's strategies
    err = capsys.readouterr().err.strip()
    assert "not xarm6's 'xarm6_parallel_tcp'" in err and "\n" not in err
    assert main([*args, "--robot", "ur5e"]) == 2
    assert "packaged: franka_panda, kuka_iiwa, xarm6" in capsys.readouterr().err
    # teaching with a robot file records the robot and its gripper
    calib = tmp_path / "calib.yaml"
    from posevox.calibration.io import Calibration, save_calibration

    save_calibration(calib, Calibration(T_b2r=invert(cell_placement(load_robot("kuka_iiwa"))
                                                     .T_r2b)))
    out = tmp_path / "s.yaml"
    assert main(["teach", "--object", str(ring_mesh), "--calib", str(calib), "--object-pose",
                 "0.5", "0.25", "0", "--gripper-pose", "0.0", "-0.45", "0.1", "180", "0", "0",
                 "--robot", "kuka_iiwa", "--out", str(out)]) == 0
    assert "kuka_iiwa_parallel_tcp at" in capsys.readouterr().out
    s = load_strategies(out)
    assert (s.gripper, s.robot) == ("kuka_iiwa_parallel_tcp", "kuka_iiwa")
