"""``posevox label`` (MoCap + recording -> dataset) and ``posevox simulate-session``."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add ``label`` and ``simulate-session`` to the ``posevox`` subcommands."""
    p = sub.add_parser(
        "label",
        help="label a cloud recording with a MoCap stream (or the object's scan) into a "
        "posevox-dataset/1 folder",
        description="Give each cloud of a ROS recording the MoCap pose of the object's rigid "
        "body at its stamp (SLERP), drop the samples that cannot be trusted (moving, tracking "
        "lost, MoCap too far in time, tilted) and write a posevox-dataset/1 folder. Without "
        "MoCap, --register MESH fits the object's scan to each cloud instead (upright, "
        "multi-start, coloured ICP) and keeps only the unambiguous fits.",
    )
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument(
        "--mocap",
        metavar="POSES.csv",
        help="OptiTrack Motive CSV export, or a plain CSV stamp_ns,x,y,z,qx,qy,qz,qw",
    )
    how.add_argument(
        "--register",
        metavar="MESH",
        help="no MoCap: register this coloured scan of the object (PLY, OBJ, ...; its own "
        "frame, metres; or a built-in object's name) onto every cloud, offline",
    )
    p.add_argument(
        "--clouds",
        required=True,
        metavar="RECORDING",
        help="ROS 1 .bag, ROS 2 bag folder (sqlite3 or MCAP) or .mcap file; with --register "
        "also a folder of PLY / PCD clouds or RGB-D pairs",
    )
    p.add_argument("--topic", default=None, metavar="T",
                   help="PointCloud2 topic (needed with --mocap; with --register, default the "
                   "recording's only cloud topic)")
    p.add_argument("--calib", required=True, metavar="CALIB", help="calibration file (T_c2b)")
    p.add_argument("--object", required=True, metavar="NAME", help="the object's name")
    p.add_argument("--out", required=True, metavar="DATASET", help="dataset folder to create")
    p.add_argument("--overwrite", action="store_true", help="replace an existing DATASET")
    _mocap_options(p)
    p.add_argument("--symmetry-order", type=int, default=1, metavar="K",
                   help="--register: the object looks the same turned by 360/K degrees (2 for "
                   "a box; default 1); its labels are not asked to tell those turns apart")
    p.add_argument("--min-margin", type=float, default=None,
                   help="--register: every distinct fit must score this much lower (relative, "
                   "default 0.15), else the cloud is dropped as ambiguous")
    p.add_argument(
        "--format",
        choices=("ply", "pcd"),
        default="ply",
        dest="cloud_format",
        help="file format of the stored clouds",
    )
    p.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object with kept and dropped (a count per reason)",
    )
    p.set_defaults(func=_label)

    s = sub.add_parser(
        "simulate-session",
        help="simulate the hardware: chessboard images, robot calibration points, a recording",
        description="Write what the paper's hardware would give a user, from the simulated lab: "
        "DIR/chessboard (images + centroids.csv), DIR/robot (robot_points.csv, "
        "mocap_points.csv) and DIR/recording (a ROS bag of Kinect clouds and a MoCap CSV), each "
        "with a truth.json to compare calibrate and label against.",
    )
    s.add_argument("--out", required=True, metavar="DIR", help="folder to create")
    s.add_argument("--object", default="detergent", help="a built-in object or a mesh file")
    s.add_argument("--placements", type=int, default=8, help="object placements (default 8)")
    s.add_argument("--boards", type=int, default=20, help="chessboard placements (default 20)")
    s.add_argument(
        "--downscale",
        type=int,
        default=1,
        metavar="K",
        help="divide the Kinect resolution by K for the recording (faster)",
    )
    s.add_argument(
        "--distractors",
        type=int,
        default=0,
        metavar="K",
        help="K distractors standing still on the bench through the recording (default 0; "
        "with clutter give label the offset: --clock-offset-s, from recording/truth.json)",
    )
    s.add_argument("--mocap-format", choices=("motive", "plain"), default="motive",
                   help="the MoCap CSV to write: motive (as OptiTrack Motive exports) or plain")
    s.add_argument("--bag-format", choices=("ros1", "sqlite3", "mcap"), default="ros1",
                   help="the recording: a ROS 1 .bag, or a ROS 2 bag (sqlite3 or MCAP)")
    s.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    s.set_defaults(func=_simulate)


def _mocap_options(p: argparse.ArgumentParser) -> None:
    """``label``'s options of the MoCap path: the clock, the Motive export, the limits."""
    p.add_argument(
        "--clock-offset-s",
        type=float,
        default=None,
        metavar="S",
        help="cloud clock minus MoCap clock, seconds (default: estimated from motion)",
    )
    p.add_argument("--mocap-format", choices=("auto", "motive", "plain"), default="auto",
                   help="the MoCap CSV's layout: motive (OptiTrack Motive export), plain "
                   "(stamp_ns, x, y, z, qx, qy, qz, qw) or auto (from its first line)")
    p.add_argument(
        "--rigid-body",
        default=None,
        metavar="NAME",
        help="the Motive rigid body (default: the only one in the file)",
    )
    p.add_argument(
        "--up-axis",
        choices=("y", "z"),
        default="y",
        help="Motive's up axis (default y, Motive's default export)",
    )
    p.add_argument("--max-speed-m-s", type=float, default=None, help="drop faster samples")
    p.add_argument("--max-angular-speed-deg-s", type=float, default=None,
                   help="drop samples turning faster (degrees per second)")
    p.add_argument(
        "--max-gap-s",
        type=float,
        default=None,
        help="largest gap between the MoCap rows around a stamp",
    )
    p.add_argument("--max-tilt-deg", type=float, default=None, help="drop tilted samples")


