"""``posevox generate`` (a simulated dataset) and ``posevox show`` (a picture of samples)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from posevox.cli.view_opts import add_view_argument, finish_view, open_view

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
    gen.add_argument("--distractors", type=int, default=None, metavar="K",
                     help="number of distractor objects on the bench (default 0, or 3 with "
                     "--distractors-from)")
    gen.add_argument("--distractors-near", type=int, default=0, metavar="K",
                     help="of the distractors, K stand right beside the object (touching it or "
                     "a few cm away, on any side), as on a real cluttered table (default 0)")
    gen.add_argument("--distractors-from", metavar="DIR", default=None,
                     help="draw the distractors from the PLY / OBJ meshes (real scans, z up, "
                     "resting on z = 0) in DIR instead of coloured primitives; the object's own "
                     "file is left out")
    gen.add_argument("--backgrounds", metavar="SRC", default=None,
                     help="real captures of your cell from this camera (--calib), empty or "
                     "cluttered, without the object: a folder of PLY / PCD clouds, RGB-D PNG "
                     "pairs or .npz captures, or a recording; each sample renders the object "
                     "into one of them on free bench, hidden by the real depth in front of it "
                     "(with --negatives, the scenes without it are real)")
    gen.add_argument("--negatives", type=float, default=0.0, metavar="FRACTION",
                     help="this share of the samples are scenes without the object (labels.csv "
                     "present = 0, no label), default 0")
    gen.add_argument("--camera", default=None, metavar="NAME",
                     help="the camera: kinect_v2 (the default; time of flight), xtion (also "
                     "kinect_v1, primesense; structured light) or d435 (active stereo): its "
                     "intrinsics, range and depth model")
    gen.add_argument("--calib", default=None, metavar="CALIB.yaml",
                     help="take T_c2b and the intrinsics from a calibration file (as posevox "
                     "calibrate writes it, or by hand); without intrinsics in it, --camera's "
                     "are used")
    gen.add_argument("--workspace", type=float, nargs=6, default=None,
                     metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                     help="the workspace box in the base frame, metres (default the paper's "
                     "0 0 0.05 1 0.5 0.45); objects stand on its x, y footprint")
    gen.add_argument("--randomise", default="none", metavar="none|sim2real|FILE.json",
                     help="per-sample randomisation of the cell: none (the paper's cell, the "
                     "default), sim2real (bench height and tilt, camera pose, object lean, "
                     "depth model and noise, table look, light), or a JSON file of "
                     "RandomisationConfig fields (docs/sim-to-real.md)")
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
    show.add_argument("--samples", type=int, default=None, metavar="K",
                      help="how many samples (default 6 in the picture, all in the viewer)")
    show.add_argument("--out", metavar="PICTURE",
                      help="the picture to write: .png, .jpg, .pdf or .svg")
    show.add_argument("--seed", type=int, default=0, help="which samples are picked (default 0)")
    add_view_argument(show, "each sample's cloud in the base frame with its label")
    show.set_defaults(func=_show)


def _generate(args: argparse.Namespace) -> int:
    from posevox._io import check_writable
    from posevox.errors import InputError
    from posevox.lab.generate import GenerateConfig, generate_dataset
    from posevox.lab.lab import LabConfig

    if args.n <= 0:
        raise InputError(f"--n must be a positive number of samples, got {args.n}")
    if not 0.0 <= args.negatives < 1.0:
        raise InputError(f"--negatives must be a share in [0, 1), got {args.negatives}")
    check_writable(args.out, "--out", folder=True)
    mode = "resume" if args.resume else "overwrite" if args.overwrite else "new"
    n_distractors = args.distractors
    if n_distractors is None:
        n_distractors = 3 if args.distractors_from else 0
    fields: dict[str, Any] = {
        "object": args.object,
        "markers": args.markers,
        "n_distractors": n_distractors,
        "distractors_near": args.distractors_near,
        "distractors_from": args.distractors_from,
        "backgrounds_from": args.backgrounds,
        "randomise": _randomisation(args.randomise),
    }
    if args.workspace is not None:
        fields["workspace"] = _workspace(args.workspace)
    T_c2b, intrinsics = _calibration(args.calib, args.camera)
    lab = LabConfig.for_camera(args.camera or "kinect_v2", T_c2b=T_c2b, intrinsics=intrinsics,
                               **fields)
    cfg = GenerateConfig(lab=lab, n=args.n, seed=args.seed, split=args.split,
                         negatives=args.negatives)
    done: dict[str, int] = {}
    out = generate_dataset(cfg, args.out, mode=mode, progress=not args.quiet, done=done)
    report = _placement(out)
    neg = f" ({report['negatives']} without the object)" if report["negatives"] else ""
    redraws = report["redraws"]

    def samples(n: int) -> str:
        return f"{n} sample" + ("s" if n != 1 else "")

    many = samples(done["written"])
    if done["start"]:  # resumed: what this run added, and the whole
        many = (f"{many} after the {done['start']} already there ({cfg.n} in all)"
                if done["written"] else f"nothing: all {samples(cfg.n)} were there")
    print(f"wrote {many}{neg} of {args.object!r} to {out}; placements drawn again: "
          f"{redraws.get('out_of_view', 0)} out of view, "
          f"{redraws.get('no_visible_pixel', 0)} without a visible pixel "
          f"({report['samples_redrawn']} sample{'' if report['samples_redrawn'] == 1 else 's'})",
          file=sys.stderr)
    return 0


def _placement(root: Any) -> dict[str, Any]:
    from posevox.data import read_info

    report = read_info(root).extra.get("placement")
    assert isinstance(report, dict)
    return report


def _workspace(values: list[float]) -> Any:
    from posevox.errors import ConfigError, InputError
    from posevox.workspace import Workspace

    try:
        return Workspace(min_m=(values[0], values[1], values[2]),
                         max_m=(values[3], values[4], values[5]))
    except ConfigError as err:
        raise InputError(f"--workspace {' '.join(f'{v:g}' for v in values)}: {err}") from err


def _calibration(path: str | None, camera: str | None) -> tuple[Any, Any]:
    """T_c2b and intrinsics of ``--calib`` (None, None without it)."""
    from posevox.calibration import load_calibration
    from posevox.errors import InputError
    from posevox.sensing.camera import camera_preset

    if path is None:
        return None, None
    if camera is not None:
        camera_preset(camera)  # an unknown name is the first error to report
    calib = load_calibration(path)
    if calib.intrinsics is None and camera is None:
        raise InputError(f"{path}: no intrinsics; add them to the file or give --camera NAME to "
                         "use that camera's")
    return calib.T_c2b, calib.intrinsics


def _randomisation(spec: str) -> Any:
    import json
    from pathlib import Path

    from posevox.config import config_from_dict
    from posevox.errors import InputError
    from posevox.lab.randomise import RANDOMISATION_PRESETS, RandomisationConfig

    if spec in RANDOMISATION_PRESETS:
        return RANDOMISATION_PRESETS[spec]
    p = Path(spec)
    if not p.suffix.lower() == ".json" and not p.exists():
        raise InputError(f"--randomise {spec!r}: use {', '.join(RANDOMISATION_PRESETS)} or a "
                         "JSON file of RandomisationConfig fields")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError as err:
        raise InputError(f"{p}: no such randomisation file") from err
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise InputError(f"{p}: not readable JSON ({err})") from err
    return config_from_dict(RandomisationConfig, data, where=str(p))


def _show(args: argparse.Namespace) -> int:
    from posevox._io import check_writable
    from posevox.errors import InputError
    from posevox.viz.show import show_dataset

    if args.out is None and args.view is None:
        raise InputError("show: give --out PICTURE, --view, or both")
    if args.out is not None:
        check_writable(args.out, "--out")
        k = 6 if args.samples is None else args.samples
        out = show_dataset(args.dir, samples=k, out=args.out, seed=args.seed)
        print(out)
    if args.view is not None:
        _show_view(args)
    return 0


def _show_view(args: argparse.Namespace) -> None:
    from posevox.data import Dataset
    from posevox.errors import InputError
    from posevox.viz.show import pick_samples
    from posevox.viz.view_runs import view_dataset
    from posevox.viz.viewer import eye_from_camera

    if args.samples is not None and args.samples < 1:
        raise InputError(f"show: --samples must be a positive integer, got {args.samples}")
    ds = Dataset.open(args.dir)
    picked = pick_samples(len(ds), args.samples or len(ds), args.seed)
    ws = ds.info.workspace
    viewer = open_view(args, eye=None if ws is None else eye_from_camera(ds.info.T_c2b, ws))
    try:
        n = view_dataset(viewer, ds, picked.tolist())
    finally:
        viewer.close()
    print(f"{n} samples sent to the viewer", file=sys.stderr)
    finish_view(viewer)
