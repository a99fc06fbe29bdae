"""Subcommands ``teach`` and ``grasp-trials``: taught grasp strategies and the paper's Table II."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from posevox.errors import InputError

__all__ = ["add_robot_argument", "parse_pose", "register"]


def add_robot_argument(p: Any) -> None:
    """``--robot ROBOT``: a robot file or a packaged robot's name (default: the Franka Panda)."""
    p.add_argument("--robot", default=None, metavar="ROBOT",
                   help="the robot: a robot file (posevox-robot/1 YAML beside its URDF: base "
                   "and tool links, home joints, gripper) or a packaged one (franka_panda, "
                   "kuka_iiwa, xarm6); default franka_panda (docs/grasping.md)")


def register(sub: Any) -> None:
    """Add ``teach`` and ``grasp-trials`` to ``sub``."""
    p = sub.add_parser(
        "teach",
        help="record a grasp strategy: T_g2o = T_b2o T_r2b T_g2r from a taught gripper pose",
        description="Record one grasp strategy from a teaching: the object's pose from the "
        "MoCap, the gripper pose read from the robot controller at the grasp (and at the "
        "intermediate pose), and the base-to-robot calibration.",
    )
    p.add_argument("--object", required=True, help="built-in object name or mesh file")
    p.add_argument("--calib", type=Path, required=True, help="calibration YAML with T_b2r")
    p.add_argument("--object-pose", type=float, nargs=3, required=True,
                   metavar=("X_M", "Y_M", "YAW_DEG"),
                   help="the object's pose on the bench (base frame) from the MoCap")
    p.add_argument("--gripper-pose", nargs="+", required=True, metavar="FILE|VALUES",
                   help="the gripper pose at the grasp, robot frame: a YAML/JSON file (4x4, or "
                   "T_g2r: 4x4, or xyz_m/rpy_deg), 16 numbers (4x4 rows), 6 (x y z m, roll "
                   "pitch yaw deg) or 7 (x y z, qx qy qz qw)")
    p.add_argument("--pre-pose", nargs="+", metavar="FILE|VALUES",
                   help="the gripper pose at the intermediate pose (same forms); default: the "
                   "grasp pose backed off along the approach by --pre-offset")
    p.add_argument("--pre-offset", type=float, default=0.10,
                   help="metres back along the gripper's approach (-z) for the intermediate "
                   "pose when --pre-pose is not given (default 0.10)")
    p.add_argument("--name", default="grasp", help="the strategy's name (default: grasp)")
    p.add_argument("--note", default="", help="free text kept with the strategy")
    p.add_argument("--yaw-symmetry", default="1", metavar="N|any",
                   help="the grasp also holds with the object turned 360/N degrees about a "
                   "vertical axis (any: at every turn, e.g. a rim grasp of a round cup); "
                   "default 1: it needs the object's yaw")
    p.add_argument("--yaw-axis", type=float, nargs=2, default=(0.0, 0.0),
                   metavar=("X_M", "Y_M"), help="that axis in the object frame (default 0 0: "
                   "the object frame's origin)")
    p.add_argument("--yaw-tolerance", type=float, default=0.0, metavar="DEG",
                   help="the grasp still holds with the yaw this far off (measured, e.g. by "
                   "bench/grasp_budget.py); default 0: not declared")
    p.add_argument("--out", type=Path, required=True, help="the strategy file to add it to")
    p.add_argument("--replace", action="store_true", help="replace a strategy of that name")
    add_robot_argument(p)
    p.set_defaults(func=_teach)

    p = sub.add_parser(
        "grasp-trials",
        help="grasp the unmarked object in the simulated cell (the paper's Table II)",
        description="Place the unmarked object at random in the simulated robot cell, estimate "
        "its pose from the lab camera with RUN, plan with the taught strategies and grasp; "
        "the same placements from the true pose as a control.",
    )
    p.add_argument("run", type=Path, help="the trained run (for the object)")
    p.add_argument("--object", required=True, help="built-in object name or mesh file")
    p.add_argument("--attempts", type=int, default=30,
                   help="random placements to grasp (default 30, the paper's)")
    p.add_argument("--strategies", type=Path, help="a grasp-strategies/1 file (default: the "
                   "run's grasp_strategies.yaml, else the built-in object's)")
    p.add_argument("--only", nargs="+", metavar="NAME", help="use only these strategies")
    p.add_argument("--calib", type=Path, help="calibration YAML with T_c2b and T_b2r "
                   "(posevox calibrate); default: the cell's truth")
    p.add_argument("--pose-noise", type=float, nargs=2, metavar=("X_CM", "YAW_DEG"),
                   help="grasp from the true pose moved X_CM and turned YAW_DEG (no estimate)")
    p.add_argument("--camera-downscale", type=int, default=1, metavar="K",
                   help="the cell's Kinect at 1/K resolution, as simulate-session --downscale "
                   "recorded it (give the camera the run was trained on; default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the placements (default 0)")
    p.add_argument("--out", type=Path, help="output folder (default RUN/grasp_OBJECT)")
    p.add_argument("--no-control", action="store_true", help="skip the true-pose control")
    p.add_argument("--no-pictures", action="store_true", help="no failure pictures or strip")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="go on with the attempts in --out")
    g.add_argument("--overwrite", action="store_true", help="start --out afresh")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    add_robot_argument(p)
    p.set_defaults(func=_trials)


def _numbers(values: list[str], where: str) -> NDArray[np.float64]:
    try:
        return np.asarray([float(v) for v in values], dtype=np.float64)
    except ValueError as err:
        raise InputError(f"{where}: expected a file or numbers, got {' '.join(values)}") from err