def _label(args: argparse.Namespace) -> int:
    import dataclasses

    if args.register is not None:
        return _label_register(args)
    if args.topic is None:
        from posevox.errors import ConfigError

        raise ConfigError("posevox label: --mocap needs --topic (the PointCloud2 topic)")

    from posevox.calibration import load_calibration
    from posevox.labelling import LabelConfig, MotionLimits, label_recording

    calib = load_calibration(args.calib)
    assert calib.T_c2b is not None
    limits = MotionLimits()
    given = {
        "max_speed_m_s": args.max_speed_m_s,
        "max_angular_speed_deg_s": args.max_angular_speed_deg_s,
        "max_gap_s": args.max_gap_s,
        "max_tilt_deg": args.max_tilt_deg,
    }
    limits = dataclasses.replace(limits, **{k: v for k, v in given.items() if v is not None})
    cfg = LabelConfig(
        limits=limits,
        clock_offset_s=args.clock_offset_s,
        mocap_format=args.mocap_format,
        rigid_body=args.rigid_body,
        up_axis=args.up_axis,
        cloud_format=args.cloud_format,
    )
    summary = label_recording(
        args.mocap,
        args.clouds,
        args.topic,
        calib.T_c2b,
        args.object,
        args.out,
        cfg=cfg,
        intrinsics=calib.intrinsics,
        overwrite=args.overwrite,
    )
    # a damaged recording (clouds lost) exits with 2, its dataset written, so that a script sees
    status = 0 if summary.lost == 0 else 2
    if args.json:
        print(json.dumps(summary.to_json()))
        return status
    clock = summary.clock
    how = f"estimated, motion correlation {clock.score:.3f}" if clock.estimated else "given"
    print(f"clock offset {clock.offset_ns / 1e9:.4f} s ({how})")
    print(f"kept {summary.kept} of {summary.n_clouds} clouds -> {summary.out}")
    for reason, n in summary.dropped.items():
        print(f"  dropped {n:5d}  {reason}")
    if summary.dropped.get("tilted"):
        print(f"  (largest tilt {summary.max_tilt_deg:.1f} deg; the object must stand upright)")
    for note in summary.notes:
        print(f"  note: {note}")
    if summary.lost != 0:
        from posevox.sensing.recovery import lost_clouds

        print(f"  damaged recording: {lost_clouds(summary.lost)} lost in the parts that could "
              "not be read")
    return status


def _label_register(args: argparse.Namespace) -> int:
    import dataclasses

    from posevox.calibration import load_calibration
    from posevox.scanlabel.register import RegisterConfig, register_recording

    calib = load_calibration(args.calib)
    assert calib.T_c2b is not None
    cfg = RegisterConfig(symmetry_order=args.symmetry_order, cloud_format=args.cloud_format)
    if args.max_tilt_deg is not None:
        cfg = dataclasses.replace(cfg, max_tilt_deg=args.max_tilt_deg)
    if args.min_margin is not None:
        cfg = dataclasses.replace(cfg, min_margin=args.min_margin)

    def progress(k: int, reg: Any) -> None:
        if args.json:
            return
        what = "unreadable" if reg is None else "kept" if reg.kept else reg.reason
        score = "" if reg is None else f" (score {reg.score:.2f}, margin {reg.margin:.2f})"
        print(f"cloud {k}: {what}{score}", file=sys.stderr, flush=True)

    summary = register_recording(args.clouds, args.register, calib.T_c2b, args.object,
                                 args.out, cfg=cfg, topic=args.topic,
                                 intrinsics=calib.intrinsics, overwrite=args.overwrite,
                                 progress=progress)
    if args.json:
        print(json.dumps(summary.to_json()))
        return 0
    print(f"kept {summary.kept} of {summary.n_clouds} clouds -> {summary.out}")
    for reason, n in summary.dropped.items():
        print(f"  dropped {n:5d}  {reason}")
    return 0


def _simulate(args: argparse.Namespace) -> int:
    from posevox.lab.session import SessionConfig, simulate_session

    cfg = SessionConfig(
        object=args.object,
        placements=args.placements,
        boards=args.boards,
        downscale=args.downscale,
        distractors=args.distractors,
        mocap_format=args.mocap_format,
        bag_format=args.bag_format,
        seed=args.seed,
    )
    s = simulate_session(args.out, cfg)
    out = s["out"]
    print(
        f"wrote {out}/chessboard ({s['n_images']} images), {out}/robot, {out}/recording "
        f"({s['n_clouds']} clouds on {s['topic']})",
        file=sys.stderr,
    )
    return 0
