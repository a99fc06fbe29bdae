"""Subcommand ``run``: the live chain on a recording, a folder, captures or the lab."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from posevox.cli.grasp_cmds import add_robot_argument
from posevox.cli.inference_opts import add_inference_options, inference_config
from posevox.cli.view_opts import add_view_argument, finish_view, open_view
from posevox.errors import InputError

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add ``run`` and ``export`` to ``sub``."""
    e = sub.add_parser("export", help="export a run's nets for another backend (ONNX Runtime)")
    e.add_argument("run", type=Path,
                   help="a trained run folder (posevox train), or an ensemble (each of its runs)")
    e.add_argument("--onnx", action="store_true", required=True,
                   help="write RUN/onnx/stage{1,2}.onnx (needs the onnx extra)")
    e.add_argument("--int8", action="store_true",
                   help="also INT8 graphs (ONNX Runtime static quantisation) calibrated on "
                   "training samples, then checked against the float graphs on the run's "
                   "validation split; --backend auto takes them where they pass")
    e.add_argument("--no-check", action="store_true",
                   help="with --int8: do not check them (e.g. the run's datasets are not here); "
                   "auto then takes them unchecked")
    e.add_argument("--calib-data", nargs="+", type=Path, default=None, metavar="DATA",
                   help="datasets to calibrate on (default: the run's training datasets)")
    e.add_argument("--calib-samples", type=int, default=64, metavar="N",
                   help="training samples to calibrate on (default 64)")
    e.set_defaults(func=_export)

    n = sub.add_parser(
        "ros-node",
        help="the chain as a ROS 1 node: PointCloud2 in, PoseStamped per object and TF out",
    )
    n.add_argument("runs", nargs="*", metavar="RUN", help="run folders (or NAME=RUN)")
    n.add_argument("--run", dest="named", action="append", default=[], metavar="NAME=RUN",
                   help="a run answering as NAME (repeat for several objects)")
    n.add_argument("--topic", required=True, help="the sensor_msgs/PointCloud2 topic")
    n.add_argument("--calib", type=Path, required=True, help="calibration YAML with T_c2b")
    n.add_argument("--name", default="posevox", help="the ROS node name")
    n.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    add_inference_options(n, live=True)
    n.add_argument("--grasp", action="store_true",
                   help="plan a grasp for every trusted answer, as posevox run --grasp, and "
                   "publish it: /posevox/OBJECT/grasp_pose (PoseStamped, T_g2r in the robot's "
                   "base frame) and /posevox/OBJECT/grasp_joints (JointState); T_b2r from --calib")
    add_robot_argument(n)
    n.add_argument("--max-clouds", type=int, default=None, help=argparse.SUPPRESS)
    n.set_defaults(func=_ros_node)

    p = sub.add_parser(
        "run",
        help="poses of one or several objects on every frame of a source (JSON lines)",
        description="Run one or several trained runs on every frame of a recording (ROS 1 / "
        "ROS 2 bag, MCAP), a folder (PLY/PCD, RGB-D pairs, .npz captures) or the lab "
        "(sim:OBJECT). One JSON line per frame and run on stdout or --out.",
    )
    p.add_argument("runs", nargs="*", metavar="RUN",
                   help="run folders (or NAME=RUN); each answers for its object")
    p.add_argument("--run", dest="named", action="append", default=[], metavar="NAME=RUN",
                   help="a run answering as NAME (repeat for several objects)")
    p.add_argument("--source", required=True,
                   help="a .bag, ROS 2 bag folder, .mcap, a folder of .ply/.pcd, rgb/ + depth/ "
                   "PNGs or .npz captures, or sim:OBJECT")
    p.add_argument("--topic", help="the PointCloud2 topic of a recording (default: its only one)")
    p.add_argument("--calib", type=Path,
                   help="calibration YAML with T_c2b (and intrinsics for RGB-D pairs); not "
                   "needed for sim: or a dataset folder")
    p.add_argument("--out", type=Path, help="write the lines here instead of stdout (and the "
                   "inference options beside them, OUT.inference.json: --config reads it back)")
    p.add_argument("--format", choices=("jsonl", "csv"), default="jsonl",
                   help="jsonl: one JSON object per frame and run (default); csv: one row each")
    p.add_argument("--out-bag", type=Path,
                   help="for a recording: write a recording of its kind with the input, "
                   "PoseStamped per object and TF (base -> posevox/OBJECT)")
    p.add_argument("--frames", type=int, default=None,
                   help="stop after N frames (sim: the lab gives N frames, default 100)")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--seed", type=int, default=0, help="the lab's seed (sim:)")
    add_inference_options(p, live=True)
    p.add_argument("--grasp", action="store_true",
                   help="plan a grasp for every trusted answer (the paper's last stage): each "
                   "run's taught strategies (RUN/grasp_strategies.yaml or the built-in "
                   "object's), the --robot's IK, T_b2r from --calib; adds 'grasp' to the lines "
                   "and, with --out-bag, T_g2r (PoseStamped) and the joints (JointState)")
    add_robot_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress or summary on stderr")
    add_view_argument(p, "every frame (the cloud, the workspace, stage 1's heatmap and peaks, "
                      "the crop, the poses, the grasp, confidences and stage times) live")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from posevox.calibration import load_calibration
    from posevox.runtime.chain import Chain
    from posevox.runtime.inputs import camera_T_c2b, open_input
    from posevox.runtime.live import print_summary, run_source
    from posevox.runtime.sinks import BagSink, CsvSink, JsonlSink, Sink

    runs = [*args.runs, *args.named]
    if not runs:
        raise InputError("run: give at least one RUN (or --run NAME=RUN)")
    if args.frames is not None and args.frames < 1:
        raise InputError(f"run: --frames must be >= 1, got {args.frames}")
    calib = load_calibration(args.calib) if args.calib is not None else None
    source = open_input(
        args.source,
        topic=args.topic,
        intrinsics=None if calib is None else calib.intrinsics,
        sim_frames=args.frames or 100,
        seed=args.seed,
    )
    sinks: list[Sink] = []
    try:
        T = camera_T_c2b(None if calib is None else calib.T_c2b, source=source.T_c2b)
        if T is None:
            raise InputError(f"{args.source}: give --calib with T_c2b (the camera pose)")
        config = inference_config(args, live=True, keep_maps=args.view is not None)
        chain = Chain.load(runs, T, config, num_threads=args.threads)
        if args.out is not None:  # the options beside the answers, for --config to read back
            config.save_beside(args.out)
        if args.grasp:
            if calib is None or calib.T_b2r is None:
                raise InputError(
                    f"{args.calib or 'run'}: --grasp needs T_b2r in the calibration file "
                    "(posevox calibrate robot)"
                )
            chain.answer_stages.append(("grasp", _grasp_stage(args, chain, calib.T_b2r)))
        if args.format == "csv":
            sinks.append(CsvSink(args.out, chain.stage_names))
        else:
            sinks.append(JsonlSink(args.out))
        if args.out_bag is not None:
            bag = BagSink(args.out_bag, source.kind, chain.names, chain.T_c2b)
            source.passthrough = bag.copy
            sinks.append(bag)
        viewer = _view_sink(args, chain, calib, sinks)
    except BaseException:
        for s in sinks:
            s.close()
        source.close()
        raise
    summary = run_source(
        chain, source, sinks, max_frames=args.frames, progress=None if args.quiet else sys.stderr
    )
    if not args.quiet:
        print_summary(summary)
    finish_view(viewer)
    if summary.interrupted:
        return 130
    return 2 if summary.damaged else 0  # a damaged recording: clouds were lost


