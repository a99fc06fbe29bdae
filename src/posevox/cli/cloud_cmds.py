"""Subcommand ``export-cloud``: one dataset sample as a PLY / PCD cloud."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add ``export-cloud`` to ``sub``."""
    p = sub.add_parser(
        "export-cloud",
        help="write one sample of a dataset as a PLY or PCD point cloud",
        description="Write sample I of a posevox-dataset/1 folder (a cloud, or an RGB-D image "
        "pair back-projected) as a binary PLY or PCD file, in the camera frame (what "
        "`posevox predict RUN CLOUD --dataset DIR` takes) or the base frame (for a viewer).",
    )
    p.add_argument("dir", type=Path, metavar="DIR", help="a posevox-dataset/1 folder")
    p.add_argument("--sample", type=int, required=True, metavar="I",
                   help="the sample's index (0-based, as labels.csv's rows; -1 is the last)")
    p.add_argument("--out", type=Path, required=True, metavar="CLOUD",
                   help="the file to write: CLOUD.ply or CLOUD.pcd")
    p.add_argument("--frame", choices=("camera", "base"), default="camera",
                   help="camera (default: the dataset's frame) or base (moved with T_c2b)")
    p.set_defaults(func=_export)


def _export(args: argparse.Namespace) -> int:
    from posevox._io import check_writable
    from posevox.data.export import export_cloud

    check_writable(args.out, "--out")
    print(export_cloud(args.dir, args.sample, args.out, frame=args.frame))
    return 0
