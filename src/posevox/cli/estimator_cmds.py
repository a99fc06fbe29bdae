"""Subcommands ``train``, ``ensemble``, ``evaluate`` and ``predict`` of the two-stage
estimator."""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from posevox.cli.inference_opts import add_inference_options, inference_config
from posevox.cli.view_opts import add_view_argument, finish_view, open_view
from posevox.errors import InputError

__all__ = ["register"]


PREDICT_EXIT_STATUS = """\
exit status (for scripts: 1 is an answer, not a failure):
  0  every answer confident
  1  some answer without a confident pose (below the threshold), none unreadable
  2  some input could not be read (its error on stderr, or in --json) or lost clouds (damaged)"""


class KeepLinesFormatter(argparse.HelpFormatter):
    """argparse's formatter, except that a text laid out in lines (an exit-status table) keeps
    them; one-line texts are wrapped as usual."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        if "\n" in text:
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


def register(sub: Any) -> None:
    """Add ``train``, ``ensemble``, ``evaluate`` and ``predict`` to ``sub``."""
    _register_train(sub)
    _register_ensemble(sub)
    _register_evaluate(sub)
    _register_predict(sub)


def _register_train(sub: Any) -> None:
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
    p.add_argument("--preset", choices=("fast", "paper", "real"), default="fast",
                   help="fast: the CPU recipe (default, minutes); real: fast with the "
                   "augmentations for a real camera (the object lifted, leaning, scaled and "
                   "partly hidden against its scan; docs/sim-to-real.md); paper: the paper's "
                   "nets and recipe (100 epochs, meant for a GPU); see docs/estimator.md")
    p.add_argument(
        "--epochs", type=int, default=None, help="epochs of each stage (default: the preset's)"
    )
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of every random draw (initial weights, batches, augmentations); "
                   "the same seed and data give the same weights on CPU (default 0)")
    p.add_argument("--position", choices=("auto", "origin", "axis"), default="auto",
                   help="what the nets learn to find: the object frame's origin, or the "
                   "vertical axis of a body of revolution (a can: its yaw cannot be seen, and "
                   "an origin off its axis would move with it); auto (default): the axis where "
                   "the object fused from the training views is a body of revolution")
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
    p.add_argument("--no-int8", action="store_true",
                   help="do not make INT8 graphs at the end (by default, where the onnx extra "
                   "is installed, the fast nets are quantised and checked on the validation "
                   "split; posevox run serves them where they pass: docs/live.md)")
    p.set_defaults(func=_train)


def _register_ensemble(sub: Any) -> None:
    p = sub.add_parser(
        "ensemble",
        help="answer with several runs of one object at once (the mean of their nets)",
        description="Write OUT, an ensemble of RUNs trained alike on the same data (e.g. "
        "`posevox train ... --seed 1`): each stage's outputs are the mean of the runs', and "
        "its confidence threshold is chosen on their validation split. OUT is then given "
        "wherever a run is (predict, evaluate, run, export); the runs stay where they are.",
    )
    p.add_argument("out", type=Path, help="the ensemble's folder (new, or an earlier ensemble)")
    p.add_argument("runs", type=Path, nargs="+", metavar="RUN", help="two or more finished runs")
    p.set_defaults(func=_ensemble)


def _ensemble(args: argparse.Namespace) -> int:
    from posevox.training.ensemble import make_ensemble

    res = make_ensemble(args.out, args.runs, say=lambda line: print(line, flush=True))
    val = res["val"].get("within_1cm_5deg")
    members = ", ".join("-" if w is None else f"{100 * w:.1f} %" for w in res["members_val_within"])
    print(f"ensemble of {len(res['members'])} runs written to {args.out} in "
          f"{res['seconds']:.0f} s: on validation "
          + ("-" if val is None else f"{100 * val:.1f} %")
          + f" within 1 cm & 5 deg (the runs alone: {members}); confidence threshold "
          f"{res['confidence_threshold']:.2f}")
    _train_trust(Path(args.out))  # the ensemble's own answers, as train does for a run
    return 0


def _register_evaluate(sub: Any) -> None:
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
    p.add_argument("--force", action="store_true",
                   help="evaluate although DATA names another object than the run was trained on")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    add_inference_options(p)
    add_view_argument(p, "each sample's cloud, pose and label (errors as scalars)")
    p.set_defaults(func=_evaluate)


def _register_predict(sub: Any) -> None:
    p = sub.add_parser(
        "predict",
        help="pose of the object in clouds, RGB-D captures, recordings or dataset samples",
        description="Predict the object's pose (x, y, yaw in the base frame) in each frame of "
        "each INPUT, and say whether to trust it: below the run's confidence threshold (chosen "
        "on validation at the end of training) the answer is 'no confident pose'. One bad "
        "input gets its own error and the others go on.",
        epilog=PREDICT_EXIT_STATUS,
        formatter_class=KeepLinesFormatter,
    )
    p.add_argument("run", type=Path, metavar="RUN", help="a trained run folder (posevox train)")
    p.add_argument(
        "inputs", nargs="*", metavar="INPUT",
        help="PLY / PCD clouds (camera frame, metres), .npz captures (rgb, depth_m, K), depth "
        "PNGs with their colour image (NAME_depth.png + NAME_rgb.png, NAME-depth.png + "
        "NAME-color.png, depth/NAME.png + rgb/NAME.png), folders of any of these, ROS 1 / ROS 2 "
        "bags and MCAP files (--topic)",
    )
    g = p.add_mutually_exclusive_group()
    g.add_argument("--calib", type=Path, metavar="FILE",
                   help="calibration YAML with T_c2b (4x4 nested list, metres) and, for depth "
                   "PNGs, the intrinsics")
    g.add_argument("--dataset", type=Path, metavar="DIR",
                   help="take T_c2b (and intrinsics, depth scale) from DIR/dataset.json and "
                   "check its workspace and object against the run's")
    p.add_argument("--sample", action="append", default=[], metavar="I",
                   help="predict sample(s) I of --dataset, drawn and printed with their label: "
                   "3, 0,4,7, 10-19 or all (repeatable)")
    p.add_argument("--topic", help="the PointCloud2 topic of recordings (default: the only one)")
    p.add_argument("--depth-scale", type=float, default=None, metavar="M",
                   help="metres per unit of depth PNGs (default: the folder's, else 0.001; "
                   "YCB-Video's 16-bit PNGs: 0.0001)")
    p.add_argument("--force", action="store_true",
                   help="predict although --dataset names another object than the run's")
    p.add_argument("--draw", type=Path, default=None, metavar="PICTURE",
                   help="draw each prediction (the cloud from above and the camera's view, "
                   "the pose, its confidence and the label): PICTURE for one answer, "
                   "PICTURE_0000.png, ... for several (.png, .jpg, .pdf, .svg)")
    p.add_argument("--json", action="store_true",
                   help="print a JSON list on stdout: per frame the pose, ok, confidence, "
                   "threshold, reason (and label), or an error field")
    add_inference_options(p)
    add_view_argument(p, "each frame's cloud, the stages' maps, the pose and the label")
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
    config = None
    if args.position != "auto":
        from dataclasses import replace

        from posevox.training.config import preset_config

        config = replace(preset_config(args.preset, seed=args.seed, epochs=args.epochs),
                         position=args.position)
    run = train(
        args.data,
        args.out,
        preset=args.preset,
        epochs=args.epochs,
        seed=args.seed,
        config=config,
        resume=args.resume,
        weights=weights,
        finetune=args.finetune,
        restart=args.restart,
    )
    print(f"run written to {run}")
    if int(os.environ.get("RANK", "0")) == 0:
        _train_trust(run)
        if not args.no_int8:
            _train_int8(run)
    return 0


def _train_trust(run: Path) -> None:
    """The run's shape trust, fitted on its validation split (posevox.training.trust), or the
    line saying why not; a failure here never loses the run."""
    from posevox.errors import PoseVoxError
    from posevox.training.trust import trust_run

    if not (run / "reference.ply").exists():
        print("no shape trust: the run has no reference cloud (answers are trusted on the "
              "networks' confidence alone)")
        return
    try:
        res = trust_run(run)
    except PoseVoxError as err:
        print(f"no shape trust: {err} (the run is complete; answers are trusted on the "
              "networks' confidence alone)")
        return
    print(f"shape trust: {res['info']['text']} ({res['seconds']:.0f} s; posevox trust)")


def _train_int8(run: Path) -> None:
    """The INT8 graphs of a run just trained, made and checked (posevox.training.int8), or the
    line saying why not; a failure here never loses the run."""
    from posevox.errors import PoseVoxError
    from posevox.training.int8 import int8_unavailable, make_int8

    why = int8_unavailable(run)
    if why is not None:
        print(f"no INT8 graphs: {why}")
        return
    try:
        print(make_int8(run)["line"])
    except PoseVoxError as err:
        print(f"no INT8 graphs: {err} (the run is complete; posevox run serves the float graphs)")


def _evaluate(args: argparse.Namespace) -> int:
    from posevox.training.evaluate import evaluate, format_table

    viewer, on_sample = _evaluate_view(args)
    try:
        res = evaluate(args.run, args.data, args.split, progress=not args.json,
                       config=inference_config(args), force=args.force, on_sample=on_sample)
    finally:
        if viewer is not None:
            viewer.close()
    if args.json:
        slim = {k: v for k, v in res.items() if k != "per_sample"}
        print(json.dumps(slim))
    else:
        print(format_table(res))
        print(f"written: {', '.join(res['files'].values())}")
    finish_view(viewer)
    return 0


def _evaluate_view(args: argparse.Namespace) -> tuple[Any, Any]:
    """With ``--view``: the viewer, its scene logged, and evaluate's ``on_sample`` for it."""
    if args.view is None:
        return None, None
    from posevox.data import read_info
    from posevox.viz.view_runs import view_sample
    from posevox.viz.viewer import eye_from_camera

    info = read_info(args.data)
    ws = info.workspace
    viewer = open_view(args, eye=None if ws is None else eye_from_camera(info.T_c2b, ws))
    viewer.scene({} if ws is None else {info.object: ws}, info.T_c2b)

    def on_sample(i: int, points_c: Any, T_c2b: Any, p: Any, sample: Any) -> None:
        view_sample(viewer, info.object, i, points_c, T_c2b, p, sample)

    return viewer, on_sample