def parse_pose(values: list[str], where: str) -> NDArray[np.float64]:
    """A (4, 4) pose from the command line: a file, 16, 6 or 7 numbers (see ``teach -h``).

    Raises:
        InputError: naming ``where`` (or the file) and the problem.
    """
    from scipy.spatial.transform import Rotation

    from posevox._io import read_text
    from posevox.calibration.io import parse_yaml
    from posevox.frames import T_from_Rt, check_T
    from posevox.grasp.strategies import pose_from_yaml

    if len(values) == 1 and not _is_number(values[0]):
        path = Path(values[0])
        data = parse_yaml(read_text(path, "pose file"), str(path))
        if isinstance(data, dict) and ("T_g2r" in data or "T" in data):
            data = data.get("T_g2r", data.get("T"))
        return pose_from_yaml(data, str(path))
    v = _numbers(values, where)
    if len(v) == 16:
        return check_T(v.reshape(4, 4), where)
    if len(v) == 6:
        return T_from_Rt(Rotation.from_euler("xyz", v[3:], degrees=True).as_matrix(), v[:3])
    if len(v) == 7:
        q = v[3:]
        if not np.isclose(np.linalg.norm(q), 1.0, atol=1e-3):
            raise InputError(f"{where}: the quaternion (qx qy qz qw) is not of unit length")
        return T_from_Rt(Rotation.from_quat(q).as_matrix(), v[:3])
    raise InputError(f"{where}: expected 16, 6 or 7 numbers or a file, got {len(v)} values")


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _teach(args: argparse.Namespace) -> int:
    from posevox.calibration import load_calibration
    from posevox.frames import T_from_Rt
    from posevox.grasp.planning import upright_pose
    from posevox.grasp.strategies import parse_yaw
    from posevox.grasp.teach import add_strategy, teach_strategy
    from posevox.lab.objects import make_object
    from posevox.robots import load_robot

    make_object(args.object)  # an unknown object fails here, before anything is written
    robot = load_robot(args.robot)
    calib = load_calibration(args.calib, need_T_c2b=False)
    if calib.T_b2r is None:
        raise InputError(f"{args.calib}: no T_b2r; run `posevox calibrate robot` first")
    T_g2r = parse_pose(args.gripper_pose, "--gripper-pose")
    if args.pre_pose:
        T_pre = parse_pose(args.pre_pose, "--pre-pose")
    else:
        T_pre = T_g2r @ T_from_Rt(np.eye(3), [0.0, 0.0, -args.pre_offset])
    T_o2b = upright_pose(*args.object_pose)
    sym: Any = args.yaw_symmetry
    if sym.strip().lower() != "any":
        try:
            sym = int(sym)
        except ValueError:
            raise InputError(f"--yaw-symmetry {args.yaw_symmetry!r}: expected a whole number "
                             f">= 1 or any") from None
    yaw = parse_yaw({"symmetry": sym, "axis_xy_m": list(args.yaw_axis),
                     "tolerance_deg": args.yaw_tolerance}, "teach")
    s = teach_strategy(args.name, T_o2b, calib.T_b2r, T_g2r, T_pre, note=args.note, yaw=yaw)
    out = add_strategy(args.out, args.object, s, replace=args.replace, robot=robot)
    g = s.T_g2o[:3, 3]
    print(f"{args.out}: strategy {s.name!r} for {out.object} ({robot.tool_name} at "
          f"[{g[0]:.4f}, {g[1]:.4f}, {g[2]:.4f}] m in the object frame, {s.yaw.describe()}); "
          f"{len(out.strategies)} in the file")
    return 0


def _trials(args: argparse.Namespace) -> int:
    from posevox.calibration import load_calibration
    from posevox.grasp.strategies import find_strategies, object_key
    from posevox.grasp.trials import TrialsConfig, format_table2, run_trials
    from posevox.lab.objects import make_object
    from posevox.robots import DEFAULT_ROBOT, load_robot

    make_object(args.object)
    robot = load_robot(args.robot)
    strategies = find_strategies(args.object, args.strategies, args.run,
                                 robot=robot).select(args.only)
    calib = load_calibration(args.calib, need_T_c2b=False) if args.calib else None
    noise = tuple(args.pose_noise) if args.pose_noise else None
    cfg = TrialsConfig(object=args.object, robot=args.robot or DEFAULT_ROBOT,
                       attempts=args.attempts, seed=args.seed,
                       control=not args.no_control, pose_noise=noise,
                       pictures=not args.no_pictures)
    name = f"grasp_{object_key(args.object)}"
    if robot.name != DEFAULT_ROBOT:
        name += f"_{robot.name}"
    if noise:
        name += f"_noise_{noise[0]:g}cm_{noise[1]:g}deg"
    out = args.out or (args.run / name)
    mode = "resume" if args.resume else "overwrite" if args.overwrite else "new"
    lab_cfg = None
    if args.camera_downscale != 1:
        from posevox.lab import CameraConfig, LabConfig
        from posevox.sensing.camera import KINECT_V2_DEPTH

        if args.camera_downscale < 1:
            raise InputError(f"--camera-downscale must be >= 1, got {args.camera_downscale}")
        lab_cfg = LabConfig(object=args.object, markers=False, camera=CameraConfig(
            intrinsics=KINECT_V2_DEPTH.scaled(1.0 / args.camera_downscale)))
    summary = run_trials(cfg, out, strategies, run_dir=None if noise else args.run,
                         calib=calib, calib_path=str(args.calib), lab_cfg=lab_cfg, mode=mode,
                         progress=not args.json)
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_table2([summary]))
        print(f"written: {out}/summary.json, {out}/attempts.jsonl, pictures in {out}")
    return 0
