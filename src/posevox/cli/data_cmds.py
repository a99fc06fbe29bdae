"""``posevox generate`` (a simulated dataset) and ``posevox show`` (a picture of samples)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["register"]


def register(sub: Any) -> None:
    """Add ``generate`` and ``show`` to the ``posevox`` subcommands."""
    gen = sub.add_parser(
        "generate",
        help="generate a simulated posevox-dataset/1 folder of labelled RGB-D samples",
        description="Generate N MoCap-labelled RGB-D samples of one object in the simulated lab "
        "and write them as a posevox-dataset/1 folder (rgb/ and depth/ PNGs, labels.csv).",
    )
    gen.add_argument("--object", required=True, metavar="NAME|MESH",
                     help="a built-in object (detergent, watering_pot, mug, ladle) or a coloured "
                     "mesh file (PLY, OBJ, GLB; z up, resting on z = 0, metres)")
    gen.add_argument("--n", type=int, required=True, metavar="N", help="number of samples (> 0)")
    gen.add_argument("--out", required=True, metavar="DIR", help="the dataset folder to write")
    gen.add_argument("--seed", type=int, default=0, metavar="S",
                     help="sample i is drawn from the seed (S, i) alone (default 0)")
    gen.add_argument("--markers", action=argparse.BooleanOptionalAction, default=True,
                     help="draw the MoCap markers as voids in the depth (the paper's marked "
                     "object; --no-markers gives the unmarked object)")
    gen.add_argument("--distractors", type=int, default=0, metavar="K",
                     help="number of distractor objects on the bench (default 0)")
    gen.add_argument("--split", default="none",
                     choices=("none", "paper", "train", "val", "test"),
                     help="fill labels.csv's split column: none (readers then make the paper's "
                     "seeded split), paper (write that split), or put every sample in one split")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    again = gen.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue a stopped run in DIR (same arguments, same samples)")
    again.add_argument("--overwrite", action="store_true",
                       help="replace the dataset in DIR (refused if DIR holds other files)")
    gen.set_defaults(func=_generate)

    show = sub.add_parser(
        "show",
        help="draw samples of a dataset from above, with their labels, to a PNG",
        description="Draw K samples of a posevox-dataset/1 folder: each cloud from above in the "
        "base frame, the labelled position and yaw drawn on it.",
    )
    show.add_argument("dir", metavar="DIR", help="a posevox-dataset/1 folder")
    show.add_argument("--samples", type=int, default=6, metavar="K",
                      help="how many samples (default 6)")
    show.add_argument("--out", required=True, metavar="PNG", help="the picture to write")
    show.add_argument("--seed", type=int, default=0, help="which samples are picked (default 0)")
    show.set_defaults(func=_show)


def _generate(args: argparse.Namespace) -> int:
    from posevox.errors import InputError
    from posevox.lab.generate import GenerateConfig, generate_dataset
    from posevox.lab.lab import LabConfig

    if args.n <= 0:
        raise InputError(f"--n must be a positive number of samples, got {args.n}")
    mode = "resume" if args.resume else "overwrite" if args.overwrite else "new"
    cfg = GenerateConfig(
        lab=LabConfig(object=args.object, markers=args.markers, n_distractors=args.distractors),
        n=args.n,
        seed=args.seed,
        split=args.split,
    )
    out = generate_dataset(cfg, args.out, mode=mode, progress=not args.quiet)
    print(f"wrote {cfg.n} samples of {args.object!r} to {out}", file=sys.stderr)
    return 0


def _show(args: argparse.Namespace) -> int:
    from posevox.viz.show import show_dataset

    out = show_dataset(args.dir, samples=args.samples, out=args.out, seed=args.seed)
    print(out)
    return 0
