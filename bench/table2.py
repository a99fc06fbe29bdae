"""The paper's Table II in the simulated cell: grasp success with estimated poses, and the
true-pose control, for the detergent, watering pot and ladle (the paper's objects) and the YCB
mug, pitcher, mustard bottle, power drill and soup can scans (real meshes), 30 attempts each;
``--calib-session`` runs each again with ``T_c2b`` and ``T_b2r`` from a simulated calibration
session (``posevox calibrate camera`` and ``calibrate robot``), as a user's are.

Runs come from ``bench/zoo.py`` (lab default camera, the paper's 600/200/200 split, marked
object, ``fast`` preset): ``--runs DIR`` uses ``DIR/<object>_run`` as they are, else they are
built (or reused) under ``--work``. The built-in objects use their packaged strategies; the
YCB scans have none, so they are taught here in the cell as a person would teach them: the
marked scan on the bench, its pose from the lab's MoCap, the gripper guided onto the handle
(a hand-chosen pose, reached with the robot's IK) and its pose read from the controller, then
``posevox teach`` with those numbers, the command a user runs. ``--robot`` grasps with another
robot (the KUKA iiwa, the xArm6, a robot file): the YCB scans are taught with it and tried.

    nice -n 10 .venv/bin/python bench/table2.py --runs /work/cache/zoo --out out/bench/table2.json
    nice -n 10 .venv/bin/python bench/table2.py --runs /work/cache/zoo --robot kuka_iiwa \
        --objects ycb_mug ycb_pitcher ycb_mustard ycb_drill ycb_soup --out out/bench/t2_iiwa.json

prints Table II beside the paper's row and one JSON object (per object: the summary of
``posevox grasp-trials``, its folder with the failure pictures and the success strip).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import zoo
from posevox._io import atomic_write_json
from posevox.calibration.io import Calibration, save_calibration
from posevox.cli.main import main as cli
from posevox.frames import T_from_Rt
from posevox.grasp.strategies import find_strategies, load_strategies
from posevox.grasp.trials import TrialsConfig, format_table2, run_trials
from posevox.robots import DEFAULT_ROBOT, load_robot

OBJECTS = ("detergent", "watering_pot", "ladle", "ycb_mug", "ycb_pitcher", "ycb_mustard",
           "ycb_drill", "ycb_soup")

# Hand-chosen gripper poses on the YCB scans, object (scan) frame: (name, xyz_m, rpy_deg, yaw),
# R = Rz(yaw) Ry(pitch) Rx(roll), yaw = the strategy's yaw dependence as `posevox teach` takes
# it. Read off the scans: the mug's handle is a 9 x 13 mm bar at +x of its axis (which stands at
# (-0.0207, 0.0173): the rim's circle, `_rim_axis`), outer face 0.058-0.067 m out, z 0.02-0.05,
# its top at z 0.068, 13 mm under the rim (z 0.081, inner radius 39-40 mm, lip 47 mm); the
# pitcher's a 20 x 19 mm bar 42 degrees round from +x about its axis at (-0.0138, 0.0336),
# 0.085-0.105 m out, z 0.11-0.19, bending back to the body at z 0.20-0.23; its top is closed
# and its body 9-15 cm across (wider than the hand opens), so it has no yaw-free grasp. Fingers
# close across the bar; the approach comes from outside horizontally ("side"; the Panda's wrist
# hits the bench below about 10 cm, so not for the mug), 45 degrees from above ("tilted"), or
# from above onto the handle's top bend ("top"). The mug's rim grasp comes from above onto the
# rim opposite the handle, one finger inside, the fingertips 3 mm over the handle's top: it
# holds at every turn about the rim's axis, over the handle too (11 turns x 3 attempts, true
# pose), so it is taught `any` about that axis. A handle grasp's tolerance is the largest yaw
# error of 10, 20, 30 degrees at which `bench/grasp_budget.py --per-strategy` lifted the scan 10
# times in 10 (the pitcher's side and tilted grasps: 9 of 10 at 10 degrees, so 0).
RIM_TCP_Z_M = 0.078  # the fingertips (7 mm beyond the TCP) at z 0.071
YCB_TEACH: dict[str, list[tuple[str, list[float], list[float], dict[str, Any]]]] = {
    "ycb_mug": [
        ("handle_tilted", [0.0445, 0.0141, 0.040], [0.0, -135.0, 0.0], {"tolerance": 20.0}),
        ("handle_top", [0.0375, 0.0141, 0.058], [180.0, 0.0, 180.0], {"tolerance": 30.0}),
        ("rim", [], [180.0, 0.0, 90.0], {"symmetry": "any"}),  # xyz from the rim's axis
    ],
    "ycb_pitcher": [
        ("handle_side", [0.0551, 0.0991, 0.15], [0.0, -90.0, 42.0], {"tolerance": 0.0}),
        ("handle_tilted", [0.0551, 0.0991, 0.16], [0.0, -135.0, 42.0], {"tolerance": 0.0}),
        ("handle_top", [0.0471, 0.0899, 0.212], [180.0, 0.0, 222.0], {"tolerance": 10.0}),
    ],
    # The mustard bottle: 9.7 x 6.7 cm across, 18.8 cm tall, its cap 3 cm off the body's centre
    # (x -0.015, y -0.0225 in the scan's frame); at z 0.14-0.16 the body is 6.1 cm across y.
    # From above across y, the fingertips at z 0.153 (beside the cap, the palm over it): the
    # jaw is the same turned half way round the body's axis, so the grasp holds at both turns
    # of a front-back flip the bottle's shape does not show (docs/sim-to-real.md); turned 30
    # degrees it still lifted the bottle 10 of 10 (`bench/grasp_budget.py --per-strategy`).
    "ycb_mustard": [
        ("body_top", [-0.015, -0.0225, 0.16], [180.0, 0.0, 0.0],
         {"symmetry": 2, "axis": (-0.015, -0.0225), "tolerance": 30.0}),
    ],
    # The power drill lies on its side (5.4 cm high): its handle runs along y from the battery
    # (y -0.09..-0.05) to the motor (y 0.05..0.09), 4.7 cm across x (-0.030..0.017) and
    # z 0.006-0.040 at y -0.03..0.0. From above across x, the fingertips at z 0.020; turned
    # 20 degrees 10 of 10 lifted, 30 degrees 9 of 10 (`bench/grasp_budget.py --per-strategy`).
    # The soup can: a body of revolution 6.7 cm across, its axis at (-0.0091, 0.0841) in the
    # scan's frame (8.5 cm off the origin); from above across it, the fingertips at z 0.08:
    # the same grasp at every turn about the axis, taught `any`.
    "ycb_soup": [
        ("body_top", [-0.0091, 0.0841, 0.087], [180.0, 0.0, 0.0],
         {"symmetry": "any", "axis": (-0.0091, 0.0841)}),
    ],
    "ycb_drill": [
        ("handle_top", [-0.0065, -0.015, 0.027], [180.0, 0.0, 90.0], {"tolerance": 20.0}),
    ],
}
TEACH_XY = (0.5, 0.25)  # the marked object mid-bench
TEACH_YAWS = (0.0, 45.0, -45.0, 90.0, -90.0, 135.0, -135.0, 180.0)
PRE_OFFSET_M = 0.10


def _pose_rpy(xyz: list[float], rpy_deg: list[float]) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return T_from_Rt(Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix(), xyz)


def _rim_axis(mesh: Any, depth_m: float = 0.008) -> tuple[float, float, float]:
    """The rim's circle of a cup-like mesh: (x, y) of its axis and its radius, metres, from a
    least-squares circle through the surface within ``depth_m`` of the top (above any
    handle), as a person measures a mug with a calliper."""
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, 100000, seed=0)
    top = pts[pts[:, 2] > pts[:, 2].max() - depth_m]
    A = np.c_[2 * top[:, 0], 2 * top[:, 1], np.ones(len(top))]
    cx, cy, c = np.linalg.lstsq(A, (top[:, :2] ** 2).sum(axis=1), rcond=None)[0]
    return float(cx), float(cy), float(np.sqrt(c + cx * cx + cy * cy))


def _guide(kin: Any, aim_r: np.ndarray, home: Any) -> np.ndarray | None:
    """Joints that put the tool at ``aim_r`` (robot frame), clear of the bench, or None."""
    from posevox.frames import T_from_Rt as _T

    toward = float(np.arctan2(aim_r[1, 3], aim_r[0, 3]))
    pre = aim_r @ _T(np.eye(3), [0.0, 0.0, -PRE_OFFSET_M])
    for wrist in (0.0, np.pi / 2, -np.pi / 2, np.pi):
        for j1 in (toward, float(home[0])):
            seed = np.asarray(home, dtype=float).copy()
            seed[0], seed[-1] = j1, seed[-1] + wrist
            seed = np.clip(seed, kin.lower, kin.upper)
            q = kin.solve(aim_r, seed)
            # the intermediate pose must be reachable too, or the strategy cannot be taught
            if q is not None and not kin.collides(q) and kin.solve(pre, q) is not None:
                return np.asarray(q)
    return None


def teach_in_cell(key: str, obj: str, out: Path, work: Path, robot: str = DEFAULT_ROBOT) -> Path:
    """Teach the hand-chosen handle grasps of a YCB scan in the cell with ``posevox teach``.

    The marked scan stands mid-bench, turned until the robot can be guided onto the handle; the
    MoCap (the lab's, marker noise included) gives its pose; for each grasp the robot is guided
    (IK) to the chosen pose and the controller's tool pose is read (forward kinematics of the
    joints reached); the intermediate pose is the grasp backed off 10 cm along the approach.
    The chosen poses are of the gripper frame (the TCP 7 mm inside the fingertips, z along the
    approach, y along the closing), which every packaged robot's gripper shares, so the same
    poses are taught with each robot, with its own IK and its own gripper's name.
    Returns the strategy file.
    """
    from posevox.grasp.ik import RobotKinematics
    from posevox.grasp.planning import upright_pose
    from posevox.lab import Lab, LabConfig
    from posevox.lab.physics import CellConfig, RobotCell

    if out.exists():
        out.unlink()
    out.parent.mkdir(parents=True, exist_ok=True)
    calib = work / f"cell_truth_calib_{robot}.yaml"
    with RobotCell(CellConfig(object=obj, robot_model=robot)) as cell:
        save_calibration(calib, Calibration(T_b2r=cell.T_b2r))
        lab = Lab(LabConfig(object=obj, markers=True), nthreads=1)
        kin = RobotKinematics(cell.model, cell.T_b2r)
        axis = _rim_axis(cell.object_mesh)
        for name, xyz, rpy, dep in YCB_TEACH[key]:
            yaw_args = ["--yaw-symmetry", str(dep.get("symmetry", 1)),
                        "--yaw-tolerance", str(dep.get("tolerance", 0.0))]
            if name == "rim":  # opposite the handle (+x), on the rim's circle
                xyz = [axis[0] - axis[2], axis[1], RIM_TCP_Z_M]
                yaw_args += ["--yaw-axis", f"{axis[0]:.5f}", f"{axis[1]:.5f}"]
            elif "axis" in dep:  # a grasp symmetric about the body's axis
                yaw_args += ["--yaw-axis", f"{dep['axis'][0]:.5f}", f"{dep['axis'][1]:.5f}"]
            # the person turns the object until the robot can be guided onto the handle
            for yaw in TEACH_YAWS:
                T_true = cell.place_object(upright_pose(*TEACH_XY, yaw, lab.rest_z_m))
                q = _guide(kin, cell.T_b2r @ T_true @ _pose_rpy(xyz, rpy), cell.home)
                if q is not None:
                    break
            if q is None:
                raise RuntimeError(f"{key}: the taught pose {name} is out of the robot's reach")
            mocap = lab.capture(T_true, np.random.default_rng(7))
            cell.reset_robot(q)
            T_g2r = cell.tcp_pose_r()  # what the controller reports
            values = [f"{v:.9f}" for v in T_g2r.reshape(-1)]
            with contextlib.redirect_stdout(io.StringIO()):
                rc = cli(["teach", "--object", obj, "--calib", str(calib), "--object-pose",
                          f"{mocap.x_m:.6f}", f"{mocap.y_m:.6f}", f"{mocap.yaw_deg:.4f}",
                          "--gripper-pose", *values, "--pre-offset", str(PRE_OFFSET_M),
                          "--name", name, "--note", "taught in the cell (bench/table2.py)",
                          *yaw_args, "--robot", robot, "--out", str(out)])
            if rc != 0:
                raise RuntimeError(f"{key}: posevox teach failed for {name}")
        kin.close()
    return out


def session_calibration(work: Path, seed: int = 0) -> tuple[Path, dict[str, float]]:
    """``T_c2b`` and ``T_b2r`` as a user calibrates them: a simulated calibration session
    (chessboard images and MoCap/robot point pairs, ``posevox simulate-session``), then
    ``posevox calibrate camera`` and ``calibrate robot``; the file and its error against the
    cell's truth (mm, deg)."""
    from posevox.calibration import load_calibration
    from posevox.frames import transform_error

    root = work / "calib_session"
    cal = root / "calib.yaml"
    session = root / "session"
    if not cal.exists():
        quiet = contextlib.redirect_stdout(io.StringIO())
        with quiet:
            steps = [
                ["simulate-session", "--out", str(session), "--object", "detergent",
                 "--placements", "2", "--downscale", "4", "--seed", str(seed)],
                ["calibrate", "camera", "--images", str(session / "chessboard"), "--centroids",
                 str(session / "chessboard/centroids.csv"), "--intrinsics", "kinect_v2",
                 "--pattern", "7x5", "--out", str(cal), "--json"],
                ["calibrate", "robot", "--robot-points", str(session / "robot/robot_points.csv"),
                 "--mocap-points", str(session / "robot/mocap_points.csv"), "--rough", "0.5",
                 "0.7", "0", "0", "0", "-90", "--out", str(cal), "--json"]]
            for argv in steps:
                if cli(argv) != 0:
                    raise RuntimeError(f"posevox {' '.join(argv)} failed")
    c = load_calibration(cal)
    assert c.T_c2b is not None and c.T_b2r is not None
    truth_c = json.loads((session / "chessboard/truth.json").read_text())
    truth_r = json.loads((session / "robot/truth.json").read_text())
    e_c, e_r = transform_error(c.T_c2b, truth_c["T_c2b"]), transform_error(c.T_b2r,
                                                                           truth_r["T_b2r"])
    return cal, {"T_c2b_mm": round(1000 * e_c[0], 3), "T_c2b_deg": round(e_c[1], 4),
                 "T_b2r_mm": round(1000 * e_r[0], 3), "T_b2r_deg": round(e_r[1], 4)}