def _single_input(args: argparse.Namespace, n_samples: int) -> bool:
    """Whether the inputs are exactly one frame (then --draw writes PICTURE itself)."""
    files = [Path(i) for i in args.inputs]
    if any(not f.is_file() or f.suffix.lower() in (".bag", ".mcap", ".db3", ".yaml")
           for f in files):
        return False
    return len(files) + n_samples == 1


def _numbered(path: Path, k: int) -> Path:
    return path.with_name(f"{path.stem}_{k:04d}{path.suffix}")


def _predict(args: argparse.Namespace) -> int:
    """Parse, build the frames, answer them through the live chain's stages
    (:func:`posevox.runtime.live.answer_frames`) and report each answer."""
    from posevox.runtime.chain import Chain
    from posevox.runtime.live import answer_frames

    _check_predict_args(args)
    where = _camera_of(args)
    chain = Chain.load([(None, args.run)], where.T_c2b,
                       inference_config(args, keep_maps=args.view is not None))
    est = chain.runs[0][1]
    if where.info is not None:
        est.check_workspace(where.info.workspace, where.dataset_json)
        if not args.force:
            est.run.check_object(where.info.object, where.dataset_json)
    notes: list[str] = []
    losses: dict[str, int | None] = {}
    report = _PredictReport(args, est, where.T_c2b, _single_input(args, len(where.samples)))
    for frame, (answer,) in answer_frames(chain, _predict_frames(args, where, notes, losses)):
        report.add(frame, answer)
    return report.finish(notes, losses)