def _view_sink(args: argparse.Namespace, chain: Any, calib: Any, sinks: list[Any]) -> Any:
    """With ``--view``: the viewer, its sink appended to ``sinks`` (else None)."""
    if args.view is None:
        return None
    from posevox.viz.view_runs import ViewSink
    from posevox.viz.viewer import eye_from_camera

    viewer = open_view(args, eye=eye_from_camera(chain.T_c2b, chain.runs[0][1].workspace))
    T_b2r = calib.T_b2r if calib is not None and args.grasp else None
    sinks.append(ViewSink(viewer, chain, T_b2r=T_b2r))
    return viewer


def _export(args: argparse.Namespace) -> int:
    from posevox.runs import RunFolder
    from posevox.runs.ensemble import member_folders
    from posevox.runtime.backends import export_onnx

    if args.no_check and not args.int8:
        raise InputError("export: --no-check goes with --int8")
    if args.int8 and args.calib_samples < 1:
        raise InputError(f"export: --calib-samples must be >= 1, got {args.calib_samples}")
    run = RunFolder.open(args.run)
    # an ensemble's graphs are its members': each exported (and checked) in its own folder
    for root in [m.root for m in member_folders(run)] if run.is_ensemble else [run.root]:
        for path in export_onnx(root):
            print(f"written: {path}")
        if args.int8:
            from posevox.training.int8 import make_int8

            res = make_int8(root, args.calib_data, args.calib_samples, check=not args.no_check)
            for path in res["written"]:
                print(f"written: {path}")
            print(res["line"])
    return 0


def _ros_node(args: argparse.Namespace) -> int:
    from posevox.calibration import load_T_c2b
    from posevox.runtime.chain import Chain
    from posevox.runtime.ros1_node import Ros1Node, import_rospy

    runs = [*args.runs, *args.named]
    if not runs:
        raise InputError("ros-node: give at least one RUN (or --run NAME=RUN)")
    import_rospy()  # fail before loading the runs where ROS 1 is missing
    T = load_T_c2b(args.calib)
    chain = Chain.load(runs, T, inference_config(args, live=True), num_threads=args.threads)
    if args.grasp:
        from posevox.calibration import load_calibration

        T_b2r = load_calibration(args.calib).T_b2r
        if T_b2r is None:
            raise InputError(f"{args.calib}: --grasp needs T_b2r in the calibration file "
                             "(posevox calibrate robot)")
        chain.answer_stages.append(("grasp", _grasp_stage(args, chain, T_b2r)))
    Ros1Node(chain, args.topic, node_name=args.name, grasp=args.grasp).spin(
        max_clouds=args.max_clouds)
    return 0


def _grasp_stage(args: argparse.Namespace, chain: Any, T_b2r: Any) -> Any:
    """The grasp planner (:func:`posevox.grasp.live.grasp_stage`) for ``--robot``."""
    from posevox.grasp.live import grasp_stage
    from posevox.robots import load_robot

    return grasp_stage(chain.runs, T_b2r, load_robot(args.robot))