def test_split_errors(run: Path, work: Path, key: str) -> dict[str, Any] | None:
    """The run's median errors on its own dataset's test split (``posevox evaluate``), what
    the cell's estimates are compared with (the issue's 1.5x)."""
    from posevox.training.evaluate import evaluate

    sets = json.loads((run / "stats.json").read_text()).get("datasets") or []
    if not sets or not Path(sets[0].get("root", "")).is_dir():
        return None
    res = evaluate(run, sets[0]["root"], "test", out_dir=work / "eval" / key, progress=False)
    return {"n": res["n"], "e_xy_median_cm": round(res["e_xy_median_cm"], 3),
            "yaw_err_median_deg": round(res["yaw_err_median_deg"], 3),
            "within_1cm_5deg": res["within_1cm_5deg"], "flip_share": res["flip_share"]}


def reach_grid(robot: str, height_m: float, robot_y_m: float | None = None,
               n: int = 5) -> dict[str, Any]:
    """Where the robot's planner reaches a top-down grasp (fingers 10 cm above it first, any
    turn of an order-2 grasp) at ``height_m`` over an n x n grid of the bench (x 0.1-0.9 m,
    y 0.05-0.45 m), the robot at its cell placement (or moved to ``robot_y_m``); what makes
    the trials place an object again."""
    from dataclasses import replace as dc_replace

    from posevox.frames import invert
    from posevox.grasp.ik import RobotKinematics
    from posevox.grasp.planning import plan_grasp_motion, upright_pose
    from posevox.grasp.strategies import GraspStrategy, StrategySet, YawDependence
    from posevox.lab.physics import cell_placement

    model = load_robot(robot)
    place = cell_placement(model)
    if robot_y_m is not None:
        x, _, z = place.robot_xyz_b
        place = dc_replace(place, robot_xyz_b=(x, robot_y_m, z))
    T_b2r = invert(place.T_r2b)
    down = np.diag([1.0, -1.0, -1.0])
    top = StrategySet("grid", (GraspStrategy(
        "top", T_from_Rt(down, [0.0, 0.0, height_m]),
        T_from_Rt(down, [0.0, 0.0, height_m + PRE_OFFSET_M]), yaw=YawDependence(2)),),
        model.tool_name)
    kin = RobotKinematics(model, T_b2r)
    missed = []
    for x in np.linspace(0.1, 0.9, n):
        for y in np.linspace(0.05, 0.45, n):
            res = plan_grasp_motion(top, upright_pose(x, y, 30.0), T_b2r, kin,
                                    np.asarray(model.home_q_rad))
            if res.plan is None:
                missed.append([round(float(x), 3), round(float(y), 3)])
    kin.close()
    return {"robot": model.name, "robot_xyz_b": list(place.robot_xyz_b), "height_m": height_m,
            "reached": n * n - len(missed), "points": n * n, "missed_xy_m": missed}