def _check_predict_args(args: argparse.Namespace) -> None:
    from posevox._io import check_writable
    from posevox.viz.common import check_figure_path

    if not args.inputs and not args.sample:
        raise InputError("predict: give INPUT files or folders, or --dataset DIR --sample I")
    if args.sample and args.dataset is None:
        raise InputError("predict: --sample needs --dataset DIR")
    if args.depth_scale is not None and not args.depth_scale > 0:
        raise InputError(f"predict: --depth-scale must be > 0 metres per unit, got "
                         f"{args.depth_scale}")
    if args.draw is not None:
        check_figure_path(args.draw)
        check_writable(args.draw, "--draw")


@dataclass
class _Camera:
    """What ``--calib`` or ``--dataset`` says of the frames: the camera pose, the intrinsics and
    depth scale of RGB-D pairs, the dataset (its info and the samples asked for)."""

    T_c2b: Any = None
    intrinsics: Any = None
    depth_scale_m: float | None = None
    info: Any = None
    dataset: Any = None
    samples: list[int] = field(default_factory=list)
    dataset_json: str = ""


def _camera_of(args: argparse.Namespace) -> _Camera:
    from posevox.calibration import load_calibration
    from posevox.data import Dataset, read_info
    from posevox.runtime.inputs import parse_samples

    out = _Camera(depth_scale_m=args.depth_scale)
    if args.calib is not None:
        calib = load_calibration(args.calib)
        out.T_c2b, out.intrinsics = calib.T_c2b, calib.intrinsics
    elif args.dataset is not None:
        out.dataset_json = str(args.dataset / "dataset.json")
        if args.sample:
            out.dataset = Dataset.open(args.dataset)
            out.info = out.dataset.info
            for text in args.sample:
                out.samples += parse_samples(text, len(out.dataset))
        else:
            out.info = read_info(args.dataset)
        out.T_c2b, out.intrinsics = out.info.T_c2b, out.info.intrinsics
        if out.depth_scale_m is None and out.info.intrinsics is not None:
            out.depth_scale_m = out.info.depth_scale_m
    return out


