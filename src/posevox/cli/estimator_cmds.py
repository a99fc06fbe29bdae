"""Subcommands ``train``, ``evaluate`` and ``predict`` of the two-stage estimator."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from posevox.errors import InputError

__all__ = ["register"]

_REFINE_HELP = (
    "refine each pose by upright ICP against the run's reference cloud (kept where it fits "
    "better within 1.5 cm and 10 deg of the networks')"
)


def register(sub: Any) -> None:
    """Add ``train``, ``evaluate`` and ``predict`` to ``sub``."""
    p = sub.add_parser("train", help="train both stages on one or several datasets")
    p.add_argument(
        "data",
        type=Path,
        nargs="+",
        help="posevox-dataset/1 folders (several: e.g. other cameras; one workspace, each its "
        "own T_c2b, splits concatenated)",
    )
    p.add_argument("--out", type=Path, required=True, metavar="RUN",
                   help="the run folder to write")
    p.add_argument("--preset", choices=("fast", "paper"), default="fast",
                   help="fast: the CPU recipe (default, minutes); paper: the paper's nets and "
                   "recipe (100 epochs, meant for a GPU); see docs/estimator.md")
    p.add_argument(
        "--epochs", type=int, default=None, help="epochs of each stage (default: the preset's)"
    )
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of every random draw (initial weights, batches, augmentations); "
                   "the same seed and data give the same weights on CPU (default 0)")
    again = p.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="continue a killed run in RUN from its last finished epoch")
    again.add_argument("--restart", action="store_true",
                       help="train again in RUN although it holds a run (finished, killed or "
                       "damaged): its files are moved into RUN/restarted-<time>/, not deleted")
    p.add_argument(
        "--weight",
        action="append",
        default=[],
        metavar="DATA=W",
        help="sampling weight of one of the datasets (repeatable; the others weigh 1): dataset "
        "d makes W_d / sum(W) of every epoch's draws, e.g. a few real labels beside simulation",
    )
    p.add_argument(
        "--finetune",
        type=Path,
        default=None,
        metavar="RUN",
        help="start from this finished run (e.g. trained on simulation at your viewpoint) and "
        "adapt it: its grids and networks, a short schedule at a tenth of its learning rate, "
        "the last epoch kept (datasets may then have no val split)",
    )
    p.set_defaults(func=_train)

    p = sub.add_parser(
        "evaluate",
        help="Table I metrics and confidence calibration of a run on a dataset split",
        description="Predict every sample of a split of a labelled dataset and compare with the "
        "labels: the paper's Table I metrics, error histograms, and whether the confidence can "
        "be trusted (reliability diagram, calibration error, share right above the threshold, "
        "share declined). Writes RUN/eval_<DATA>_<split>.json and .png files.",
    )
    p.add_argument("run", type=Path, metavar="RUN", help="a trained run folder (posevox train)")
    p.add_argument("data", type=Path, metavar="DATA",
                   help="a labelled posevox-dataset/1 folder of the same object and workspace")
    p.add_argument("--split", choices=("train", "val", "test"), default="test",
                   help="which split (default test; the split column, else the seeded split)")
    p.add_argument("--min-confidence", type=float, default=None, metavar="C",
                   help="the threshold of the calibration figures (default: the run's)")
    p.add_argument("--force", action="store_true",
                   help="evaluate although DATA names another object than the run was trained on")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--refine", action="store_true", help=_REFINE_HELP)
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("predict", help="pose of the object in PLY / PCD clouds (camera frame)")
    p.add_argument("run", type=Path)
    p.add_argument("clouds", type=Path, nargs="+")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--calib", type=Path, help="a YAML file with T_c2b (4x4 nested list, metres)")
    g.add_argument(
        "--dataset", type=Path, help="take T_c2b (and check the workspace) from DIR/dataset.json"
    )
    p.add_argument("--json", action="store_true", help="print a JSON list on stdout")
    p.add_argument("--refine", action="store_true", help=_REFINE_HELP)
    p.set_defaults(func=_predict)


def _train(args: argparse.Namespace) -> int:
    from posevox._io import check_writable
    from posevox.training import train

    check_writable(args.out, "--out", folder=True)
    weights: dict[str | Path, float] | None = None
    for spec in args.weight:
        data, sep, w = spec.rpartition("=")
        if not sep or not data:
            raise InputError(f"--weight {spec}: expected DATA=W (a dataset folder and a number)")
        try:
            weights = {**(weights or {}), data: float(w)}
        except ValueError as err:
            raise InputError(f"--weight {spec}: {w!r} is not a number") from err
    run = train(
        args.data,
        args.out,
        preset=args.preset,
        epochs=args.epochs,
        seed=args.seed,
        resume=args.resume,
        weights=weights,
        finetune=args.finetune,
        restart=args.restart,
    )
    print(f"run written to {run}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from posevox.training.evaluate import evaluate, format_table

    res = evaluate(args.run, args.data, args.split, progress=not args.json, refine=args.refine,
                   min_confidence=args.min_confidence, force=args.force)
    if args.json:
        slim = {k: v for k, v in res.items() if k != "per_sample"}
        print(json.dumps(slim))
    else:
        print(format_table(res))
        print(f"written: {', '.join(res['files'].values())}")
    return 0


def _predict(args: argparse.Namespace) -> int:
    from posevox.calibration import load_T_c2b
    from posevox.runtime import Estimator
    from posevox.sensing.files import read_cloud

    est = Estimator.load(args.run, refine=args.refine)
    if args.calib is not None:
        T = load_T_c2b(args.calib)
    else:
        from posevox.data import read_info

        info = read_info(args.dataset)
        est.check_workspace(info.workspace, str(args.dataset / "dataset.json"))
        T = info.T_c2b
    out = []
    for path in args.clouds:
        cloud = read_cloud(path)
        try:
            p = est.predict(cloud.points, T)
        except InputError as err:
            raise InputError(f"{path}: {err}") from err
        out.append({"file": str(path), **p.to_json()})
        if not args.json:
            v = out[-1]
            if v["x_m"] is None:
                print(f"{path}: no prediction (confidence 0): {p.reason}")
            else:
                line = (
                    f"{path}: x {p.x_m:.4f} m  y {p.y_m:.4f} m  yaw {p.yaw_deg:.1f} deg  "
                    f"confidence {p.confidence:.2f}"
                )
                line += f"  ({p.reason})" if p.reason else ""
                print(line + (f"  [{p.refine_note}]" if p.refine_note else ""))
    if args.json:
        json.dump(out, sys.stdout)
        print()
    return 0