def _zoo_run(runs: Path | None, work: Path, key: str) -> Path | str:
    """The object's zoo run: ``runs/KEY_run`` where ``--runs`` is given (or why it is not
    there), else built or reused under ``work/zoo``."""
    if runs is None:
        return Path(zoo.object_entry(work / "zoo", key)["run"])
    run = runs / f"{key}_run"
    marker = run / "zoo.json"
    if not marker.exists() or not json.loads(marker.read_text()).get("done"):
        return f"{run}: not a finished zoo run"
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, help="a zoo folder with finished <object>_run folders")
    ap.add_argument("--work", type=Path, default=Path("out/bench/table2_work"))
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=OBJECTS)
    ap.add_argument("--attempts", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--resume", action="store_true", help="go on with killed trials")
    ap.add_argument("--calib-session", action="store_true",
                    help="also run each object's trials with T_c2b and T_b2r from a simulated "
                    "calibration session (calibrate camera + robot), as a user's are")
    ap.add_argument("--robot", default=DEFAULT_ROBOT,
                    help="the robot that grasps: a packaged one (franka_panda, kuka_iiwa, xarm6) "
                    "or a robot file; another than the Panda grasps the YCB scans only (the "
                    "built-in objects' packaged strategies are the Panda hand's) and each is "
                    "taught with it")
    ap.add_argument("--reach", type=float, nargs="+", metavar=("HEIGHT_M", "ROBOT_Y_M"),
                    help="only where --robot reaches a top-down grasp at HEIGHT_M over a 5 x 5 "
                    "grid of the bench (optionally standing at ROBOT_Y_M): print it and stop")
    ap.add_argument("--out", type=Path, default=Path("out/bench/table2.json"))
    args = ap.parse_args()
    if args.reach:
        print(json.dumps(reach_grid(args.robot, *args.reach)))
        return
    work = args.work
    work.mkdir(parents=True, exist_ok=True)
    results: dict[str, Any] = {}
    summaries = []
    calibs: list[tuple[str, Any]] = [("truth", None)]
    robot = load_robot(args.robot)
    tag = "" if robot.name == DEFAULT_ROBOT else f"_{robot.name}"
    if args.calib_session and robot.cell_xyz_b_m != load_robot().cell_xyz_b_m:
        ap.error(f"--calib-session: the simulated session calibrates the Panda's placement, "
                 f"and {robot.name} stands elsewhere in the cell")
    if args.calib_session:
        from posevox.calibration import load_calibration

        cal_path, cal_err = session_calibration(work, args.seed)
        results["calibration_session"] = {"file": str(cal_path), "error": cal_err}
        calibs.append(("session", load_calibration(cal_path)))
    for key in args.objects:
        try:
            obj = zoo.object_source(key)
        except FileNotFoundError as err:
            results[key] = {"skipped": str(err)}
            continue
        t0 = time.perf_counter()
        if tag and key not in YCB_TEACH:
            results[key] = {"skipped": f"{key}: its packaged strategies are the Panda hand's"}
            continue
        run = _zoo_run(args.runs, work, key)
        if isinstance(run, str):
            results[key] = {"skipped": run}
            continue
        if key in YCB_TEACH:
            sfile = teach_in_cell(key, obj, work / f"strategies{tag}" / f"{key}.yaml", work,
                                  args.robot)
            strategies = load_strategies(sfile)
        else:
            strategies = find_strategies(obj)
        test = test_split_errors(run, work, key)
        for cal_name, calib in calibs:
            out = work / f"trials{tag}" / (key if cal_name == "truth"
                                            else f"{key}_{cal_name}_calib")
            cfg = TrialsConfig(object=obj, robot=args.robot, attempts=args.attempts,
                               seed=args.seed)
            s = run_trials(cfg, out, strategies, run_dir=run, calib=calib,
                           calib_path=f"{cal_name} calibration",
                           mode="resume" if args.resume else "overwrite")
            s["object"] = (key if cal_name == "truth" else f"{key} ({cal_name} calib)") + tag
            s["folder"] = str(out)
            s["wall_s"] = round(time.perf_counter() - t0, 1)
            if test is not None and s.get("median_e_xy_cm") is not None:
                s["test_split"] = test
                s["cell_over_test"] = {
                    "xy": round(s["median_e_xy_cm"] / max(test["e_xy_median_cm"], 1e-9), 3),
                    "yaw": round(s["median_e_yaw_deg"] / max(test["yaw_err_median_deg"], 1e-9),
                                 3)}
            results[s["object"]] = s
            summaries.append(s)
            print(format_table2([s]), file=sys.stderr, flush=True)
    print(format_table2(summaries))
    report = {"command": " ".join(sys.argv), "robot": robot.name, "objects": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out, report)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