def _predict_frames(args: argparse.Namespace, where: _Camera, notes: list[str],
                    losses: dict[str, int | None]) -> Any:
    """The frames to answer: the dataset samples asked for, then every frame of every input
    (what the readers worked around added to ``notes``, damaged recordings to ``losses``)."""
    from posevox.runtime.inputs import dataset_frames, source_frames

    return itertools.chain(
        dataset_frames(where.dataset, where.samples) if where.dataset is not None else (),
        source_frames(args.inputs, topic=args.topic, intrinsics=where.intrinsics,
                      depth_scale_m=where.depth_scale_m, notes=notes, losses=losses),
    )


class _PredictReport:
    """What ``predict`` says of each answer: a line (or the ``--json`` list), a drawing
    (``--draw``), the viewer (``--view``), and the exit status from the counts."""

    def __init__(self, args: argparse.Namespace, est: Any, T_c2b: Any, single: bool) -> None:
        self.args, self.est, self.single, self.T_c2b = args, est, single, T_c2b
        self.viewer = _predict_view(args, est, T_c2b)
        self.out: list[dict[str, Any]] = []
        self.counts = {"ok": 0, "doubt": 0, "error": 0}
        self.drawn: list[Path] = []

    def add(self, f: Any, a: Any) -> None:
        """One frame's answer (its prediction, or why the frame could not be answered)."""
        args, est = self.args, self.est
        entry: dict[str, Any] = {"input": f.name, "file": f.name, "frame": f.index}
        if f.label is not None:
            entry["label"] = {"x_m": f.label[0], "y_m": f.label[1], "yaw_deg": f.label[2]}
        elif f.present is False:
            entry["label"] = {"present": False}
        from posevox.runtime.inputs import camera_T_c2b

        p = a.prediction
        T = camera_T_c2b(self.T_c2b, source=f.T_c2b)  # the pose it was answered in
        self.out.append(entry)
        if p is None:
            self.counts["error"] += 1
            entry["error"] = a.skipped
            _view(self.viewer, len(self.out) - 1, f, None, T, est, a.skipped)
            if not args.json:
                print(f"posevox predict: error: {a.skipped}", file=sys.stderr)
            return
        self.counts["ok" if p.ok else "doubt"] += 1
        entry.update(p.to_json())
        _view(self.viewer, len(self.out) - 1, f, p, T, est)
        if not args.json:
            print(_line(f.name, p, f.label, f.present))
        if args.draw is not None:
            target = args.draw if self.single else _numbered(args.draw, len(self.drawn))
            _draw(target, f, p, T, est)
            self.drawn.append(target)
            entry["drawing"] = str(target)

    def finish(self, notes: list[str], losses: dict[str, int | None]) -> int:
        """The JSON list or the summary, the notes and the damaged recordings' losses, the
        viewer closed; the exit status."""
        from posevox.sensing.recovery import lost_clouds

        out, counts, drawn = self.out, self.counts, self.drawn
        if self.args.json:
            json.dump(out, sys.stdout)
            print()
        else:
            if drawn:
                print(f"drawn: {drawn[0]}" + (f" ... {drawn[-1]} ({len(drawn)})"
                                               if len(drawn) > 1 else ""), file=sys.stderr)
            if len(out) > 1:
                print(f"{len(out)} frames: {counts['ok']} confident poses, {counts['doubt']} "
                      f"without a confident pose, {counts['error']} unreadable", file=sys.stderr)
        for note in notes:  # on stderr with --json too: a cut recording is worth hearing
            print(f"posevox predict: note: {note}", file=sys.stderr)
        for name, lost in losses.items():
            print(f"posevox predict: {name}: a damaged recording, {lost_clouds(lost)} lost",
                  file=sys.stderr)
        finish_view(self.viewer)
        if counts["error"] or losses:
            return 2
        return 1 if counts["doubt"] else 0


def _predict_view(args: argparse.Namespace, est: Any, T: Any) -> Any:
    """With ``--view``: the viewer, the run's workspace logged (its maps kept: keep_maps)."""
    if args.view is None:
        return None
    from posevox.viz.viewer import eye_from_camera

    viewer = open_view(args, eye=None if T is None else eye_from_camera(T, est.workspace))
    viewer.scene({_name(est): est.workspace})
    return viewer


def _name(est: Any) -> str:
    obj = est.run.object
    return obj if isinstance(obj, str) and obj else est.run_dir.name


def _view(viewer: Any, k: int, f: Any, p: Any, T: Any, est: Any, error: str | None = None) -> None:
    if viewer is not None:
        from posevox.viz.view_runs import view_input

        view_input(viewer, k, f, p, T, _name(est), error)


def _line(name: str, p: Any, label: Any, present: bool | None) -> str:
    """One line for a prediction: "no confident pose" first where it is not trusted."""
    if not p.found:
        text = f"{name}: no confident pose: {p.reason}"
    else:
        pose = f"x {p.x_m:.4f} m  y {p.y_m:.4f} m  yaw {p.yaw_deg:.1f} deg"
        if p.ok:
            text = f"{name}: {pose}  confidence {p.confidence:.2f}"
            if p.decided_by == "shape":  # the nets alone were not sure: say who vouched
                text += (f" (the shape vouches: {p.shape_confidence:.2f}; nets "
                         f"{p.nets_confidence:.2f})")
        else:
            text = (f"{name}: no confident pose (confidence {p.confidence:.2f} < "
                    f"{p.threshold:.2f}{': ' + p.reason if p.reason else ''}); best guess {pose}")
    if label is not None:
        x, y, yaw = label
        text += f"  [label x {x:.4f} m  y {y:.4f} m  yaw {yaw:.1f} deg"
        if p.found:
            e = 100 * math.hypot(p.x_m - x, p.y_m - y)
            dyaw = abs((p.yaw_deg - yaw + 180.0) % 360.0 - 180.0)
            text += f": off by {e:.2f} cm, {dyaw:.1f} deg"
        text += "]"
    elif present is False:
        text += "  [label: no object in this scene]"
    return text + (f"  [{p.refine_note}]" if p.refine_note else "")


def _draw(target: Path, f: Any, p: Any, T: Any, est: Any) -> None:
    from posevox.viz.prediction import Drawn, draw_prediction

    draw_prediction(
        target,
        f.cloud.points,
        T,
        shape=f.cloud.shape,
        estimate=Drawn(p.x_m, p.y_m, p.yaw_deg) if p.found else None,
        confidence=p.confidence,
        threshold=p.threshold,
        ok=p.ok,
        reason=p.reason,
        label=None if f.label is None else Drawn(*f.label),
        absent=f.present is False,
        workspace=est.workspace,
        title=f"{f.name}  (run {est.run_dir})",
    )
